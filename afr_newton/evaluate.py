"""Evaluation: success rate and recovery time per terrain (the paper's Table III), measured directly from
the env's stable-standing test, never from the reward; torque profiles; zero-shot transfer to other robots.

Every world runs exactly one episode from its own random supine start (the paper's start poses, the
default ``ResetCfg``, whatever start poses the policy was trained from); difficulty levels are drawn
uniformly over the full range (no curriculum) with evaluation seeds distinct from training's. Besides
success, each row counts the episodes that ended upright (``SuccessCfg.upright_gravity_z``), successes
among them: upright minus successes is rolled over but not standing still.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .config import EnvCfg, ResetCfg, TerrainCfg, randomization_preset
from .export import load_policy


@dataclass
class TerrainResult:
    terrain: str
    episodes: int
    successes: int
    recovery_times: list[float] = field(default_factory=list)
    upright: int = 0  # episodes that ended upright (successes included)

    @property
    def success_rate(self) -> float:
        return self.successes / max(self.episodes, 1)

    @property
    def upright_rate(self) -> float:
        return self.upright / max(self.episodes, 1)

    @property
    def mean_recovery_time(self) -> float:
        return float(np.mean(self.recovery_times)) if self.recovery_times else float("nan")


@dataclass
class EvalResult:
    robot: str
    variant: str
    rows: list[TerrainResult]
    torques: np.ndarray | None = None  # (T, 12) applied torques [N m] of one recovery

    def table(self) -> str:
        lines = [f"robot {self.robot}, policy {self.variant}",
                 "| terrain | episodes | success rate | recovery time [s] | ended upright |", "|---|---|---|---|---|"]
        for r in self.rows:
            lines.append(f"| {r.terrain} | {r.episodes} | {100 * r.success_rate:.0f}% | {r.mean_recovery_time:.2f} | "
                         f"{100 * r.upright_rate:.0f}% |")
        return "\n".join(lines)

    def to_json(self) -> dict:
        return {"robot": self.robot, "variant": self.variant, "rows": [
            {"terrain": r.terrain, "episodes": r.episodes, "success_rate": r.success_rate,
             "recovery_time_s": r.mean_recovery_time, "upright_rate": r.upright_rate} for r in self.rows]}


@dataclass
class Episodes:
    """One episode per world, as ``run_episodes`` saw them (NumPy arrays of shape (N,) unless noted)."""

    success: np.ndarray  # passed the stable-standing test
    recovery_time: np.ndarray  # s, NaN where no success
    final_gravity_z: np.ndarray  # g_z of the base at the episode's end (-1 = level, right side up)
    upright: np.ndarray  # ended upright: final g_z <= SuccessCfg.upright_gravity_z (successes included)
    torques: np.ndarray  # (T, 12) applied torques of one world [N m]


def run_episodes(env, policy_fn, *, torque_world: int | None = 0, max_steps: int | None = None,
                 on_step=None) -> Episodes:
    """Run every world to the end of its first episode (or ``max_steps``; a world still running then
    reports its pose at that step). ``on_step(t, info, running)``, if given, is called after step ``t``
    (0-based) with the step's ``info`` and a bool tensor of the worlds still in their first episode, e.g.
    to record poses (``benchmarks/final_pose.py``)."""
    n = env.num_envs
    finished = torch.zeros(n, dtype=torch.bool, device=env.torch_device)
    success = torch.zeros(n, dtype=torch.bool, device=env.torch_device)
    rtime = torch.full((n,), float("nan"), device=env.torch_device)
    final_gz = torch.full((n,), float("nan"), device=env.torch_device)
    torques = []
    env.reset()
    _, hist, _ = env.get_observations()
    steps = max_steps or env.max_episode_length
    with torch.no_grad():
        for t in range(steps):
            _, _, _, done, info = env.step(policy_fn(hist))
            hist = info["obs_history"]
            if torque_world is not None and not bool(finished[torque_world]):
                torques.append(info["torques"][torque_world].cpu().numpy().copy())
            new = done & ~finished
            success |= new & info["successes"]
            rtime = torch.where(new & info["successes"], info["recovery_time"], rtime)
            final_gz = torch.where(new, info["terminal_gravity"][:, 2], final_gz)
            finished |= done
            if on_step is not None:
                on_step(t, info, ~finished)
            if bool(finished.all()):
                break
    final_gz = torch.where(finished, final_gz, info["terminal_gravity"][:, 2]).cpu().numpy()
    return Episodes(success.cpu().numpy(), rtime.cpu().numpy(), final_gz,
                    final_gz <= env.cfg.success.upright_gravity_z, np.asarray(torques))


def evaluation_env_cfg(train_env: EnvCfg, *, terrains=("all",), episodes: int = 50, robot: str | None = None,
                       device: str = "cpu", seed: int = 1000, randomization: str = "payload",
                       num_levels: int = 10) -> EnvCfg:
    """The env of an evaluation: the policy's training env with ``episodes`` worlds per terrain, levels
    fixed over the whole range (no curriculum), the ``randomization`` preset, the evaluation seed and the
    paper's supine starts (the default ``ResetCfg``, whatever the policy was trained from)."""
    from .terrain import resolve_types

    env_cfg = dataclasses.replace(train_env)
    if robot is not None:
        env_cfg.robot = robot
    env_cfg.device = device
    env_cfg.seed = seed
    env_cfg.randomization = randomization_preset(randomization)
    env_cfg.reset = ResetCfg()  # Table III: recovery from the paper's supine starts
    env_cfg.spawn_upright = False
    env_cfg.terrain = TerrainCfg(types=tuple(terrains), num_levels=num_levels, curriculum=False, seed=seed)
    env_cfg.num_envs = episodes * len(resolve_types(env_cfg.terrain.types))
    return env_cfg


