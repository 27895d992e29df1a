"""Rollout benchmark: the rollout step's torch work as two recorded CUDA graphs against the same code run
eagerly (``PPOCfg.rollout_cuda_graph``), on the real env, back to back on one card.

For each world count: one env, two runners (graphed and eager). Twice, both collect a rollout from the
same env state, weights, exploration noise and RNG state, and everything is compared: the stored fields,
returns and advantages, the episode statistics, and what the next rollout starts from (env state, noise,
RNG state). First the recording rollout (its first step runs for real, the rest are replays), then, after
a PPO update and a normaliser update of the weights, a rollout of pure replays. Then ``--repeats``
rollouts of each are timed. Prints seconds per rollout (``num_steps_per_env`` steps), the speed-up, the
fields that differ, and the card; exits non-zero unless everything is bit-identical.

    python benchmarks/rollout_graph.py --num-envs 4096 8192 --terrain all
    python benchmarks/rollout_graph.py --num-envs 8192 --set ppo.noise_correlation=0   # white noise (rsample)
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


def flat(saved: dict) -> dict[str, torch.Tensor]:
    """A runner's snapshot (what the next rollout starts from: env, noise and RNG state), flattened for
    comparison."""
    out = {f"after: {k}": v for k, v in saved["env"].items()}
    if saved["exploration_noise"] is not None:
        out["after: noise"] = saved["exploration_noise"]["eps"]
    out.update({f"after: rng {k}": v for k, v in saved["rng"].items()})
    return out


def compare(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> dict[str, float]:
    return {k: float((a[k].double() - b[k].double()).abs().max()) if a[k].numel() else 0.0 for k in a}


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
    diffs: dict[str, float] = {}
    # 1. The recording rollout (its first step runs for real on a side stream, the others are replays)
    #    against the eager one, from the same env state, weights, noise and RNG state.
    start, weights = graphed.snapshot(), copy.deepcopy(graphed.ac.state_dict())
    a = collect(graphed)
    middle = graphed.snapshot()
    a |= flat(middle)
    eager.restore(start)
    eager.ac.load_state_dict(weights)
    b = collect(eager) | flat(eager.snapshot())
    diffs.update({f"recording rollout, {k}": v for k, v in compare(a, b).items()})
    # 2. After a PPO update and a normaliser update (new weights and statistics in the same tensors), a
    #    rollout of pure replays against the eager one, again from one state.
    graphed.alg.update(graphed.storage)
    st = graphed.storage
    graphed.ac.update_normalization(st.obs.flatten(0, 1), st.critic.flatten(0, 1))
    eager.ac.load_state_dict(graphed.ac.state_dict())
    graphed.restore(middle)
    a = collect(graphed) | flat(graphed.snapshot())
    eager.restore(middle)
    b = collect(eager) | flat(eager.snapshot())
    diffs.update({f"replayed rollout, {k}": v for k, v in compare(a, b).items()})
    graph_s, eager_s = timed(graphed, repeats, device), timed(eager, repeats, device)
    return {"num_envs": n, "terrain": terrain, "steps": cfg.ppo.num_steps_per_env, "eager_s": eager_s,
            "graph_s": graph_s, "recorded": graphed._step_graphs is not None, "max_difference": diffs,
            "noise_correlation": cfg.ppo.noise_correlation, "card": card_name(device)}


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
    print(f"card: {rows[0]['card']}, terrain {args.terrain}, {rows[0]['steps']} steps per rollout, "
          f"noise correlation {rows[0]['noise_correlation']}")
    print("| worlds | eager s/rollout | CUDA graph s/rollout | speed-up | graph recorded | fields that differ "
          "(of stored data, episode statistics, the state after) | largest difference |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        diff = r["max_difference"]
        differ = [k for k, v in diff.items() if v != 0.0]
        worst = max(diff, key=diff.get)
        print(f"| {r['num_envs']} | {r['eager_s']:.4f} | {r['graph_s']:.4f} | {r['eager_s'] / r['graph_s']:.2f}x | "
              f"{r['recorded']} | {len(differ)} of {len(diff)} | {diff[worst]:.1e} ({worst}) |")
        for k in differ[:20]:
            print(f"  differs: {k}: {diff[k]:.2e}")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(rows, f, indent=1)
    if any(v != 0.0 for r in rows for v in r["max_difference"].values()):
        raise SystemExit("the graphed rollout does not reproduce the eager one bit for bit")


if __name__ == "__main__":
    main()
