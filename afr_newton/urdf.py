"""URDF generator for the project's four quadruped models.

A robot is described with small frozen dataclasses (``RobotDescription`` -> ``Leg`` -> ``Link`` / ``Joint``,
collision primitives ``Box`` / ``Sphere`` / ``Cylinder`` / ``Capsule``) filled in from the published figures in
``../shared/robots.md``; ``to_urdf`` turns a description into URDF text. Every model has the same topology:

    trunk (floating; box collision)
      <LEG>_hip    revolute, axis x   (abduction; short cylinder collision)
        <LEG>_thigh  revolute, axis y (capsule collision)
          <LEG>_calf   revolute, axis y (capsule collision)
            <LEG>_foot   fixed       (sphere collision, the only intended ground contact when standing)

Masses are the published link masses. Inertias are NOT the vendors' values: every link's inertia tensor is
that of a solid, uniform-density primitive (the link's collision shape) of the link's mass, taken about the
shape's centre (the trunk of Go1 keeps its published COM). Rotors of the Unitree URDFs are not bodies here;
their reflected inertia is the joint armature stored in ``afr_newton.robots`` (URDF has no armature field),
and their mass is left out of the model (each model's header comment gives the total mass it ends with).

Capsules are written as ``<capsule radius=".." height=".."/>``, the element Newton's URDF importer reads:
``height`` is the length of the cylindrical segment between the two hemisphere centres (``2 * half_height``
in Newton). Cylinders and capsules are along the local z axis of their ``<origin>`` frame (URDF convention).

Regenerate all model files with ``python -m afr_newton.urdf`` (``--check`` only compares).
Units: SI (m, kg, kg m^2, rad, N m, rad/s).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

Vec3 = tuple[float, float, float]

ASSET_DIR: Path = Path(__file__).resolve().parents[1] / "assets" / "robots"
"""Where the generated URDF files live (``<repo>/assets/robots``)."""

# ---------------------------------------------------------------------------------------------------
# Collision primitives and their solid-body inertia
# ---------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Box:
    """Axis-aligned box: full edge lengths ``size`` [m], centred at ``center`` [m] in the link frame."""

    size: Vec3
    center: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Sphere:
    """Sphere of ``radius`` [m] centred at ``center`` [m] in the link frame."""

    radius: float
    center: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Cylinder:
    """Solid cylinder of ``radius`` [m] whose flat faces are centred at ``start`` and ``end`` [m]."""

    radius: float
    start: Vec3
    end: Vec3


@dataclass(frozen=True)
class Capsule:
    """Capsule of ``radius`` [m]: the segment ``start`` -> ``end`` [m] swept by a sphere (the hemisphere
    centres are ``start`` and ``end``, so the capsule reaches ``radius`` beyond both)."""

    radius: float
    start: Vec3
    end: Vec3


Shape = Box | Sphere | Cylinder | Capsule


def shape_center(shape: Shape) -> np.ndarray:
    """Geometric centre of a primitive in the link frame [m]."""
    if isinstance(shape, Box | Sphere):
        return np.asarray(shape.center, dtype=float)
    return 0.5 * (np.asarray(shape.start, dtype=float) + np.asarray(shape.end, dtype=float))


def _segment(shape: Cylinder | Capsule) -> tuple[float, np.ndarray]:
    """Length [m] and unit direction of a cylinder's / capsule's axis (+z when degenerate)."""
    d = np.asarray(shape.end, dtype=float) - np.asarray(shape.start, dtype=float)
    length = float(np.linalg.norm(d))
    return length, (d / length if length > 0.0 else np.array([0.0, 0.0, 1.0]))


def axis_rpy(direction: np.ndarray) -> Vec3:
    """URDF roll-pitch-yaw [rad] of a frame whose local +z points along the unit vector ``direction``.

    With yaw = 0, R = Ry(pitch) Rx(roll) maps z to (sin p cos r, -sin r, cos p cos r)."""
    dx, dy, dz = (float(v) for v in direction)
    roll = -math.asin(max(-1.0, min(1.0, dy)))
    pitch = math.atan2(dx, dz) if math.hypot(dx, dz) > 1e-12 else 0.0
    return (roll, pitch, 0.0)


def rpy_matrix(rpy: Vec3) -> np.ndarray:
    """Rotation matrix of URDF fixed-axis roll-pitch-yaw angles [rad]: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    return rz @ ry @ rx


