"""Training on the CPU: resume, variants, export, the rsl_rl interface, and that learning does something."""

import dataclasses
import json

import numpy as np
import pytest
import torch
from conftest import flat_cfg

from afr_newton.checkpoint import CheckpointError, load_checkpoint
from afr_newton.config import TrainCfg
from afr_newton.env import FallRecoveryEnv
from afr_newton.exploration import noise_correlation_at
from afr_newton.kernels import contacts
from afr_newton.kernels.rewards import PENALTY_CURRICULUM_TERMS, REWARD_TERMS
from afr_newton.runner import EpisodeStats, OnPolicyRunner, noise_correlation_of_checkpoint, penalty_scale


def small_train_cfg(num_envs=8, steps=8, variant="afr") -> TrainCfg:
    cfg = TrainCfg()
    cfg.env = flat_cfg(num_envs)
    cfg.ppo.num_steps_per_env = steps
    cfg.ppo.num_mini_batches = 2
    cfg.ppo.num_learning_epochs = 2
    cfg.network = dataclasses.replace(cfg.network, variant=variant, actor_hidden=(64, 64), critic_hidden=(64, 64),
                                      estimator_hidden=(64,), height_encoder_hidden=(64,))
    cfg.save_interval = 2
    return cfg


@pytest.fixture(scope="module")
def small_env():
    return FallRecoveryEnv(small_train_cfg().env)


def params(runner):
    return {k: v.detach().clone() for k, v in runner.ac.state_dict().items()}


def test_log_resumed_from_an_older_checkpoint_drops_the_iterations_after_it(tmp_path):
    """A run killed at iteration 5 whose last checkpoint is iteration 3 logs 4 and 5 again on resume: the
    CSV must hold each iteration once, in order."""
    import csv

    from afr_newton.logger import TrainLogger

    log = TrainLogger(tmp_path, total=10, tensorboard=False, progress=False)
    for it in range(1, 6):
        log.log(it, {"mean_reward": float(it)})
    log.close()
    log = TrainLogger(tmp_path, total=10, start=3, tensorboard=False, progress=False)
    for it in (4, 5, 6):
        log.log(it, {"mean_reward": 10.0 * it})
    log.close()
    rows = list(csv.DictReader(open(tmp_path / "progress.csv")))
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3, 4, 5, 6]
    assert [float(r["mean_reward"]) for r in rows] == [1.0, 2.0, 3.0, 40.0, 50.0, 60.0]


def test_log_gains_the_columns_a_resumed_run_adds(tmp_path):
    """Resumed with a new loss switched on (``--set ppo.symmetry_loss_coef=...``), the CSV keeps every row
    and gets the new column, empty for the iterations before it."""
    import csv

    from afr_newton.logger import TrainLogger

    log = TrainLogger(tmp_path, total=10, tensorboard=False, progress=False)
    for it in (1, 2):
        log.log(it, {"loss": float(it)})
    log.close()
    log = TrainLogger(tmp_path, total=10, start=2, tensorboard=False, progress=False)
    log.log(3, {"loss": 3.0, "symmetry": 0.5})
    log.log(4, {"loss": 4.0, "symmetry": 0.25})
    log.close()
    rows = list(csv.DictReader(open(tmp_path / "progress.csv")))
    assert [r["loss"] for r in rows] == ["1.0", "2.0", "3.0", "4.0"]
    assert [r["symmetry"] for r in rows] == ["", "", "0.5", "0.25"]


def test_resume_is_bit_for_bit(tmp_path):
    cfg = small_train_cfg()
    r1 = OnPolicyRunner(FallRecoveryEnv(cfg.env), cfg, log_dir=tmp_path)
    r1.learn(2)
    ckpt = tmp_path / "model_2.pt"
    assert ckpt.exists() and not list(tmp_path.glob("*.tmp"))
    r1.learn(2)
    p1 = params(r1)
    r2 = OnPolicyRunner(FallRecoveryEnv(cfg.env), cfg, log_dir=tmp_path / "b")
    r2.load(ckpt)
    assert r2.iteration == 2
    r2.learn(2)
    p2 = params(r2)
    for k in p1:
        torch.testing.assert_close(p1[k], p2[k], rtol=0, atol=0, msg=f"{k} differs after resume")
    np.testing.assert_array_equal(r1.env.joint_q(), r2.env.joint_q())
    # and the run really moved: not a trivially equal pair
    r0 = OnPolicyRunner(FallRecoveryEnv(cfg.env), cfg)
    assert any((p1[k] - v).abs().max() > 0 for k, v in params(r0).items())


