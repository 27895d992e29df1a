"""The fall-recovery env on the CPU: frames and layout, success detection, randomization, robustness."""

import dataclasses
import math

import numpy as np
import pytest
import torch
import warp as wp
from conftest import flat_cfg
from test_kernels import CONSTANT_TERM

from afr_newton.config import EnvCfg, Range, TerrainCfg, randomization_preset
from afr_newton.env import ContactOverflowError, FallRecoveryEnv
from afr_newton.kernels import rewards
from afr_newton.kernels.observations import CRITIC_DIM, OBS_DIM
from afr_newton.runner import EpisodeStats

ETA = slice(OBS_DIM, OBS_DIM + 36)


def eta_parts(critic):
    e = critic[:, ETA]
    return {"m": e[:, 0:4], "kpd": e[:, 4:16], "com": e[:, 16:19], "mu": e[:, 19], "contact": e[:, 20:24],
            "force": e[:, 24:36]}


# ------------------------------------------------------------------------------------------------
# frames and layout
# ------------------------------------------------------------------------------------------------


def test_upright_at_rest_frames_and_shapes(stand_env):
    env = stand_env
    obs, critic = env.reset()
    assert obs.shape == (5, OBS_DIM) and critic.shape == (5, CRITIC_DIM) == (5, 265)
    _, hist, _ = env.get_observations()
    assert hist.shape == (5, 5 * OBS_DIM)
    np.testing.assert_allclose(obs[:, 3:6].numpy(), np.tile([0.0, 0.0, -1.0], (5, 1)), atol=1e-3)
    np.testing.assert_allclose(obs[:, 0:3].numpy(), 0.0, atol=1e-5)
    # history is filled with the first observation at a reset
    np.testing.assert_allclose(hist.view(5, 5, OBS_DIM).numpy(), np.repeat(obs.numpy()[:, None], 5, axis=1))
    _, _, r, d, info = env.step(env.actions_for_pose(env.spec.q_stand))
    assert r.shape == (5,) and d.shape == (5,) and d.dtype == torch.bool
    assert info["reward_terms"].shape == (5, len(env.reward_term_names)) == (5, 15) and info["torques"].shape == (5, 12)
    np.testing.assert_allclose(info["reward_terms"].sum(1).numpy(), r.numpy(), rtol=1e-5, atol=1e-6)
    # standing (once the rear feet, a little shorter in the stand pose, have touched down): all four
    # feet in contact, with upward forces of about the robot's weight in total
    for _ in range(5):
        env.step(env.actions_for_pose(env.spec.q_stand))
    e = eta_parts(env.critic_t)
    assert torch.all(e["contact"] == 1.0)
    fz = e["force"].view(5, 4, 3)[:, :, 2].sum(1)
    weight = env.spec.total_mass * 9.81
    assert torch.all((fz > 0.5 * weight) & (fz < 2.0 * weight))
    assert (env.leg_contact.numpy() == 0.0).all() and (env.trunk_contact.numpy() == 0.0).all()  # on its feet only


def test_leg_contact_reads_a_robot_sitting_on_its_folded_legs(stand_env):
    """env.leg_contact (the leg_contact term's reading): 0 standing on the feet, 1 once a level robot that folds
    its legs into q_init rests on its thighs and calves, the trunk still free."""
    env = stand_env
    env.reset()
    for _ in range(30):
        env.step(env.actions_for_pose(env.spec.q_init))
    assert (env.leg_contact.numpy() == 1.0).all() and (env.trunk_contact.numpy() == 0.0).all()
    env.reset()


def test_current_action_reference_aims_from_the_present_joint_angles():
    """With action_reference "current" (q* = q_t + s a), re-aiming at q_stand each step drives the robot as the
    fixed q_stand reference does with a zero action; a zero action aims where the joints already are, so the
    stand sinks under its own weight."""
    from afr_newton.env import FallRecoveryEnv

    def run(reference, aim):
        cfg = flat_cfg(2, spawn_upright=True, action_reference=reference)
        cfg.randomization = randomization_preset("none")
        cfg.reset = dataclasses.replace(cfg.reset, max_drop=0.0)
        env = FallRecoveryEnv(cfg)
        env.reset()
        for _ in range(25):
            env.step(env.actions_for_pose(env.spec.q_stand) if aim else torch.zeros(2, 12))
        return env.q.numpy().copy(), env.base_height.numpy().copy()

    q_fixed, h_fixed = run("q_stand", aim=True)
    q_cur, h_cur = run("current", aim=True)
    np.testing.assert_allclose(q_cur, q_fixed, atol=2e-3)
    np.testing.assert_allclose(h_cur, h_fixed, atol=1e-3)
    _, h_limp = run("current", aim=False)
    assert np.all(h_limp < h_fixed - 0.02)