def shape_origin(shape: Shape) -> tuple[np.ndarray, Vec3]:
    """``<origin>`` (xyz [m], rpy [rad]) of a primitive's URDF element: its centre, z along its axis."""
    if isinstance(shape, Box | Sphere):
        return shape_center(shape), (0.0, 0.0, 0.0)
    _, direction = _segment(shape)
    if direction[2] < 0.0:  # both primitives are symmetric end to end: prefer the upward axis (simpler rpy)
        direction = -direction
    return shape_center(shape), axis_rpy(direction)


def solid_inertia(shape: Shape, mass: float) -> np.ndarray:
    """Inertia tensor [kg m^2] of a solid, uniform primitive of ``mass`` [kg] about its own centre, expressed
    in the link frame (principal tensor rotated by the primitive's orientation)."""
    if isinstance(shape, Box):
        a, b, c = shape.size
        local = mass / 12.0 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])
        return local
    if isinstance(shape, Sphere):
        return np.eye(3) * (0.4 * mass * shape.radius**2)
    r = shape.radius
    h, direction = _segment(shape)
    if isinstance(shape, Cylinder):
        axial = 0.5 * mass * r * r
        transverse = mass * (3.0 * r * r + h * h) / 12.0
    else:
        # Capsule: cylinder of length h plus two hemispheres (one sphere) of radius r, same density.
        v_cyl = math.pi * r * r * h
        v_sph = 4.0 / 3.0 * math.pi * r**3
        m_cyl = mass * v_cyl / (v_cyl + v_sph)
        m_sph = mass - m_cyl
        axial = 0.5 * m_cyl * r * r + 0.4 * m_sph * r * r
        # Hemisphere about its own centroid (3r/8 from the flat face), moved by parallel axis to the capsule
        # centre: I = 2/5 (m/2) r^2 + (m/2) (h^2/4 + 3 h r / 8) per cap; both caps together:
        transverse = m_cyl * (r * r / 4.0 + h * h / 12.0) + m_sph * (0.4 * r * r + h * h / 4.0 + 3.0 * h * r / 8.0)
    local = np.diag([transverse, transverse, axial])
    rot = rpy_matrix(axis_rpy(direction))
    return rot @ local @ rot.T


# ---------------------------------------------------------------------------------------------------
# Typed robot description
# ---------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Link:
    """A rigid link: published ``mass`` [kg], one collision ``shape``, optional published ``com`` [m]
    (default: the shape's centre). ``note`` is written next to the link in the URDF."""

    name: str
    mass: float
    shape: Shape
    com: Vec3 | None = None
    note: str = ""

    @property
    def center_of_mass(self) -> np.ndarray:
        """COM in the link frame [m]."""
        return np.asarray(self.com, dtype=float) if self.com is not None else shape_center(self.shape)

    @property
    def inertia(self) -> np.ndarray:
        """Inertia about the COM [kg m^2]: the solid primitive's (see module docstring)."""
        return solid_inertia(self.shape, self.mass)


@dataclass(frozen=True)
class Joint:
    """A revolute joint: ``origin`` [m] of the child frame in the parent link frame (no rotation), unit
    ``axis``, position limits ``lower``/``upper`` [rad], ``effort`` [N m] and ``velocity`` [rad/s] limits."""

    name: str
    origin: Vec3
    axis: Vec3
    lower: float
    upper: float
    effort: float
    velocity: float


