"""Exploration from supine: can the rollout's noise alone tip a robot over?

Every world starts from the paper's supine poses and the policy is replaced by its exploration noise
around a zero mean, a_t = std * eps_t (joint targets q_init + action_scale * a_t), for one episode.
Noise kinds:
  white      eps_t drawn afresh every step (rsl_rl's sampling, ``PPOCfg.noise_correlation = 0``);
  ar1:BETA   eps_t = BETA eps_{t-1} + sqrt(1 - BETA^2) xi_t (``exploration.CorrelatedNoise``, what
             ``PPOCfg.noise_correlation = BETA`` samples);
  hold:K     one draw held for K steps (a reference: piecewise-constant poses).
Prints, per noise kind and std, how far from supine the worlds got (the lowest g_z of the episode: +1 is
supine, 0 on the side, -1 upright), how many passed the side (g_z < 0) and came within 26 degrees of
upright (g_z < -0.9), what that exploration costs per step in the Table I penalties, how fast the
worlds move (p99.9 and maximum over world-steps of the fastest joint, the base speed and the base angular
speed, against ``SolverCfg``'s divergence bounds) and how many worlds diverged and were reset.

    python benchmarks/exploration.py --num-envs 64 --std 1 2 --noise white ar1:0.8 hold:5
    python benchmarks/exploration.py --num-envs 64 --std 1 --noise white ar1:0.8 --set env.action_scale=1.0
    python benchmarks/exploration.py --num-envs 128 --terrain all --std 1 3 --noise ar1:0.8   # speeds, blow-ups
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from afr_newton import quiet_warp

quiet_warp()

from afr_newton.config import TerrainCfg, TrainCfg, apply_override  # noqa: E402
from afr_newton.env import FallRecoveryEnv  # noqa: E402
from afr_newton.exploration import CorrelatedNoise  # noqa: E402
from afr_newton.kernels.rewards import PENALTY_CURRICULUM_TERMS, REWARD_TERMS  # noqa: E402


def broken_worlds(env: FallRecoveryEnv) -> int:
    """Worlds reset so far for non-finite physics or for moving past the divergence bounds."""
    health = env.check_health()
    return int(health["nonfinite_worlds"] + health["diverged_worlds"])


def noise_source(kind: str, n: int, a: int, device):
    """A callable giving eps_t (N, A) for step t."""
    name, _, arg = kind.partition(":")
    if name == "white":
        return lambda t: torch.randn(n, a, device=device)
    if name == "ar1":
        proc = CorrelatedNoise(n, a, float(arg), device)
        return lambda t: proc.step()
    if name == "hold":
        k, held = int(arg), {}

        def draw(t):
            if t % k == 0:
                held["eps"] = torch.randn(n, a, device=device)
            return held["eps"]
        return draw
    raise SystemExit(f"--noise {kind!r}: use white, ar1:BETA or hold:K")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--std", type=float, nargs="+", default=[1.0])
    p.add_argument("--noise", nargs="+", default=["white", "ar1:0.8"])
    p.add_argument("--terrain", default="flat")
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="PATH=VALUE")
    args = p.parse_args()
    cfg = TrainCfg()
    cfg.env.num_envs, cfg.env.device, cfg.env.seed = args.num_envs, args.device, args.seed
    cfg.env.terrain = TerrainCfg(types=tuple(t for t in args.terrain.split(",") if t))
    for s in args.overrides:
        apply_override(cfg, s)
    cfg.validate()
    env = FallRecoveryEnv(cfg.env)
    n, steps = env.num_envs, env.max_episode_length
    penalty_cols = [REWARD_TERMS.index(k) for k in PENALTY_CURRICULUM_TERMS]
    print(f"{n} worlds, terrain {args.terrain}, action scale {cfg.env.action_scale}, {steps} steps from supine, "
          f"device {args.device}")
    sv = cfg.env.solver
    print(f"divergence bounds: joint {sv.divergence_joint_speed:g} rad/s, base {sv.divergence_base_speed:g} m/s, "
          f"base angular {sv.divergence_base_angular_speed:g} rad/s")
    print("| noise | std | lowest g_z per world: 10 / 50 / 90 % | passed the side (g_z < 0) | within 26 deg of upright "
          "(g_z < -0.9) | motion penalties per step | all Table I terms per step | fastest joint [rad/s], "
          "p99.9 / max | base speed [m/s] | base angular speed [rad/s] | diverged worlds |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for kind in args.noise:
        for std in args.std:
            torch.manual_seed(args.seed)
            env.reset()
            draw = noise_source(kind, n, env.num_actions, env.torch_device)
            lowest = np.full(n, np.inf)
            running = np.ones(n, dtype=bool)
            motion = total = 0.0
            alive_steps = 0
            speeds = ([], [], [])  # per world-step of a running world: fastest joint, base, base angular
            diverged = broken_worlds(env)
            for t in range(steps):
                _, _, _, done, info = env.step(std * draw(t))
                d = done.cpu().numpy().astype(bool)
                live = running & ~d
                speeds[0].append(np.abs(env.qd.numpy()[live]).max(axis=1))
                speeds[1].append(np.linalg.norm(env.base_lin_vel.numpy()[live], axis=1))
                speeds[2].append(np.linalg.norm(env.base_ang_vel.numpy()[live], axis=1))
                gz = np.where(d, info["terminal_gravity"][:, 2].cpu().numpy(), info["gravity"][:, 2].cpu().numpy())
                lowest = np.where(running, np.minimum(lowest, gz), lowest)
                terms = info["reward_terms"].cpu().numpy()[running]
                motion += float(terms[:, penalty_cols].sum())
                total += float(terms.sum())
                alive_steps += int(running.sum())
                running &= ~d
            q10, q50, q90 = np.percentile(lowest, [10, 50, 90])
            peaks = " | ".join(f"{np.percentile(x, 99.9):.1f} / {x.max():.1f}"
                               for x in (np.concatenate(s_) for s_ in speeds))
            diverged = broken_worlds(env) - diverged
            print(f"| {kind} | {std:g} | {q10:+.2f} / {q50:+.2f} / {q90:+.2f} | {(lowest < 0).sum()} of {n} | "
                  f"{(lowest < -0.9).sum()} of {n} | {motion / alive_steps:+.3f} | {total / alive_steps:+.3f} | "
                  f"{peaks} | {diverged} |", flush=True)


if __name__ == "__main__":
    main()