def test_supine_reset_is_upside_down_and_near_the_ground(dr_env):
    obs, critic = dr_env.reset()
    gz = obs[:, 5].numpy()
    assert np.all(gz > math.cos(math.radians(dr_env.cfg.reset.max_tilt_deg)) - 1e-3)
    # the robot starts resting on or just above the terrain: lowest point 0..5 cm up, so no fall
    clearance = dr_env.lowest_clearance()
    assert np.all(clearance > -1e-4) and np.all(clearance < dr_env.cfg.reset.max_drop + 1e-4)
    assert clearance.max() - clearance.min() > 0.02  # the drop is random, not a constant
    zero = torch.zeros(64, 12)
    for _ in range(10):
        dr_env.step(zero)
    assert np.all(dr_env.lowest_clearance() < 0.02)  # settled on the ground, not floating


def test_a_standing_fraction_of_starts_stand_level_in_q_stand_the_rest_lie_supine():
    from afr_newton.config import ResetCfg

    env = FallRecoveryEnv(flat_cfg(64, reset=ResetCfg(standing_fraction=0.5)))
    obs, _ = env.reset()
    gz = obs[:, 5].numpy()
    standing = gz < -0.99
    assert 16 <= standing.sum() <= 48  # about half of 64 (binomial, p = 0.5)
    assert np.all(gz[~standing] > math.cos(math.radians(30.0)) - 1e-3)  # the others: the paper's supine starts
    np.testing.assert_allclose(env.q.numpy()[standing], np.tile(env.spec.q_stand, (int(standing.sum()), 1)),
                               atol=1e-5)
    with pytest.raises(ValueError, match="standing_fraction"):
        EnvCfg(reset=ResetCfg(standing_fraction=1.5)).validate()


# ------------------------------------------------------------------------------------------------
# success detection
# ------------------------------------------------------------------------------------------------


def test_success_detection(stand_env):
    env = stand_env
    spec = env.spec
    dt = env.policy_dt
    env.reset()
    stand = env.actions_for_pose(spec.q_stand)
    for _ in range(40):  # settle into the PD's static stand
        env.step(stand)
    jq = env.joint_q()
    settled_pos, settled_quat = jq[0, 0:3].copy(), jq[0, 3:7].copy()
    settled_q = jq[0, env.scene.policy_to_coord].copy()
    frog = np.array(spec.q_stand, dtype=np.float32)
    frog[0::3] = np.array([-0.6, 0.6, -0.6, 0.6])  # hips splayed out (right legs negative)
    frog[1::3] = 1.45
    frog[2::3] = -2.7
    supine = [1.0, 0.0, 0.0, 0.0]  # pi about x
    side = [math.sin(math.pi / 4), 0.0, 0.0, math.cos(math.pi / 4)]
    env.set_pose(
        [0, 1, 2, 3, 4],
        base_pos=[settled_pos, [0, 0, 0.15], [0, 0, 0.2], [0, 0, 0.2], settled_pos],
        base_quat=[settled_quat, supine, side, [0, 0, 0, 1], settled_quat],
        joint_pos=[settled_q, spec.q_init, spec.q_init, frog, settled_q],
    )
    a_stand = env.actions_for_pose(spec.q_stand)[0]
    a_fold = env.actions_for_pose(spec.q_init)[0]
    a_frog = env.actions_for_pose(frog)[0]
    crouch = np.array(spec.q_stand, dtype=np.float32)
    crouch[1::3] += 0.2
    crouch[2::3] -= 0.35
    a_crouch = env.actions_for_pose(crouch)[0]  # a dip that breaks the stable stretch, then stands again
    first_success = [None] * 5
    rt = [None] * 5
    gz_end = None
    for t in range(1, 261):
        a = torch.stack([a_stand, a_fold, a_fold, a_frog, a_crouch if 60 <= t < 70 else a_stand])
        _, _, _, done, info = env.step(a)
        for w in range(5):
            if first_success[w] is None and bool(info["successes"][w]):
                first_success[w] = t
                rt[w] = float(info["recovery_time"][w])
        if t == 50:
            gz_end = info["gravity"][3, 2].item()
            frog_height = info["base_height"][3].item()
    assert first_success[0] == 100 and rt[0] == 0.0
    assert first_success[1] is None and first_success[2] is None and first_success[3] is None
    # the frog squat is upright but too low: it fails the height test, not the tilt test
    assert gz_end < -0.9 and frog_height < env.cfg.success.min_height_fraction * spec.nominal_height
    # interrupted at step 60: succeeds exactly 100 steps after the stretch that starts once it stands again
    start = round(rt[4] / dt)
    assert start >= 60 and first_success[4] == start + 100