@dataclass(frozen=True)
class Leg:
    """One leg: hip (axis x), thigh and calf (axis y) revolute joints and the fixed foot.
    ``foot_origin`` [m] is the foot-sphere centre in the calf frame."""

    prefix: str
    hip_joint: Joint
    hip: Link
    thigh_joint: Joint
    thigh: Link
    calf_joint: Joint
    calf: Link
    foot_joint_name: str
    foot_origin: Vec3
    foot: Link

    @property
    def joints(self) -> tuple[Joint, Joint, Joint]:
        """The three revolute joints, hip -> calf."""
        return (self.hip_joint, self.thigh_joint, self.calf_joint)

    @property
    def links(self) -> tuple[Link, Link, Link, Link]:
        """Hip, thigh, calf and foot links."""
        return (self.hip, self.thigh, self.calf, self.foot)

    @property
    def foot_radius(self) -> float:
        """Foot-sphere radius [m]."""
        assert isinstance(self.foot.shape, Sphere)
        return self.foot.shape.radius


@dataclass(frozen=True)
class RobotDescription:
    """A whole quadruped. ``legs`` are in URDF order (the vendor's); ``header`` is the provenance comment."""

    name: str
    trunk: Link
    legs: tuple[Leg, ...]
    header: str

    @property
    def links(self) -> tuple[Link, ...]:
        return (self.trunk, *(link for leg in self.legs for link in leg.links))

    @property
    def joints(self) -> tuple[Joint, ...]:
        return tuple(j for leg in self.legs for j in leg.joints)

    @property
    def total_mass(self) -> float:
        """Sum of all link masses [kg]."""
        return float(sum(link.mass for link in self.links))

    def leg(self, prefix: str) -> Leg:
        for leg in self.legs:
            if leg.prefix == prefix:
                return leg
        raise KeyError(f"{self.name} has no leg {prefix!r}; legs are {[lg.prefix for lg in self.legs]}")

    def joint(self, name: str) -> Joint:
        for j in self.joints:
            if j.name == name:
                return j
        raise KeyError(f"{self.name} has no joint {name!r}")


def _leg(
    prefix: str,
    joint_names: tuple[str, str, str],
    *,
    hip_origin: Vec3,
    thigh_origin: Vec3,
    knee_origin: Vec3,
    foot_origin: Vec3,
    masses: tuple[float, float, float, float],
    hip_shape: Cylinder,
    thigh_radius: float,
    calf_radius: float,
    foot_radius: float,
    limits: tuple[tuple[float, float], tuple[float, float], tuple[float, float]],
    effort: Vec3,
    velocity: Vec3,
    thigh_start: Vec3 = (0.0, 0.0, 0.0),
    notes: tuple[str, str, str, str] = ("", "", "", ""),
) -> Leg:
    """One leg from its kinematic figures. The thigh capsule runs ``thigh_start`` -> knee joint, the calf
    capsule knee -> foot-sphere centre (so with ``calf_radius < foot_radius`` the calf's lower cap lies
    inside the foot sphere and the foot stays the lowest point of a standing leg)."""
    if calf_radius >= foot_radius:
        raise ValueError(f"{prefix}: calf radius {calf_radius} must be smaller than the foot radius {foot_radius}")
    x, y = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)
    (hl, hu), (tl, tu), (cl, cu) = limits
    hip_mass, thigh_mass, calf_mass, foot_mass = masses
    return Leg(
        prefix=prefix,
        hip_joint=Joint(joint_names[0], hip_origin, x, hl, hu, effort[0], velocity[0]),
        hip=Link(f"{prefix}_hip", hip_mass, hip_shape, note=notes[0]),
        thigh_joint=Joint(joint_names[1], thigh_origin, y, tl, tu, effort[1], velocity[1]),
        thigh=Link(f"{prefix}_thigh", thigh_mass, Capsule(thigh_radius, thigh_start, knee_origin), note=notes[1]),
        calf_joint=Joint(joint_names[2], knee_origin, y, cl, cu, effort[2], velocity[2]),
        calf=Link(f"{prefix}_calf", calf_mass, Capsule(calf_radius, (0.0, 0.0, 0.0), foot_origin), note=notes[2]),
        foot_joint_name=f"{prefix}_foot_fixed",
        foot_origin=foot_origin,
        foot=Link(f"{prefix}_foot", foot_mass, Sphere(foot_radius), note=notes[3]),
    )