def evaluate_checkpoint(checkpoint, *, terrains=("all",), episodes: int = 50, robot: str | None = None,
                        device: str = "cpu", seed: int = 1000, randomization: str = "payload",
                        out_dir=None, num_levels: int = 10) -> EvalResult:
    from .env import FallRecoveryEnv

    ac, cfg = load_policy(checkpoint, device=device)
    env_cfg = evaluation_env_cfg(cfg.env, terrains=terrains, episodes=episodes, robot=robot, device=device,
                                 seed=seed, randomization=randomization, num_levels=num_levels)
    env = FallRecoveryEnv(env_cfg)
    ep = run_episodes(env, ac.act_inference)
    type_of = env.info["terrain_types"].cpu().numpy()
    rows = []
    for k, name in enumerate(env.terrain.types):
        sel = type_of == k
        rows.append(TerrainResult(name, int(sel.sum()), int(ep.success[sel].sum()),
                                  [float(t) for t in ep.recovery_time[sel & ep.success]], int(ep.upright[sel].sum())))
    result = EvalResult(env_cfg.robot, cfg.network.variant, rows, ep.torques)
    if out_dir is not None:
        write_result(result, out_dir, dt=env.policy_dt)
    return result


def write_result(result: EvalResult, out_dir, *, dt: float) -> list[Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "evaluation.json"]
    paths[0].write_text(json.dumps(result.to_json(), indent=2))
    (out / "evaluation.md").write_text(result.table() + "\n")
    paths.append(out / "evaluation.md")
    if result.torques is not None and len(result.torques):
        csv = out / "torques.csv"
        np.savetxt(csv, result.torques, delimiter=",", header="torques [N m] per policy step, policy joint order")
        paths.append(csv)
        try:
            import matplotlib

            matplotlib.use("Agg")
            import matplotlib.pyplot as plt
        except ImportError:
            return paths
        t = np.arange(len(result.torques)) * dt
        fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
        for j, name in enumerate(("hip", "thigh", "calf")):
            for leg in range(4):
                axes[j].plot(t, result.torques[:, 3 * leg + j], label=f"leg {leg}")
            axes[j].set_ylabel(f"{name} [N m]")
        axes[0].legend(ncol=4, fontsize=8)
        axes[-1].set_xlabel("time [s]")
        fig.suptitle(f"Joint torques during one recovery ({result.robot})")
        fig.tight_layout()
        png = out / "torques.png"
        fig.savefig(png, dpi=120)
        plt.close(fig)
        paths.append(png)
    return paths