@pytest.mark.parametrize("promotion", ["upright", "success"])
def test_a_time_out_standing_moves_the_curriculum_up_only_under_upright_promotion(promotion):
    """Episodes of 30 steps (shorter than the 100-step hold, so nobody can succeed): world 0 stands in
    q_stand, world 1 lies supine. At the time-out "upright" promotion moves the standing world a level up,
    "success" moves it down; the supine world goes down under both."""
    cfg = flat_cfg(2, spawn_upright=True, episode_length=30)
    cfg.randomization = randomization_preset("none")
    cfg.reset = dataclasses.replace(cfg.reset, max_drop=0.0)
    cfg.terrain = TerrainCfg(types=("flat",), num_levels=3, max_init_level=0, curriculum_promotion=promotion)
    env = FallRecoveryEnv(cfg)
    env.reset()
    env.levels.fill_(1)
    env.set_pose([1], base_pos=[[0.0, 0.0, 0.15]], base_quat=[[1.0, 0.0, 0.0, 0.0]], joint_pos=[env.spec.q_init])
    stand = env.actions_for_pose(env.spec.q_stand)
    for t in range(1, 31):
        _, _, _, done, info = env.step(stand)
        if t < 30:
            assert not bool(done.any())
    assert bool(info["time_outs"].all()) and not bool(info["successes"].any())
    assert info["terminal_gravity"][0, 2] < -0.95 and info["terminal_gravity"][1, 2] > 0.5  # standing, supine
    assert info["levels"].tolist() == ([0, 0] if promotion == "success" else [2, 0])


# ------------------------------------------------------------------------------------------------
# domain randomization
# ------------------------------------------------------------------------------------------------


def test_randomization_spans_table2_and_is_in_the_model(dr_env):
    env = dr_env
    dr = env.cfg.randomization
    parts = []
    for _ in range(4):
        _, critic = env.reset()
        parts.append(eta_parts(critic.clone()))
    cat = {k: torch.cat([p[k] for p in parts]).numpy() for k in parts[0]}

    def spans(x, r, name):
        span = r.high - r.low
        assert x.min() >= r.low - 1e-5 and x.max() <= r.high + 1e-5, name
        assert x.min() < r.low + 0.08 * span and x.max() > r.high - 0.08 * span, name

    m = cat["m"]
    spans(m[:, 1], dr.hip_mass, "hip")
    spans(m[:, 2], dr.thigh_mass, "thigh")
    spans(m[:, 3], dr.calf_mass, "calf")
    spans(m[:, 0], Range(dr.trunk_mass.low + dr.payload.low, dr.trunk_mass.high + dr.payload.high), "trunk+payload")
    kpd = cat["kpd"].reshape(-1, 4, 3)
    spans(kpd[:, :, 0].ravel(), dr.kp_factor, "kp")
    spans(kpd[:, :, 1].ravel(), dr.kd_factor, "kd")
    spans(kpd[:, :, 2].ravel(), dr.motor_strength, "strength")
    spans(cat["com"].ravel(), dr.com_shift, "com [m]")
    spans(cat["mu"], dr.friction, "friction")

    # the last draw is what the Newton model simulates
    last = parts[-1]
    model = env.scene.model
    bpw, spw = env.scene.bodies_per_world, env.scene.shapes_per_world
    body_mass = model.body_mass.numpy().reshape(64, bpw)
    group = env.scene.body_group
    for g in range(4):
        np.testing.assert_allclose(body_mass[:, group == g],
                                   np.repeat(last["m"][:, g:g + 1].numpy(), (group == g).sum(), 1), rtol=1e-6)
    rs = env.scene.robot_shapes
    mu = model.shape_material_mu.numpy()[: 64 * spw].reshape(64, spw)
    np.testing.assert_allclose(mu[:, :rs], np.repeat(last["mu"].numpy()[:, None], rs, 1), rtol=1e-6)
    com = model.body_com.numpy().reshape(64, bpw, 3)[:, group == 0][:, 0]
    np.testing.assert_allclose(com - env.nominal_body_com.numpy()[group == 0][0], last["com"].numpy(), atol=1e-6)


