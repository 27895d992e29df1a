"""The success rule (SuccessCfg, kernels/terminations.py's conditions) on hand-built poses of a Go1: the
feet and trunk placed by hand, ``stance_kernel`` measuring them as the env does, then the conditions.

A crouch at 0.6 x, a three-legged stance, a rocking stance and a crouch astride a gap fail; a level stand on
flat ground, on a stair tread, across two stair steps (trunk parallel to its feet) and on a 20-degree slope
pass."""

import math

import numpy as np
import pytest
import warp as wp

from afr_newton.config import SuccessCfg
from afr_newton.kernels import state, terminations
from afr_newton.kernels.state import make_struct
from afr_newton.robots import get_robot

DEV = "cpu"
GO1 = get_robot("go1")
FOOT_RADIUS = 0.02
FEET = np.array([[0.19, -0.13], [0.19, 0.13], [-0.19, -0.13], [-0.19, 0.13]])  # FR, FL, RR, RL in the trunk frame


def pitch_quat(pitch: float) -> np.ndarray:
    """xyzw of a rotation about y that lifts the nose by ``pitch`` [rad]."""
    return np.array([0.0, math.sin(-pitch / 2), 0.0, math.cos(-pitch / 2)])


def rot(quat) -> np.ndarray:
    x, y, z, w = quat
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def pose(leg_length: float, *, pitch: float = 0.0, ground: float = 0.0, lift=(0.0, 0.0, 0.0, 0.0)):
    """Base and foot centres of a trunk pitched by ``pitch`` whose feet sit ``leg_length`` below it along its
    own down axis, the feet's mean on ``ground`` (+ ``lift`` per foot)."""
    q = pitch_quat(pitch)
    r = rot(q)
    local = np.column_stack([FEET, np.full(4, -leg_length)])
    feet = local @ r.T
    offset = np.array([0.0, 0.0, ground + FOOT_RADIUS]) - feet.mean(0)
    feet = feet + offset + np.outer(lift, [0.0, 0.0, 1.0])
    return offset, q, feet


def success_now(base, quat, feet, *, loaded=(1, 1, 1, 1), trunk=0.0, lin_vel=(0, 0, 0), ang_vel=(0, 0, 0)) -> dict:
    """Which conditions of the success rule the pose meets (stance measured by ``stance_kernel``)."""
    body_q = np.zeros((5, 7), np.float32)
    body_q[0, :3], body_q[0, 3:] = base, quat
    body_q[1:, :3], body_q[1:, 6] = feet, 1.0
    arr = lambda x, dt=float: wp.array(np.asarray(x, np.float32), dtype=dt, device=DEV)  # noqa: E731
    stance, plane = (wp.zeros(1, dtype=float, device=DEV) for _ in range(2))
    wp.launch(state.stance_kernel, 1, inputs=[
        wp.array(body_q, dtype=wp.transform, device=DEV), 5, wp.array([1, 2, 3, 4], dtype=int, device=DEV),
        FOOT_RADIUS, arr([base], wp.vec3), arr([quat], wp.quat), wp.zeros(1, dtype=int, device=DEV),
        wp.zeros((1, 4), dtype=wp.vec3, device=DEV), stance, plane], device=DEV)
    g_b = rot(quat).T @ np.array([0.0, 0.0, -1.0])
    zeros = lambda *shape: wp.zeros(shape, dtype=float, device=DEV)  # noqa: E731
    s = make_struct(
        state.StepState, gravity_b=arr([g_b], wp.vec3), base_height=zeros(1), base_lin_vel=arr([lin_vel], wp.vec3),
        base_ang_vel=arr([ang_vel], wp.vec3), q=zeros(1, 12), qd=zeros(1, 12), qd_prev=zeros(1, 12),
        torques=zeros(1, 12), actions=zeros(1, 12), actions_prev=zeros(1, 12), actions_prev2=zeros(1, 12),
        foot_contact=arr([loaded]), trunk_contact=arr([trunk]), leg_contact=zeros(1),
        nonfinite=wp.zeros(1, dtype=int, device=DEV),
        stance_height=stance, plane_cos=plane)
    sc = SuccessCfg()
    p = make_struct(terminations.TerminationParams, max_gravity_z=sc.max_gravity_z,
                    min_height=sc.min_height_fraction * GO1.nominal_height, min_feet=sc.min_feet_in_contact,
                    max_lin_speed=sc.max_lin_speed, max_ang_speed=sc.max_ang_speed, hold_steps=1, episode_length=10,
                    policy_dt=0.02)
    met = wp.zeros((1, len(terminations.CONDITIONS)), dtype=int, device=DEV)
    terminations.launch_conditions(terminations.CONDITIONS, s, p, met, device=DEV)
    out = {c.name: bool(m) for c, m in zip(terminations.CONDITIONS, met.numpy()[0], strict=True)}
    out["stance_fraction"] = float(stance.numpy()[0]) / GO1.nominal_height
    return out


