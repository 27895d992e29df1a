"""Learner tests (CPU): GAE and PPO losses against hand-computed numbers, the estimator's regression loss,
the information each variant's actor and critic can see, the std modes, the normaliser and the mini-batches."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from afr_newton.config import NetworkCfg, PPOCfg
from afr_newton.networks import ActorCritic, EmpiricalNormalizer
from afr_newton.ppo import PPO, adapt_learning_rate, gaussian_kl, ppo_losses, set_matmul_precision
from afr_newton.storage import RolloutStorage

NUM_OBS, HISTORY, NUM_ETA, NUM_HEIGHT, NUM_ACTIONS = 42, 5, 36, 187, 12
CRITIC_DIM = NUM_OBS + NUM_ETA + NUM_HEIGHT
# Table II mass ranges; the base includes the payload [-2.5, 2.5] kg.
MASS_LOW = [4.0 - 2.5, 0.3, 0.4, 0.1]
MASS_HIGH = [28.0 + 2.5, 0.7, 4.0, 0.8]
SMALL = dict(estimator_hidden=(64, 32), height_encoder_hidden=(32,), actor_hidden=(64, 32), critic_hidden=(64, 32))
# PPO's own losses; the default mirror loss has its tests in tests/test_symmetry.py.
PPO_CFG = PPOCfg(symmetry_loss_coef=0.0)


def make_ac(variant: str = "afr", std_mode: str = "network", **kw) -> ActorCritic:
    cfg = NetworkCfg(variant=variant, std_mode=std_mode, **SMALL)
    return ActorCritic(cfg, NUM_OBS, HISTORY, NUM_ETA, NUM_HEIGHT, NUM_ACTIONS, MASS_LOW, MASS_HIGH, **kw)


def random_masses(n: int, gen: torch.Generator) -> torch.Tensor:
    low, high = torch.tensor(MASS_LOW), torch.tensor(MASS_HIGH)
    return low + (high - low) * torch.rand(n, 4, generator=gen)


def random_inputs(n: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    obs_history = torch.randn(n, HISTORY * NUM_OBS, generator=gen)
    critic = torch.randn(n, CRITIC_DIM, generator=gen)
    critic[:, :NUM_OBS] = obs_history[:, -NUM_OBS:]
    critic[:, NUM_OBS:NUM_OBS + 4] = random_masses(n, gen)
    return obs_history, critic


# ---------------------------------------------------------------------------------------------------
# GAE
# ---------------------------------------------------------------------------------------------------

GAMMA, LAM = 0.9, 0.5


def tiny_rollout(with_bootstrap_values: bool) -> RolloutStorage:
    """3 steps, 2 envs. env 0: time-out at t=1 (V(s_T) = 2). env 1: success at t=0 (V(s_T) = 10), then a
    non-bootstrapped end at t=2. 99 marks bootstrap values that the mask must ignore."""
    s = RolloutStorage(num_envs=2, num_steps=3, obs_dim=1, critic_dim=1, action_dim=1)
    rewards = [[1.0, 1.0], [2.0, 1.0], [3.0, 1.0]]
    values = [[0.5, 1.0], [1.0, 1.0], [1.5, 1.0]]
    dones = [[0.0, 1.0], [1.0, 0.0], [0.0, 1.0]]
    bootstrap = [[0.0, 1.0], [1.0, 0.0], [0.0, 0.0]]
    boot_values = [[99.0, 10.0], [2.0, 99.0], [99.0, 99.0]]
    z = torch.zeros(2, 1)
    for t in range(3):
        s.add(obs=z, critic=z, actions=z, rewards=torch.tensor(rewards[t]), dones=torch.tensor(dones[t]),
              values=torch.tensor(values[t]), log_probs=torch.zeros(2), mu=z, sigma=z + 1.0,
              bootstrap=torch.tensor(bootstrap[t]),
              bootstrap_values=torch.tensor(boot_values[t]) if with_bootstrap_values else None)
    s.compute_returns(torch.tensor([4.0, 5.0]), GAMMA, LAM)
    return s


def test_gae_hand_computed():
    s = tiny_rollout(with_bootstrap_values=True)
    # env 0, gamma 0.9, lam 0.5:
    #   t=2: delta = 3 + 0.9 * 4 - 1.5 = 5.1                      A = 5.1
    #   t=1: time-out: r = 2 + 0.9 * 2 = 3.8; delta = 3.8 - 1 = 2.8  A = 2.8 (cut: done)
    #   t=0: delta = 1 + 0.9 * 1 - 0.5 = 1.4                      A = 1.4 + 0.45 * 2.8 = 2.66
    # env 1:
    #   t=2: end without bootstrap: delta = 1 - 1 = 0 (last value 5 cut)   A = 0
    #   t=1: delta = 1 + 0.9 * 1 - 1 = 0.9                        A = 0.9 + 0.45 * 0 = 0.9
    #   t=0: success: r = 1 + 0.9 * 10 = 10; delta = 10 - 1 = 9   A = 9
    expected_adv = torch.tensor([[2.66, 9.0], [2.8, 0.9], [5.1, 0.0]])
    expected_ret = torch.tensor([[3.16, 10.0], [3.8, 1.9], [6.6, 1.0]])  # A + V
    torch.testing.assert_close(s.advantages, expected_adv)
    torch.testing.assert_close(s.returns, expected_ret)


def test_success_step_return_includes_bootstrapped_value():
    s = tiny_rollout(with_bootstrap_values=True)
    # env 1 succeeds at t=0: the value target is r + gamma * V(s_T), not r alone.
    assert s.returns[0, 1].item() == pytest.approx(1.0 + GAMMA * 10.0)
    assert s.returns[0, 1].item() != pytest.approx(1.0)
    # the time-out of env 0 at t=1 likewise
    assert s.returns[1, 0].item() == pytest.approx(2.0 + GAMMA * 2.0)


def test_bootstrap_values_default_to_step_value():
    s = tiny_rollout(with_bootstrap_values=False)
    # env 0, t=1: r = 2 + 0.9 * V(s_1) = 2 + 0.9 * 1 = 2.9, A = 1.9; t=0: A = 1.4 + 0.45 * 1.9 = 2.255
    # env 1, t=0: r = 1 + 0.9 * 1 = 1.9, A = 0.9
    torch.testing.assert_close(s.advantages, torch.tensor([[2.255, 0.9], [1.9, 0.9], [5.1, 0.0]]))
    torch.testing.assert_close(s.returns, torch.tensor([[2.755, 1.9], [2.9, 1.9], [6.6, 1.0]]))


def test_storage_guards():
    s = RolloutStorage(2, 1, 1, 1, 1)
    z = torch.zeros(2, 1)
    args = dict(obs=z, critic=z, actions=z, rewards=torch.zeros(2), dones=torch.zeros(2), values=torch.zeros(2),
                log_probs=torch.zeros(2), mu=z, sigma=z)
    s.add(**args)
    with pytest.raises(RuntimeError):
        s.add(**args)
    s.clear()
    with pytest.raises(RuntimeError):
        s.compute_returns(torch.zeros(2), 0.99, 0.95)


def test_storage_write_through_a_device_slot_matches_an_int_slot():
    """RolloutStorage.write: a one-element index tensor (what the recorded rollout uses) writes the same
    step as the int index; bool and (N, 1) inputs are converted and reshaped; unknown names are refused."""
    g = torch.Generator().manual_seed(3)
    a, b = RolloutStorage(4, 3, 2, 1, 1), RolloutStorage(4, 3, 2, 1, 1)
    for t in range(3):
        obs, values = torch.randn(4, 2, generator=g), torch.randn(4, 1, generator=g)
        dones = torch.rand(4, generator=g) < 0.5
        a.write(t, obs=obs, values=values, dones=dones)
        b.write(torch.tensor([t]), obs=obs, values=values, dones=dones)
    for k in ("obs", "values", "dones"):
        torch.testing.assert_close(getattr(a, k), getattr(b, k), rtol=0, atol=0)
    assert a.obs.abs().sum(-1).min() > 0 and a.dones.dtype == torch.float32
    with pytest.raises(KeyError, match="no field 'step'"):
        a.write(0, step=torch.zeros(4))


# ---------------------------------------------------------------------------------------------------
# PPO losses and schedule
# ---------------------------------------------------------------------------------------------------


def test_ppo_losses_hand_computed():
    old = torch.zeros(3)
    new = torch.log(torch.tensor([1.5, 0.5, 1.0]))  # ratios 1.5, 0.5, 1.0
    adv = torch.tensor([1.0, -2.0, 0.5])
    values = torch.tensor([1.0, 2.0, 0.0])
    old_values = torch.tensor([0.5, 2.1, 0.0])
    returns = torch.tensor([2.0, 1.0, 1.0])
    entropy = torch.tensor([1.0, 2.0, 3.0])
    out = ppo_losses(new, old, adv, values, old_values, returns, entropy, clip_param=0.2, use_clipped_value_loss=True)
    # surrogate: -min(1.5 * 1, 1.2 * 1) = -1.2; -min(0.5 * -2, 0.8 * -2) = 1.6; -min(0.5, 0.5) = -0.5
    assert out["surrogate"].item() == pytest.approx((-1.2 + 1.6 - 0.5) / 3)
    # value, clipped: V_clip = (0.7, 2.0, 0.0); max((1-2)^2, (0.7-2)^2) = 1.69; max(1, 1) = 1; max(1, 1) = 1
    assert out["value"].item() == pytest.approx((1.69 + 1.0 + 1.0) / 3)
    assert out["entropy"].item() == pytest.approx(2.0)
    assert out["clip_fraction"].item() == pytest.approx(2.0 / 3.0)
    plain = ppo_losses(new, old, adv, values, old_values, returns, entropy, 0.2, use_clipped_value_loss=False)
    assert plain["value"].item() == pytest.approx(1.0)  # (1 + 1 + 1) / 3
    assert plain["surrogate"].item() == pytest.approx(out["surrogate"].item())


def test_gaussian_kl_hand_computed():
    zero, one = torch.zeros(1, 2), torch.ones(1, 2)
    # mean shift 1, equal std 1: 0.5 per dim
    assert gaussian_kl(zero, one, one, one).item() == pytest.approx(1.0)
    # same mean, std 1 -> 2: log 2 + 1/8 - 1/2 per dim
    assert gaussian_kl(zero, one, zero, 2 * one).item() == pytest.approx(2 * (math.log(2.0) + 0.125 - 0.5))


def test_adaptive_learning_rate():
    lr = torch.tensor(1.0e-3)
    d = 0.01
    assert adapt_learning_rate(lr, torch.tensor(0.03), d).item() == pytest.approx(1.0e-3 / 1.5)
    assert adapt_learning_rate(lr, torch.tensor(0.001), d).item() == pytest.approx(1.5e-3)
    assert adapt_learning_rate(lr, torch.tensor(0.01), d).item() == pytest.approx(1.0e-3)
    floor = PPOCfg().min_learning_rate  # the default floor
    assert adapt_learning_rate(torch.tensor(1.2 * floor), torch.tensor(1.0), d).item() == pytest.approx(floor)
    assert adapt_learning_rate(torch.tensor(1.2e-5), torch.tensor(1.0), d, min_lr=1e-5).item() == pytest.approx(1e-5)
    assert adapt_learning_rate(torch.tensor(9.0e-3), torch.tensor(0.0), d).item() == pytest.approx(1.0e-2)


# ---------------------------------------------------------------------------------------------------
# Estimator
# ---------------------------------------------------------------------------------------------------


def test_mass_targets_normalised():
    ac = make_ac()
    low, high = torch.tensor([MASS_LOW]), torch.tensor([MASS_HIGH])
    critic = torch.zeros(3, CRITIC_DIM)
    critic[0, NUM_OBS:NUM_OBS + 4] = low
    critic[1, NUM_OBS:NUM_OBS + 4] = high
    critic[2, NUM_OBS:NUM_OBS + 4] = 0.5 * (low + high)
    t = ac.mass_targets(critic)
    torch.testing.assert_close(t, torch.tensor([[-1.0] * 4, [1.0] * 4, [0.0] * 4]))
    torch.testing.assert_close(ac.denormalize_masses(t), critic[:, NUM_OBS:NUM_OBS + 4])
    assert "mass_center" in ac.state_dict() and "mass_scale" in ac.state_dict()


@pytest.mark.parametrize("variant", ["afr", "afr_raw"])
def test_estimator_regression_reaches_estimator_and_lowers_error(variant):
    torch.manual_seed(0)
    ac = make_ac(variant)
    learner = PPO(ac, PPO_CFG)
    obs_history, critic = random_inputs(256, seed=1)
    # Learnable masses: a fixed function of the current frame.
    low, high = torch.tensor(MASS_LOW), torch.tensor(MASS_HIGH)
    critic[:, NUM_OBS:NUM_OBS + 4] = low + (high - low) * torch.sigmoid(obs_history[:, -NUM_OBS:-NUM_OBS + 4])

    _, m_hat = ac.policy_and_estimate(obs_history)
    loss, _ = learner.estimator_loss(m_hat, critic)
    loss.backward()
    for p in ac.estimator_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0
    for p in ac.critic.parameters():
        assert p.grad is None
    ac.zero_grad(set_to_none=True)

    # The actor loss reaches the estimator too (joint training).
    ac.distribution(obs_history).mean.sum().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in ac.estimator_parameters())
    ac.zero_grad(set_to_none=True)

    def rmse_kg() -> float:
        with torch.no_grad():
            return (ac.estimate_masses(obs_history) - critic[:, NUM_OBS:NUM_OBS + 4]).square().mean().sqrt().item()

    before = rmse_kg()
    opt = torch.optim.Adam(ac.estimator_parameters(), lr=1.0e-3)
    for _ in range(100):
        _, m_hat = ac.policy_and_estimate(obs_history)
        loss, _ = learner.estimator_loss(m_hat, critic)
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = rmse_kg()
    assert after < 0.5 * before, (before, after)


def test_ppo_variant_has_no_estimator():
    ac = make_ac("ppo")
    obs_history, _ = random_inputs(4)
    assert ac.estimate_masses(obs_history) is None
    assert not ac.has_estimator and ac.estimator_parameters() == []


# ---------------------------------------------------------------------------------------------------
# What each variant sees
# ---------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("variant", ["afr", "afr_raw", "ppo"])
def test_privileged_inputs_reach_only_the_critic_of_afr_variants(variant):
    torch.manual_seed(0)
    ac = make_ac(variant)
    obs_history, critic = random_inputs(16, seed=2)
    for seed in range(3):  # non-trivial normaliser statistics
        h, c = random_inputs(64, seed=10 + seed)
        ac.update_normalization(3.0 * h + 1.0, 2.0 * c - 1.0)
    gen = torch.Generator().manual_seed(3)
    perturbed = critic.clone()
    perturbed[:, NUM_OBS:] += torch.randn(16, NUM_ETA + NUM_HEIGHT, generator=gen)
    eta_only = critic.clone()
    eta_only[:, NUM_OBS:NUM_OBS + NUM_ETA] += 1.0
    height_only = critic.clone()
    height_only[:, NUM_OBS + NUM_ETA:] += 1.0

    with torch.no_grad():
        outputs = {}
        for name, state in (("base", critic), ("both", perturbed), ("eta", eta_only), ("height", height_only)):
            dist = ac.distribution(obs_history)
            outputs[name] = (dist.mean, dist.stddev, ac.act_inference(obs_history), ac.evaluate(state))
    for name in ("both", "eta", "height"):
        for a, b in zip(outputs["base"][:3], outputs[name][:3], strict=True):
            assert torch.equal(a, b)  # the actor never sees eta or the height map
        v_base, v_pert = outputs["base"][3], outputs[name][3]
        if variant == "ppo":
            assert torch.equal(v_base, v_pert)
        else:
            assert not torch.allclose(v_base, v_pert)
    # sanity: the ppo critic does read o_t
    shifted = critic.clone()
    shifted[:, :NUM_OBS] += 1.0
    with torch.no_grad():
        assert not torch.allclose(ac.evaluate(shifted), outputs["base"][3])


def test_ppo_actor_reads_only_the_newest_frame():
    ac = make_ac("ppo")
    obs_history, _ = random_inputs(8)
    older = obs_history.clone()
    older[:, :-NUM_OBS] += 1.0
    with torch.no_grad():
        assert torch.equal(ac.act_inference(obs_history), ac.act_inference(older))
    afr = make_ac("afr")
    with torch.no_grad():
        assert not torch.allclose(afr.act_inference(obs_history), afr.act_inference(older))


# ---------------------------------------------------------------------------------------------------
# Std modes and an end-to-end update
# ---------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("std_mode", ["network", "learned"])
def test_std_modes(std_mode):
    torch.manual_seed(0)
    ac = make_ac("afr", std_mode)
    cfg = ac.actor
    obs_history, _ = random_inputs(8)
    dist = ac.distribution(obs_history)
    init_std, min_std = NetworkCfg().init_std, NetworkCfg().min_std
    torch.testing.assert_close(dist.stddev, torch.full((8, NUM_ACTIONS), init_std))
    actions, log_prob = ac.act(obs_history)
    assert actions.shape == (8, NUM_ACTIONS) and log_prob.shape == (8,)
    log_prob_grad = ac.distribution(obs_history).log_prob(actions).sum()
    log_prob_grad.backward()
    std_params = [cfg.std_param] if std_mode == "learned" else list(cfg.std_head.parameters())
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in std_params)
    with torch.no_grad():
        for p in std_params:
            p.add_(torch.randn_like(p))
        std = ac.distribution(obs_history).stddev
    assert (std >= min_std).all()
    varies = not torch.allclose(std, std[:1].expand_as(std))
    assert varies == (std_mode == "network")


def fill_random_rollout(storage: RolloutStorage, ac: ActorCritic, gen: torch.Generator) -> None:
    for t in range(storage.num_steps):
        obs_history, critic = random_inputs(storage.num_envs, seed=100 + t)
        ac.update_normalization(obs_history, critic)
        with torch.no_grad():
            sample = ac.sample(obs_history)
            values = ac.evaluate(critic)
        dones = (torch.rand(storage.num_envs, generator=gen) < 0.2).float()
        storage.add(obs=obs_history, critic=critic, actions=sample.actions,
                    rewards=torch.randn(storage.num_envs, generator=gen), dones=dones, values=values,
                    log_probs=sample.log_prob, mu=sample.mean, sigma=sample.std, bootstrap=dones,
                    bootstrap_values=values + 0.1)


@pytest.mark.parametrize("variant", ["afr", "afr_raw", "ppo"])
@pytest.mark.parametrize("std_mode", ["network", "learned"])
def test_update_runs_for_every_variant(variant, std_mode):
    torch.manual_seed(0)
    ac = make_ac(variant, std_mode)
    cfg = dataclasses.replace(PPO_CFG, num_mini_batches=2, num_learning_epochs=2)
    learner = PPO(ac, cfg)
    storage = RolloutStorage(16, 4, HISTORY * NUM_OBS, CRITIC_DIM, NUM_ACTIONS)
    gen = torch.Generator().manual_seed(0)
    fill_random_rollout(storage, ac, gen)
    learner.compute_returns(storage, random_inputs(16, seed=999)[1])
    before = [p.detach().clone() for p in ac.parameters()]
    stats = learner.update(storage)
    expected = {"surrogate", "value", "entropy", "clip_fraction", "kl", "loss", "lr"}
    if variant != "ppo":
        expected |= {"estimator_mse", "estimator_mse_kg2", "estimator_rmse_kg"}
    assert set(stats) == expected
    assert all(torch.isfinite(v).all() and v.dim() == 0 for v in stats.values())
    assert any(not torch.equal(a, b) for a, b in zip(before, ac.parameters(), strict=True))
    assert ADAPTIVE_BOUNDS[0] <= stats["lr"].item() <= ADAPTIVE_BOUNDS[1]
    # checkpoint round trip keeps a tensor learning rate
    learner.load_state_dict(learner.state_dict())
    assert torch.is_tensor(learner.learning_rate)


ADAPTIVE_BOUNDS = (PPOCfg.min_learning_rate, 1.0e-2)


def test_gradient_and_scalar_hooks_are_called():
    ac = make_ac("afr")
    calls = {"grad": 0, "scalar": 0}

    def reduce_gradients(params):
        calls["grad"] += 1
        assert any(p.grad is not None for p in params)

    def reduce_scalar(x):
        calls["scalar"] += 1
        return x

    cfg = dataclasses.replace(PPO_CFG, num_mini_batches=2, num_learning_epochs=3)
    learner = PPO(ac, cfg, reduce_gradients=reduce_gradients, reduce_scalar=reduce_scalar)
    storage = RolloutStorage(8, 2, HISTORY * NUM_OBS, CRITIC_DIM, NUM_ACTIONS)
    fill_random_rollout(storage, ac, torch.Generator().manual_seed(1))
    learner.compute_returns(storage, random_inputs(8)[1])
    learner.update(storage)
    # per mini-batch step: one gradient reduction; three scalar means (the KL, and the advantages' mean
    # and variance, normalised over the union of all processes' mini-batches)
    assert calls == {"grad": 6, "scalar": 18}


def _learner_pair(device: str, **cfg_kw):
    """Two identical (learner, storage) pairs on ``device`` from one random rollout."""
    import copy

    torch.manual_seed(0)
    ac = make_ac("afr")
    storage = RolloutStorage(16, 4, HISTORY * NUM_OBS, CRITIC_DIM, NUM_ACTIONS)
    fill_random_rollout(storage, ac, torch.Generator().manual_seed(3))
    cfg = dataclasses.replace(PPO_CFG, num_mini_batches=4, num_learning_epochs=3, **cfg_kw)
    pairs = []
    for _ in range(2):
        a, st = copy.deepcopy(ac).to(device), copy.deepcopy(storage)
        for name, value in list(vars(st).items()):
            if torch.is_tensor(value):
                setattr(st, name, value.to(device))
        st.device = torch.device(device)
        learner = PPO(a, cfg, device, generator=torch.Generator(device=device).manual_seed(5))
        learner.compute_returns(st, random_inputs(16, seed=999)[1].to(device))
        pairs.append((learner, st))
    return pairs


def _assert_same_learners(a, b, stats_a, stats_b, atol):
    for k in stats_a:
        torch.testing.assert_close(stats_a[k], stats_b[k], atol=atol, rtol=atol)
    for pa, pb in zip(a.actor_critic.parameters(), b.actor_critic.parameters(), strict=True):
        torch.testing.assert_close(pa, pb, atol=atol, rtol=atol)
        sa, sb = a.optimizer.state[pa], b.optimizer.state[pb]  # Adam moments and step counts
        assert sa.keys() == sb.keys() and sa
        for k in sa:
            torch.testing.assert_close(sa[k], sb[k], atol=atol, rtol=atol)


def test_fixed_buffer_update_equals_the_mini_batch_loop():
    """The update through one index buffer (the path CUDA records as a graph) draws the same mini-batches
    and gives the same weights, Adam state and loss means as the mini-batch generator loop, twice in a row
    (the second time reusing its buffers after the rollout changed)."""
    (eager, st_e), (static, st_s) = _learner_pair("cpu")
    for round_ in range(2):
        if round_:
            for st in (st_e, st_s):
                st.rewards.mul_(-1.0)
                st.advantages.zero_()
            for learner, st in ((eager, st_e), (static, st_s)):
                learner.compute_returns(st, random_inputs(16, seed=7)[1])
        out_e = eager.update(st_e)
        out_s = static._update_static(st_s, use_graph=False)
        _assert_same_learners(eager, static, out_e, out_s, atol=0.0)
    assert static._static is not None and static._graph is None


@pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA graphs need a GPU")
def test_cuda_graph_update_equals_the_eager_update():
    """On CUDA, the update replayed from a recorded graph (whose warm-up steps are undone) matches the eager
    loop after three updates, and again after a checkpoint round trip forces a new recording."""
    (eager, st_e), (graphed, st_g) = _learner_pair("cuda", cuda_graph=True)
    eager.cfg = dataclasses.replace(eager.cfg, cuda_graph=False)
    for _ in range(3):
        out_e, out_g = eager.update(st_e), graphed.update(st_g)
    assert graphed._graph is not None and eager._graph is None
    _assert_same_learners(eager, graphed, out_e, out_g, atol=1e-5)
    graphed.load_state_dict(graphed.state_dict())
    eager.load_state_dict(eager.state_dict())
    assert graphed._graph is None
    out_e, out_g = eager.update(st_e), graphed.update(st_g)
    assert graphed._graph is not None
    _assert_same_learners(eager, graphed, out_e, out_g, atol=1e-5)


# ---------------------------------------------------------------------------------------------------
# Normaliser
# ---------------------------------------------------------------------------------------------------


def test_normalizer_matches_numpy():
    rng = np.random.default_rng(0)
    norm = EmpiricalNormalizer(6)
    seen = []
    for size, loc, scale in ((7, 0.0, 1.0), (100, 3.0, 0.5), (1, -2.0, 4.0), (33, 10.0, 2.0), (500, 1.0, 0.1)):
        batch = rng.normal(loc, scale, size=(size, 6)).astype(np.float32)
        seen.append(batch)
        norm.update(torch.from_numpy(batch))
        data = np.concatenate(seen).astype(np.float64)
        np.testing.assert_allclose(norm.mean.numpy(), data.mean(0), rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(norm.var.numpy(), data.var(0), rtol=1e-5, atol=1e-6)
        assert norm.count.item() == data.shape[0]
    x = torch.from_numpy(rng.normal(size=(4, 6)).astype(np.float32))
    expected = np.clip((x.numpy() - data.mean(0)) / np.sqrt(data.var(0) + norm.eps), -5.0, 5.0)
    np.testing.assert_allclose(norm(x).numpy(), expected, rtol=1e-4, atol=1e-4)
    assert norm(torch.full((1, 6), 1.0e6)).max().item() == pytest.approx(5.0)
    # state dict round trip
    other = EmpiricalNormalizer(6)
    other.load_state_dict(norm.state_dict())
    torch.testing.assert_close(other(x), norm(x))


def test_normalizer_reduce_fn_combines_processes():
    """Two 'processes' whose reduce_fn sums their batch statistics end with the stats of both batches."""
    rng = np.random.default_rng(1)
    xa = torch.from_numpy(rng.normal(1.0, 2.0, size=(50, 3)).astype(np.float32))
    xb = torch.from_numpy(rng.normal(-1.0, 0.5, size=(30, 3)).astype(np.float32))
    a, b = EmpiricalNormalizer(3), EmpiricalNormalizer(3)
    a.update(xa, reduce_fn=lambda s: s + b.batch_stats(xb))
    b.update(xb, reduce_fn=lambda s: s + a.batch_stats(xa))
    data = torch.cat((xa, xb)).double().numpy()
    for n in (a, b):
        np.testing.assert_allclose(n.mean.numpy(), data.mean(0), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(n.var.numpy(), data.var(0), rtol=1e-5, atol=1e-6)
        assert n.count.item() == 80


def test_history_normalised_per_frame():
    ac = make_ac("afr")
    frames = torch.randn(20, HISTORY, NUM_OBS) * 3.0 + 2.0
    hist = frames.reshape(20, -1)
    ac.update_normalization(hist)
    # only the newest frame o_t is counted (older frames were counted at their own step) ...
    assert ac.obs_normalizer.count.item() == 20
    torch.testing.assert_close(ac.obs_normalizer.mean, frames[:, -1].mean(0))
    # ... and every frame of the history goes through the same normaliser as o_t
    out = ac.normalize_history(hist).reshape(20, HISTORY, NUM_OBS)
    torch.testing.assert_close(out, ac.obs_normalizer(frames))


# ---------------------------------------------------------------------------------------------------
# Mini-batches
# ---------------------------------------------------------------------------------------------------


def test_mini_batches_cover_every_sample_once_per_epoch():
    T, N = 3, 5
    s = RolloutStorage(N, T, obs_dim=1, critic_dim=1, action_dim=1)
    s.obs.copy_(torch.arange(T * N, dtype=torch.float32).view(T, N, 1))
    s.returns.copy_(torch.arange(T * N, dtype=torch.float32).view(T, N))
    s.step = T
    gen = torch.Generator().manual_seed(0)
    num_mb, epochs = 4, 3
    batches = list(s.mini_batch_generator(num_mb, epochs, gen))
    assert len(batches) == num_mb * epochs
    orders = []
    for e in range(epochs):
        epoch = batches[e * num_mb:(e + 1) * num_mb]
        ids = torch.cat([b.obs.view(-1) for b in epoch])
        torch.testing.assert_close(torch.cat([b.returns for b in epoch]), ids)  # fields stay aligned
        assert sorted(ids.long().tolist()) == list(range(T * N))
        assert max(len(b.obs) for b in epoch) - min(len(b.obs) for b in epoch) <= 1
        orders.append(ids.long().tolist())
    assert orders[0] != orders[1] or orders[1] != orders[2]  # reshuffled each epoch


def test_a_config_saved_before_later_fields_existed_loads_with_their_old_behaviour():
    """rigid_body_interval (then: draws at every reset), noise_correlation (then: white noise),
    noise_correlation_decay (then: constant), symmetry_loss_coef (then: off), min_learning_rate (then: 1e-5)."""
    from afr_newton.config import TrainCfg, to_dict, train_cfg_from_dict

    data = to_dict(TrainCfg())
    loaded = train_cfg_from_dict(data)
    assert loaded.env.randomization.rigid_body_interval == 24 and loaded.ppo.noise_correlation == 0.8
    assert loaded.ppo.noise_correlation_decay == 100
    del data["env"]["randomization"]["rigid_body_interval"]
    del data["ppo"]["noise_correlation"]
    del data["ppo"]["noise_correlation_decay"]
    data["ppo"]["matmul_precision"] = "high"
    assert train_cfg_from_dict(data).ppo.matmul_precision == "high"
    del data["ppo"]["matmul_precision"]
    del data["ppo"]["symmetry_loss_coef"]
    del data["ppo"]["min_learning_rate"]
    loaded = train_cfg_from_dict(data)
    assert loaded.env.randomization.rigid_body_interval == 1 and loaded.ppo.noise_correlation == 0.0
    assert loaded.ppo.noise_correlation_decay == 0
    assert loaded.ppo.matmul_precision == "highest"  # full float32, as before the field existed
    assert loaded.ppo.symmetry_loss_coef == 0.0 and loaded.ppo.min_learning_rate == 1.0e-5


def test_a_config_saved_with_a_removed_curriculum_promotion_loads_with_its_replacement():
    """The shipped policy was trained under "standing", a promotion this version no longer has: its
    checkpoint loads with "success" (what it behaved like) instead of failing validation."""
    from afr_newton.checkpoint import load_checkpoint
    from afr_newton.config import TrainCfg, to_dict, train_cfg_from_dict
    from afr_newton.policies import POLICY_DIR
    from afr_newton.runner import config_from_checkpoint

    shipped = POLICY_DIR / "go1_flat" / "checkpoint.pt"
    assert load_checkpoint(shipped)["config"]["env"]["terrain"]["curriculum_promotion"] == "standing"
    assert config_from_checkpoint(shipped).env.terrain.curriculum_promotion == "success"
    data = to_dict(TrainCfg())
    assert train_cfg_from_dict(data).env.terrain.curriculum_promotion == "upright"  # current values read as saved


def test_set_overrides_parse_each_field_type_and_name_what_exists():
    import pytest

    from afr_newton.config import Range, TrainCfg, apply_override, randomization_preset

    cfg = TrainCfg()
    cfg.env.randomization = randomization_preset("payload")  # mass ranges off (None)
    for text in ("env.reward_params.upright_epsilon=0.5", "env.terrain.types=stairs,beams", "ppo.num_mini_batches=8",
                 "env.use_cuda_graph=false", "env.randomization.hip_mass=0.3,0.7", "env.device=cuda:1",
                 "env.randomization.trunk_mass=none"):
        apply_override(cfg, text)
    assert cfg.env.reward_params.upright_epsilon == 0.5 and cfg.env.terrain.types == ("stairs", "beams")
    assert cfg.ppo.num_mini_batches == 8 and cfg.env.use_cuda_graph is False and cfg.env.device == "cuda:1"
    assert cfg.env.randomization.hip_mass == Range(0.3, 0.7) and cfg.env.randomization.trunk_mass is None
    with pytest.raises(ValueError, match="low,high"):  # friction is not optional
        apply_override(cfg, "env.randomization.friction=none")
    with pytest.raises(ValueError, match="upright_epsilon"):
        apply_override(cfg, "env.reward_params.epsilon=1")
    with pytest.raises(ValueError, match="expected a int"):
        apply_override(cfg, "env.num_envs=many")
    with pytest.raises(ValueError, match="names a section"):
        apply_override(cfg, "env.terrain=all")


# ---------------------------------------------------------------------------------------------------
# Exploration noise
# ---------------------------------------------------------------------------------------------------


def test_correlated_noise_matches_the_ar1_recursion_and_its_statistics():
    from afr_newton.exploration import CorrelatedNoise

    beta, n, a, steps = 0.8, 4000, 3, 60
    torch.manual_seed(3)
    noise = CorrelatedNoise(n, a, beta, "cpu")
    eps0 = noise.eps.clone()
    # the recursion, against NumPy with the same innovations (the same seed gives the same randn stream)
    torch.manual_seed(4)
    xi = [torch.randn(n, a).numpy() for _ in range(2)]
    torch.manual_seed(4)
    ref = eps0.numpy().copy()
    for k in range(2):
        ref = beta * ref + math.sqrt(1 - beta ** 2) * xi[k]
        got = noise.step().numpy()
        np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-6)
    # marginally N(0, 1) at every step, lag-1 correlation beta, lag-5 beta^5
    draws = np.stack([noise.step().clone().numpy() for _ in range(steps)])
    assert abs(draws.std() - 1.0) < 0.02 and abs(draws.mean()) < 0.02
    lag = lambda k: np.mean(draws[k:] * draws[:-k])  # noqa: E731
    assert abs(lag(1) - beta) < 0.02 and abs(lag(5) - beta ** 5) < 0.02
    # a finished episode starts independently, the others keep their state
    before = noise.eps.clone()
    dones = torch.zeros(n, dtype=torch.bool)
    dones[: n // 2] = True
    noise.restart(dones)
    torch.testing.assert_close(noise.eps[n // 2:], before[n // 2:], rtol=0, atol=0)
    fresh, old = noise.eps[: n // 2].numpy(), before[: n // 2].numpy()
    assert abs(np.mean(fresh * old)) < 0.05 and abs(fresh.std() - 1.0) < 0.05
    with pytest.raises(ValueError, match="in \\[0, 1\\)"):
        CorrelatedNoise(2, 2, 1.0, "cpu")
    with pytest.raises(ValueError, match="--num-envs"):
        noise.load_state_dict({"eps": torch.zeros(3, a)})


def test_exploration_noise_gives_white_noise_for_beta_zero_with_the_same_interface():
    from afr_newton.exploration import CorrelatedNoise, WhiteNoise, exploration_noise

    white = exploration_noise(5, 3, 0.0, "cpu")
    assert isinstance(white, WhiteNoise)
    torch.manual_seed(0)
    before = torch.get_rng_state()
    # no draw of its own: ActorCritic.sample draws eps itself, on torch's stream; nothing to restart or save
    assert white.step() is None
    white.restart(torch.ones(5, dtype=torch.bool))
    assert white.state_dict() is None
    torch.testing.assert_close(torch.get_rng_state(), before, rtol=0, atol=0)
    correlated = exploration_noise(5, 3, 0.5, "cpu")
    assert isinstance(correlated, CorrelatedNoise) and correlated.step().shape == (5, 3)


def test_sample_with_given_noise_is_mean_plus_std_times_noise():
    torch.manual_seed(0)
    ac = make_ac("afr")
    obs_history, _ = random_inputs(6)
    noise = torch.randn(6, NUM_ACTIONS)
    s = ac.sample(obs_history, noise)
    dist = ac.distribution(obs_history)
    torch.testing.assert_close(s.actions, dist.mean + dist.stddev * noise)
    ref = (-0.5 * noise ** 2 - torch.log(dist.stddev) - 0.5 * math.log(2 * math.pi)).sum(-1)
    torch.testing.assert_close(s.log_prob, ref.detach(), rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="shape"):
        ac.sample(obs_history, noise[:, :3])
    with pytest.raises(ValueError, match="noise_correlation"):
        PPOCfg(noise_correlation=1.0).validate()
    with pytest.raises(ValueError, match="min_learning_rate"):
        PPOCfg(min_learning_rate=0.0).validate()


def test_matmul_precision_is_applied_on_cuda_only_and_checked():
    before = torch.get_float32_matmul_precision()
    try:
        torch.set_float32_matmul_precision("highest")
        set_matmul_precision("high", "cpu")
        assert torch.get_float32_matmul_precision() == "highest"
        set_matmul_precision("high", "cuda:0")  # only a process-wide flag: no GPU needed to set it
        assert torch.get_float32_matmul_precision() == "high"
    finally:
        torch.set_float32_matmul_precision(before)
    with pytest.raises(ValueError, match="matmul_precision"):
        PPOCfg(matmul_precision="tf32").validate()