def test_heavier_trunk_changes_the_dynamics(trunk_mass_env):
    env = trunk_mass_env
    env.reset()
    stand = env.actions_for_pose(env.spec.q_stand)
    for _ in range(30):
        env.step(stand)
    mass = env.info["masses"][:, 0].numpy()
    height = env.info["base_height"].numpy()
    assert mass.max() - mass.min() > 8.0
    assert np.corrcoef(mass, height)[0, 1] < -0.8
    assert height[np.argmin(mass)] - height[np.argmax(mass)] > 0.01


# ------------------------------------------------------------------------------------------------
# robustness and bad input
# ------------------------------------------------------------------------------------------------


def test_nonfinite_world_is_reset_and_counted(dr_env):
    env = dr_env
    env.reset()
    before = env.check_health(raise_on_overflow=False)
    qd = env.state_0.joint_qd.numpy()
    qd[3 * env.scene.dof_stride + 8] = np.nan
    env.state_0.joint_qd.assign(qd)
    obs, critic, r, done, info = env.step(torch.zeros(64, 12))
    after = env.check_health(raise_on_overflow=False)
    assert after["nonfinite_worlds"] == before["nonfinite_worlds"] + 1
    assert after["diverged_worlds"] == before["diverged_worlds"]
    assert bool(done[3]) and not bool(info["successes"][3])
    assert torch.isfinite(obs).all() and torch.isfinite(critic).all() and torch.isfinite(r).all()
    assert np.isfinite(env.state_0.joint_qd.numpy()).all()
    assert int(info["episode_step"][3]) == 0
    nan_actions = torch.zeros(64, 12)
    nan_actions[5, 2] = float("nan")
    obs, critic, r, done, info = env.step(nan_actions)
    assert env.check_health(raise_on_overflow=False)["nonfinite_actions"] >= 1
    assert torch.isfinite(obs).all()


def test_world_that_blows_up_while_finite_is_reset_and_counted(dr_env):
    """A joint kicked to 2000 rad/s makes MuJoCo's solver blow the world up to ~1e7 rad/s within one step
    while every number stays finite (reward ~-2e10 before the divergence bounds). It must be reset and
    counted like a non-finite world, its reward 0, and nothing of it passed on."""
    env = dr_env
    env.reset()
    before = env.check_health(raise_on_overflow=False)
    qd = env.state_0.joint_qd.numpy()
    qd[6 * env.scene.dof_stride + 8] = 2000.0
    env.state_0.joint_qd.assign(qd)
    obs, critic, r, done, info = env.step(env.actions_for_pose(env.spec.q_init))  # the others hold the fold
    after = env.check_health(raise_on_overflow=False)
    assert after["diverged_worlds"] == before["diverged_worlds"] + 1  # counted apart from non-finite worlds
    assert after["nonfinite_worlds"] == before["nonfinite_worlds"]
    assert bool(done[6]) and bool(info["nonfinite"][6]) and float(r[6]) == 0.0
    assert int(info["episode_step"][6]) == 0
    assert float(r.abs().max()) < 1.0 and float(obs.abs().max()) < 100.0
    qd_after = env.state_0.joint_qd.numpy().reshape(64, -1)
    assert np.abs(qd_after).max() < env.cfg.solver.divergence_joint_speed


