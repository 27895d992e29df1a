"""Rollout benchmark: the rollout step's torch work as two recorded CUDA graphs against the same code run
eagerly (``PPOCfg.rollout_cuda_graph``), on the real env, back to back on one card.

For each world count: one env, two runners with the same weights (graphed and eager). After a warm-up
rollout each (compiles, records the env's and the rollout's graphs), both collect one rollout from the
same env state, exploration noise and RNG state, and the stored fields are compared (the float64
episode statistics are sums of atomics, so only their order may differ). Then ``--repeats`` rollouts of
each are timed. Prints seconds per rollout (``num_steps_per_env`` steps), the speed-up, the largest
difference of any stored field, and the card.

    python benchmarks/rollout_graph.py --num-envs 4096 8192 --terrain all
    python benchmarks/rollout_graph.py --device cpu --num-envs 16 --repeats 1   # the eager path only
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import time

import torch

from throughput import card_name, sync  # benchmarks/ is the script's directory

from afr_newton.config import TrainCfg, apply_override
from afr_newton.env import FallRecoveryEnv
from afr_newton.runner import OnPolicyRunner


def rollout_state(runner: OnPolicyRunner) -> dict:
    """Everything a rollout starts from, so that it can be repeated."""
    rng = torch.cuda.get_rng_state(runner.device) if runner.device.type == "cuda" else torch.get_rng_state()
    return {"env": runner.env.state_dict(), "noise": runner.noise.state_dict(), "rng": rng}


def restore(runner: OnPolicyRunner, saved: dict) -> None:
    runner.env.load_state_dict(saved["env"])
    if saved["noise"] is not None:
        runner.noise.load_state_dict(saved["noise"])
    if runner.device.type == "cuda":
        torch.cuda.set_rng_state(saved["rng"], runner.device)
    else:
        torch.set_rng_state(saved["rng"])


def collect(runner: OnPolicyRunner) -> dict[str, torch.Tensor]:
    runner.storage.clear()
    runner.stats.clear()
    runner.rollout()
    st = runner.storage
    out = {k: getattr(st, k).clone() for k in st.FIELDS}
    out["episode statistics"] = runner.stats.buf.clone()
    return out


def timed(runner: OnPolicyRunner, repeats: int, device: str) -> float:
    sync(device)
    t0 = time.perf_counter()
    for _ in range(repeats):
        runner.storage.clear()
        runner.rollout()
    sync(device)
    return (time.perf_counter() - t0) / repeats


def bench(n: int, terrain: str, device: str, repeats: int, overrides: tuple[str, ...]) -> dict:
    cfg = TrainCfg()
    for assignment in overrides:
        apply_override(cfg, assignment)
    cfg.env.num_envs, cfg.env.device = n, device
    cfg.env.terrain = dataclasses.replace(cfg.env.terrain, types=(terrain,))
    eager_cfg = copy.deepcopy(cfg)
    cfg.ppo.rollout_cuda_graph, eager_cfg.ppo.rollout_cuda_graph = True, False
    env = FallRecoveryEnv(cfg.env)
    env.reset()
    env.randomize_episode_steps()
    graphed, eager = OnPolicyRunner(env, cfg), OnPolicyRunner(env, eager_cfg)
    eager.ac.load_state_dict(graphed.ac.state_dict())
    for runner in (graphed, eager):  # warm-up: kernels, the env's graphs, the rollout's graphs
        collect(runner)
    start = rollout_state(graphed)
    a = collect(graphed)
    restore(eager, start)
    b = collect(eager)
    diff = {k: float((a[k].double() - b[k].double()).abs().max()) for k in a}
    graph_s, eager_s = timed(graphed, repeats, device), timed(eager, repeats, device)
    return {"num_envs": n, "terrain": terrain, "steps": cfg.ppo.num_steps_per_env, "eager_s": eager_s,
            "graph_s": graph_s, "recorded": graphed._step_graphs is not None, "max_difference": diff,
            "card": card_name(device)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, nargs="+", default=[4096, 8192])
    p.add_argument("--terrain", default="all")
    p.add_argument("--device", default="cuda:0" if torch.cuda.is_available() else "cpu")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="PATH=VALUE")
    p.add_argument("--out", help="also write the rows as JSON here")
    args = p.parse_args()
    rows = [bench(n, args.terrain, args.device, args.repeats, tuple(args.overrides)) for n in args.num_envs]
    print(f"card: {rows[0]['card']}, terrain {args.terrain}, {rows[0]['steps']} steps per rollout")
    print("| worlds | eager s/rollout | CUDA graph s/rollout | speed-up | graph recorded | "
          "largest stored-field difference | episode-statistics difference |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        diff = dict(r["max_difference"])
        stats = diff.pop("episode statistics")
        worst = max(diff, key=diff.get)
        print(f"| {r['num_envs']} | {r['eager_s']:.4f} | {r['graph_s']:.4f} | {r['eager_s'] / r['graph_s']:.2f}x | "
              f"{r['recorded']} | {diff[worst]:.1e} ({worst}) | {stats:.1e} |")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