def test_checkpoint_errors(tmp_path, small_env):
    cfg = small_train_cfg()
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")
    bad = tmp_path / "corrupt.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="corrupt"):
        load_checkpoint(bad)
    runner = OnPolicyRunner(small_env, cfg)
    path = runner.save(tmp_path / "model_0.pt")
    other = small_train_cfg(variant="ppo")
    with pytest.raises(CheckpointError, match=r"different setup: network.variant 'afr' \(checkpoint\) vs 'ppo'"):
        OnPolicyRunner(small_env, other).load(path)
    wider = small_train_cfg()
    wider.network = dataclasses.replace(wider.network, actor_hidden=(64, 32))
    with pytest.raises(CheckpointError, match=r"network.actor_hidden \(64, 64\) \(checkpoint\) vs \(64, 32\)"):
        OnPolicyRunner(small_env, wider).load(path)
    data = torch.load(path, weights_only=True)  # loads without arbitrary pickle
    data["version"] = 999
    torch.save(data, tmp_path / "future.pt")
    with pytest.raises(CheckpointError, match="version"):
        load_checkpoint(tmp_path / "future.pt")


def test_resume_may_lower_the_std_floor(tmp_path, small_env):
    """network.min_std changes no parameter: a run resumes with a new floor (``--set network.min_std=``), the
    weights load as saved and the policy's std moves by the change of floor."""
    cfg = small_train_cfg()
    runner = OnPolicyRunner(small_env, cfg)
    path = runner.save(tmp_path / "model_0.pt")
    lower = small_train_cfg()
    lower.network = dataclasses.replace(lower.network, min_std=0.01)
    resumed = OnPolicyRunner(small_env, lower)
    resumed.load(path)
    for k, v in params(runner).items():
        torch.testing.assert_close(params(resumed)[k], v, rtol=0, atol=0)
    hist = torch.randn(4, small_env.num_obs * small_env.history_length)
    std_before = runner.ac.distribution(hist).stddev
    std_after = resumed.ac.distribution(hist).stddev
    torch.testing.assert_close(std_before - std_after, torch.full_like(std_before, cfg.network.min_std - 0.01))


def test_a_run_resumes_with_the_mirror_loss_switched_on(tmp_path, small_env):
    """A run without the mirror loss resumed with ``--set ppo.symmetry_loss_coef=...``: the weights load, the
    runner builds the robot's mirror maps, and the update logs the mirror loss."""
    off = small_train_cfg()
    off.ppo.symmetry_loss_coef = 0.0
    runner = OnPolicyRunner(small_env, off)
    path = runner.save(tmp_path / "model_0.pt")
    assert runner.alg.mirror is None
    cfg = small_train_cfg()
    cfg.ppo.symmetry_loss_coef = 0.5
    resumed = OnPolicyRunner(small_env, cfg)
    resumed.load(path)
    resumed.learn(1)
    row = resumed.history_log[-1]
    assert np.isfinite(row["symmetry"]) and row["symmetry"] > 0.0
    runner.learn(1)
    assert "symmetry" not in runner.history_log[-1]


def test_a_resumed_run_logs_only_the_broken_worlds_it_adds(tmp_path, small_env):
    """The env's health counters are cumulative and saved with it: the first row after a resume must count
    the worlds reset in that iteration, not every one since the run began."""
    runner = OnPolicyRunner(small_env, small_train_cfg())
    kept = small_env.counters.numpy().copy()
    counts = kept.copy()
    counts[contacts.COUNTER_NONFINITE] += 5  # non-finite and diverged worlds of the earlier run
    counts[contacts.COUNTER_DIVERGED] += 3
    small_env.counters.assign(counts)
    path = runner.save(tmp_path / "model_0.pt")
    resumed = OnPolicyRunner(small_env, small_train_cfg())
    resumed.load(path)
    resumed.learn(1)
    row = resumed.history_log[-1]
    assert (row["nonfinite_worlds"], row["diverged_worlds"]) == (0.0, 0.0)
    small_env.counters.assign(kept)


