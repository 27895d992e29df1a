"""Would a policy gain by rising from where it settles, under its own exploration noise?

From the paper's supine starts on flat ground, a policy acts with its mean action for ``--switch`` steps (it rolls
over and settles). Then, for ``--hold`` more steps, one copy of the worlds goes on with the policy's mean action
and another aims the PD target at the stand q_stand (``actions_for_pose``: the zero action under the default
q_stand reference, re-aimed each step under the "current" one). Both add
``--noise`` x the policy's own std of white noise, the exploration of training. Prints, per arm, the successes
after the switch, the policy's mean std in the states visited and the reward per step (weighted, not scaled by
dt, penalty curriculum at 1) over the last ``--hold`` - 50 steps of the worlds still in their first episode.

If the stand wins without noise and loses with it, PPO is taught to stay down by its own noise.

    python benchmarks/rise_under_noise.py runs/<run>/model_1000.pt --noise 0
    python benchmarks/rise_under_noise.py runs/<run>/model_1000.pt --noise 1
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from afr_newton import quiet_warp

quiet_warp()

from afr_newton.env import FallRecoveryEnv  # noqa: E402
from afr_newton.evaluate import evaluation_env_cfg  # noqa: E402
from afr_newton.export import load_policy  # noqa: E402


def run_arm(ac, cfg, arm: str, args) -> dict:
    """One arm ("policy" or "stand") from the same supine starts; its successes, std and reward per step."""
    torch.manual_seed(args.seed)
    ec = evaluation_env_cfg(cfg.env, terrains=("flat",), episodes=args.num_envs, device="cpu")
    ec.reward_params.penalty_curriculum_start = 1.0
    ec.episode_length = args.switch + args.hold
    env = FallRecoveryEnv(ec)
    env.reset()
    _, hist, _ = env.get_observations()
    running = torch.ones(env.num_envs, dtype=torch.bool)
    successes = torch.zeros(env.num_envs, dtype=torch.bool)
    terms, samples, stds = np.zeros(len(env.reward_term_names)), 0, []
    with torch.no_grad():
        for t in range(args.switch + args.hold):
            dist = ac.distribution(hist)
            after = t >= args.switch
            a = env.actions_for_pose(env.spec.q_stand) if after and arm == "stand" else dist.mean
            if after:
                a = a + args.noise * dist.stddev * torch.randn_like(a)
            _, _, _, done, info = env.step(a)
            hist = info["obs_history"]
            if after:
                successes |= running & info["successes"]
            if t >= args.switch + 50 and running.any():
                terms += info["reward_terms"][running].sum(0).numpy() / env.policy_dt
                samples += int(running.sum())
                stds.append(float(dist.stddev[running].mean()))
            running &= ~done
    return {"successes": int(successes.sum()), "std": float(np.mean(stds)) if stds else float("nan"),
            "terms": terms / max(samples, 1), "names": env.reward_term_names, "samples": samples}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("policy", help="a model_*.pt, a run folder, an export folder or a shipped policy's name")
    p.add_argument("--noise", type=float, default=1.0, help="white noise after the switch, x the policy's std")
    p.add_argument("--num-envs", type=int, default=32)
    p.add_argument("--switch", type=int, default=200, help="policy steps before the arms part")
    p.add_argument("--hold", type=int, default=250, help="policy steps after the switch")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    ac, cfg = load_policy(args.policy, device="cpu")
    arms = {arm: run_arm(ac, cfg, arm, args) for arm in ("policy", "stand")}
    print(f"{args.policy}: {args.num_envs} supine starts, flat; the arms part at step {args.switch}; noise "
          f"{args.noise} x the policy's std; reward per step over the last {args.hold - 50} steps")
    print(f"| | policy's mean action | PD target q_stand ({cfg.env.action_reference} reference) |\n|---|---|---|")
    print(f"| successes after the switch | {arms['policy']['successes']} | {arms['stand']['successes']} |")
    print(f"| policy std in the states visited | {arms['policy']['std']:.3f} | {arms['stand']['std']:.3f} |")
    print(f"| (world, step) samples | {arms['policy']['samples']} | {arms['stand']['samples']} |")
    for k, name in enumerate(arms["policy"]["names"]):
        a, b = arms["policy"]["terms"][k], arms["stand"]["terms"][k]
        if max(abs(a), abs(b)) >= 0.01:
            print(f"| {name} | {a:+.2f} | {b:+.2f} |")
    print(f"| **total** | **{arms['policy']['terms'].sum():+.2f}** | **{arms['stand']['terms'].sum():+.2f}** |")


if __name__ == "__main__":
    main()