# Leg sign conventions: sx = +1 front / -1 rear (hind), sy = +1 left / -1 right.
_UNITREE_LEGS: tuple[tuple[str, float, float], ...] = (("FR", 1.0, -1.0), ("FL", 1.0, 1.0), ("RR", -1.0, -1.0),
                                                       ("RL", -1.0, 1.0))


def go1() -> RobotDescription:
    """Unitree Go1 from ../shared/robots.md (figures of Unitree's unitree_ros go1_description)."""
    legs = []
    for p, sx, sy in _UNITREE_LEGS:
        legs.append(_leg(
            p, (f"{p}_hip_joint", f"{p}_thigh_joint", f"{p}_calf_joint"),
            hip_origin=(sx * 0.1881, sy * 0.04675, 0.0),
            thigh_origin=(0.0, sy * 0.08, 0.0),
            knee_origin=(0.0, 0.0, -0.213),
            foot_origin=(0.0, 0.0, -0.213),
            masses=(0.591, 0.92, 0.1359, 0.06),
            # Hip: the short cylinder (thigh-motor housing) from the hip joint out to the thigh joint.
            hip_shape=Cylinder(0.046, (0.0, 0.0, 0.0), (0.0, sy * 0.08, 0.0)),
            thigh_radius=0.02, calf_radius=0.013, foot_radius=0.02,
            limits=((-0.863, 0.863), (-0.686, 4.501), (-2.818, -0.888)),
            effort=(23.7, 23.7, 35.55), velocity=(30.1, 30.1, 20.06),
        ))
    header = """
Unitree Go1 for afr-newton. Generated by afr_newton/urdf.py (python -m afr_newton.urdf): do not edit.
Figures: ../shared/robots.md, section "Unitree Go1", which collects them from Unitree's unitree_ros
go1_description URDF/xacro, MuJoCo Menagerie's go1 and the legged_gym / walk-these-ways configurations.
Choices where the sources disagree or are silent:
- Link masses: the URDF's (trunk 5.204, hip 0.591, thigh 0.92, calf 0.1359, foot 0.06 kg). The 3 x 0.089 kg
  rotors per leg are NOT bodies and their mass is not folded in; their reflected inertia is the joint armature
  (0.004 / 0.004 / 0.0091 kg m^2, in afr_newton/robots.py). Total mass of this model: 12.032 kg
  (sources: 12.84 kg xacro comment, 13.10 kg URDF sum with rotors, 12.74 kg Menagerie).
- Foot radius 0.02 m (the URDF's, with its 0.213 m calf) rather than Menagerie's 0.023 m.
- Trunk COM (0.0223, 0.002, -0.0005) m as published. All inertias are those of the solid collision
  primitives (trunk box: diag(0.00943, 0.06701, 0.06517) kg m^2 vs the published diag(0.01681, 0.06301,
  0.07165)).
- Collision radii are ours: hip cylinder r 0.046 m, thigh capsule r 0.02 m, calf capsule r 0.013 m
  (< foot radius, so the foot is the lowest point when standing).
"""
    return RobotDescription("go1", Link("trunk", 5.204, Box((0.3762, 0.0935, 0.114)), com=(0.0223, 0.002, -0.0005),
                                 note="COM as published"),
                            tuple(legs), header)


