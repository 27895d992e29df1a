"""The KL to the rollout's policy that each mini-batch of PPO updates reads, resumed from a checkpoint.

Shows how the KL-adaptive schedule (``PPOCfg.schedule = "adaptive"``, adapted on every mini-batch) moves
within an update: the rate it starts from, where it ends, and the KL each mini-batch computes before its
step (the first is 0 unless the sampling and the update disagree). Each update is one training iteration
(``OnPolicyRunner.learn``).

    python benchmarks/kl_by_minibatch.py runs/go1_afr/model_550.pt --updates 3
    python benchmarks/kl_by_minibatch.py runs/go1_afr/model_550.pt --set min_learning_rate=1e-5
"""

from __future__ import annotations

import argparse

from afr_newton import quiet_warp

quiet_warp()

import afr_newton.ppo as ppo  # noqa: E402
from afr_newton.config import apply_override  # noqa: E402
from afr_newton.env import FallRecoveryEnv  # noqa: E402
from afr_newton.runner import OnPolicyRunner, config_from_checkpoint  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint", help="a training checkpoint (model_*.pt)")
    p.add_argument("--updates", type=int, default=3)
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="a PPOCfg field, e.g. "
                   "min_learning_rate=1e-5 (repeatable)")
    args = p.parse_args()
    cfg = config_from_checkpoint(args.checkpoint)
    for assignment in args.set:
        apply_override(cfg, f"ppo.{assignment}")
    runner = OnPolicyRunner(FallRecoveryEnv(cfg.env), cfg)
    runner.load(args.checkpoint)
    kls: list[float] = []
    kl_of = ppo.gaussian_kl

    def recorded(*a):  # the KL each mini-batch computes before its step, as the schedule reads it
        out = kl_of(*a)
        kls.append(float(out.mean()))
        return out

    ppo.gaussian_kl = recorded
    print(f"{args.checkpoint}: {cfg.env.num_envs} worlds, {cfg.ppo.num_learning_epochs} epochs x "
          f"{cfg.ppo.num_mini_batches} mini-batches, desired KL {cfg.ppo.desired_kl}, floor "
          f"{cfg.ppo.min_learning_rate}")
    for _ in range(args.updates):
        lr0 = float(runner.alg.learning_rate)
        kls.clear()
        runner.learn(1)
        print(f"lr {lr0:.2e} -> {float(runner.alg.learning_rate):.2e}, "
              f"per mini-batch: {' '.join(f'{k:.4f}' for k in kls)}")


if __name__ == "__main__":
    main()
