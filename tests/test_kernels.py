"""Each Warp kernel against a plain NumPy reference on random inputs (CPU)."""

import dataclasses
import math

import numpy as np
import pytest
import warp as wp

from afr_newton.config import REWARD_FORMS, RewardParams, RewardWeights
from afr_newton.kernels import actuation, height_map, observations, rewards, state, terminations
from afr_newton.kernels.state import RobotConsts, StepState, make_struct, struct_numpy

DEV = "cpu"
RNG = np.random.default_rng(1234)


def wpa(x, dtype=float):
    return wp.array(np.asarray(x, dtype=np.float32), dtype=dtype, device=DEV)


def struct_of(cls, **values):
    """An instance of the struct ``cls`` from NumPy values: arrays by the field's dtype, scalars as given."""
    fields = {}
    for name, v in values.items():
        t = cls.vars[name].type
        fields[name] = wp.array(np.asarray(v), dtype=t.dtype, device=DEV) if wp.types.is_array(t) else v
    return make_struct(cls, **fields)


def robot_consts(**given):
    """RobotConsts for 12 joints: the given fields, zeros for the others (which the kernel under test ignores)."""
    fields = {name: np.zeros(12, np.float32) for name in RobotConsts.vars if name != "nominal_height"}
    fields["nominal_height"] = 0.32
    fields.update(given)
    return struct_of(RobotConsts, **fields)


def step_state(n, **given):
    """StepState for n worlds and 12 joints: the given fields, zeros for the others."""
    shapes = {"gravity_b": (n, 3), "base_lin_vel": (n, 3), "base_ang_vel": (n, 3), "base_height": (n,),
              "trunk_contact": (n,), "leg_contact": (n,), "foot_contact": (n, 4), "stance_height": (n,),
              "plane_cos": (n,)}
    fields = {name: np.zeros(shapes.get(name, (n, 12)), np.float32) for name in StepState.vars}
    fields["nonfinite"] = np.zeros(n, np.int32)
    fields.update(given)
    return struct_of(StepState, **fields)


def random_quats(n):
    q = RNG.normal(size=(n, 4))
    return (q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32)


def quat_rotate_inv_np(q, v):
    """Rotate v by the inverse of unit quaternion q (xyzw), row-wise."""
    xyz, w = q[:, :3], q[:, 3:4]
    t = 2.0 * np.cross(xyz, v)
    return v - w * t + np.cross(xyz, t)


# ------------------------------------------------------------------------------------------------
# rewards (Table I)
# ------------------------------------------------------------------------------------------------