def test_load_without_env_takes_the_weights_and_keeps_this_runs_state(tmp_path, small_env):
    """``load(path, load_env=False)``: the checkpoint's weights and iteration, but the env, exploration noise
    and RNG states stay this run's (a full load would put the saved ones back)."""
    cfg = small_train_cfg()
    saved = OnPolicyRunner(small_env, cfg)
    saved.iteration = 7
    with torch.no_grad():
        next(saved.ac.parameters()).add_(1.0)  # weights a fresh runner does not have
    path = saved.save(tmp_path / "model_7.pt")
    fresh = OnPolicyRunner(small_env, cfg)
    fresh.rollout()  # env, noise and RNG move on from the saved ones
    fresh.storage.clear()
    before = fresh.snapshot()
    fresh.load(path, load_env=False)
    assert fresh.iteration == 7
    for k, v in params(saved).items():
        torch.testing.assert_close(params(fresh)[k], v, rtol=0, atol=0)
    after = fresh.snapshot()
    for k, v in before["env"].items():
        assert torch.equal(after["env"][k], v), k
    assert torch.equal(after["exploration_noise"]["eps"], before["exploration_noise"]["eps"])
    assert torch.equal(after["rng"]["torch"], before["rng"]["torch"])
    fresh.load(path)  # and a full load does put them back, so the checks above could fail
    assert not torch.equal(fresh.snapshot()["exploration_noise"]["eps"], before["exploration_noise"]["eps"])


def test_a_stop_request_saves_the_iteration_it_ends_on(tmp_path, small_env):
    """Ctrl-C / SIGTERM during `afr-newton train`: the first signal only sets the flag (the iteration
    finishes), learn() then writes model_<it>.pt off the save interval and returns; a second signal aborts."""
    import os
    import signal

    from afr_newton.cli import StopRequest

    cfg = small_train_cfg()
    cfg.save_interval = 100
    runner = OnPolicyRunner(small_env, cfg, log_dir=tmp_path)
    before = signal.getsignal(signal.SIGINT)  # Python's default, or SIG_IGN in a background job
    with StopRequest() as stop:
        os.kill(os.getpid(), signal.SIGINT)
        assert stop()  # handled, no KeyboardInterrupt
        rows = runner.learn(5, stop=stop)
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGTERM)
    assert signal.getsignal(signal.SIGINT) is before  # restored on exit
    assert len(rows) == 1 and runner.iteration == 1
    assert [p.name for p in tmp_path.glob("model_*.pt")] == ["model_1.pt"]
    assert load_checkpoint(tmp_path / "model_1.pt")["iteration"] == 1
    rows = runner.learn(2, stop=lambda: False)  # no request: the full count, saved only at the end
    assert len(rows) == 3 and sorted(p.name for p in tmp_path.glob("model_*.pt")) == ["model_1.pt", "model_3.pt"]


@pytest.mark.parametrize("beta", [0.0, 0.8])
def test_rollout_noise_has_the_configured_step_to_step_correlation(beta, small_env, tmp_path):
    """PPOCfg.noise_correlation: the rollout's standardised noise (a - mu) / sigma correlates with the
    previous step's by beta within an episode (0: white), and the noise state travels in the checkpoint."""
    cfg = small_train_cfg(steps=24)
    cfg.ppo.noise_correlation = beta
    runner = OnPolicyRunner(small_env, cfg)
    runner.rollout()
    st = runner.storage
    eps = (st.actions - st.mu) / st.sigma  # (steps, envs, actions)
    same_episode = (1.0 - st.dones[:-1]).unsqueeze(-1).expand_as(eps[1:]).bool()
    corr = (eps[1:] * eps[:-1])[same_episode].mean().item()
    assert abs(corr - beta) < 0.12, corr
    assert abs(eps.std().item() - 1.0) < 0.1
    path = runner.save(tmp_path / "m.pt")
    data = load_checkpoint(path)
    assert ("exploration_noise" in data) == (beta > 0)
    if beta > 0:
        other = OnPolicyRunner(small_env, cfg)
        other.load(path)
        torch.testing.assert_close(other.noise.eps, runner.noise.eps, rtol=0, atol=0)