def aliengo() -> RobotDescription:
    """Unitree Aliengo from ../shared/robots.md (figures of Unitree's unitree_ros aliengo_description)."""
    legs = []
    for p, sx, sy in _UNITREE_LEGS:
        legs.append(_leg(
            p, (f"{p}_hip_joint", f"{p}_thigh_joint", f"{p}_calf_joint"),
            hip_origin=(sx * 0.2407, sy * 0.051, 0.0),
            thigh_origin=(0.0, sy * 0.0868, 0.0),
            knee_origin=(0.0, 0.0, -0.25),
            foot_origin=(0.0, 0.0, -0.25),
            masses=(1.993, 0.639, 0.207, 0.06),
            hip_shape=Cylinder(0.05, (0.0, 0.0, 0.0), (0.0, sy * 0.0868, 0.0)),
            thigh_radius=0.025, calf_radius=0.016, foot_radius=0.0265,
            limits=((-1.2217, 1.2217), (-2.094, 4.189), (-2.775, -0.646)),
            effort=(35.278, 35.278, 44.4), velocity=(20.0, 20.0, 15.89),
        ))
    header = """
Unitree Aliengo for afr-newton. Generated by afr_newton/urdf.py (python -m afr_newton.urdf): do not edit.
Figures: ../shared/robots.md, section "Unitree Aliengo", which collects them from Unitree's unitree_ros
aliengo_description URDF and common RL configurations.
Choices where the sources disagree or are silent:
- Link masses: the URDF's (trunk 11.644, hip 1.993, thigh 0.639, calf 0.207, foot 0.06 kg). Rotors
  (0.146 / 0.146 / 0.132 kg per leg) are NOT bodies and their mass is not folded in; their reflected inertia
  is approximated by the joint armature in afr_newton/robots.py (our estimate: no published figure).
  Total mass of this model: 23.240 kg (24.94 kg URDF sum with rotors).
- No published trunk COM: the COM is the centre of the trunk box. All inertias are those of the solid
  collision primitives.
- Collision radii are ours: hip cylinder r 0.05 m, thigh capsule r 0.025 m, calf capsule r 0.016 m
  (< foot radius 0.0265 m).
"""
    return RobotDescription("aliengo", Link("trunk", 11.644, Box((0.647, 0.15, 0.112))), tuple(legs), header)


def anymal_b() -> RobotDescription:
    """ANYbotics ANYmal B from ../shared/robots.md (figures of ANYbotics' ANYmal B description)."""
    legs = []
    lim = 9.42  # "effectively none" in the description
    for p, sx, sy in (("LF", 1.0, 1.0), ("RF", 1.0, -1.0), ("LH", -1.0, 1.0), ("RH", -1.0, -1.0)):
        hfe = (sx * 0.0635, sy * 0.041, 0.0)
        legs.append(_leg(
            p, (f"{p}_HAA", f"{p}_HFE", f"{p}_KFE"),
            hip_origin=(sx * 0.277, sy * 0.116, 0.0),
            thigh_origin=hfe,
            knee_origin=(0.0, sy * 0.109, -0.25),
            foot_origin=(sx * 0.1, -sy * 0.02, -0.298),
            masses=(1.425, 1.635, 0.207, 0.140),
            # Hip: the HFE drive, a cylinder on the HFE axis (y) centred on the HFE joint.
            hip_shape=Cylinder(0.05, (hfe[0], hfe[1] - sy * 0.04, 0.0), (hfe[0], hfe[1] + sy * 0.04, 0.0)),
            # Thigh capsule in the plane of the knee (offset 0.109 m outboard of the HFE), HFE height -> KFE.
            thigh_start=(0.0, sy * 0.109, 0.0),
            thigh_radius=0.04, calf_radius=0.025, foot_radius=0.031,
            limits=((-lim, lim), (-lim, lim), (-lim, lim)),
            effort=(80.0, 80.0, 80.0), velocity=(15.0, 15.0, 15.0),
            notes=("", "", "the shank", "the foot adapter and foot"),
        ))
    header = """
ANYbotics ANYmal B for afr-newton. Generated by afr_newton/urdf.py (python -m afr_newton.urdf): do not edit.
Figures: ../shared/robots.md, section "ANYbotics ANYmal B", which collects them from ANYbotics' public
ANYmal B description and the legged_gym / Isaac Lab configurations.
Naming: joints are ANYbotics' LF/RF/LH/RH x HAA/HFE/KFE; links follow the project's pattern
base, <LEG>_hip, <LEG>_thigh, <LEG>_calf (= ANYmal's shank), <LEG>_foot.
Choices where the sources disagree or are silent:
- Masses as published: base 16.79, hip 1.425, thigh 1.635, shank 0.207, foot adapter 0.140 kg.
  Total mass of this model: 30.418 kg (published 30.4 kg).
- Base COM: centre of the published collision box (z +0.08 m); no published COM. All inertias are those of
  the solid collision primitives.
- Joint limits: the description's +-9.42 rad (effectively unlimited). Effort 80 N m. Velocity limit
  15 rad/s, the low end of the description's 15-20 rad/s (Isaac Lab's motor model uses 7.5 rad/s).
- Collision radii are ours: hip (HFE drive) cylinder r 0.05 m, thigh capsule r 0.04 m in the knee's plane,
  shank capsule r 0.025 m (< foot radius 0.031 m). No armature (no published figure).
"""
    base = Link("base", 16.79, Box((0.531, 0.27, 0.24), center=(0.0, 0.0, 0.08)))
    return RobotDescription("anymal_b", base, tuple(legs), header)