def test_undersized_contact_buffer_is_reported():
    cfg = flat_cfg(2)
    cfg.contacts = dataclasses.replace(cfg.contacts, per_world=1)
    env = FallRecoveryEnv(cfg)
    for _ in range(3):
        env.step(torch.zeros(2, 12))
    with pytest.raises(ContactOverflowError, match="per_world"):
        env.check_health()
    assert env.check_health(raise_on_overflow=False)["contact_overflow_substeps"] > 0


def test_bad_input_raises(dr_env):
    with pytest.raises(ValueError, match="unknown robot|known"):
        FallRecoveryEnv(dataclasses.replace(flat_cfg(2), robot="rover"))
    with pytest.raises(ValueError, match="num_envs"):
        FallRecoveryEnv(flat_cfg(0))
    with pytest.raises(ValueError, match="low"):
        cfg = flat_cfg(2)
        cfg.randomization = dataclasses.replace(cfg.randomization, payload=Range(2.0, -2.0))
        FallRecoveryEnv(cfg)
    with pytest.raises(ValueError, match="terrain|unknown"):
        cfg = flat_cfg(2)
        cfg.terrain = TerrainCfg(types=("lava",))
        FallRecoveryEnv(cfg)
    with pytest.raises(ValueError, match="collision_interval"):
        cfg = flat_cfg(2)
        cfg.contacts.collision_interval = 0
        FallRecoveryEnv(cfg)
    with pytest.raises(ValueError, match="min_feet_in_contact"):
        cfg = flat_cfg(2)
        cfg.success.min_feet_in_contact = 5
        FallRecoveryEnv(cfg)
    with pytest.raises(ValueError, match="divergence_joint_speed"):
        cfg = flat_cfg(2)
        cfg.solver.divergence_base_speed = 0.0
        FallRecoveryEnv(cfg)
    with pytest.raises(ValueError, match="shape"):
        dr_env.step(torch.zeros(3, 12))
    with pytest.raises(TypeError, match="float32"):
        dr_env.step(torch.zeros(64, 12, dtype=torch.float64))
    with pytest.raises(ValueError, match="actions are on meta"):
        dr_env.step(torch.zeros(64, 12, device="meta"))
    with pytest.raises(TypeError):
        dr_env.step(np.zeros((64, 12), np.float32))


def test_collision_runs_once_per_collision_interval(dr_env):
    """Newton's collision pass runs on substeps 0, k, 2k, ... of each policy step (k = collision_interval);
    the substeps in between reuse its contact set (the solver re-evaluates each contact's distance)."""
    env, calls = dr_env, []
    collide = env.scene.pipeline.collide
    env.scene.pipeline.collide = lambda *a, **k: (calls.append(1), collide(*a, **k))[1]
    try:
        for k, expected in ((1, 4), (2, 2), (3, 2), (4, 1)):
            env.cfg.contacts.collision_interval = k
            calls.clear()
            env.step(torch.zeros(64, 12))
            assert len(calls) == expected == math.ceil(env.cfg.decimation / k)
    finally:
        env.cfg.contacts.collision_interval = EnvCfg().contacts.collision_interval
        del env.scene.pipeline.collide


def test_collision_interval_keeps_the_standing_robot_where_every_substep_puts_it():
    """A nominal robot held in the stand pose for 50 steps: one collision pass per policy step leaves
    it within 2 mm of the height and 1 mm of the joint angles it reaches with a pass every substep
    (a contact set not re-evaluated between passes would let it sink into the ground)."""
    def stand(k):
        cfg = flat_cfg(2, spawn_upright=True)
        cfg.randomization = randomization_preset("none")
        cfg.reset = dataclasses.replace(cfg.reset, max_drop=0.0)
        cfg.contacts.collision_interval = k
        env = FallRecoveryEnv(cfg)
        env.reset()
        for _ in range(50):
            env.step(env.actions_for_pose(env.spec.q_stand))
        return env.base_height.numpy().copy(), env.joint_q().copy(), env.spec.nominal_height

    h1, q1, nominal = stand(1)
    h4, q4, _ = stand(4)
    assert np.all(h1 > 0.6 * nominal)  # standing, not lying
    np.testing.assert_allclose(h4, h1, atol=2e-3)
    np.testing.assert_allclose(q4, q1, atol=1e-3)