def passes(result: dict) -> bool:
    return all(v for k, v in result.items() if k != "stance_fraction")


STAND = 0.9 * GO1.nominal_height - FOOT_RADIUS  # leg length of a stand at 0.9 x


def test_a_level_stand_on_flat_ground_passes():
    r = success_now(*pose(STAND))
    assert passes(r) and r["stance_fraction"] == pytest.approx(0.9, abs=1e-3)


@pytest.mark.parametrize("case", ["crouch at 0.6 x", "three legs", "rocking", "astride a gap"])
def test_what_is_not_standing_fails(case):
    if case == "crouch at 0.6 x":
        r = success_now(*pose(0.6 * GO1.nominal_height - FOOT_RADIUS))
        assert not r["tall_enough"]
    elif case == "three legs":  # the front-left foot lifted off the ground
        r = success_now(*pose(STAND, lift=(0.0, 0.06, 0.0, 0.0)), loaded=(1, 0, 1, 1))
        assert not r["feet_loaded"]
    elif case == "rocking":
        r = success_now(*pose(STAND), ang_vel=(1.0, 0.0, 0.0))
        assert not r["still_angular"]
    else:  # feet on the rims of a gap, legs splayed, the belly sagging into it: low above the feet
        base, quat, feet = pose(0.4 * GO1.nominal_height - FOOT_RADIUS)
        feet[:, 1] *= 2.5  # feet wide apart, on either side of the gap
        r = success_now(base, quat, feet)
        assert not r["tall_enough"]
    assert not passes(r)


@pytest.mark.parametrize(("case", "pitch", "ground"), [
    ("on a stair tread", 0.0, 0.15),
    ("across two stair steps", math.atan2(0.15, 0.38), 0.075),
    ("on a 20-degree slope", math.radians(20.0), 0.0),
])
def test_a_stand_on_stairs_and_slopes_passes(case, pitch, ground):
    r = success_now(*pose(STAND, pitch=pitch, ground=ground))
    assert passes(r), (case, r)
    if pitch > math.radians(18.5):  # beyond the tilt limit to gravity: level to the plane of its feet
        r_tilted_feet = success_now(*pose(STAND, pitch=pitch, ground=ground), loaded=(1, 1, 1, 0))
        assert not r_tilted_feet["level"]


def test_stance_kernel_matches_numpy():
    rng = np.random.default_rng(3)
    for _ in range(5):
        pitch, lift = rng.uniform(-0.5, 0.5), rng.uniform(0.0, 0.1, 4)
        base, quat, feet = pose(rng.uniform(0.1, 0.3), pitch=pitch, ground=rng.uniform(0, 0.3), lift=lift)
        r = success_now(base, quat, feet)
        stance = base[2] - feet[:, 2].mean() + FOOT_RADIUS
        assert r["stance_fraction"] == pytest.approx(stance / GO1.nominal_height, abs=1e-4)