def test_noise_correlation_decays_to_white_noise_over_the_configured_iterations(small_env, tmp_path):
    """PPOCfg.noise_correlation_decay: beta falls linearly from noise_correlation to 0 at that iteration
    (and stays 0), the rollout's noise correlates by the current beta, progress rows log it, and a
    checkpoint tells the beta of its iteration."""
    cfg = small_train_cfg(steps=24)
    cfg.ppo.noise_correlation, cfg.ppo.noise_correlation_decay = 0.8, 4
    runner = OnPolicyRunner(small_env, cfg)

    def rollout_correlation():
        runner.rollout()
        st = runner.storage
        eps = (st.actions - st.mu) / st.sigma
        same_episode = (1.0 - st.dones[:-1]).unsqueeze(-1).expand_as(eps[1:]).bool()
        corr = (eps[1:] * eps[:-1])[same_episode].mean().item()
        st.clear()
        return corr

    seen = {}
    for start in (2, 7):
        runner.iteration = start
        runner.learn(1)
        seen[start] = (runner.history_log[-1]["noise_correlation"], runner.noise.beta, rollout_correlation())
        # the checkpoint is of iteration start + 1: beta 0.8 x (1 - 3 / 4) = 0.2, and 0 after iteration 4
        saved_beta = noise_correlation_of_checkpoint(runner.save(tmp_path / f"m{start}.pt"))
        assert saved_beta == pytest.approx({2: 0.2, 7: 0.0}[start])
    assert seen[2][:2] == (pytest.approx(0.4), pytest.approx(0.4)) and abs(seen[2][2] - 0.4) < 0.12, seen
    assert seen[7][:2] == (0.0, 0.0) and abs(seen[7][2]) < 0.12, seen
    assert noise_correlation_at(0, 0.8, 4) == 0.8 and noise_correlation_at(3, 0.8, 0) == 0.8
    with pytest.raises(ValueError, match="noise_correlation_decay"):
        dataclasses.replace(cfg.ppo, noise_correlation_decay=-1).validate()


def test_rollout_stores_what_a_plain_step_loop_stores(small_env):
    """The runner's rollout (its two halves around env.advance, writing through a device-side slot index,
    the code that is recorded as CUDA graphs on the GPU) against a plain loop over env.step and
    RolloutStorage.add from the same env state, noise and RNG: every stored field, the returns and the
    episode statistics are bit-identical."""
    cfg = small_train_cfg(steps=24)
    runner = OnPolicyRunner(small_env, cfg)
    runner.rollout()  # a first rollout, so that the second starts mid-episode
    runner.storage.clear()
    small_env.info["episode_step"][:4] = small_env.max_episode_length - 5  # and half the worlds time out in it
    start = runner.snapshot()
    runner.stats.clear()
    runner.rollout()
    got = {k: getattr(runner.storage, k).clone() for k in runner.storage.FIELDS}
    got_stats = runner.stats.buf.clone()

    runner.restore(start)
    st, ac = runner.storage, runner.ac
    stats = EpisodeStats(len(small_env.terrain.types), "cpu", small_env.reward_term_names)
    st.clear()
    _, hist, critic = small_env.get_observations()
    with torch.no_grad():
        for _ in range(cfg.ppo.num_steps_per_env):
            sample = ac.sample(hist, runner.noise.step())
            values = ac.evaluate(critic)
            obs_in, critic_in = hist.clone(), critic.clone()
            _, critic, rewards, dones, info = small_env.step(sample.actions)
            hist = info["obs_history"]
            st.add(obs=obs_in, critic=critic_in, actions=sample.actions, rewards=rewards, dones=dones,
                   values=values, log_probs=sample.log_prob, mu=sample.mean, sigma=sample.std,
                   bootstrap=info["time_outs"] | info["nonfinite"],
                   bootstrap_values=torch.where(info["time_outs"], ac.evaluate(info["terminal_critic_state"]), values))
            stats.add_step(rewards, dones, info, cfg.env.success.upright_gravity_z)
            runner.noise.restart(dones)
        runner.alg.compute_returns(st, critic)
    assert st.dones.sum() > 0  # some episodes ended inside the rollout
    for k, v in got.items():
        torch.testing.assert_close(v, getattr(st, k), rtol=0, atol=0, msg=k)
    torch.testing.assert_close(got_stats, stats.buf, rtol=0, atol=0)
    runner.storage.clear()


