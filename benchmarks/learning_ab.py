"""Learning A/B: train the same setup under several config changes, then evaluate each policy from the
paper's supine starts. The measure is what the env decides, never the reward: the share of training
episodes that end upright (``SuccessCfg.upright_gravity_z``, fixed whatever the reward settings), and,
after training, success and "ended upright" of one episode per world from supine starts, mean actions,
with Table III's randomization (the ``payload`` preset, as ``afr-newton evaluate``).

Each ``--arm`` is ``name`` or ``name:path=value;path=value`` (any config field, as ``--set``; values
may hold commas, as ranges and tuples do):

    python benchmarks/learning_ab.py --device cpu --num-envs 64 --iterations 300 --terrain flat \\
        --arm paper --arm clip:env.reward_params.only_positive_rewards=true \\
        --arm "tilt180:env.reset.max_tilt_deg=180;env.reward_params.upright_epsilon=0.3" --out ab.json
    python benchmarks/learning_ab.py --device cuda --num-envs 4096 --iterations 1000 --terrain all --arm paper

Arms run one after another in this process; the JSON (rows of every iteration, the evaluation) is
rewritten after each arm, so an interrupted run keeps the finished arms.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import warp as wp

from afr_newton import quiet_warp

quiet_warp()

from afr_newton.config import TerrainCfg, TrainCfg, apply_override, randomization_preset  # noqa: E402
from afr_newton.env import FallRecoveryEnv  # noqa: E402
from afr_newton.evaluate import evaluation_env_cfg, run_episodes  # noqa: E402
from afr_newton.runner import OnPolicyRunner  # noqa: E402


def parse_arm(text: str) -> tuple[str, list[str]]:
    name, _, sets = text.partition(":")
    if not name or "=" in name:
        raise SystemExit(f"--arm {text!r}: write name or name:path=value;path=value")
    return name, [s.strip() for s in sets.split(";") if s.strip()]


def run_arm(args, name: str, sets: list[str]) -> dict:
    cfg = TrainCfg()
    cfg.env.num_envs = args.num_envs
    cfg.env.device = args.device
    cfg.env.seed = args.seed
    cfg.env.terrain = TerrainCfg(types=tuple(args.terrain))
    cfg.env.randomization = randomization_preset(args.randomization)
    for s in sets:
        apply_override(cfg, s)
    env = FallRecoveryEnv(cfg.env)
    runner = OnPolicyRunner(env, cfg)
    if cfg.init_at_random_ep_len:
        env.randomize_episode_steps(seed=cfg.env.seed)
    t0 = time.perf_counter()
    rows = runner.learn(args.iterations)
    train_s = time.perf_counter() - t0
    ended = [r for r in rows[len(rows) // 2:] if r["episodes"] > 0]
    n_ep = sum(r["episodes"] for r in ended)
    # Table III's condition, as `afr-newton evaluate`: nominal link masses, payload and gains randomized
    eval_cfg = evaluation_env_cfg(cfg.env, terrains=cfg.env.terrain.types, episodes=args.eval_episodes,
                                  device=args.device, randomization="payload", num_levels=cfg.env.terrain.num_levels)
    ep = run_episodes(FallRecoveryEnv(eval_cfg), runner.ac.act_inference, torque_world=None)
    return {
        "arm": name, "sets": sets, "train_s": train_s,
        "train_upright_second_half": sum(r["upright_fraction"] * r["episodes"] for r in ended) / max(n_ep, 1),
        "train_episodes_second_half": n_ep,
        "final_action_std": rows[-1]["action_std"],
        "eval_episodes": int(len(ep.success)), "eval_success": float(ep.success.mean()),
        "eval_upright": float(ep.upright.mean()),
        "eval_recovery_time_s": float(np.nanmean(ep.recovery_time)) if ep.success.any() else float("nan"),
        "rows": rows,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--arm", action="append", required=True, help="name or name:path=value;path=value")
    p.add_argument("--device", default="cuda" if wp.is_cuda_available() else "cpu")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--iterations", type=int, default=300)
    p.add_argument("--terrain", nargs="+", default=["flat"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--randomization", default="table2", choices=["table2", "payload", "none"],
                   help="training randomization preset (evaluation always uses payload, as Table III)")
    p.add_argument("--eval-episodes", type=int, default=64, help="evaluation episodes per terrain")
    p.add_argument("--out", default=None, help="JSON file for every arm's rows and evaluation")
    args = p.parse_args()
    if args.device == "cuda":
        args.device = "cuda:0"
    if args.iterations < 1:
        raise SystemExit("--iterations must be >= 1")
    arms = [parse_arm(text) for text in args.arm]  # all checked before the first arm trains
    results = []
    for name, sets in arms:
        results.append(run_arm(args, name, sets))
        if args.out:
            with open(args.out, "w") as f:
                json.dump({"args": vars(args), "arms": results}, f)
    print(f"device {args.device}, {args.num_envs} worlds, {args.iterations} iterations, "
          f"terrain {' '.join(args.terrain)}, training randomization {args.randomization}")
    print("| arm | changes | training episodes ending upright (2nd half) | final action std | "
          "from supine: success | ended upright |")
    print("|---|---|---|---|---|---|")
    for r in results:
        print(f"| {r['arm']} | {'; '.join(r['sets']) or '-'} | {r['train_upright_second_half']:.3f} "
              f"(n={r['train_episodes_second_half']:.0f}) | {r['final_action_std']:.2f} | "
              f"{r['eval_success']:.3f} | {r['eval_upright']:.3f} (n={r['eval_episodes']}) |")


if __name__ == "__main__":
    main()
