"""Same env, same budget: afr-newton's PPO against rsl_rl's PPO (rsl-rl-lib), on the upright fraction at
episode end (g_z <= SuccessCfg.upright_gravity_z), the measure the learning test uses.

    python benchmarks/compare_rsl_rl.py --iterations 100 --num-envs 64 --device cpu
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import torch

from afr_newton import quiet_warp

quiet_warp()

from afr_newton.config import TerrainCfg, TrainCfg  # noqa: E402
from afr_newton.env import FallRecoveryEnv  # noqa: E402
from afr_newton.runner import OnPolicyRunner  # noqa: E402


def make_cfg(num_envs: int, device: str, variant: str) -> TrainCfg:
    cfg = TrainCfg()
    cfg.env.num_envs = num_envs
    cfg.env.device = device
    cfg.env.use_cuda_graph = device.startswith("cuda")
    cfg.env.terrain = TerrainCfg(types=("flat",), num_levels=1)
    cfg.env.episode_length = 48
    cfg.env.reset = dataclasses.replace(cfg.env.reset, max_tilt_deg=180.0)
    cfg.network = dataclasses.replace(cfg.network, variant=variant)
    return cfg


def ours(args, variant) -> list[float]:
    cfg = make_cfg(args.num_envs, args.device, variant)
    rows = OnPolicyRunner(FallRecoveryEnv(cfg.env), cfg).learn(args.iterations)
    return [r["upright_fraction"] for r in rows if r["episodes"] > 0]


def rsl(args) -> list[float]:
    from rsl_rl.runners import OnPolicyRunner as RslRunner

    from afr_newton.rsl_rl_env import make_vec_env, rsl_rl_train_cfg

    cfg = make_cfg(args.num_envs, args.device, "ppo")
    env = FallRecoveryEnv(cfg.env)
    venv = make_vec_env(env)
    upright_gz = cfg.env.success.upright_gravity_z
    fractions, acc = [], [0.0, 0.0]
    step = venv.step

    def recording_step(actions):
        out = step(actions)
        done = out[2].bool()
        if bool(done.any()):
            g = env.info["terminal_gravity"][done]
            acc[0] += float((g[:, 2] <= upright_gz).sum())
            acc[1] += float(done.sum())
            if acc[1] >= args.num_envs:  # one batch of episode ends
                fractions.append(acc[0] / acc[1])
                acc[0] = acc[1] = 0.0
        return out

    venv.step = recording_step
    runner = RslRunner(venv, rsl_rl_train_cfg(), log_dir=None, device=str(env.torch_device))
    runner.learn(args.iterations)
    return fractions


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--iterations", type=int, default=100)
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", default=None)
    args = p.parse_args()
    torch.manual_seed(0)
    result = {"afr": ours(args, "afr"), "ppo (ours)": ours(args, "ppo"), "rsl_rl PPO": rsl(args)}
    for name, f in result.items():
        last = f[-10:]
        print(f"{name:12s} upright at episode end: first {sum(f[:5]) / 5:.3f}, "
              f"last 10 mean {sum(last) / len(last):.3f}")
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(result, fh)


if __name__ == "__main__":
    main()
