"""Lying on the belly or standing: which pays more under the exploration noise of training?

Half the worlds start level on their belly in the splayed pose that the 2026-12-19 GPU policies ended in
(``BELLY``), half in the stand pose; each world holds its pose as PD target plus white Gaussian noise of
``--noise`` (in action units, so ``--noise`` x the action scale in rad) for 200 policy steps, with the penalty
curriculum at ``--penalty-scale``. Prints the mean reward per step of both groups from step 50 on, and the terms
that differ. If the stand pays less than the belly, a policy under that noise is right to stay down.

    python benchmarks/noisy_hold.py --noise 0.5 --penalty-scale 0.3
    python benchmarks/noisy_hold.py --noise 0.5 --penalty-scale 0.3 --set env.action_scale=1.0
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from afr_newton import quiet_warp

quiet_warp()

from afr_newton.config import TerrainCfg, TrainCfg, apply_override, randomization_preset  # noqa: E402
from afr_newton.env import FallRecoveryEnv  # noqa: E402
from afr_newton.kernels.rewards import REWARD_TERMS  # noqa: E402

# Go1, policy order: hips splayed out, calves folded (benchmarks/RESULTS.md, "Standing up", 2026-12-19) [rad]
BELLY = (-0.64, 1.21, -2.52, 0.56, 1.75, -2.48, -0.67, 1.08, -2.58, 0.71, 1.98, -2.63)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--num-envs", type=int, default=32, help="worlds per pose")
    p.add_argument("--noise", type=float, default=0.5, help="std of the white noise on the action")
    p.add_argument("--penalty-scale", type=float, default=0.3, help="k_c of the penalty curriculum")
    p.add_argument("--randomization", default="payload", choices=["table2", "payload", "none"])
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="PATH=VALUE")
    args = p.parse_args()
    cfg = TrainCfg()
    n = args.num_envs
    e = cfg.env
    e.num_envs, e.device, e.spawn_upright, e.episode_length = 2 * n, "cpu", True, 1000
    e.terrain, e.randomization = TerrainCfg(types=("flat",), curriculum=False), randomization_preset(args.randomization)
    e.success.hold_steps = 10_000  # no world ends its episode while we measure
    for s in args.overrides:
        apply_override(cfg, s)
    env = FallRecoveryEnv(e)
    env.reset()
    env.set_penalty_scale(args.penalty_scale)
    env.set_pose(list(range(n)), base_pos=[[0.0, 0.0, 0.12]] * n, base_quat=[[0.0, 0.0, 0.0, 1.0]] * n,
                 joint_pos=[BELLY] * n)
    targets = np.array([BELLY] * n + [env.spec.q_stand] * n, dtype=np.float32)  # (2n, 12): belly, then stand
    g = torch.Generator().manual_seed(0)
    terms, total, steps = np.zeros((2, len(REWARD_TERMS))), np.zeros(2), 0
    for t in range(200):
        # the poses' action, recomputed each step (the "current" reference adds it to the measured q)
        hold = env.actions_for_pose(targets)
        _, _, r, _, info = env.step(hold + args.noise * torch.randn(hold.shape, generator=g))
        if t >= 50:
            rt, rr = info["reward_terms"].numpy(), r.numpy()
            terms += (rt[:n].mean(0), rt[n:].mean(0))
            total += (rr[:n].mean(), rr[n:].mean())
            steps += 1
    terms, total = terms / steps, total / steps
    print(f"{e.robot}, {args.randomization}, action scale {e.action_scale} ({e.action_reference}), noise "
          f"{args.noise} = {args.noise * e.action_scale:.2f} rad, k_c {args.penalty_scale}: reward per step, "
          f"steps 50-199, {n} worlds each")
    print("| term | belly | stand |\n|---|---|---|")
    for name, b, s in zip(REWARD_TERMS, terms[0], terms[1], strict=True):
        if max(abs(b), abs(s)) >= 1e-3:
            print(f"| {name} | {b:+.4f} | {s:+.4f} |")
    print(f"| **total** | **{total[0]:+.4f}** | **{total[1]:+.4f}** |")


if __name__ == "__main__":
    main()
