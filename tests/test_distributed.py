"""Data-parallel PPO over 2 gloo processes equals one process trained on the union of their batches; a checkpoint
written by 2 ranks gives each rank back its own env, exploration noise and RNG states."""

import os
import socket

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from afr_newton.config import NetworkCfg, PPOCfg
from afr_newton.networks import ActorCritic
from afr_newton.ppo import PPO
from afr_newton.storage import RolloutStorage

N, T, H = 6, 5, 5


def network() -> ActorCritic:
    torch.manual_seed(0)
    cfg = NetworkCfg(actor_hidden=(32, 32), critic_hidden=(32, 32), estimator_hidden=(32,), height_encoder_hidden=(32,))
    return ActorCritic(cfg, mass_low=[2.0, 0.3, 0.4, 0.1], mass_high=[30.0, 0.7, 4.0, 0.8])


def batch(rank: int) -> dict:
    g = torch.Generator().manual_seed(100 + rank)
    r = lambda *s: torch.randn(*s, generator=g)  # noqa: E731
    critic = r(T, N, 265)
    critic[..., 42:46] = torch.tensor([10.0, 0.5, 2.0, 0.4]) + 0.1 * r(T, N, 4)
    return {"obs": r(T, N, H * 42), "critic": critic, "actions": r(T, N, 12), "rewards": r(T, N),
            "dones": (torch.rand(T, N, generator=g) < 0.2).float(), "last": r(N, 265)}


def fill(ac, data: dict, n: int) -> RolloutStorage:
    st = RolloutStorage(n, T, H * 42, 265, 12)
    with torch.no_grad():
        for t in range(T):
            dist_t = ac.distribution(data["obs"][t])
            st.add(obs=data["obs"][t], critic=data["critic"][t], actions=data["actions"][t], rewards=data["rewards"][t],
                   dones=data["dones"][t], values=ac.evaluate(data["critic"][t]),
                   log_probs=dist_t.log_prob(data["actions"][t]).sum(-1), mu=dist_t.mean, sigma=dist_t.stddev)
    return st


def train(data: dict, n: int, hooks: dict) -> dict:
    ac = network()
    ac.update_normalization(data["obs"].flatten(0, 1), data["critic"].flatten(0, 1), reduce_fn=hooks.get("reduce_sum"))
    alg = PPO(ac, PPOCfg(num_mini_batches=1, num_learning_epochs=3, symmetry_loss_coef=0.0), "cpu",
              reduce_gradients=hooks.get("reduce_gradients"), reduce_scalar=hooks.get("reduce_scalar"),
              generator=torch.Generator().manual_seed(0))
    st = fill(ac, data, n)
    alg.compute_returns(st, data["last"])
    alg.update(st)
    return {k: v.detach().clone() for k, v in ac.state_dict().items()}


def _worker(rank: int, port: int, out_dir: str) -> None:
    from afr_newton.distributed import DistInfo, hooks

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    dist.init_process_group("gloo", rank=rank, world_size=2)
    try:
        result = train(batch(rank), N, hooks(DistInfo(rank=rank, world_size=2)))
        torch.save(result, os.path.join(out_dir, f"rank{rank}.pt"))
        # Both ranks past their last collective before either closes its sockets: tearing the group down
        # while the peer's last message is in flight aborted a rank once on the CI machine (SIGABRT,
        # "terminate called without an active exception").
        dist.barrier()
    finally:
        dist.destroy_process_group()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_ranks_match_one_process_on_the_union(tmp_path):
    mp.spawn(_worker, args=(free_port(), str(tmp_path)), nprocs=2, join=True)
    r0 = torch.load(tmp_path / "rank0.pt", weights_only=True)
    r1 = torch.load(tmp_path / "rank1.pt", weights_only=True)
    b0, b1 = batch(0), batch(1)
    union = {k: torch.cat([b0[k], b1[k]], dim=1 if k != "last" else 0) for k in b0}
    ref = train(union, 2 * N, {})
    alone = train(b0, N, {})
    init = network().state_dict()
    for k in ref:
        torch.testing.assert_close(r0[k], r1[k], rtol=0, atol=0, msg=f"ranks disagree on {k}")
        if not ref[k].is_floating_point() or torch.equal(ref[k], init[k]) and "normalizer" not in k:
            continue
        # Adam divides by sqrt(v): entries with near-zero gradients amplify float rounding, so compare the
        # change each tensor made, as a whole, against the change a run on rank 0's data alone makes.
        step = (ref[k] - init[k]).double()
        err = (r0[k] - ref[k]).double().norm() / step.norm().clamp(min=1e-12)
        err_alone = (alone[k] - ref[k]).double().norm() / step.norm().clamp(min=1e-12)
        assert err < 0.05, f"{k}: distributed update is {err:.3f} (relative) away from the union run"
        assert err_alone > 5 * err, f"{k}: one rank's data alone is as close ({err_alone:.3f}); the test could not fail"


