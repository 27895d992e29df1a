"""Robot models and registry: URDFs against the published figures (../shared/robots.md), the registry
against the URDFs, and the URDFs through Newton's importer and forward kinematics (CPU)."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from afr_newton import robots, urdf
from afr_newton.config import RewardParams
from afr_newton.robots import ROBOTS, get_robot, shared_joint_range

# Published figures, typed in again from ../shared/robots.md (independent of afr_newton/urdf.py).
# hip: hip-joint position in the trunk (|x|, |y|, z); thigh: thigh-joint offset from the hip joint;
# knee: calf-joint offset from the thigh joint; foot: foot centre from the calf joint (front-left leg).
FIGURES = {
    "go1": dict(
        legs=("FR", "FL", "RR", "RL"), joints=("{}_hip_joint", "{}_thigh_joint", "{}_calf_joint"),
        trunk=5.204, hip=0.591, thigh=0.92, calf=0.1359, foot=0.06, box=(0.3762, 0.0935, 0.114),
        hip_pos=(0.1881, 0.04675, 0.0), thigh_off=(0.0, 0.08, 0.0), knee=(0.0, 0.0, -0.213),
        foot_off=(0.0, 0.0, -0.213), foot_r=0.02,
        limits=((-0.863, 0.863), (-0.686, 4.501), (-2.818, -0.888)),
        effort=(23.7, 23.7, 35.55), velocity=(30.1, 30.1, 20.06),
    ),
    "aliengo": dict(
        legs=("FR", "FL", "RR", "RL"), joints=("{}_hip_joint", "{}_thigh_joint", "{}_calf_joint"),
        trunk=11.644, hip=1.993, thigh=0.639, calf=0.207, foot=0.06, box=(0.647, 0.15, 0.112),
        hip_pos=(0.2407, 0.051, 0.0), thigh_off=(0.0, 0.0868, 0.0), knee=(0.0, 0.0, -0.25),
        foot_off=(0.0, 0.0, -0.25), foot_r=0.0265,
        limits=((-1.2217, 1.2217), (-2.094, 4.189), (-2.775, -0.646)),
        effort=(35.278, 35.278, 44.4), velocity=(20.0, 20.0, 15.89),
    ),
    "anymal_b": dict(
        legs=("RF", "LF", "RH", "LH"), joints=("{}_HAA", "{}_HFE", "{}_KFE"),
        trunk=16.79, hip=1.425, thigh=1.635, calf=0.207, foot=0.140, box=(0.531, 0.27, 0.24),
        hip_pos=(0.277, 0.116, 0.0), thigh_off=(0.0635, 0.041, 0.0), knee=(0.0, 0.109, -0.25),
        foot_off=(0.1, -0.02, -0.298), foot_r=0.031,  # (+-0.1, -+0.02): y inward
        limits=((-9.42, 9.42),) * 3, effort=(80.0, 80.0, 80.0), velocity=(15.0, 15.0, 15.0), total=30.4,
    ),
    "spot": dict(
        legs=("fr", "fl", "hr", "hl"), joints=("{}_hx", "{}_hy", "{}_kn"),
        trunk=32.86, hip=1.68, thigh=2.34, calf_plus_foot=0.35, box=None,
        hip_pos=(0.29785, 0.055, 0.0), thigh_off=(0.0, 0.1109, 0.0), knee=(0.025, 0.0, -0.3205),
        foot_off=(0.0, 0.0, -0.3365), foot_r=0.036,
        limits=((-0.785, 0.785), (-0.899, 2.295), (-2.793, -0.25)),
        effort=(45.0, 45.0, 113.0), velocity=(15.0, 15.0, 15.0), total=50.34,
    ),
}


def _vec(text: str | None) -> np.ndarray:
    return np.array([float(v) for v in (text or "0 0 0").split()])


def _parse(name: str):
    root = ET.parse(get_robot(name).urdf).getroot()
    links = {el.get("name"): el for el in root.findall("link")}
    joints = {el.get("name"): el for el in root.findall("joint")}
    return root, links, joints


def _mass(link: ET.Element) -> float:
    return float(link.find("inertial/mass").get("value"))


def name_is_anymal(prefix: str) -> bool:
    return prefix in ("LF", "RF", "LH", "RH")


def _signs(leg: str) -> tuple[float, float]:
    """(sx, sy): +1 front / -1 rear, +1 left / -1 right, from a vendor leg prefix."""
    if name_is_anymal(leg):  # LF, RF, LH, RH
        front, left = leg[1] == "F", leg[0] == "L"
    else:  # FR, FL, RR, RL (Unitree); fr, fl, hr, hl (Spot)
        front, left = leg[0].upper() == "F", leg[1].upper() == "L"
    return (1.0 if front else -1.0, 1.0 if left else -1.0)


# ---------------------------------------------------------------------------------------------------
# URDF files against the figures
# ---------------------------------------------------------------------------------------------------


def test_generated_files_up_to_date():
    assert urdf.stale_files() == [], "run `python -m afr_newton.urdf` to regenerate assets/robots"


@pytest.mark.parametrize("name", ROBOTS)
def test_urdf_header_names_sources(name):
    text = get_robot(name).urdf.read_text()
    assert text.startswith("<!--")
    header = text[: text.index("-->")]
    assert "../shared/robots.md" in header
    assert "Total mass of this model" in header


@pytest.mark.parametrize("name", ROBOTS)
def test_urdf_masses(name):
    fig = FIGURES[name]
    spec = get_robot(name)
    _, links, _ = _parse(name)
    assert _mass(links[spec.base_body]) == pytest.approx(fig["trunk"])
    for leg in fig["legs"]:
        assert _mass(links[f"{leg}_hip"]) == pytest.approx(fig["hip"])
        assert _mass(links[f"{leg}_thigh"]) == pytest.approx(fig["thigh"])
        if "calf_plus_foot" in fig:  # Spot: the published lower-leg mass includes the foot body
            assert _mass(links[f"{leg}_calf"]) + _mass(links[f"{leg}_foot"]) == pytest.approx(fig["calf_plus_foot"])
        else:
            assert _mass(links[f"{leg}_calf"]) == pytest.approx(fig["calf"])
            assert _mass(links[f"{leg}_foot"]) == pytest.approx(fig["foot"])
    total = sum(_mass(el) for el in links.values())
    assert total == pytest.approx(spec.total_mass, abs=1e-6)
    if "total" in fig:
        assert total == pytest.approx(fig["total"], abs=0.05)
    assert spec.nominal_masses == pytest.approx(
        (_mass(links[spec.base_body]), _mass(links[spec.link_groups["hip"][0]]),
         _mass(links[spec.link_groups["thigh"][0]]), _mass(links[spec.link_groups["calf"][0]])))
    assert len(links) == 17


def test_unitree_total_mass_without_rotors():
    # Rotors are not bodies: Go1 ends at 12.03 kg, Aliengo at 23.24 kg (URDF sums with rotors 13.10 / 24.94).
    assert get_robot("go1").total_mass == pytest.approx(13.10 - 12 * 0.089, abs=0.01)
    assert get_robot("aliengo").total_mass == pytest.approx(24.94 - 4 * (0.146 + 0.146 + 0.132), abs=0.01)


@pytest.mark.parametrize("name", ROBOTS)
def test_urdf_joint_limits_and_kinematics(name):
    fig = FIGURES[name]
    _, links, joints = _parse(name)
    revolute = [n for n, j in joints.items() if j.get("type") == "revolute"]
    assert len(revolute) == 12
    for leg in fig["legs"]:
        sx, sy = _signs(leg)
        names = [pattern.format(leg) for pattern in fig["joints"]]
        for k, jname in enumerate(names):
            lim = joints[jname].find("limit")
            assert float(lim.get("lower")) == pytest.approx(fig["limits"][k][0])
            assert float(lim.get("upper")) == pytest.approx(fig["limits"][k][1])
            assert float(lim.get("effort")) == pytest.approx(fig["effort"][k])
            assert float(lim.get("velocity")) == pytest.approx(fig["velocity"][k])
            assert _vec(joints[jname].find("axis").get("xyz")) == pytest.approx((1, 0, 0) if k == 0 else (0, 1, 0))
        hip, thigh, calf = (_vec(joints[n].find("origin").get("xyz")) for n in names)
        hx, hy, hz = fig["hip_pos"]
        assert hip == pytest.approx((sx * hx, sy * hy, hz))
        tx, ty, tz = fig["thigh_off"]
        assert thigh == pytest.approx((sx * tx if name_is_anymal(leg) else tx, sy * ty, tz))
        kx, ky, kz = fig["knee"]
        assert calf == pytest.approx((kx, sy * ky, kz))
        foot_joint = next(j for j in joints.values() if j.find("child").get("link") == f"{leg}_foot")
        assert foot_joint.get("type") == "fixed"
        fx, fy, fz = fig["foot_off"]
        foot = _vec(foot_joint.find("origin").get("xyz"))
        assert foot == pytest.approx((sx * fx if name_is_anymal(leg) else fx, sy * fy, fz))
        radius = float(links[f"{leg}_foot"].find("collision/geometry/sphere").get("radius"))
        assert radius == pytest.approx(fig["foot_r"])
        calf_geom = links[f"{leg}_calf"].find("collision/geometry")[0]
        assert calf_geom.tag in ("capsule", "cylinder")
        assert float(calf_geom.get("radius")) < radius
    if fig["box"] is not None:
        box = links[get_robot(name).base_body].find("collision/geometry/box")
        assert _vec(box.get("size")) == pytest.approx(fig["box"])


@pytest.mark.parametrize("name", ROBOTS)
def test_link_lengths(name):
    """Thigh length (thigh joint -> knee) and effective calf length (knee -> foot centre)."""
    fig = FIGURES[name]
    desc = urdf.description(name)
    for leg in desc.legs:
        assert np.linalg.norm(leg.calf_joint.origin) == pytest.approx(np.linalg.norm(fig["knee"]))
        assert np.linalg.norm(leg.foot_origin) == pytest.approx(np.linalg.norm(fig["foot_off"]))
    if name == "go1":
        assert np.linalg.norm(fig["knee"]) == pytest.approx(0.213)
    if name == "anymal_b":
        assert np.linalg.norm(fig["foot_off"]) == pytest.approx(0.314, abs=1e-3)


@pytest.mark.parametrize("name", ROBOTS)
def test_inertias_physical(name):
    _, links, _ = _parse(name)
    for link in links.values():
        el = link.find("inertial/inertia")
        i = np.array([[float(el.get("ixx")), float(el.get("ixy")), float(el.get("ixz"))],
                      [float(el.get("ixy")), float(el.get("iyy")), float(el.get("iyz"))],
                      [float(el.get("ixz")), float(el.get("iyz")), float(el.get("izz"))]])
        ev = np.linalg.eigvalsh(i)
        assert ev.min() > 0.0
        assert ev[0] + ev[1] >= ev[2] * (1.0 - 1e-9)  # triangle inequality of principal moments


def test_solid_inertia_formulas():
    m, r = 2.0, 0.05
    sphere = urdf.solid_inertia(urdf.Sphere(r), m)
    assert np.diag(sphere) == pytest.approx([0.4 * m * r * r] * 3)
    # A capsule with a zero-length segment is a sphere; a thin one is a rod (m h^2 / 12 transverse).
    assert urdf.solid_inertia(urdf.Capsule(r, (0, 0, 0), (0, 0, 0)), m) == pytest.approx(sphere)
    rod = urdf.solid_inertia(urdf.Capsule(1e-6, (0, 0, 0), (0, 0, 1.0)), m)
    assert rod[0, 0] == pytest.approx(m / 12.0, rel=1e-4)
    box = urdf.solid_inertia(urdf.Box((1.0, 2.0, 3.0)), 12.0)
    assert np.diag(box) == pytest.approx([13.0, 10.0, 5.0])
    # A cylinder along x: axial moment m r^2 / 2 about x.
    cyl = urdf.solid_inertia(urdf.Cylinder(r, (-0.1, 0, 0), (0.1, 0, 0)), m)
    assert cyl[0, 0] == pytest.approx(0.5 * m * r * r)
    assert cyl[1, 1] == pytest.approx(m * (3 * r * r + 0.04) / 12.0)


# ---------------------------------------------------------------------------------------------------
# Registry
# ---------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ROBOTS)
def test_spec_consistent_with_urdf(name):
    fig = FIGURES[name]
    spec = get_robot(name)
    _, links, joints = _parse(name)
    assert spec.urdf.is_absolute() and spec.urdf.is_file()
    assert spec.name == name
    assert spec.leg_names == fig["legs"]
    assert spec.joint_names == tuple(p.format(leg) for leg in fig["legs"] for p in fig["joints"])
    for field in ("q_init", "q_stand", "kp", "kd", "effort_limit", "velocity_limit", "joint_lower",
                  "joint_upper", "armature"):
        assert len(getattr(spec, field)) == 12, field
    assert set(spec.link_groups) == {"base", "hip", "thigh", "calf"}
    assert spec.link_groups["base"] == (spec.base_body,)
    for group in ("hip", "thigh", "calf"):
        assert spec.link_groups[group] == tuple(f"{leg}_{group}" for leg in spec.leg_names)
    assert spec.foot_bodies == tuple(f"{leg}_foot" for leg in spec.leg_names)
    for body in (*spec.foot_bodies, *(b for g in spec.link_groups.values() for b in g)):
        assert body in links
    for k, jname in enumerate(spec.joint_names):
        lim = joints[jname].find("limit")
        assert spec.joint_lower[k] == float(lim.get("lower"))
        assert spec.joint_upper[k] == float(lim.get("upper"))
        assert spec.effort_limit[k] == float(lim.get("effort"))
        assert spec.velocity_limit[k] == float(lim.get("velocity"))
    assert all(k > 0 for k in spec.kp) and all(d > 0 for d in spec.kd) and all(a >= 0 for a in spec.armature)


@pytest.mark.parametrize("name", ROBOTS)
def test_postures_inside_limits(name):
    spec = get_robot(name)
    lo, hi = spec.joint_lower, spec.joint_upper
    for pose in (spec.q_init, spec.q_stand):
        assert all(a <= q <= b for a, q, b in zip(lo, pose, hi, strict=True)), pose
    # q_init is also inside the soft limits of the Position Limits reward term.
    slo, shi = robots.soft_limits(spec, RewardParams().soft_position_fraction)
    assert all(a <= q <= b for a, q, b in zip(slo, spec.q_init, shi, strict=True))


def test_go1_values():
    spec = get_robot("go1")
    assert spec.kp == (30.0,) * 12 and spec.kd == (0.8,) * 12
    assert spec.joint_names[:3] == ("FR_hip_joint", "FR_thigh_joint", "FR_calf_joint")
    for leg in range(4):
        hip, thigh, calf = spec.q_init[3 * leg: 3 * leg + 3]
        assert hip == 0.0 and 1.1 <= thigh <= 1.3 and calf == pytest.approx(-2.6, abs=0.1)
    assert spec.q_stand == pytest.approx((-0.1, 0.8, -1.5, 0.1, 0.8, -1.5, -0.1, 1.0, -1.5, 0.1, 1.0, -1.5))
    assert 0.30 < spec.nominal_height < 0.34
    assert spec.armature == pytest.approx((0.004, 0.004, 0.0091) * 4)


def test_folded_posture_is_the_same_leg_geometry():
    """q_init puts every robot's thigh line 1.2 rad behind and foot line 1.4 rad ahead of the vertical
    (front legs; mirrored for ANYmal's hind legs), like Go1's (0, 1.2, -2.6)."""
    for name in ROBOTS:
        spec = get_robot(name)
        desc = urdf.description(name)
        q = dict(zip(spec.joint_names, spec.q_init, strict=True))
        feet = urdf.foot_positions(desc, q)
        for leg in desc.legs:
            sign = -1.0 if name == "anymal_b" and leg.hip_joint.origin[0] < 0 else 1.0
            knee = np.asarray(leg.hip_joint.origin) + np.asarray(leg.thigh_joint.origin)
            rot = urdf.axis_angle_matrix((0, 1, 0), q[leg.thigh_joint.name])
            knee_pos = knee + rot @ np.asarray(leg.calf_joint.origin)
            thigh_vec = knee_pos - knee
            foot_vec = feet[leg.prefix] - knee_pos
            thigh_angle = math.atan2(-thigh_vec[0], -thigh_vec[2])  # Unitree convention: + = knee back
            foot_angle = math.atan2(-foot_vec[0], -foot_vec[2])
            assert sign * thigh_angle == pytest.approx(1.2, abs=2e-3), (name, leg.prefix)
            assert sign * foot_angle == pytest.approx(-1.4, abs=2e-3), (name, leg.prefix)


@pytest.mark.parametrize("name", ROBOTS)
def test_policy_frame_reads_every_leg_as_a_go1_leg(name):
    """Seen through joint_sign (the policy's frame), each robot's hind legs hold the front legs' folded pose, and
    every leg stands thigh forward of the fold and calf bent back, as Go1's do: so a Go1 policy's fold and
    unfold mean the same on each leg (ANYmal B's hind knees bend the other way in the robot's own frame)."""
    spec = get_robot(name)
    sign = np.asarray(spec.joint_sign)
    assert set(sign.tolist()) <= {-1.0, 1.0}
    q_init = (sign * np.asarray(spec.q_init)).reshape(4, 3)
    q_stand = (sign * np.asarray(spec.q_stand)).reshape(4, 3)
    np.testing.assert_allclose(q_init[2:], q_init[:2], atol=1e-9)
    assert np.all(q_init[:, 1] > 1.0) and np.all(q_init[:, 2] < -2.0)
    assert np.all(q_stand[:, 1] > 0.0) and np.all(q_stand[:, 2] < 0.0)


def test_shared_joint_range_is_the_overlap_in_the_policy_frame():
    go1 = get_robot("go1")
    lo, hi = shared_joint_range(get_robot("aliengo"), go1)
    assert lo[0] == pytest.approx(-0.863, abs=1e-3) and hi[0] == pytest.approx(0.863, abs=1e-3)  # Aliengo's: 1.22
    assert (lo[1], hi[1]) == pytest.approx((go1.joint_lower[1], 4.189), abs=1e-3)  # the two ranges' overlap
    anymal = get_robot("anymal_b")
    lo, hi = shared_joint_range(anymal, go1)
    k = 7  # a hind thigh: mirrored, so Go1's range flipped
    assert (lo[k], hi[k]) == pytest.approx((-go1.joint_upper[k], -go1.joint_lower[k]))
    assert shared_joint_range(go1, go1) == (go1.joint_lower, go1.joint_upper)


def test_get_robot_names():
    assert ROBOTS == ("go1", "aliengo", "anymal_b", "spot")
    assert get_robot("Go1").name == "go1"
    assert get_robot("ANYMAL_B").name == "anymal_b"
    with pytest.raises(ValueError) as err:
        get_robot("a1")
    for name in ROBOTS:
        assert name in str(err.value)
    spec = get_robot("go1")
    spec.link_groups["hip"] = ()
    assert get_robot("go1").link_groups["hip"] != ()  # callers cannot edit the registry


@pytest.mark.parametrize("name", ROBOTS)
def test_nominal_height_matches_fk(name):
    spec = get_robot(name)
    assert spec.nominal_height == pytest.approx(robots.compute_nominal_height(name), abs=0.01)
    # Level-trunk FK by hand for the symmetric poses: foot depth + radius brackets the value.
    desc = urdf.description(name)
    feet = urdf.foot_positions(desc, dict(zip(spec.joint_names, spec.q_stand, strict=True)))
    depths = [-p[2] + desc.legs[0].foot_radius for p in feet.values()]
    assert min(depths) - 1e-4 <= spec.nominal_height <= max(depths) + 1e-4


# ---------------------------------------------------------------------------------------------------
# Newton's importer and forward kinematics
# ---------------------------------------------------------------------------------------------------


def _newton_model(name: str):
    newton = pytest.importorskip("newton")
    spec = get_robot(name)
    builder = newton.ModelBuilder()
    builder.add_urdf(str(spec.urdf), floating=True, collapse_fixed_joints=False)
    return newton, spec, builder


def _suffix_index(labels, name: str) -> int:
    hits = [i for i, label in enumerate(labels) if label == name or label.endswith("/" + name)]
    assert len(hits) == 1, (name, labels)
    return hits[0]


@pytest.mark.parametrize("name", ROBOTS)
def test_newton_import(name):
    _, spec, b = _newton_model(name)
    assert b.body_count == 17  # trunk + 4 x (hip, thigh, calf, foot): the fixed feet are kept
    assert b.joint_count == 17  # free base + 12 revolute + 4 fixed
    for jname in spec.joint_names:
        assert any(label.endswith(jname) for label in b.joint_label), jname
    for body in (spec.base_body, *spec.foot_bodies, *(x for g in spec.link_groups.values() for x in g)):
        _suffix_index(b.body_label, body)
    assert sum(b.body_mass) == pytest.approx(spec.total_mass, abs=1e-4)
    # Limits came through in policy order via the labels.
    for k, jname in enumerate(spec.joint_names):
        dof = b.joint_qd_start[_suffix_index(b.joint_label, jname)]
        assert b.joint_limit_lower[dof] == pytest.approx(spec.joint_lower[k])
        assert b.joint_limit_upper[dof] == pytest.approx(spec.joint_upper[k])
        assert b.joint_effort_limit[dof] == pytest.approx(spec.effort_limit[k])


def _lowest_points(model, body_q: np.ndarray) -> list[tuple[int, int, float]]:
    """(shape, body, lowest world z [m]) of every collision primitive."""
    import newton

    types = model.shape_type.numpy()
    scales = model.shape_scale.numpy()
    xforms = model.shape_transform.numpy()
    bodies = model.shape_body.numpy()
    out = []
    for s, (t, sc, tf, b) in enumerate(zip(types, scales, xforms, bodies, strict=True)):
        bq = body_q[b]
        pos, rot = _compose(bq, tf)
        if t == newton.GeoType.SPHERE:
            z = pos[2] - sc[0]
        elif t == newton.GeoType.CAPSULE:
            az = rot[2, 2]
            z = pos[2] - abs(az) * sc[1] - sc[0]
        elif t == newton.GeoType.CYLINDER:
            az = rot[2, 2]
            z = pos[2] - abs(az) * sc[1] - sc[0] * math.sqrt(max(0.0, 1.0 - az * az))
        elif t == newton.GeoType.BOX:
            corners = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)]) * sc
            z = float(np.min(pos[2] + corners @ rot[2]))
        else:
            raise AssertionError(f"unexpected shape type {t}")
        out.append((s, int(b), float(z)))
    return out


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def _compose(body_tf: np.ndarray, shape_tf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    rb = _quat_matrix(body_tf[3:7])
    rs = _quat_matrix(shape_tf[3:7])
    return body_tf[:3] + rb @ shape_tf[:3], rb @ rs


@pytest.mark.parametrize("name", ROBOTS)
def test_newton_stand_pose_feet_lowest(name):
    """Stand pose through Newton's FK: the level-trunk foot positions reproduce nominal_height (within 1 cm),
    and standing at (nominal_height, stance pitch) puts every foot sphere on z = 0 with every other collision
    shape above the ground."""
    newton, spec, b = _newton_model(name)
    model = b.finalize(device="cpu")
    q = model.joint_q.numpy()
    free = _suffix_index(b.joint_label, "floating_base")
    base = b.joint_q_start[free]
    for k, jname in enumerate(spec.joint_names):
        q[b.joint_q_start[_suffix_index(b.joint_label, jname)]] = spec.q_stand[k]
    height, pitch = robots.stance(spec)

    def fk(base_pos, base_quat) -> np.ndarray:
        q[base: base + 3] = base_pos
        q[base + 3: base + 7] = base_quat
        state = model.state()
        import warp as wp

        joint_q = wp.array(q, dtype=wp.float32, device="cpu")
        newton.eval_fk(model, joint_q, model.joint_qd, state)
        return state.body_q.numpy()

    # 1) Level trunk at the origin: nominal height from Newton's foot positions.
    body_q = fk((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    feet = {leg: body_q[_suffix_index(b.body_label, f"{leg}_foot")] for leg in spec.leg_names}
    radius = FIGURES[name]["foot_r"]
    front = np.mean([p[:3] for p in feet.values() if p[0] > 0], axis=0)
    rear = np.mean([p[:3] for p in feet.values() if p[0] < 0], axis=0)
    phi = math.atan2(front[2] - rear[2], front[0] - rear[0])
    newton_height = radius - (-math.sin(phi) * front[0] + math.cos(phi) * front[2])
    assert newton_height == pytest.approx(spec.nominal_height, abs=0.01)
    assert phi == pytest.approx(pitch, abs=1e-3)

    # 2) Standing: trunk at nominal height, pitched so that all four feet touch.
    body_q = fk((0.0, 0.0, spec.nominal_height), (0.0, math.sin(0.5 * pitch), 0.0, math.cos(0.5 * pitch)))
    foot_bodies = {_suffix_index(b.body_label, f) for f in spec.foot_bodies}
    lowest = _lowest_points(model, body_q)
    foot_z = [z for _, body, z in lowest if body in foot_bodies]
    other_z = [z for _, body, z in lowest if body not in foot_bodies]
    assert len(foot_z) == 4
    assert foot_z == pytest.approx([0.0] * 4, abs=2e-3)
    assert min(other_z) > max(foot_z) + 0.005, "a non-foot shape reaches the ground before the feet"


@pytest.mark.parametrize("name", ROBOTS)
def test_newton_no_self_penetration(name):
    """In q_init and q_stand no pair of collision shapes that Newton does not filter overlaps (the robot
    starts an episode without internal contact forces)."""
    newton, spec, b = _newton_model(name)
    import warp as wp

    model = b.finalize(device="cpu")
    pipeline = newton.CollisionPipeline(model)
    contacts = pipeline.contacts()
    shape_body = model.shape_body.numpy()
    for pose in (spec.q_init, spec.q_stand):
        q = model.joint_q.numpy()
        q[2] = 5.0  # far above the (absent) ground
        for k, jname in enumerate(spec.joint_names):
            q[b.joint_q_start[_suffix_index(b.joint_label, jname)]] = pose[k]
        state = model.state()
        newton.eval_fk(model, wp.array(q, dtype=wp.float32, device="cpu"), model.joint_qd, state)
        pipeline.collide(state, contacts)
        n = int(contacts.rigid_contact_count.numpy()[0])
        body_q = state.body_q.numpy()
        s0, s1 = contacts.rigid_contact_shape0.numpy()[:n], contacts.rigid_contact_shape1.numpy()[:n]
        p0, p1 = contacts.rigid_contact_point0.numpy()[:n], contacts.rigid_contact_point1.numpy()[:n]
        normal = contacts.rigid_contact_normal.numpy()[:n]
        thick = contacts.rigid_contact_margin0.numpy()[:n] + contacts.rigid_contact_margin1.numpy()[:n]
        for i in range(n):
            b0, b1 = body_q[shape_body[s0[i]]], body_q[shape_body[s1[i]]]
            w0 = b0[:3] + _quat_matrix(b0[3:7]) @ p0[i]
            w1 = b1[:3] + _quat_matrix(b1[3:7]) @ p1[i]
            gap = float(normal[i] @ (w1 - w0)) - float(thick[i])
            pair = (b.body_label[shape_body[s0[i]]], b.body_label[shape_body[s1[i]]])
            assert gap > 0.005, (pose, pair, gap)


def test_pd_gain_override_reaches_every_joint_and_leaves_the_registry():
    spec = get_robot("go1", kp=35.0, kd=0.5)
    assert spec.kp == (35.0,) * 12 and spec.kd == (0.5,) * 12
    assert get_robot("go1").kp == (30.0,) * 12 and get_robot("go1").kd == (0.8,) * 12
    assert get_robot("go1", kd=0.5).kp == (30.0,) * 12
    with pytest.raises(ValueError, match="kp must be > 0"):
        get_robot("go1", kp=0.0)


def test_a_transfer_robot_stops_at_the_training_robots_joint_range():
    """EnvCfg.joint_range_robot reaches the Newton model: Aliengo's hips stop at Go1's +-0.863 rad, not its own
    +-1.222; without it the URDF's limits stay."""
    pytest.importorskip("newton")
    from afr_newton.scene import build_robot

    spec = get_robot("aliengo")
    for shared, expect in ((None, spec.joint_upper[0]), (shared_joint_range(spec, get_robot("go1")), 0.863)):
        robot, info = build_robot(spec, shared)
        hip = int(info["policy_to_dof"][0])
        assert robot.joint_limit_upper[hip] == pytest.approx(expect, abs=1e-3)
        assert robot.joint_limit_lower[hip] == pytest.approx(-expect, abs=1e-3)