@pytest.mark.parametrize("variant", ["afr", "afr_raw", "ppo"])
def test_each_variant_trains_and_exports(variant, small_env, tmp_path):
    ort = pytest.importorskip("onnxruntime")
    from afr_newton.export import export_policy, load_policy

    cfg = small_train_cfg(variant=variant)
    runner = OnPolicyRunner(small_env, cfg, log_dir=tmp_path)
    before = params(runner)
    rows = runner.learn(1)
    assert np.isfinite(rows[0]["mean_reward"]) and rows[0]["total_steps"] == 8 * 8
    assert any((params(runner)[k] - v).abs().max() > 0 for k, v in before.items())
    if variant != "ppo":
        assert rows[0]["estimator_rmse_kg"] > 0
    ckpt = runner.save(tmp_path / "model_1.pt")
    paths = export_policy(ckpt, tmp_path / "export")
    names = sorted(p.name for p in paths)
    assert names == ["checkpoint.pt", "policy.json", "policy.onnx", "policy.pt"]
    ac, _ = load_policy(ckpt)
    x = torch.randn(16, 5 * 42) * 2
    ref = ac.act_inference(x).detach()
    from_folder, _ = load_policy(tmp_path / "export")  # the export folder is a POLICY: its weights-only checkpoint
    torch.testing.assert_close(from_folder.act_inference(x).detach(), ref)
    ts_actions, ts_masses = torch.jit.load(str(tmp_path / "export" / "policy.pt"))(x)
    torch.testing.assert_close(ts_actions, ref, rtol=1e-5, atol=1e-5)
    onnx_out = ort.InferenceSession(str(tmp_path / "export" / "policy.onnx")).run(None, {"obs_history": x.numpy()})
    np.testing.assert_allclose(onnx_out[0], ref.numpy(), rtol=1e-4, atol=1e-4)
    if variant != "ppo":
        torch.testing.assert_close(ts_masses, ac.estimate_masses(x).detach(), rtol=1e-5, atol=1e-5)
    spec = json.loads((tmp_path / "export" / "policy.json").read_text())
    assert spec["joint_names"][0] == "FR_hip_joint" and len(spec["joint_names"]) == 12
    # the small env keeps conftest.flat_cfg's fixed reference
    assert spec["action"]["reference"] == cfg.env.action_reference == "q_stand"
    assert (spec["action"]["action_scale"] == cfg.env.action_scale == 0.5
            and spec["timing"]["control_dt"] == pytest.approx(0.02))
    assert sum(part["size"] for part in spec["observation"]["layout"]) == 42
    assert spec["history"]["length"] == 5 and "oldest first" in spec["history"]["frame_order"]


def test_export_states_the_action_reference():
    from afr_newton.export import deployment_spec
    from afr_newton.robots import get_robot

    cfg = TrainCfg()
    action = deployment_spec(cfg, get_robot("go1"))["action"]  # the default
    assert action["reference"] == "current"
    assert action["target"].startswith("q_target = q + action_scale * joint_sign * action")
    cfg.env.action_reference = "q_init"
    target = deployment_spec(cfg, get_robot("go1"))["action"]["target"]
    assert target == "q_target = q_init + action_scale * joint_sign * action"


def test_rsl_rl_ppo_runs_on_our_env(small_env):
    pytest.importorskip("rsl_rl")
    from rsl_rl.runners import OnPolicyRunner as RslRunner

    from afr_newton.rsl_rl_env import make_vec_env, rsl_rl_train_cfg

    venv = make_vec_env(small_env)
    obs = venv.get_observations()
    assert obs["policy"].shape == (8, 210) and obs["critic"].shape == (8, 265)
    runner = RslRunner(venv, rsl_rl_train_cfg(num_steps_per_env=8, hidden=(64, 64)), log_dir=None, device="cpu")
    before = {k: v.clone() for k, v in runner.alg.actor.state_dict().items()}
    runner.learn(2)
    after = runner.alg.actor.state_dict()
    assert any((after[k] - v).abs().max() > 0 for k, v in before.items())


def test_episode_stats_count_upright_ends_by_the_fixed_tilt_not_the_reward_eps():
    """upright_fraction counts finished episodes whose terminal g_z <= the threshold (whatever the reward's
    epsilon); worlds reset for non-finite physics are no episodes; successes and recovery time per episode."""
    gz = torch.tensor([-1.0, -0.95, -0.89, 0.0, 1.0, -1.0])
    g = torch.stack((torch.sqrt(1 - gz.square()), torch.zeros(6), gz), dim=1)
    info = {
        "terminal_gravity": g, "nonfinite": torch.tensor([False, False, False, False, False, True]),
        "successes": torch.tensor([True, False, False, False, False, False]),
        "recovery_time": torch.tensor([1.5, 0, 0, 0, 0, 0]), "terrain_types": torch.zeros(6, dtype=torch.int32),
        "episode_sums": torch.zeros(6, len(REWARD_TERMS)),
    }
    dones = torch.tensor([True, True, True, True, False, True])
    stats = EpisodeStats(1, "cpu", REWARD_TERMS)
    stats.add_step(torch.zeros(6), dones, info, upright_gravity_z=-0.9)
    row = stats.summary(["flat"])
    assert row["episodes"] == 4  # world 4 is not done, world 5 was reset for non-finite physics
    assert row["upright_fraction"] == pytest.approx(2 / 4)  # g_z -1 and -0.95, not -0.89
    assert row["success_rate"] == pytest.approx(1 / 4) and row["recovery_time"] == pytest.approx(1.5)
    stats.clear()
    stats.add_step(torch.zeros(6), dones, info, upright_gravity_z=-0.99)
    assert stats.summary(["flat"])["upright_fraction"] == pytest.approx(1 / 4)