def _checkpoint_worker(rank: int, port: int, out_dir: str) -> None:
    import dataclasses

    from conftest import flat_cfg

    from afr_newton.config import TrainCfg
    from afr_newton.distributed import DistInfo, hooks
    from afr_newton.env import FallRecoveryEnv
    from afr_newton.runner import OnPolicyRunner

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    dist.init_process_group("gloo", rank=rank, world_size=2)
    try:
        cfg = TrainCfg()
        cfg.env = flat_cfg(4)
        cfg.ppo.num_steps_per_env = 4
        env = FallRecoveryEnv(dataclasses.replace(cfg.env, seed=cfg.env.seed + rank))  # as `afr-newton train`
        rank_hooks = hooks(DistInfo(rank=rank, world_size=2))
        runner = OnPolicyRunner(env, cfg, **rank_hooks)
        runner.rollout()  # env, noise and RNG move on from their seeds
        path = os.path.join(out_dir, "model.pt")
        runner.save(path)  # collective
        expected = runner.snapshot()
        env.reset()
        resumed = OnPolicyRunner(env, cfg, **rank_hooks)  # seeds the RNG afresh
        dist.barrier()  # rank 0 has written the file
        resumed.load(path)
        out = {"expected": expected, "resumed": resumed.snapshot()}
        # a one-process checkpoint resumed on 2 ranks: rank 0 continues its worlds, rank 1 keeps its own
        single = os.path.join(out_dir, "single.pt")
        if rank == 0:
            one = OnPolicyRunner(env, cfg)
            one.save(single)
            out["single"] = one.snapshot()
        out["before single"] = resumed.snapshot()
        dist.barrier()
        resumed.load(single)
        out["after single"] = resumed.snapshot()
        torch.save(out, os.path.join(out_dir, f"rank{rank}.pt"))
        dist.barrier()
    finally:
        dist.destroy_process_group()


def _flat(snapshot: dict) -> dict[str, torch.Tensor]:
    out = {f"env {k}": v for k, v in snapshot["env"].items()}
    out |= {f"rng {k}": v for k, v in snapshot["rng"].items()}
    out["noise"] = snapshot["exploration_noise"]["eps"]
    return out


def test_each_rank_resumes_its_own_env_noise_and_rng(tmp_path):
    mp.spawn(_checkpoint_worker, args=(free_port(), str(tmp_path)), nprocs=2, join=True)
    ranks = [torch.load(tmp_path / f"rank{r}.pt", weights_only=True) for r in (0, 1)]
    for r, saved in enumerate(ranks):
        expected, resumed = _flat(saved["expected"]), _flat(saved["resumed"])
        for k, v in expected.items():
            torch.testing.assert_close(resumed[k], v, rtol=0, atol=0, msg=f"rank {r}: {k}")
    first, second = _flat(ranks[0]["expected"]), _flat(ranks[1]["expected"])
    # the ranks explore differently, so a checkpoint that gave every rank rank 0's state would fail above
    for k in ("noise", "rng torch", "env state/joint_q"):
        assert not torch.equal(first[k], second[k]), k
    single_0, single_1 = (_flat(ranks[r]["after single"]) for r in (0, 1))
    written, kept_1 = _flat(ranks[0]["single"]), _flat(ranks[1]["before single"])
    for k in kept_1:
        assert torch.equal(single_0[k], written[k]), f"rank 0 did not take the one-process checkpoint's {k}"
        assert torch.equal(single_1[k], kept_1[k]), f"rank 1 took rank 0's {k} from a one-process checkpoint"


@pytest.mark.parametrize("world", [1])
def test_hooks_are_empty_for_one_process(world):
    from afr_newton.distributed import DistInfo, hooks

    assert hooks(DistInfo(world_size=world)) == {}
