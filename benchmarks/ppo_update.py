"""PPO update benchmark: the learner's update alone, eager mini-batch loop against the CUDA-graph replay.

A synthetic rollout with the env's dimensions (the ActorCritic defaults: 42-d observations x 5 frames,
265-d critic state, 12 actions) and the default AFR networks and PPOCfg (5 epochs x 4 mini-batches, the
Go1's mirror loss); no simulator and no Warp (torch only), so it runs in seconds. Checks that both paths
give the same weights, then prints seconds per update and the card.

    python benchmarks/ppo_update.py --num-envs 4096 8192 --matmul-precision highest high
    python benchmarks/ppo_update.py --device cpu --num-envs 256 --repeats 2
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import time

import torch

from afr_newton.config import MATMUL_PRECISIONS, DomainRandomization, NetworkCfg, PPOCfg
from afr_newton.networks import ActorCritic
from afr_newton.ppo import PPO
from afr_newton.robots import get_robot
from afr_newton.storage import RolloutStorage
from afr_newton.symmetry import Mirror


def card_name(device: str) -> str:
    return torch.cuda.get_device_name(device) if device.startswith("cuda") else "CPU"


def synthetic_rollout(ac: ActorCritic, n: int, steps: int, device: str) -> RolloutStorage:
    g = torch.Generator(device=device).manual_seed(0)
    obs_dim = ac.history * ac.num_obs
    storage = RolloutStorage(n, steps, obs_dim, ac.critic_dim, ac.num_actions, device)
    for _ in range(steps):
        obs = torch.randn(n, obs_dim, device=device, generator=g)
        critic = torch.randn(n, ac.critic_dim, device=device, generator=g)
        critic[:, ac.num_obs:ac.num_obs + 4] = 1.0 + 5.0 * torch.rand(n, 4, device=device, generator=g)
        ac.update_normalization(obs, critic)
        with torch.no_grad():
            s = ac.sample(obs)
            values = ac.evaluate(critic)
        dones = (torch.rand(n, device=device, generator=g) < 0.01).float()
        storage.add(obs=obs, critic=critic, actions=s.actions, rewards=torch.randn(n, device=device, generator=g),
                    dones=dones, values=values, log_probs=s.log_prob, mu=s.mean, sigma=s.std)
    return storage


def sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize(device)


def bench(n: int, device: str, repeats: int, precision: str) -> dict:
    dr = DomainRandomization()
    low = [dr.trunk_mass.low + dr.payload.low, dr.hip_mass.low, dr.thigh_mass.low, dr.calf_mass.low]
    high = [dr.trunk_mass.high + dr.payload.high, dr.hip_mass.high, dr.thigh_mass.high, dr.calf_mass.high]
    torch.manual_seed(0)
    ac = ActorCritic(NetworkCfg(), mass_low=low, mass_high=high).to(device)
    cfg = PPOCfg(matmul_precision=precision)
    mirror = Mirror.for_robot(get_robot("go1"), device)  # PPO uses it only when symmetry_loss_coef > 0
    storage = synthetic_rollout(ac, n, cfg.num_steps_per_env, device)
    last_critic = torch.randn(n, ac.critic_dim, device=device)
    out = {"num_envs": n, "batch": storage.batch_size, "precision": precision}
    learners = {}
    for name, graph in (("eager", False), ("graph", True)):
        learner = PPO(copy.deepcopy(ac), dataclasses.replace(cfg, cuda_graph=graph), device,
                      generator=torch.Generator(device=device).manual_seed(1), mirror=mirror)
        learner.compute_returns(storage, last_critic)
        learner.update(storage)  # warm-up (and, for the graph, its recording)
        sync(device)
        t0 = time.perf_counter()
        for _ in range(repeats):
            learner.update(storage)
        sync(device)
        out[f"{name}_s"] = (time.perf_counter() - t0) / repeats
        out[f"{name}_recorded"] = learner._graph is not None
        learners[name] = learner
    diff = max((a - b).abs().max().item() for a, b in zip(learners["eager"].actor_critic.parameters(),
                                                          learners["graph"].actor_critic.parameters(), strict=True))
    out["max_weight_difference"] = diff
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, nargs="+", default=[4096, 8192])
    p.add_argument("--device", default="cuda:0" if torch.cuda.is_available() else "cpu")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--matmul-precision", nargs="+", default=["highest", "high"], choices=MATMUL_PRECISIONS,
                   help="PPOCfg.matmul_precision values to time (CUDA only; the CPU ignores them)")
    args = p.parse_args()
    rows = [bench(n, args.device, args.repeats, m) for m in args.matmul_precision for n in args.num_envs]
    print(f"card: {card_name(args.device)}")
    print("| matmul precision | worlds | samples per update | eager s/update | CUDA graph s/update | graph recorded | "
          "max weight difference |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['precision']} | {r['num_envs']} | {r['batch']:,} | {r['eager_s']:.4f} | {r['graph_s']:.4f} | "
              f"{r['graph_recorded']} | {r['max_weight_difference']:.1e} |")


if __name__ == "__main__":
    main()