def _trajectory(seed, *, episode_length=350, gate_resets=True):
    cfg = flat_cfg(3, seed=seed, episode_length=episode_length)
    env = FallRecoveryEnv(cfg)
    env._gate_resets = gate_resets
    g = torch.Generator().manual_seed(0)
    for _ in range(15):
        env.step(torch.randn(3, 12, generator=g))
    return env.joint_q().copy()


def test_state_dict_is_a_snapshot_that_restores_the_step(dr_env):
    """env.state_dict() holds copies (on the CPU a Warp array's numpy() is a view of the live buffer):
    stepping on leaves it as it was, and loading it back repeats the same step exactly."""
    env = dr_env
    env.reset()
    actions = torch.randn(env.num_envs, 12, generator=torch.Generator().manual_seed(5))
    env.step(actions)
    saved = env.state_dict()
    frozen = {k: v.clone() for k, v in saved.items()}
    _, critic, reward, _, _ = env.step(actions)
    first = critic.clone(), reward.clone(), env.history_t.clone()
    for k, v in saved.items():
        torch.testing.assert_close(v, frozen[k], rtol=0, atol=0, msg=k)
    env.load_state_dict(saved)
    _, critic, reward, _, _ = env.step(actions)
    for a, b in zip(first, (critic, reward, env.history_t), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    env.reset()


@pytest.mark.parametrize("device", ["cpu", pytest.param("cuda:0", marks=pytest.mark.skipif(
    not wp.is_cuda_available(), reason="CUDA graphs need a GPU"))])
def test_penalty_scale_set_after_the_structs_and_graphs_exist_changes_the_next_step(device):
    """The reward kernel reads its weights through a struct built once (recorded by value in the CUDA graph):
    set_penalty_scale writes the weights array it points to, so the next step, replayed from a graph recorded
    before, pays the scaled penalty terms and leaves the others unchanged."""
    env = FallRecoveryEnv(flat_cfg(4, seed=3, device=device, use_cuda_graph=True))
    g = torch.Generator().manual_seed(2)
    actions = [torch.randn(4, 12, generator=g).to(env.torch_device) for _ in range(3)]
    for a in actions:
        env.step(a)  # on CUDA: records the graph of each variant these steps take
    saved = env.state_dict()
    ta = env.step(actions[-1])[4]["reward_terms"].clone()
    env.load_state_dict(saved)
    env.set_penalty_scale(0.25)
    tb = env.step(actions[-1])[4]["reward_terms"].clone()
    scaled = [rewards.REWARD_TERMS.index(n) for n in rewards.PENALTY_CURRICULUM_TERMS]
    kept = [i for i in range(len(rewards.REWARD_TERMS)) if i not in scaled]
    tol = {} if device == "cpu" else {"rtol": 1e-4, "atol": 1e-5}
    torch.testing.assert_close(tb[:, scaled], 0.25 * ta[:, scaled], **tol)
    torch.testing.assert_close(tb[:, kept], ta[:, kept], **tol)
    assert (ta[:, scaled].abs() > 0).any()  # the random actions do pay these penalties


def test_a_new_reward_term_reaches_the_reward_and_the_logs(monkeypatch):
    """A term appended to the reward table (nothing else changed) is a column of info["reward_terms"] and of
    the episode sums, part of the reward, and a reward/<name> entry of the runner's episode statistics."""
    monkeypatch.setattr(rewards, "TERMS", (*rewards.TERMS, CONSTANT_TERM))
    env = FallRecoveryEnv(flat_cfg(3, episode_length=3))
    assert env.reward_term_names == (*rewards.REWARD_TERMS, "constant")
    stats = EpisodeStats(1, "cpu", env.reward_term_names)
    for _ in range(3):
        _, _, reward, done, info = env.step(torch.zeros(3, 12))
        stats.add_step(reward, done, info, upright_gravity_z=-0.9)
        terms = info["reward_terms"]
        assert terms.shape == (3, len(rewards.REWARD_TERMS) + 1)
        torch.testing.assert_close(terms[:, -1], torch.full((3,), 2.0 * env.policy_dt))
        torch.testing.assert_close(terms.sum(1), reward)
    assert done.all()
    torch.testing.assert_close(info["episode_sums"][:, -1], torch.full((3,), 3 * 2.0 * env.policy_dt))
    assert stats.summary(["flat"])["reward/constant"] == pytest.approx(3 * 2.0 * env.policy_dt)


def test_state_saved_before_the_diverged_counter_loads(dr_env):
    """Checkpoints from before ``diverged_worlds`` hold four health counters: they load, keep those four, and
    start the diverged count at 0."""
    env = dr_env
    saved = env.state_dict()
    old = torch.tensor([0, 0, 7, 3], dtype=saved["env/counters"].dtype)
    env.load_state_dict(dict(saved, **{"env/counters": old}))
    health = env.check_health(raise_on_overflow=False)
    assert (health["nonfinite_worlds"], health["solver_iteration_limit_world_substeps"]) == (7, 3)
    assert health["diverged_worlds"] == 0
    env.load_state_dict(saved)
    env.reset()


def test_state_saved_before_the_stand_still_term_loads(dr_env):
    """Checkpoints from before the stand_still term hold 13 episode-sum columns: they load, keep them, and the
    new column starts at 0."""
    env = dr_env
    saved = env.state_dict()
    sums = torch.arange(env.num_envs * 13, dtype=torch.float32).reshape(env.num_envs, 13)
    env.load_state_dict(dict(saved, **{"env/episode_sums": sums, "env/final_sums": sums}))
    got = torch.from_numpy(env.episode_sums.numpy().copy())
    torch.testing.assert_close(got[:, :13], sums)
    assert (got[:, 13:] == 0).all() and got.shape[1] == len(env.reward_table)
    env.load_state_dict(saved)
    env.reset()


def test_same_seed_same_trajectory_different_seed_different():
    a, b, c = _trajectory(1), _trajectory(1), _trajectory(2)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1e-2
    # resets every 4 steps: the reset path gated on "any world done" gives the same result as always running it
    np.testing.assert_array_equal(_trajectory(1, episode_length=4), _trajectory(1, episode_length=4, gate_resets=False))


def test_env_cfg_defaults_match_the_paper():
    cfg = EnvCfg()
    assert cfg.episode_length == 350 and cfg.success.hold_steps == 100
    assert math.isclose(cfg.policy_dt, 0.02) and cfg.history_length == 5


def test_episode_end_is_reported_before_the_reset():
    """At a done step the returned obs already belong to the new (supine) episode; how the old one ended
    is in the terminal fields."""
    env = FallRecoveryEnv(flat_cfg(2, episode_length=3))
    env.set_pose([0, 1], base_pos=[[0, 0, 0.34]] * 2, base_quat=[[0, 0, 0, 1]] * 2, joint_pos=[env.spec.q_stand] * 2)
    stand = env.actions_for_pose(env.spec.q_stand)
    for _ in range(2):
        _, _, _, done, _ = env.step(stand)
        assert not done.any()
    obs, _, _, done, info = env.step(stand)
    assert done.all() and info["time_outs"].all() and not info["successes"].any()
    assert torch.all(info["terminal_gravity"][:, 2] < -0.9)  # ended standing
    assert torch.all(info["terminal_critic_state"][:, 5] < -0.9)
    assert torch.all(obs[:, 5] > 0.8)  # the new episode starts supine
    assert torch.all(info["terminal_base_height"] > 0.2) and torch.all(info["base_height"] < 0.2)


@pytest.mark.parametrize("robot", ["aliengo", "anymal_b", "spot"])
def test_transfer_robots_slot_in_without_env_changes(robot):
    env = FallRecoveryEnv(flat_cfg(2, robot=robot, randomization=randomization_preset("table2")))
    obs, critic = env.reset()
    assert obs.shape == (2, 42) and critic.shape == (2, 265)
    assert torch.all(obs[:, 5] > 0.8)  # supine
    for _ in range(5):
        obs, critic, r, done, info = env.step(torch.zeros(2, 12))
    assert torch.isfinite(critic).all() and torch.isfinite(r).all()
    dr = env.cfg.randomization
    trunk = info["masses"][:, 0].numpy()
    assert np.all((trunk >= dr.trunk_mass.low + dr.payload.low) & (trunk <= dr.trunk_mass.high + dr.payload.high))
    assert env.check_health()["nonfinite_worlds"] == 0
    assert np.all(env.lowest_clearance() > -0.02)  # resting on the ground, not through it


def test_random_initial_episode_steps_spread_the_resets(dr_env):
    env = dr_env
    env.reset()
    env.randomize_episode_steps(seed=3)
    start = env.info["episode_step"].clone()
    assert start.min() >= 0 and start.max() < env.max_episode_length
    assert len(set(start.tolist())) > 40  # 64 worlds, spread over 350 steps
    last = int(start.max())
    steps_left = env.max_episode_length - last
    zero = torch.zeros(env.num_envs, 12)
    for _ in range(steps_left):
        _, _, _, done, info = env.step(zero)
    # exactly the worlds that started latest in their episode timed out now, the others go on
    np.testing.assert_array_equal(done.numpy(), (start == last).numpy())
    assert info["time_outs"][done].all()
    # their next episodes are whole again; the others still count from where they started
    import warp as wp

    first = wp.to_torch(env.episode_start)
    assert (first[done] == 0).all() and torch.equal(first[~done], start[~done].to(first.dtype))
    env.reset()


def test_rigid_body_draws_renew_only_on_their_steps():
    """With rigid_body_interval = 3, a world that resets on a draw step gets new masses / CoM / friction
    (in eta and in the Newton model alike); one that resets on another step keeps its draw and gets only
    new gains."""
    import warp as wp

    from afr_newton.env import rigid_draw_due

    cfg = flat_cfg(6)
    cfg.randomization = dataclasses.replace(cfg.randomization, rigid_body_interval=3)
    env = FallRecoveryEnv(cfg)
    episode_step = wp.to_torch(env.episode_step)
    gains = wp.to_torch(env.gain_factors)
    group = env.scene.body_group
    bpw = env.scene.bodies_per_world
    zero = torch.zeros(env.num_envs, 12)
    renewed, first = [], env._steps_taken
    for step in range(12):
        w = step % env.num_envs
        m0, g0 = env.info["masses"].clone(), gains.clone()
        mu0 = env.scene.model.shape_material_mu.numpy().copy()
        episode_step[w] = env.max_episode_length - 1  # world w times out on this step
        _, _, _, done, info = env.step(zero)
        assert done.nonzero().flatten().tolist() == [w]
        changed = not torch.allclose(info["masses"][w], m0[w])
        renewed.append(changed)
        assert (env.scene.model.shape_material_mu.numpy() != mu0).any() == changed
        assert not torch.allclose(gains[w], g0[w])  # gains are drawn at every reset
        others = torch.arange(env.num_envs) != w
        assert torch.equal(info["masses"][others], m0[others]) and torch.equal(gains[others], g0[others])
        # the model simulates what eta says: trunk body mass = eta's trunk + payload
        body_mass = env.scene.model.body_mass.numpy().reshape(env.num_envs, bpw)
        np.testing.assert_allclose(body_mass[w, group == 0].sum(), info["masses"][w, 0].item(), rtol=1e-5)
    assert renewed == [rigid_draw_due(cfg.seed, first + k, 3) for k in range(12)]
    assert any(renewed) and not all(renewed)


def test_rigid_draw_steps_do_not_lock_onto_the_episode_period():
    """All worlds timing out every 350 steps, at every phase: each one is redrawn now and then (a fixed
    stride of 24 would never redraw the worlds on odd phases), about one reset in 24."""
    from afr_newton.env import rigid_draw_due

    due = np.array([rigid_draw_due(0, k, 24) for k in range(350 * 200)])
    per_phase = due.reshape(200, 350).sum(axis=0)  # draws seen by a world of each phase in 200 episodes
    assert per_phase.min() >= 1
    assert abs(due.mean() - 1 / 24) < 0.004
    assert all(rigid_draw_due(5, k, 1) for k in range(50))
