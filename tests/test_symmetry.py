"""The left-right mirror maps (afr_newton/symmetry.py) against the robot models, the observation kernel and
the PPO update's mirror loss (CPU)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
import warp as wp
from test_learner import CRITIC_DIM, HISTORY, NUM_ACTIONS, NUM_OBS, fill_random_rollout, make_ac, random_inputs

from afr_newton import urdf
from afr_newton.config import PPOCfg
from afr_newton.kernels import observations
from afr_newton.kernels.state import make_struct
from afr_newton.ppo import PPO
from afr_newton.robots import ROBOTS, get_robot
from afr_newton.storage import RolloutStorage
from afr_newton.symmetry import LEG_MIRROR, Mirror, check_symmetric_pose, joint_mirror, observation_mirror

RNG = np.random.default_rng(7)
REFLECT = np.array([1.0, -1.0, 1.0])  # y -> -y


def mirrored(x: np.ndarray, perm_sign: tuple[list[int], list[float]]) -> np.ndarray:
    perm, sign = perm_sign
    return x[..., perm] * np.asarray(sign)


def test_maps_are_their_own_inverse_and_swap_right_with_left():
    for perm_sign in (joint_mirror(), observation_mirror()):
        x = RNG.normal(size=(5, len(perm_sign[0])))
        np.testing.assert_array_equal(mirrored(mirrored(x, perm_sign), perm_sign), x)
        assert sorted(perm_sign[0]) == list(range(len(perm_sign[0])))
    perm, sign = joint_mirror()
    assert perm[:6] == [3, 4, 5, 0, 1, 2] and sign[:3] == [-1.0, 1.0, 1.0]  # FR hip <- -FL hip, ...
    m = Mirror.for_robot(get_robot("go1"))
    h = torch.randn(4, HISTORY * NUM_OBS)
    torch.testing.assert_close(m.observations(m.observations(h)), h, rtol=0, atol=0)
    # frame by frame: mirroring the history equals mirroring each of its five frames
    frames = h.reshape(4, HISTORY, NUM_OBS)
    torch.testing.assert_close(m.observations(h), torch.cat([m.observations(frames[:, k]) for k in range(HISTORY)], 1))
    with pytest.raises(ValueError, match="whole 42-frames"):
        m.observations(torch.zeros(2, 43))


@pytest.mark.parametrize("robot", ROBOTS)
def test_mirrored_joint_angles_put_the_mirrored_legs_where_the_model_mirrors_them(robot):
    """Forward kinematics of the model: the mirror of q places each foot at the reflection of its partner's
    foot. This fixes the joint signs against each robot's own axes and offsets, and the joint limits and
    link masses must be mirror images too."""
    spec = get_robot(robot)
    desc = urdf.description(robot)
    lo, hi = np.array(spec.joint_lower), np.array(spec.joint_upper)
    perm, sign = joint_mirror()
    for _ in range(20):
        q = lo + (hi - lo) * RNG.random(12)
        q_m = mirrored(q, (perm, sign))
        feet = urdf.foot_positions(desc, dict(zip(spec.joint_names, q, strict=True)))
        feet_m = urdf.foot_positions(desc, dict(zip(spec.joint_names, q_m, strict=True)))
        for i, leg in enumerate(spec.leg_names):
            partner = spec.leg_names[LEG_MIRROR[i]]
            np.testing.assert_allclose(feet_m[partner], REFLECT * feet[leg], atol=1e-9)
    # the mirror of a joint range is its partner's range (the hip's negated)
    s = np.array(sign)
    np.testing.assert_allclose(np.where(s > 0, lo[perm], -hi[perm]), lo, atol=1e-12)
    np.testing.assert_allclose(np.where(s > 0, hi[perm], -lo[perm]), hi, atol=1e-12)
    for group in ("hip", "thigh", "calf"):
        masses = [desc.links[[lk.name for lk in desc.links].index(b)].mass for b in spec.link_groups[group]]
        assert masses == [masses[j] for j in LEG_MIRROR]
    check_symmetric_pose(spec, spec.q_init, "q_init")
    check_symmetric_pose(spec, spec.q_stand, "q_stand")


def test_an_asymmetric_start_pose_is_refused():
    spec = get_robot("go1")
    bent = list(spec.q_init)
    bent[0] = 0.2  # FR hip abducted, FL not
    with pytest.raises(ValueError, match="FR_hip_joint.*symmetry_loss_coef=0"):
        Mirror.for_robot(dataclasses.replace(spec, q_init=tuple(bent)))


def _quat_mirror(quat: np.ndarray) -> np.ndarray:
    """The orientation S R S of R reflected through the x-z plane (S = diag(1, -1, 1)), xyzw."""
    return quat * np.array([-1.0, 1.0, -1.0, 1.0])


def test_the_observation_of_a_mirrored_state_is_the_mirrored_observation():
    """Build the mirror image of random states by hand (orientation S R S, world angular velocity as a
    pseudo-vector, joints through the joint map) and run the real observation kernel on both."""
    spec = get_robot("go1")
    n = 32
    quat = RNG.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    omega_w = RNG.normal(size=(n, 3))
    q0 = np.array(spec.q_init)
    q, qd, a = q0 + 0.5 * RNG.normal(size=(n, 12)), RNG.normal(size=(n, 12)), RNG.normal(size=(n, 12))
    jm = joint_mirror()
    states = [(quat, omega_w, q, qd, a),
              (_quat_mirror(quat), -REFLECT * omega_w, mirrored(q, jm), mirrored(qd, jm), mirrored(a, jm))]
    scales = make_struct(observations.ObservationScales, ang_vel=0.25, gravity=1.0, dof_pos=1.0, dof_vel=0.05,
                         action=1.0)
    out = []
    for qt, om, qq, qqd, aa in states:
        def arr(x, dtype=float):
            return wp.array(np.asarray(x, dtype=np.float32), dtype=dtype, device="cpu")
        obs = wp.zeros((n, NUM_OBS), dtype=float, device="cpu")
        grav = wp.zeros(n, dtype=wp.vec3, device="cpu")
        wp.launch(observations.observation_kernel, dim=n,
                  inputs=[arr(qt, wp.quat), arr(om, wp.vec3), arr(qq), arr(qqd), arr(aa), arr(q0),
                          arr(spec.joint_sign), scales, wp.zeros(n, dtype=int, device="cpu"), 0, obs, grav],
                  device="cpu")
        out.append(torch.from_numpy(obs.numpy()))
    m = Mirror.for_robot(spec)
    torch.testing.assert_close(out[1], m.observations(out[0]), atol=2e-5, rtol=0)
    assert not torch.allclose(out[1], out[0], atol=1e-2)  # the states really differ


def _symmetry_error(ac, m: Mirror, obs_history: torch.Tensor) -> float:
    with torch.no_grad():
        return float((ac.act_inference(m.observations(obs_history)) - m.actions(ac.act_inference(obs_history)))
                     .square().mean())


def test_the_mirror_loss_makes_the_policy_answer_mirrored_histories_with_mirrored_actions():
    m = Mirror.for_robot(get_robot("go1"))
    held_out = random_inputs(256, seed=4321)[0]
    errors = {}
    for coef in (0.0, 10.0):
        torch.manual_seed(0)
        ac = make_ac("afr")
        cfg = dataclasses.replace(PPOCfg(), num_mini_batches=2, num_learning_epochs=5, symmetry_loss_coef=coef)
        learner = PPO(ac, cfg, mirror=m)
        storage = RolloutStorage(64, 4, HISTORY * NUM_OBS, CRITIC_DIM, NUM_ACTIONS)
        fill_random_rollout(storage, ac, torch.Generator().manual_seed(0))
        learner.compute_returns(storage, random_inputs(64, seed=999)[1])
        before = _symmetry_error(ac, m, held_out)
        for _ in range(8):
            stats = learner.update(storage)
        errors[coef] = (before, _symmetry_error(ac, m, held_out))
        assert ("symmetry" in stats) == (coef > 0)
        if coef > 0:
            assert torch.isfinite(stats["symmetry"]) and stats["symmetry"] > 0
    assert errors[0.0][0] == errors[10.0][0]  # same start
    assert errors[10.0][1] < 0.5 * errors[0.0][1], errors
    assert errors[10.0][1] < 0.5 * errors[10.0][0], errors


def test_the_mirror_loss_needs_the_maps():
    with pytest.raises(ValueError, match="mirror maps"):
        PPO(make_ac("afr"), dataclasses.replace(PPOCfg(), symmetry_loss_coef=1.0))
    with pytest.raises(ValueError, match="symmetry_loss_coef must be >= 0"):
        PPOCfg(symmetry_loss_coef=-1.0).validate()