def test_penalty_curriculum_scales_exactly_the_motor_and_smoothness_terms():
    """Two identical envs stepped with the same actions, one with the penalty scale at 0.25: its six Motor
    Control and Motion Smoothness reward columns are 0.25 x the other env's, every other column is
    unchanged; and the runner sets k_c = start ** (rate ** iteration) at each iteration."""
    envs = [FallRecoveryEnv(flat_cfg(4, seed=3)) for _ in range(2)]
    envs[1].set_penalty_scale(0.25)
    scaled = [REWARD_TERMS.index(n) for n in PENALTY_CURRICULUM_TERMS]
    kept = [i for i in range(len(REWARD_TERMS)) if i not in scaled]
    g = torch.Generator().manual_seed(0)
    for _ in range(5):
        a = torch.randn(4, 12, generator=g)
        (*_, info_a), (*_, info_b) = envs[0].step(a), envs[1].step(a)
        ta, tb = info_a["reward_terms"].clone(), info_b["reward_terms"].clone()
        torch.testing.assert_close(tb[:, scaled], 0.25 * ta[:, scaled])
        torch.testing.assert_close(tb[:, kept], ta[:, kept])
    assert (ta[:, scaled].abs() > 0).any()  # the random actions do pay these penalties
    with pytest.raises(ValueError, match="penalty scale"):
        envs[0].set_penalty_scale(0.0)

    cfg = small_train_cfg()
    cfg.env.reward_params = dataclasses.replace(cfg.env.reward_params, penalty_curriculum_start=0.25,
                                                penalty_curriculum_rate=0.5)
    rows = OnPolicyRunner(FallRecoveryEnv(cfg.env), cfg).learn(3)
    assert [r["penalty_scale"] for r in rows] == pytest.approx([0.25, 0.5, 0.25 ** 0.25])
    assert penalty_scale(0, 1.0, 0.997) == 1.0


def test_learning_raises_the_upright_fraction():
    """PPO on the CPU for 60 iterations (128 worlds, flat, random fallen orientations with tilt up to 180 deg
    from supine, 48-step episodes) ends more episodes upright (g_z <= SuccessCfg.upright_gravity_z) over its last
    20 iterations than the same setup with learning rate 0 does over 20, by more than three standard errors of the two
    binomial estimates (1,280 episodes each; measured 0.27 against 0.03, three standard errors 0.04). Mean reward is
    not used: it also rises when the policy merely shrinks its exploration noise."""

    def run(lr: float, iterations: int) -> list[dict]:
        cfg = TrainCfg()
        cfg.env = flat_cfg(128, episode_length=48)
        cfg.env.reset = dataclasses.replace(cfg.env.reset, max_tilt_deg=180.0)
        # every episode its own rigid-body draw: the two runs see the same spread of robots per episode
        cfg.env.randomization = dataclasses.replace(cfg.env.randomization, rigid_body_interval=1)
        cfg.ppo.learning_rate = lr
        cfg.ppo.schedule = "adaptive" if lr > 0 else "fixed"
        rows = OnPolicyRunner(FallRecoveryEnv(cfg.env), cfg).learn(iterations)
        return [r for r in rows if r["episodes"] > 0]

    def upright(rows: list[dict]) -> tuple[float, float]:
        n = sum(r["episodes"] for r in rows)
        return sum(r["upright_fraction"] * r["episodes"] for r in rows) / n, n

    p_l, n_l = upright(run(1e-3, 60)[-10:])  # episodes end on every other iteration: the last 20
    p_b, n_b = upright(run(0.0, 20))
    p = (p_l * n_l + p_b * n_b) / (n_l + n_b)
    se = (p * (1 - p) * (1 / n_l + 1 / n_b)) ** 0.5
    print(f"upright at episode end: learned {p_l:.3f} (n={n_l}) vs lr=0 {p_b:.3f} (n={n_b}), 3 SE = {3 * se:.3f}")
    assert p_l - p_b > 3 * se, f"upright at episode end: learned {p_l:.3f} vs lr=0 {p_b:.3f} (3 SE = {3 * se:.3f})"
