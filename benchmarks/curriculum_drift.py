"""Does the terrain curriculum move under the training noise? A checkpoint's policy, actions sampled as
in training (its std times its exploration noise), on the terrain grid with the curriculum on, for each
``TerrainCfg.curriculum_promotion`` rule: episodes, successes, level moves up and down, and the mean
level at the start and the end.

    python benchmarks/curriculum_drift.py runs/go1_afr_all_s0/model_1500.pt --num-envs 64 --steps 700
"""

from __future__ import annotations

import argparse
import dataclasses

import torch

from afr_newton import quiet_warp

quiet_warp()

from afr_newton.config import CURRICULUM_PROMOTION  # noqa: E402
from afr_newton.env import FallRecoveryEnv  # noqa: E402
from afr_newton.evaluate import load_policy  # noqa: E402
from afr_newton.exploration import exploration_noise  # noqa: E402
from afr_newton.runner import noise_correlation_of_checkpoint  # noqa: E402


def drift(ac, train_cfg, rule: str, *, terrain: str, num_envs: int, steps: int, seed: int, device: str,
          beta: float) -> dict:
    env_cfg = dataclasses.replace(train_cfg.env, num_envs=num_envs, device=device, seed=seed,
                                  use_cuda_graph=device.startswith("cuda"))
    env_cfg.terrain = dataclasses.replace(env_cfg.terrain, types=(terrain,), curriculum=True,
                                          curriculum_promotion=rule)
    env = FallRecoveryEnv(env_cfg)
    env.reset()
    noise = exploration_noise(num_envs, env.num_actions, beta, env.torch_device)
    _, hist, _ = env.get_observations()
    start = env.info["levels"].float().mean().item()
    out = {"episodes": 0, "successes": 0, "up": 0, "down": 0}
    with torch.no_grad():
        for _ in range(steps):
            before = env.info["levels"].clone()
            sample = ac.sample(hist, noise.step())
            _, _, _, done, info = env.step(sample.actions)
            hist = info["obs_history"]
            noise.restart(done)
            after = info["levels"]
            out["episodes"] += int(done.sum())
            out["successes"] += int((done & info["successes"]).sum())
            out["up"] += int((done & (after > before)).sum())
            out["down"] += int((done & (after < before)).sum())
    out.update(rule=rule, start_level=start, end_level=env.info["levels"].float().mean().item())
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint")
    p.add_argument("--terrain", default="all")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=700, help="policy steps (350 per episode)")
    p.add_argument("--seed", type=int, default=5)
    p.add_argument("--device", default="cpu")
    args = p.parse_args()
    if args.num_envs < 1 or args.steps < 1:
        raise SystemExit(f"--num-envs and --steps must be >= 1, got {args.num_envs} and {args.steps}")
    ac, cfg = load_policy(args.checkpoint, device=args.device)
    beta = noise_correlation_of_checkpoint(args.checkpoint)  # the training noise's, at its iteration
    print(f"{args.checkpoint}: terrain {args.terrain}, {args.num_envs} worlds, {args.steps} steps, sampled actions "
          f"(noise correlation {beta:g})")
    print("| promotion rule | episodes | successes | level up | level down | mean level start -> end |")
    print("|---|---|---|---|---|---|")
    for rule in CURRICULUM_PROMOTION:
        r = drift(ac, cfg, rule, terrain=args.terrain, num_envs=args.num_envs, steps=args.steps, seed=args.seed,
                  device=args.device, beta=beta)
        print(f"| {rule} | {r['episodes']} | {r['successes']} | {r['up']} | {r['down']} | "
              f"{r['start_level']:.2f} -> {r['end_level']:.2f} |")


if __name__ == "__main__":
    main()