def spot() -> RobotDescription:
    """Boston Dynamics Spot from ../shared/robots.md (figures of the Spot descriptions used by Isaac Lab and
    MuJoCo Menagerie)."""
    legs = []
    for p, sx, sy in (("fl", 1.0, 1.0), ("fr", 1.0, -1.0), ("hl", -1.0, 1.0), ("hr", -1.0, -1.0)):
        legs.append(_leg(
            p, (f"{p}_hx", f"{p}_hy", f"{p}_kn"),
            hip_origin=(sx * 0.29785, sy * 0.055, 0.0),
            thigh_origin=(0.0, sy * 0.1109, 0.0),
            knee_origin=(0.025, 0.0, -0.3205),
            foot_origin=(0.0, 0.0, -0.3365),
            # The published lower-leg mass 0.35 kg includes the foot: 0.30 kg lower leg + 0.05 kg foot body.
            masses=(1.68, 2.34, 0.30, 0.05),
            hip_shape=Cylinder(0.05, (0.0, 0.0, 0.0), (0.0, sy * 0.1109, 0.0)),
            thigh_radius=0.045, calf_radius=0.025, foot_radius=0.036,
            limits=((-0.785, 0.785), (-0.899, 2.295), (-2.793, -0.25)),
            effort=(45.0, 45.0, 113.0), velocity=(15.0, 15.0, 15.0),
            notes=("", "the upper leg", "the lower leg (published 0.35 kg less the 0.05 kg foot body)",
                   "0.05 kg taken from the published lower-leg mass"),
        ))
    header = """
Boston Dynamics Spot for afr-newton. Generated by afr_newton/urdf.py (python -m afr_newton.urdf): do not edit.
Figures: ../shared/robots.md, section "Boston Dynamics Spot", which collects them from the public Spot
descriptions used by Isaac Lab and MuJoCo Menagerie.
Naming: joints are Boston Dynamics' fl/fr/hl/hr x hx/hy/kn; links follow the project's pattern
base, <LEG>_hip, <LEG>_thigh (= upper leg), <LEG>_calf (= lower leg), <LEG>_foot.
Choices where the sources disagree or are silent:
- Masses: body 32.86, hip 1.68, upper leg 2.34 kg as published; the published lower leg 0.35 kg is split
  into a 0.30 kg lower leg and a 0.05 kg foot body (a massless body would be static in some solvers).
  Total mass of this model: 50.34 kg, as published.
- Body collision box 0.84 x 0.22 x 0.16 m: ours (not in the figures), sized to the hip layout (the upper
  legs at y = +-0.166 m stay clear of it). COM at its centre. All inertias are those of the solid primitives.
- Knee upper limit -0.25 rad (published as ~-0.25). Knee effort 113 N m, the peak of Isaac Lab's
  angle-dependent 31-113 N m curve (the curve itself is not modelled here); hips 45 N m.
- Velocity limits 15 rad/s: ours (no published figure).
- Collision radii are ours: hip cylinder r 0.05 m, upper-leg capsule r 0.045 m, lower-leg capsule r 0.025 m
  (< foot radius 0.036 m). No armature (no published figure).
"""
    return RobotDescription("spot", Link("base", 32.86, Box((0.84, 0.22, 0.16))), tuple(legs), header)