def reward_inputs(n, posture_sigma=1.0, only_positive=0, table=rewards.TERMS):
    """Random robot states (a sixth of them upright, still and near the stand pose) as the reward kernel's
    structs, with the default weights of ``table`` (leg_contact, off by default, at -1)."""
    g = RNG.normal(size=(n, 3))
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    g[: n // 3] = np.array([0.0, 0.0, -1.0]) + 0.03 * RNG.normal(size=(n // 3, 3))  # some upright
    d = {
        "gravity_b": g.astype(np.float32),
        "base_height": RNG.uniform(0.0, 0.5, n).astype(np.float32),
        "foot_contact": (RNG.random((n, 4)) > 0.5).astype(np.float32),
        "trunk_contact": (RNG.random(n) > 0.5).astype(np.float32),
        "leg_contact": (RNG.random(n) > 0.5).astype(np.float32),
        "q": RNG.uniform(-3, 3, (n, 12)).astype(np.float32),
        "qd": RNG.uniform(-30, 30, (n, 12)).astype(np.float32),
        "qd_prev": RNG.uniform(-30, 30, (n, 12)).astype(np.float32),
        "torques": RNG.uniform(-30, 30, (n, 12)).astype(np.float32),
        "actions": RNG.normal(size=(n, 12)).astype(np.float32),
        "actions_prev": RNG.normal(size=(n, 12)).astype(np.float32),
        "actions_prev2": RNG.normal(size=(n, 12)).astype(np.float32),
        "stance_height": RNG.uniform(-0.2, 0.4, n).astype(np.float32),
        "base_lin_vel": RNG.normal(scale=0.3, size=(n, 3)).astype(np.float32),
        "base_ang_vel": RNG.normal(scale=0.5, size=(n, 3)).astype(np.float32),
    }
    c = {
        "q_stand": RNG.uniform(-1, 1, 12).astype(np.float32),
        "soft_lower": RNG.uniform(-2, -1, 12).astype(np.float32),
        "soft_upper": RNG.uniform(1, 2, 12).astype(np.float32),
        "qd_max": RNG.uniform(15, 30, 12).astype(np.float32),
    }
    d["q"][:, :3] = c["q_stand"][:3] + 0.1 * RNG.normal(size=(n, 3))  # posture term away from 0
    calm = slice(0, n // 6)  # upright, still robots near the stand pose: a positive total reward
    d["q"][calm] = c["q_stand"] + 0.05 * RNG.normal(size=(n // 6, 12))
    for k in ("qd", "qd_prev", "torques", "actions", "actions_prev", "actions_prev2", "base_lin_vel", "base_ang_vel"):
        d[k][calm] *= 0.01
    d["foot_contact"][calm] = 1.0
    d["trunk_contact"][calm] = 0.0
    d["stance_height"][calm] = RNG.uniform(0.0, 0.4, n // 6)  # some below stand_still's minimum height
    weights = rewards.term_weights(table, RewardWeights(leg_contact=-1.0))
    p = struct_of(rewards.RewardCoeffs, weights=weights, upright_epsilon=0.1,
                  target_height_sigma=1.0, target_posture_sigma=posture_sigma, joint_velocity_soft_fraction=0.8,
                  joint_velocity_excess_clip=1.0, dt=0.02, scale=0.02, only_positive=only_positive,
                  still_lin_speed=0.3, still_ang_speed=0.5, still_min_height=0.1)
    return step_state(n, **d), robot_consts(**c, nominal_height=0.32), p


def run_rewards(table, s, c, p, valid):
    """Launch the reward kernel of ``table`` as the env does; (terms, reward, episode sums) as arrays."""
    n = len(valid)
    terms = wp.zeros((n, len(table)), dtype=float, device=DEV)
    reward = wp.zeros(n, dtype=float, device=DEV)
    sums = wp.zeros((n, len(table)), dtype=float, device=DEV)
    rewards.launch_rewards(table, s, c, p, wp.array(valid, dtype=int, device=DEV), terms, reward, sums, device=DEV)
    return terms.numpy(), reward.numpy(), sums.numpy()


DEFAULT_TABLE = rewards.table_for(RewardParams())  # the default readings


@pytest.mark.parametrize(("only_positive", "posture_sigma", "table"),
                         [(0, 1.0, rewards.TERMS), (1, 2.0, rewards.TERMS), (0, 2.0, DEFAULT_TABLE)],
                         ids=["literal", "literal-clipped", "defaults"])
def test_reward_terms_match_numpy(only_positive, posture_sigma, table):
    n = 257
    s, c, p = reward_inputs(n, posture_sigma, only_positive, table=table)
    valid = np.ones(n, dtype=np.int32)
    valid[5] = 0
    got, reward, sums = run_rewards(table, s, c, p, valid)
    ref = rewards.reference_rewards(table, struct_numpy(s), struct_numpy(c), struct_numpy(p))
    ref[5] = 0.0
    np.testing.assert_allclose(got, ref, rtol=2e-4, atol=1e-6)
    total = np.maximum(ref.sum(1), 0.0) if only_positive else ref.sum(1)
    np.testing.assert_allclose(reward, total, rtol=2e-4, atol=1e-5)
    np.testing.assert_allclose(sums, ref, rtol=2e-4, atol=1e-6)  # the terms stay unclipped
    assert (ref.sum(1) < 0).sum() >= n // 4 and (ref.sum(1) > 0).sum() >= n // 10  # both signs occur
    # the gated posture term is really gated and really paid
    for name in ("target_posture", "stand_still", "leg_contact"):
        k = rewards.REWARD_TERMS.index(name)
        assert (got[:, k] != 0).sum() >= n // 10 and (got[:, k] == 0).sum() >= n // 3, name
    low = struct_numpy(s).stance_height < 0.1  # stand_still's minimum height: nothing paid below it
    assert (got[low, rewards.REWARD_TERMS.index("stand_still")] == 0).all() and low.sum() >= n // 10


def test_each_reading_is_a_term_of_the_same_name_and_config_names_them():
    """Every RewardParams *_form field names a term of READINGS, every reading of a term carries the term's
    name and penalty group, "literal" is Table I's entry, and table_for swaps only what the params choose."""
    assert {f"{k}_form" for k in rewards.READINGS} == set(REWARD_FORMS)
    for term, forms in rewards.READINGS.items():
        assert set(forms) == set(REWARD_FORMS[f"{term}_form"]) and "literal" in forms
        base = next(t for t in rewards.TERMS if t.name == term)
        assert all(r.name == term and r.penalty == base.penalty for r in forms.values())
        if term != "angular_velocity_limit":  # Table I prints max(|qd| - 0.8, 0); TERMS keeps the soft-limit reading
            assert forms["literal"] is base
    literal = RewardParams(**{k: "literal" for k in REWARD_FORMS})
    assert [t.name for t in rewards.table_for(literal)] == list(rewards.REWARD_TERMS)
    assert rewards.table_for(RewardParams()) != rewards.table_for(literal)


def test_reward_weights_are_the_table_names_in_order():
    """RewardWeights holds the weight of every Table I term (and our stand_still and leg_contact), by the table's
    names and in its order; each term and reading is a @wp.func with a one-line docstring."""
    assert tuple(f.name for f in dataclasses.fields(RewardWeights)) == rewards.REWARD_TERMS
    assert len(rewards.REWARD_TERMS) == 15 and all(t.weight is None for t in rewards.TERMS)
    assert rewards.REWARD_TERMS[-2:] == ("stand_still", "leg_contact")  # ours, after Table I's 13
    assert rewards.PENALTY_CURRICULUM_TERMS == (  # Table I's Motor Control and Motion Smoothness terms
        "action", "joint_torques", "joint_acceleration", "joint_velocity", "angular_velocity_limit", "action_smoothing")
    for t in (*rewards.TERMS, *(r for forms in rewards.READINGS.values() for r in forms.values())):
        doc = t.func.func.__doc__
        assert isinstance(t.func, wp.Function) and doc and doc.count("\n") <= 1, t.name


@wp.func
def constant_one(s: StepState, c: RobotConsts, p: rewards.RewardCoeffs, w: int) -> float:
    """1 in every world (a throwaway term)."""
    return 1.0


#: A term RewardWeights has no field for: its weight comes from the entry.
CONSTANT_TERM = rewards.RewardTerm("constant", constant_one, lambda s, c, p: np.ones(len(s.base_height)), weight=2.0)


def test_a_new_term_is_one_function_and_one_table_entry():
    """A throwaway term added to the table shows up in the kernel's terms and total and in the NumPy
    reference, with nothing else changed; the Table I columns stay as they were."""
    n = 64
    table = (*rewards.TERMS, CONSTANT_TERM)
    s, c, p = reward_inputs(n, table=table)
    assert p.weights.numpy()[-1] == 2.0
    valid = np.ones(n, dtype=np.int32)
    got, reward, _ = run_rewards(table, s, c, p, valid)
    np.testing.assert_allclose(got[:, -1], 2.0 * 0.02)
    ref = rewards.reference_rewards(table, struct_numpy(s), struct_numpy(c), struct_numpy(p))
    np.testing.assert_allclose(got, ref, rtol=2e-4, atol=1e-6)
    np.testing.assert_allclose(reward, got.sum(1), rtol=1e-5, atol=1e-5)
    p13 = make_struct(rewards.RewardCoeffs, **{**vars(struct_numpy(p)), "weights": wpa(p.weights.numpy()[:-1])})
    got13, reward13, _ = run_rewards(rewards.TERMS, s, c, p13, valid)
    np.testing.assert_array_equal(got[:, :-1], got13)
    np.testing.assert_allclose(reward - reward13, 2.0 * 0.02, atol=1e-5)
    # a table is its own kernel, module and cache entry; the same table gives the same kernel
    assert rewards.reward_kernel_for(table) is rewards.reward_kernel_for(list(table))
    assert rewards.reward_kernel_for(table).module.name != rewards.reward_kernel.module.name


def test_term_weights_come_from_the_config_or_the_entry_never_both():
    weights = rewards.term_weights(rewards.TERMS, RewardWeights(action=-0.5), penalty_scale=0.5)
    assert weights[rewards.REWARD_TERMS.index("action")] == -0.25  # penalty group: scaled
    assert weights[rewards.REWARD_TERMS.index("upright_orientation")] == 6.0  # not scaled
    twice = dataclasses.replace(rewards.TERMS[0], weight=1.0)
    nowhere = dataclasses.replace(CONSTANT_TERM, weight=None)
    for bad in (twice, nowhere):
        with pytest.raises(ValueError, match=bad.name):
            rewards.term_weights((bad,), RewardWeights())


# ------------------------------------------------------------------------------------------------
# observations
# ------------------------------------------------------------------------------------------------


def test_observation_kernel_matches_numpy():
    n = 64
    quat = random_quats(n)
    ang = RNG.normal(size=(n, 3)).astype(np.float32)
    q = RNG.normal(size=(n, 12)).astype(np.float32)
    qd = RNG.normal(size=(n, 12)).astype(np.float32)
    a = RNG.normal(size=(n, 12)).astype(np.float32)
    q0 = RNG.normal(size=12).astype(np.float32)
    sign = np.tile([1.0, -1.0, -1.0], 4).astype(np.float32)  # a mirrored leg's thigh and calf
    obs = wp.zeros((n, 42), dtype=float, device=DEV)
    grav = wp.zeros(n, dtype=wp.vec3, device=DEV)
    mask = wp.zeros(n, dtype=int, device=DEV)
    scales = make_struct(observations.ObservationScales, ang_vel=0.25, gravity=1.0, dof_pos=1.0, dof_vel=0.05,
                         action=1.0)
    wp.launch(
        observations.observation_kernel,
        dim=n,
        inputs=[wpa(quat, wp.quat), wpa(ang, wp.vec3), wpa(q), wpa(qd), wpa(a), wpa(q0), wpa(sign), scales, mask, 0,
                obs, grav],
        device=DEV,
    )
    omega = quat_rotate_inv_np(quat, ang)
    g = quat_rotate_inv_np(quat, np.tile([0.0, 0.0, -1.0], (n, 1)))
    ref = np.concatenate([0.25 * omega, g, sign * (q - q0), 0.05 * sign * qd, a], axis=1)
    np.testing.assert_allclose(obs.numpy(), ref, atol=1e-5)
    np.testing.assert_allclose(grav.numpy(), g, atol=1e-5)


def test_history_kernel_rolls_and_fills_on_reset():
    n, H = 6, 5
    hist = wp.array(RNG.normal(size=(n, H, 42)).astype(np.float32), dtype=float, device=DEV)
    before = hist.numpy().copy()
    obs = RNG.normal(size=(n, 42)).astype(np.float32)
    reset = np.array([0, 1, 0, 0, 1, 0], dtype=np.int32)
    wp.launch(observations.history_kernel, dim=(n, 42),
              inputs=[wpa(obs), wp.array(reset, dtype=int, device=DEV), hist], device=DEV)
    after = hist.numpy()
    for w in range(n):
        if reset[w]:
            np.testing.assert_allclose(after[w], np.tile(obs[w], (H, 1)))
        else:
            np.testing.assert_allclose(after[w, :-1], before[w, 1:])
            np.testing.assert_allclose(after[w, -1], obs[w])


# ------------------------------------------------------------------------------------------------
# actuation
# ------------------------------------------------------------------------------------------------


def test_pd_control_matches_numpy_and_clips():
    n, nj, cs, ds = 9, 12, 19, 18
    joint_q = RNG.normal(size=n * cs).astype(np.float32)
    joint_qd = RNG.normal(size=n * ds).astype(np.float32) * 10
    p2c = (np.arange(12) + 7).astype(np.int32)[::-1].copy()  # a permuted mapping
    p2d = (np.arange(12) + 6).astype(np.int32)[::-1].copy()
    act = RNG.normal(size=(n, nj)).astype(np.float32) * 3
    q0 = RNG.normal(size=nj).astype(np.float32)
    kp = np.full(nj, 30.0, np.float32)
    kd = np.full(nj, 0.8, np.float32)
    gains = RNG.uniform(0.9, 1.1, (n, 12)).astype(np.float32)
    eff = np.tile(np.array([23.7, 23.7, 35.55], np.float32), 4)
    jf = wp.zeros(n * ds, dtype=float, device=DEV)
    tq = wp.zeros((n, nj), dtype=float, device=DEV)
    joints = struct_of(state.JointMap, policy_to_coord=p2c, policy_to_dof=p2d, coord_stride=cs, dof_stride=ds)
    q_init = RNG.normal(size=nj).astype(np.float32)  # not the action's offset here
    sign = np.tile(np.array([1.0, -1.0, -1.0], np.float32), 4)  # a mirrored leg's thigh and calf
    robot = robot_consts(q_init=q_init, kp=kp, kd=kd, effort_limit=eff, joint_sign=sign)
    q_ref = np.tile(q0, (n, 1)) + RNG.normal(size=(n, nj)).astype(np.float32)  # one reference per world
    wp.launch(actuation.pd_control_kernel, dim=(n, nj),
              inputs=[wpa(joint_q), wpa(joint_qd), joints, robot, wpa(q_ref), wpa(act), 0.5, wpa(gains), jf, tq],
              device=DEV)
    qv = joint_q.reshape(n, cs)[:, p2c]
    qdv = joint_qd.reshape(n, ds)[:, p2d]
    leg = np.arange(nj) // 3
    q_target = q_ref + 0.5 * sign * act
    tau = gains[:, 3 * leg + 2] * (kp * gains[:, 3 * leg] * (q_target - qv) - kd * gains[:, 3 * leg + 1] * qdv)
    tau = np.clip(tau, -eff, eff)
    np.testing.assert_allclose(tq.numpy(), tau, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(jf.numpy().reshape(n, ds)[:, p2d], tau, rtol=1e-5, atol=1e-4)
    assert np.all(jf.numpy().reshape(n, ds)[:, :6] == 0.0)
    assert np.any(np.abs(tau) == eff)  # clipping was exercised


def test_hold_reference_takes_the_current_joint_angles():
    n, cs = 3, 19
    joint_q = RNG.normal(size=n * cs).astype(np.float32)
    joint_q[cs + 9] = np.nan  # world 1's joint at coordinate 9 reads as q_init
    p2c = (np.arange(12) + 7).astype(np.int32)[::-1].copy()
    joints = struct_of(state.JointMap, policy_to_coord=p2c, policy_to_dof=p2c - 1, coord_stride=cs, dof_stride=cs - 1)
    q_init = RNG.normal(size=12).astype(np.float32)
    q_ref = wp.zeros((n, 12), dtype=float, device=DEV)
    wp.launch(actuation.hold_reference_kernel, dim=(n, 12), inputs=[wpa(joint_q), joints,
              robot_consts(q_init=q_init), q_ref], device=DEV)
    expect = joint_q.reshape(n, cs)[:, p2c]
    j = int(np.where(p2c == 9)[0][0])
    expect[1, j] = q_init[j]
    np.testing.assert_allclose(q_ref.numpy(), expect)


def test_process_actions_zeroes_and_counts_nonfinite():
    n = 4
    a_in = RNG.normal(size=(n, 12)).astype(np.float32)
    a_in[1, 3] = np.nan
    a_in[2, 0] = np.inf
    a = wpa(RNG.normal(size=(n, 12)))
    a1 = wpa(RNG.normal(size=(n, 12)))
    a0_before, a1_before = a.numpy().copy(), a1.numpy().copy()
    a2 = wpa(np.zeros((n, 12)))
    cnt = wp.zeros(n, dtype=int, device=DEV)
    wp.launch(actuation.process_actions_kernel, dim=(n, 12), inputs=[wpa(a_in), a, a1, a2, cnt], device=DEV)
    expect = np.nan_to_num(a_in, nan=0.0, posinf=0.0, neginf=0.0)
    np.testing.assert_allclose(a.numpy(), expect)
    np.testing.assert_allclose(a1.numpy(), a0_before)
    np.testing.assert_allclose(a2.numpy(), a1_before)
    assert cnt.numpy().tolist() == [0, 1, 1, 0]


# ------------------------------------------------------------------------------------------------
# state gather and divergence
# ------------------------------------------------------------------------------------------------


def test_gather_robot_state_matches_numpy_and_flags_diverged_worlds():
    n, nj = 10, 12
    cs, ds = 7 + nj + 2, 6 + nj + 1  # strides with spare coordinates, as a scene with more than the robot has
    perm = RNG.permutation(nj)
    joint_q = RNG.normal(size=(n, cs)).astype(np.float32)
    joint_qd = RNG.normal(scale=5.0, size=(n, ds)).astype(np.float32)
    bounds = (500.0, 50.0, 500.0)  # joint speed [rad/s], base speed [m/s], base angular speed [rad/s]
    joint_q[1, 7 + perm[4]] = np.nan  # a non-finite joint position
    joint_qd[2, 6 + perm[7]] = -600.0  # a joint past the speed bound, still finite
    joint_qd[3, 0:3] = [40.0, 30.0, 5.0]  # 50.2 m/s
    joint_qd[4, 3:6] = [0.0, 400.0, -320.0]  # 512 rad/s
    joint_qd[5, 6 + perm[0]] = 499.0  # just under every bound: healthy
    joint_qd[5, 0:3] = [0.0, 49.0, 0.0]
    joint_q[6, 3] = np.inf  # the base orientation
    joint_qd[7, 6 + ds - 7] = 1e9  # a coordinate outside the robot: not checked
    pos, quat, v, omega = (wp.zeros(n, dtype=t, device=DEV) for t in (wp.vec3, wp.quat, wp.vec3, wp.vec3))
    q, qd = wp.zeros((n, nj), dtype=float, device=DEV), wp.zeros((n, nj), dtype=float, device=DEV)
    bad = wp.full(n, 7, dtype=int, device=DEV)
    joints = struct_of(state.JointMap, policy_to_coord=7 + perm, policy_to_dof=6 + perm, coord_stride=cs, dof_stride=ds)
    limits = make_struct(state.DivergenceBounds, joint_speed=bounds[0], base_speed=bounds[1],
                         base_angular_speed=bounds[2])
    wp.launch(state.gather_robot_state_kernel, dim=n, device=DEV, inputs=[
        wpa(joint_q.ravel()), wpa(joint_qd.ravel()), joints, limits, pos, quat, v, omega, q, qd, bad])
    pos, quat, v, omega, q, qd, bad = (o.numpy() for o in (pos, quat, v, omega, q, qd, bad))

    q_ref, qd_ref = joint_q[:, 7 + perm], joint_qd[:, 6 + perm]
    nonfinite_ref = (~np.isfinite(joint_q[:, :7]).all(1) | ~np.isfinite(joint_qd[:, :6]).all(1)
                     | ~np.isfinite(q_ref).all(1) | ~np.isfinite(qd_ref).all(1))
    fast_ref = ((np.abs(qd_ref) > bounds[0]).any(1) | (np.linalg.norm(joint_qd[:, 0:3], axis=1) > bounds[1])
                | (np.linalg.norm(joint_qd[:, 3:6], axis=1) > bounds[2]))
    code_ref = np.where(nonfinite_ref, int(state.NONFINITE), np.where(fast_ref, int(state.DIVERGED), 0))
    assert code_ref.tolist() == [0, 1, 2, 2, 2, 0, 1, 0, 0, 0]
    assert bad.tolist() == code_ref.tolist()
    bad_ref = code_ref != 0
    ok = ~bad_ref
    quat_ref = joint_q[ok, 3:7] / np.linalg.norm(joint_q[ok, 3:7], axis=1, keepdims=True)
    np.testing.assert_allclose(pos[ok], joint_q[ok, 0:3])
    np.testing.assert_allclose(quat[ok], quat_ref, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(v[ok], joint_qd[ok, 0:3])
    np.testing.assert_allclose(omega[ok], joint_qd[ok, 3:6])
    np.testing.assert_allclose(q[ok], q_ref[ok])
    np.testing.assert_allclose(qd[ok], qd_ref[ok])
    # a diverged world gets the upright placeholder: no number of it is passed on
    assert np.all(pos[bad_ref] == 0) and np.all(v[bad_ref] == 0) and np.all(omega[bad_ref] == 0)
    assert np.all(q[bad_ref] == 0) and np.all(qd[bad_ref] == 0)
    np.testing.assert_array_equal(quat[bad_ref], np.tile([0.0, 0.0, 0.0, 1.0], (bad_ref.sum(), 1)))


# ------------------------------------------------------------------------------------------------
# terminations
# ------------------------------------------------------------------------------------------------


def termination_params(hold=5, length=20):
    return make_struct(terminations.TerminationParams, max_gravity_z=-0.95, min_height=0.26, min_feet=4,
                       max_lin_speed=0.3, max_ang_speed=0.5, hold_steps=hold, episode_length=length, policy_dt=0.02)


def run_termination(stable_seq, hold=5, length=20, start=0, conditions=terminations.CONDITIONS):
    """Drive one world through a sequence of stable/unstable steps; return per-step (success, timeout, rt).
    ``start``: the episode began part-way, at that step."""
    out = []
    step, count, stand_start, success, time_out, done = (wp.zeros(1, dtype=int, device=DEV) for _ in range(6))
    step.fill_(start)
    first = wp.array([start], dtype=int, device=DEV)
    rt = wp.zeros(1, dtype=float, device=DEV)
    p = termination_params(hold, length)
    for k in stable_seq:
        # 1: stable; 0: supine; 2: level, tall and still but one foot off the ground
        g = [0.0, 0.0, -1.0] if k else [0.0, 0.0, 1.0]
        feet = [[1.0, 1.0, 0.0, 1.0]] if k == 2 else [[1.0, 1.0, 1.0, 1.0]]
        s = step_state(1, gravity_b=[g], stance_height=[0.33], foot_contact=feet, plane_cos=[-1.0])
        terminations.launch_termination(conditions, s, p, first, step, count, stand_start, success, time_out, done, rt,
                                        device=DEV)
        out.append((int(success.numpy()[0]), int(time_out.numpy()[0]), float(rt.numpy()[0])))
    return out


def test_termination_success_after_hold_and_recovery_time():
    out = run_termination([1] * 5)
    assert [o[0] for o in out] == [0, 0, 0, 0, 1]
    assert out[-1][2] == 0.0
    # interrupted: stable steps 0-2, unstable at 3, stable again from step 4 -> success at step 8
    out = run_termination([1, 1, 1, 0, 1, 1, 1, 1, 1])
    assert [o[0] for o in out].index(1) == 8
    assert math.isclose(out[8][2], 4 * 0.02, rel_tol=1e-6)
    # a foot off the ground breaks the stretch as a tilt does
    out = run_termination([1, 1, 2, 1, 1, 1, 1, 1])
    assert [o[0] for o in out].index(1) == 7
    assert math.isclose(out[7][2], 3 * 0.02, rel_tol=1e-6)
    # a first episode that started part-way at step 12: stable from its first step -> recovery time 0,
    # and it times out at the same episode length as every other
    out = run_termination([1] * 5, start=12)
    assert out[-1][0] == 1 and out[-1][2] == 0.0
    out = run_termination([0] * 8, start=12)
    assert [o[1] for o in out] == [0] * 7 + [1]
    # never stable -> time-out at the episode length, not before
    out = run_termination([0] * 20)
    assert [o[1] for o in out] == [0] * 19 + [1]
    assert all(o[0] == 0 for o in out)


def standing_inputs(n):
    """Random worlds, about half of them meeting each stable-standing condition, as the termination structs."""
    g = RNG.normal(size=(n, 3)).astype(np.float32)
    g[RNG.random(n) > 0.5] = [0.0, 0.0, -1.0]  # half of them level
    g += RNG.normal(scale=0.05, size=(n, 3)).astype(np.float32)
    s = step_state(n, gravity_b=g, stance_height=RNG.uniform(0.0, 0.4, n), trunk_contact=(RNG.random(n) > 0.7) * 1.0,
                   foot_contact=(RNG.random((n, 4)) > 0.15) * 1.0, base_lin_vel=RNG.normal(scale=0.25, size=(n, 3)),
                   base_ang_vel=RNG.normal(scale=0.4, size=(n, 3)), plane_cos=RNG.uniform(0.8, 1.0, n))
    p = make_struct(terminations.TerminationParams, max_gravity_z=-0.95, min_height=0.16, min_feet=4,
                    max_lin_speed=0.3, max_ang_speed=0.5, hold_steps=1, episode_length=20, policy_dt=0.02)
    return s, p


def test_stable_standing_conditions_match_numpy():
    """Each condition of the table against its NumPy reference, and stable standing (a one-step hold) is
    their conjunction."""
    n = 1000
    s, p = standing_inputs(n)
    conds = terminations.CONDITIONS
    met = wp.zeros((n, len(conds)), dtype=int, device=DEV)
    terminations.launch_conditions(conds, s, p, met, device=DEV)
    ref = terminations.reference_conditions(conds, struct_numpy(s), struct_numpy(p))
    np.testing.assert_array_equal(met.numpy().astype(bool), ref)
    assert np.all((ref.sum(0) > n // 10) & (ref.sum(0) < n - n // 10))  # every condition both met and not
    assert [c.name for c in conds] == ["level", "tall_enough", "trunk_free", "feet_loaded", "still_linear",
                                       "still_angular"]
    start, step, count, stand_start, success, time_out, done = (wp.zeros(n, dtype=int, device=DEV) for _ in range(7))
    rt = wp.zeros(n, dtype=float, device=DEV)
    terminations.launch_termination(conds, s, p, start, step, count, stand_start, success, time_out, done, rt,
                                    device=DEV)
    np.testing.assert_array_equal(success.numpy().astype(bool), ref.all(1))
    assert ref.all(1).sum() > 5


@wp.func
def never(s: StepState, p: terminations.TerminationParams, w: int) -> bool:
    """Never met (a throwaway condition)."""
    return False


def test_a_new_condition_is_one_function_and_one_table_entry():
    """A throwaway condition added to the table is asked by the termination kernel (nothing succeeds any more)
    and shows up in the per-condition kernel and its NumPy reference."""
    conds = (*terminations.CONDITIONS, terminations.Condition("never", never, lambda s, p: np.zeros(len(s.q), bool)))
    assert run_termination([1] * 5)[-1][0] == 1
    out = run_termination([1] * 20, conditions=conds)
    assert all(o[0] == 0 for o in out) and out[-1][1] == 1
    s, p = standing_inputs(50)
    met = wp.zeros((50, len(conds)), dtype=int, device=DEV)
    terminations.launch_conditions(conds, s, p, met, device=DEV)
    np.testing.assert_array_equal(met.numpy().astype(bool),
                                  terminations.reference_conditions(conds, struct_numpy(s), struct_numpy(p)))
    assert not met.numpy()[:, -1].any()
    assert terminations.kernels_for(conds).termination.module.name != terminations.termination_kernel.module.name


# ------------------------------------------------------------------------------------------------
# height map
# ------------------------------------------------------------------------------------------------


def slope_mesh(angle_rad, size=20.0, z0=2.0):
    """A plane z = z0 + tan(a) * x over [-size, size]^2, two CCW triangles (above the ground plane where
    the tests sample it: the ground plane z = 0 hides anything below it)."""
    t = math.tan(angle_rad)
    pts = np.array([[-size, -size, z0 - size * t], [size, -size, z0 + size * t], [size, size, z0 + size * t],
                    [-size, size, z0 - size * t]])
    faces = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32)
    return wp.Mesh(points=wp.array(pts.astype(np.float32), dtype=wp.vec3, device=DEV),
                   indices=wp.array(faces.ravel(), dtype=wp.int32, device=DEV))


def run_height_map(mesh, base, yaw, clip=5.0, scale=1.0) -> np.ndarray:
    """The height-map kernel for bases (n, 3) and yaws (n,) against ``mesh``; (n, 187)."""
    n = len(base)
    heights = wp.zeros((n, 187), dtype=float, device=DEV)
    wp.launch(height_map.height_map_kernel, dim=(n, 187),
              inputs=[mesh.id, 1, wpa(base, wp.vec3), wpa(yaw), wpa(height_map.height_map_points(), wp.vec2), 1.0,
                      clip, scale, wp.zeros(n, dtype=int, device=DEV), 0, heights], device=DEV)
    return heights.numpy()


def test_height_map_on_a_slope_with_yaw():
    a = math.radians(20.0)
    mesh = slope_mesh(a)
    n = 5
    base = np.stack([RNG.uniform(-3, 3, n), RNG.uniform(-3, 3, n), RNG.uniform(3.5, 4.5, n)], 1).astype(np.float32)
    yaw = RNG.uniform(-math.pi, math.pi, n).astype(np.float32)
    pts = height_map.height_map_points()
    heights = run_height_map(mesh, base, yaw)
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    x = base[:, :1] + c * pts[None, :, 0] - s * pts[None, :, 1]
    ref = 2.0 + np.tan(a) * x - base[:, 2:3]
    np.testing.assert_allclose(heights, ref, atol=2e-4)
    # base-relative terrain height
    bh = wp.zeros(n, dtype=float, device=DEV)
    tz = wp.zeros(n, dtype=float, device=DEV)
    wp.launch(height_map.terrain_height_kernel, dim=n, inputs=[mesh.id, 1, wpa(base, wp.vec3), 1.0, bh, tz], device=DEV)
    np.testing.assert_allclose(tz.numpy(), 2.0 + np.tan(a) * base[:, 0], atol=2e-4)
    np.testing.assert_allclose(bh.numpy(), base[:, 2] - tz.numpy(), atol=1e-5)
    # clipping: a base far above the terrain sees -clip * scale
    assert np.allclose(run_height_map(mesh, np.array([[0.0, 0.0, 9.0]]), np.zeros(1), clip=1.0, scale=5.0), -5.0)


def test_height_map_layout_is_17_by_11_at_10cm():
    pts = height_map.height_map_points()
    assert pts.shape == (187, 2)
    assert np.isclose(pts[:, 0].min(), -0.8) and np.isclose(pts[:, 0].max(), 0.8)
    assert np.isclose(pts[:, 1].min(), -0.5) and np.isclose(pts[:, 1].max(), 0.5)
    assert np.allclose(pts[1] - pts[0], [0.0, 0.1])


@pytest.mark.parametrize("kernel_module", [rewards, observations, terminations, actuation, height_map])
def test_kernel_modules_name_kernels_with_suffix(kernel_module):
    names = [k for k, v in vars(kernel_module).items() if isinstance(v, wp.Kernel)]
    assert names and all(k.endswith("_kernel") for k in names)


# ------------------------------------------------------------------------------------------------
# curriculum and height map on a real stair tile
# ------------------------------------------------------------------------------------------------


def test_curriculum_kernel_matches_the_reference_rule():
    import torch

    from afr_newton.kernels import resets
    from afr_newton.terrain import update_levels

    n, L = 400, 6
    levels = RNG.integers(0, L, n).astype(np.int32)
    success = (RNG.random(n) > 0.5).astype(np.int32)
    mask = (RNG.random(n) > 0.3).astype(np.int32)
    valid = (RNG.random(n) > 0.1).astype(np.int32)
    start = np.where(RNG.random(n) > 0.8, RNG.integers(1, 350, n), 0).astype(np.int32)  # first episodes cut short
    lv = wp.array(levels, dtype=int, device=DEV)
    wp.launch(resets.curriculum_kernel, dim=n,
              inputs=[wp.array(mask, dtype=int, device=DEV), wp.array(success, dtype=int, device=DEV),
                      wp.array(valid, dtype=int, device=DEV), 1, L, 7,
                      wp.zeros(n, dtype=int, device=DEV), wp.array(start, dtype=int, device=DEV), lv], device=DEV)
    got = lv.numpy()
    # a non-finite reset keeps its level, and so does a failed episode that started part-way
    counted = (mask == 1) & (valid == 1) & ((start == 0) | (success == 1))
    assert ((mask == 1) & (valid == 1) & (start > 0) & (success == 0)).sum() > 10
    ref = update_levels(torch.as_tensor(levels), torch.as_tensor(success).bool(), torch.as_tensor(counted), L).numpy()
    passed = counted & (success == 1) & (levels == L - 1)
    np.testing.assert_array_equal(got[~passed], ref[~passed])  # deterministic part: up, down, clamp, unchanged
    assert np.all((got[passed] >= 0) & (got[passed] < L)) and len(np.unique(got[passed])) > 2  # random level
    assert np.all(got[~counted] == levels[~counted])


def test_promotion_kernel_matches_a_numpy_reference():
    """Curriculum promotion: success always; with "upright" also a time-out whose last step was level, tall
    enough and trunk-free, whatever its feet and speeds; never a time-out lying or low."""
    n = 5000
    success = (RNG.random(n) > 0.8).astype(np.int32)
    time_out = ((RNG.random(n) > 0.4) & (success == 0)).astype(np.int32)
    s, p = standing_inputs(n)
    pose = [c for c in terminations.CONDITIONS if c.pose]
    assert [c.name for c in pose] == ["level", "tall_enough", "trunk_free"]
    ns, np_ = struct_numpy(s), struct_numpy(p)
    upright = terminations.reference_conditions(pose, ns, np_).all(1)
    stable = terminations.reference_conditions(terminations.CONDITIONS, ns, np_).all(1)
    ended = {"success": np.zeros(n, bool), "upright": upright}
    for promotion, ended_well in ended.items():
        out = wp.zeros(n, dtype=int, device=DEV)
        terminations.launch_promotion(terminations.CONDITIONS, wp.array(success, dtype=int, device=DEV),
                                      wp.array(time_out, dtype=int, device=DEV), s, p, promotion, out,
                                      device=DEV)
        ref = (success == 1) | ((time_out == 1) & ended_well)
        np.testing.assert_array_equal(out.numpy().astype(bool), ref)
    assert ((time_out == 1) & ~upright).sum() > 20  # time-outs lying or low are in the sample, and stay
    assert ((time_out == 1) & upright & ~stable).sum() > 20  # upright ones that fail the feet or speeds go up


def test_height_map_on_a_stair_tile_matches_the_exact_geometry():
    from afr_newton.config import TerrainCfg
    from afr_newton.terrain import TerrainGrid

    grid = TerrainGrid.build(TerrainCfg(types=("stairs",), num_levels=3, seed=2))
    tm = grid.mesh()
    mesh = wp.Mesh(points=wp.array(np.asarray(tm.vertices, np.float32), dtype=wp.vec3, device=DEV),
                   indices=wp.array(np.asarray(tm.faces, np.int32).ravel(), dtype=wp.int32, device=DEV))
    n = 6
    centres = grid.origins[:, 0, :2]
    xy = centres[RNG.integers(0, 3, n)] + RNG.uniform(-1.2, 1.2, (n, 2))
    base = np.concatenate([xy, np.full((n, 1), 1.0)], 1).astype(np.float32)
    yaw = RNG.uniform(-math.pi, math.pi, n).astype(np.float32)
    pts = height_map.height_map_points()
    heights = run_height_map(mesh, base, yaw)
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    wx = base[:, :1] + c * pts[None, :, 0] - s * pts[None, :, 1]
    wy = base[:, 1:2] + s * pts[None, :, 0] + c * pts[None, :, 1]
    ref = grid.surface_height(np.stack([wx, wy], -1).reshape(-1, 2), z_top=2.0).reshape(n, 187) - base[:, 2:3]
    got = heights
    # exact except within a hair of a riser, where float32 rays may land on either side
    close = np.abs(got - ref) < 1e-3
    assert close.mean() > 0.99, close.mean()
    assert len(np.unique(np.round(ref, 3))) > 3  # the map really sees several steps


# ------------------------------------------------------------------------------------------------
# per-world terrain collision zones
# ------------------------------------------------------------------------------------------------


def test_collision_zone_kernels_match_numpy():
    from afr_newton.kernels import collision_zones as cz

    n, slots, stride, first, nboxes = 9, 5, 8, 3, 20
    x0, y0, cell, nx, ny = -1.0, -2.0, 0.5, 6, 4
    pos = RNG.uniform(-1.5, 2.5, size=(n, 3)).astype(np.float32)
    pos[0] = np.nan  # a non-finite world has no cell
    ix, iy = np.floor((pos[:, 0] - x0) / cell), np.floor((pos[:, 1] - y0) / cell)
    inside = np.isfinite(ix) & (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
    ref_cell = np.where(inside, np.nan_to_num(ix) * ny + np.nan_to_num(iy), -1).astype(np.int64)
    new_cell = wp.zeros(n, dtype=int, device=DEV)
    wp.launch(cz.zone_cell_kernel, n, [wpa(pos, wp.vec3), x0, y0, cell, nx, ny, new_cell], device=DEV)
    np.testing.assert_array_equal(new_cell.numpy(), ref_cell)

    table = RNG.integers(-1, nboxes, size=(nx * ny, slots)).astype(np.int32)
    xform = np.concatenate([RNG.normal(size=(nboxes, 3)), random_quats(nboxes)], axis=1).astype(np.float32)
    half = RNG.uniform(0.05, 1.0, size=(nboxes, 3)).astype(np.float32)
    old_cell = ref_cell.copy()
    old_cell[::2] = -2  # odd worlds: same cell as before, their slots must stay untouched
    old_cell[0] = 5  # world 0 left the cells: parked
    total = first + n * stride
    st0 = RNG.normal(size=(total, 7)).astype(np.float32)
    sc0 = RNG.normal(size=(total, 3)).astype(np.float32)
    rad0 = RNG.normal(size=total).astype(np.float32)
    st, sc, rad = wpa(st0, wp.transform), wpa(sc0, wp.vec3), wpa(rad0)
    wp.launch(cz.fill_zone_kernel, (n, slots), [
        new_cell, wp.array(old_cell.astype(np.int32), dtype=int, device=DEV), wp.array(table, dtype=int, device=DEV),
        wpa(xform, wp.transform), wpa(half, wp.vec3), first, stride, -10.0, 0.01, st, sc, rad,
    ], device=DEV)
    exp_t, exp_s, exp_r = st0.copy(), sc0.copy(), rad0.copy()
    for w in range(n):
        if ref_cell[w] == old_cell[w]:
            continue
        for k in range(slots):
            i = first + w * stride + k
            b = table[ref_cell[w], k] if ref_cell[w] >= 0 else -1
            if b >= 0:
                exp_t[i], exp_s[i], exp_r[i] = xform[b], half[b], np.linalg.norm(half[b])
            else:
                exp_t[i], exp_s[i], exp_r[i] = [0, 0, -10.0, 0, 0, 0, 1], [0.01] * 3, math.sqrt(3) * 0.01
    np.testing.assert_allclose(st.numpy(), exp_t, rtol=1e-6)
    np.testing.assert_allclose(sc.numpy(), exp_s, rtol=1e-6)
    np.testing.assert_allclose(rad.numpy(), exp_r, rtol=1e-5)
    assert (ref_cell != old_cell).sum() >= 3  # the test moved some worlds and kept others