DESCRIPTIONS = {"go1": go1, "aliengo": aliengo, "anymal_b": anymal_b, "spot": spot}
"""Description factories by robot name."""


def description(name: str) -> RobotDescription:
    """The description of robot ``name`` (one of ``DESCRIPTIONS``)."""
    try:
        return DESCRIPTIONS[name]()
    except KeyError:
        raise ValueError(f"unknown robot {name!r}; known robots: {', '.join(DESCRIPTIONS)}") from None


# ---------------------------------------------------------------------------------------------------
# Kinematics of a description (numpy; no simulator)
# ---------------------------------------------------------------------------------------------------


def axis_angle_matrix(axis: Vec3, angle: float) -> np.ndarray:
    """Rotation matrix [-] of ``angle`` [rad] about ``axis`` (Rodrigues)."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def foot_positions(desc: RobotDescription, q: Mapping[str, float]) -> dict[str, np.ndarray]:
    """Foot-sphere centres [m] in the trunk frame, by leg prefix, for joint angles ``q`` [rad] keyed by joint
    name (joints missing from ``q`` are at 0)."""
    out = {}
    for leg in desc.legs:
        rot = np.eye(3)
        pos = np.zeros(3)
        for joint in leg.joints:
            pos = pos + rot @ np.asarray(joint.origin, dtype=float)
            rot = rot @ axis_angle_matrix(joint.axis, float(q.get(joint.name, 0.0)))
        out[leg.prefix] = pos + rot @ np.asarray(leg.foot_origin, dtype=float)
    return out


def stance(desc: RobotDescription, q: Mapping[str, float]) -> tuple[float, float]:
    """Height [m] and pitch [rad] of the trunk frame when the robot stands in joint pose ``q`` [rad] on flat
    ground z = 0 with all four foot spheres touching it and no roll.

    The front pair's and the rear pair's mean foot centres (x, z in the trunk frame) must touch: pitch phi
    about +y (positive = nose down) solves -sin(phi) x_f + cos(phi) z_f = -sin(phi) x_r + cos(phi) z_r, and
    the height puts the sphere bottoms (centre z - radius) at z = 0."""
    feet = foot_positions(desc, q)
    front = [p for leg, p in feet.items() if desc.leg(leg).hip_joint.origin[0] > 0.0]
    rear = [p for leg, p in feet.items() if desc.leg(leg).hip_joint.origin[0] < 0.0]
    pf, pr = np.mean(front, axis=0), np.mean(rear, axis=0)
    pitch = math.atan2(pf[2] - pr[2], pf[0] - pr[0])
    radius = desc.legs[0].foot_radius
    height = radius - (-math.sin(pitch) * pf[0] + math.cos(pitch) * pf[2])
    return float(height), float(pitch)


# ---------------------------------------------------------------------------------------------------
# URDF text
# ---------------------------------------------------------------------------------------------------


def _f(x: float) -> str:
    x = 0.0 if abs(float(x)) < 1e-12 else float(x)  # drop round-off of the rotated inertia tensors
    s = f"{x:.9g}"
    return "0" if s in ("-0", "0", "-0.0") else s


def _v(v) -> str:
    return " ".join(_f(x) for x in v)


def _geometry(shape: Shape) -> str:
    if isinstance(shape, Box):
        return f'<box size="{_v(shape.size)}"/>'
    if isinstance(shape, Sphere):
        return f'<sphere radius="{_f(shape.radius)}"/>'
    length, _ = _segment(shape)
    if isinstance(shape, Cylinder):
        return f'<cylinder radius="{_f(shape.radius)}" length="{_f(length)}"/>'
    return f'<capsule radius="{_f(shape.radius)}" height="{_f(length)}"/>'


_SOLID = {Box: "solid box", Sphere: "solid sphere", Cylinder: "solid cylinder", Capsule: "solid capsule"}


def _link_xml(link: Link) -> list[str]:
    com = link.center_of_mass
    i = link.inertia
    xyz, rpy = shape_origin(link.shape)
    what = f" ({link.note})" if link.note else ""
    return [
        f'  <link name="{link.name}">',
        f"    <!-- {_f(link.mass)} kg{what}; inertia of a {_SOLID[type(link.shape)]} of that mass (the collision"
        " shape) about its centre -->",
        "    <inertial>",
        f'      <origin xyz="{_v(com)}" rpy="0 0 0"/>',
        f'      <mass value="{_f(link.mass)}"/>',
        f'      <inertia ixx="{_f(i[0, 0])}" ixy="{_f(i[0, 1])}" ixz="{_f(i[0, 2])}" iyy="{_f(i[1, 1])}"'
        f' iyz="{_f(i[1, 2])}" izz="{_f(i[2, 2])}"/>',
        "    </inertial>",
        f'    <collision name="{link.name}_collision">',
        f'      <origin xyz="{_v(xyz)}" rpy="{_v(rpy)}"/>',
        f"      <geometry>{_geometry(link.shape)}</geometry>",
        "    </collision>",
        "  </link>",
    ]


def _joint_xml(joint: Joint, parent: str, child: str) -> list[str]:
    return [
        f'  <joint name="{joint.name}" type="revolute">',
        f'    <parent link="{parent}"/>',
        f'    <child link="{child}"/>',
        f'    <origin xyz="{_v(joint.origin)}" rpy="0 0 0"/>',
        f'    <axis xyz="{_v(joint.axis)}"/>',
        f'    <limit lower="{_f(joint.lower)}" upper="{_f(joint.upper)}" effort="{_f(joint.effort)}"'
        f' velocity="{_f(joint.velocity)}"/>',
        "  </joint>",
    ]


def to_urdf(desc: RobotDescription) -> str:
    """URDF text of a description. It starts with the provenance comment (``desc.header``)."""
    header = desc.header.strip("\n").replace("--", "-")  # "--" is not allowed inside XML comments
    lines = ["<!--", *header.splitlines(), "-->", f'<robot name="{desc.name}">', *_link_xml(desc.trunk)]
    for leg in desc.legs:
        parent = desc.trunk.name
        lines.append(f"  <!-- leg {leg.prefix} -->")
        for joint, link in zip(leg.joints, leg.links[:3], strict=True):
            lines += _link_xml(link)
            lines += _joint_xml(joint, parent, link.name)
            parent = link.name
        lines += _link_xml(leg.foot)
        lines += [
            f'  <joint name="{leg.foot_joint_name}" type="fixed">',
            f'    <parent link="{leg.calf.name}"/>',
            f'    <child link="{leg.foot.name}"/>',
            f'    <origin xyz="{_v(leg.foot_origin)}" rpy="0 0 0"/>',
            "  </joint>",
        ]
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


def urdf_path(name: str) -> Path:
    """Absolute path of robot ``name``'s generated URDF [file]."""
    return ASSET_DIR / f"{name}.urdf"


def write_all(out_dir: Path = ASSET_DIR) -> list[Path]:
    """(Re)generate every model into ``out_dir``; returns the written paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in DESCRIPTIONS:
        path = out_dir / f"{name}.urdf"
        path.write_text(to_urdf(description(name)))
        paths.append(path)
    return paths


def stale_files(out_dir: Path = ASSET_DIR) -> list[Path]:
    """Model files in ``out_dir`` that differ from what the generator writes now."""
    stale = []
    for name in DESCRIPTIONS:
        path = out_dir / f"{name}.urdf"
        if not path.is_file() or path.read_text() != to_urdf(description(name)):
            stale.append(path)
    return stale


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m afr_newton.urdf", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ASSET_DIR, help="output folder (default: assets/robots)")
    parser.add_argument("--check", action="store_true", help="only report files that are out of date")
    args = parser.parse_args(argv)
    if args.check:
        stale = stale_files(args.out)
        for path in stale:
            print(f"out of date: {path}")
        return 1 if stale else 0
    for path in write_all(args.out):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
