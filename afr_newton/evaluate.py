"""Evaluation: success rate and recovery time per terrain (the paper's Table III), measured directly from
the env's stable-standing test, never from the reward; torque profiles; zero-shot transfer to other robots.

``evaluation.json`` (``EvalResult.to_json``) is the one evaluation schema, also for other simulators'
evaluations: ``success_rule`` (every threshold of the rule, ``SuccessCfg``) and per terrain ``episodes``,
``success_rate`` with its Wilson 95 % interval, ``recovery_time_s`` (mean and std over successes),
``stance_height_fraction`` (median base height above the feet over the nominal standing height at the end
of the successful episodes), ``upright_rate`` and ``levels`` (episodes and successes per difficulty
level); missing values are null. ``env_overrides`` lists the ``--set`` changes made to the evaluation env
(e.g. ``env.terrain.feature_height=0.2``), empty for the protocol as it stands.

Every world runs exactly one episode from its own random supine start (the paper's start poses, the
default ``ResetCfg``, whatever start poses the policy was trained from); difficulty levels are drawn
uniformly over the full range (no curriculum) with evaluation seeds distinct from training's. Besides
success, each row counts the episodes that ended upright (``SuccessCfg.upright_gravity_z``), successes
among them: upright minus successes is rolled over but not standing still.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .config import (
    PAPER_TABLE_III,
    EnvCfg,
    ResetCfg,
    SuccessCfg,
    TerrainCfg,
    TrainCfg,
    apply_override,
    randomization_preset,
)
from .export import load_policy
from .plots import has_levels, level_chart, success_chart, torques_png


@dataclass
class TerrainResult:
    terrain: str
    episodes: int
    successes: int
    recovery_times: list[float] = field(default_factory=list)
    upright: int = 0  # episodes that ended upright (successes included)
    stance_heights: list[float] = field(default_factory=list)  # of the successes, x nominal standing height
    level_episodes: list[int] = field(default_factory=list)  # per difficulty level
    level_successes: list[int] = field(default_factory=list)

    @property
    def success_rate(self) -> float:
        return self.successes / max(self.episodes, 1)

    @property
    def upright_rate(self) -> float:
        return self.upright / max(self.episodes, 1)

    @property
    def mean_recovery_time(self) -> float:
        return float(np.mean(self.recovery_times)) if self.recovery_times else float("nan")

    @property
    def wilson_interval(self) -> tuple[float, float]:
        return wilson_interval(self.successes, self.episodes)

    def to_json(self) -> dict:
        rt = self.recovery_times
        return {
            "terrain": self.terrain, "episodes": self.episodes, "successes": self.successes,
            "success_rate": self.success_rate, "success_rate_wilson95": list(self.wilson_interval),
            "recovery_time_s": {"mean": _finite(np.mean(rt)) if rt else None,
                                "std": _finite(np.std(rt)) if rt else None},
            "stance_height_fraction": _finite(np.median(self.stance_heights)) if self.stance_heights else None,
            "upright_rate": self.upright_rate,
            "levels": [{"level": k, "episodes": e, "successes": s}
                       for k, (e, s) in enumerate(zip(self.level_episodes, self.level_successes, strict=True))],
        }


def _finite(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % by default); (0, 1) for n = 0."""
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    den = 1.0 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, mid - half), min(1.0, mid + half)


@dataclass
class EvalResult:
    robot: str
    variant: str
    rows: list[TerrainResult]
    torques: np.ndarray | None = None  # (T, 12) applied torques [N m] of one recovery
    success_rule: dict = field(default_factory=lambda: dataclasses.asdict(SuccessCfg()))
    randomization: str = "payload"
    env_overrides: list[str] = field(default_factory=list)  # --set changes to the evaluation env

    def table(self) -> str:
        rule = self.success_rule
        changed = f"; env changed: {', '.join(self.env_overrides)}" if self.env_overrides else ""
        lines = [f"robot {self.robot}, policy {self.variant}, randomization {self.randomization}{changed}; success: "
                 f"{rule['hold_steps']} steps level, four feet, trunk free, base >= {rule['min_height_fraction']} x "
                 f"standing height above the feet, |v| < {rule['max_lin_speed']} m/s, |omega| < "
                 f"{rule['max_ang_speed']} rad/s",
                 "| terrain | episodes | success rate (95 % CI) | recovery time [s] | stance height | ended upright "
                 "| paper AFR / PPO |",
                 "|---|---|---|---|---|---|---|"]
        for r in self.rows:
            lo, hi = r.wilson_interval
            j = r.to_json()
            rt = j["recovery_time_s"]
            rts = f"{rt['mean']:.2f} +- {rt['std']:.2f}" if rt["mean"] is not None else "-"
            sh = f"{j['stance_height_fraction']:.2f}" if j["stance_height_fraction"] is not None else "-"
            rate = f"{100 * r.success_rate:.0f}% ({100 * lo:.0f}-{100 * hi:.0f})"
            p = PAPER_TABLE_III.get(r.terrain)
            paper = (f"{100 * p.afr_success:.0f}% {p.afr_time:.1f} s / {100 * p.ppo_success:.0f}% {p.ppo_time:.1f} s"
                     if p else "-")
            lines.append(f"| {r.terrain} | {r.episodes} | {rate} | "
                         f"{rts} | {sh} | {100 * r.upright_rate:.0f}% | {paper} |")
        return "\n".join(lines)

    def to_json(self) -> dict:
        return {"robot": self.robot, "variant": self.variant, "randomization": self.randomization,
                "env_overrides": list(self.env_overrides), "success_rule": self.success_rule,
                "rows": [r.to_json() for r in self.rows]}


@dataclass
class Episodes:
    """One episode per world, as ``run_episodes`` saw them (NumPy arrays of shape (N,) unless noted)."""

    success: np.ndarray  # passed the stable-standing test
    recovery_time: np.ndarray  # s, NaN where no success
    final_gravity_z: np.ndarray  # g_z of the base at the episode's end (-1 = level, right side up)
    upright: np.ndarray  # ended upright: final g_z <= SuccessCfg.upright_gravity_z (successes included)
    torques: np.ndarray  # (T, 12) applied torques of one world [N m]
    stance_height: np.ndarray  # m, base height above the feet at the episode's end
    levels: np.ndarray  # difficulty level of each world's episode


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
    final_h = torch.full((n,), float("nan"), device=env.torch_device)
    torques = []
    env.reset()
    levels = env.info["levels"].cpu().numpy().copy()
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
            final_h = torch.where(new, info["terminal_stance_height"], final_h)
            finished |= done
            if on_step is not None:
                on_step(t, info, ~finished)
            if bool(finished.all()):
                break
    final_gz = torch.where(finished, final_gz, info["terminal_gravity"][:, 2]).cpu().numpy()
    final_h = torch.where(finished, final_h, info["terminal_stance_height"]).cpu().numpy()
    return Episodes(success.cpu().numpy(), rtime.cpu().numpy(), final_gz,
                    final_gz <= env.cfg.success.upright_gravity_z, np.asarray(torques), final_h, levels)


# Evaluation env fields that have their own flag, so --set does not bypass it.
_FLAG_OF = {"env.num_envs": "--episodes", "env.terrain.types": "--terrain", "env.robot": "--robot",
            "env.seed": "--seed", "env.device": "--device", "env.randomization": "--randomization"}


def evaluation_env_cfg(train_env: EnvCfg, *, terrains=("all",), episodes: int = 50, robot: str | None = None,
                       device: str = "cpu", seed: int = 1000, randomization: str = "payload",
                       num_levels: int = 10, overrides=()) -> EnvCfg:
    """The env of an evaluation: the policy's training env with ``episodes`` worlds per terrain, levels
    fixed over the whole range (no curriculum), the ``randomization`` preset, the evaluation seed and the
    paper's supine starts (the default ``ResetCfg``, whatever the policy was trained from); then
    ``overrides`` (``"env.PATH=VALUE"``, e.g. ``"env.terrain.feature_height=0.2"``) for a variant of it."""
    from .terrain import resolve_types

    env_cfg = copy.deepcopy(train_env)  # overrides of nested sections must not reach the policy's config
    if robot is not None and robot != env_cfg.robot:
        # zero-shot: the other robot's own gains, its joints stopped at the training robot's ranges
        env_cfg.joint_range_robot = env_cfg.robot
        env_cfg.robot, env_cfg.kp, env_cfg.kd = robot, None, None
    env_cfg.device = device
    env_cfg.seed = seed
    env_cfg.randomization = randomization_preset(randomization)
    env_cfg.reset = ResetCfg()  # Table III: recovery from the paper's supine starts
    env_cfg.spawn_upright = False
    env_cfg.terrain = TerrainCfg(types=tuple(terrains), num_levels=num_levels, curriculum=False, seed=seed)
    holder = TrainCfg(env=env_cfg)
    for assignment in overrides:
        path = assignment.split("=", 1)[0].strip()
        if not path.startswith("env."):
            raise ValueError(f"--set {path}: evaluate changes the evaluation env only; write env.PATH=VALUE")
        flag = next((f for p, f in _FLAG_OF.items() if path == p or path.startswith(p + ".")), None)
        if flag is not None:
            raise ValueError(f"--set {path}: use evaluate's {flag} flag for this")
        apply_override(holder, assignment)
    env_cfg.num_envs = episodes * len(resolve_types(env_cfg.terrain.types))
    return env_cfg


def evaluate_checkpoint(checkpoint, *, terrains=("all",), episodes: int = 50, robot: str | None = None,
                        device: str = "cpu", seed: int = 1000, randomization: str = "payload",
                        out_dir=None, num_levels: int = 10, overrides=()) -> EvalResult:
    from .env import FallRecoveryEnv

    ac, cfg = load_policy(checkpoint, device=device)
    env_cfg = evaluation_env_cfg(cfg.env, terrains=terrains, episodes=episodes, robot=robot, device=device,
                                 seed=seed, randomization=randomization, num_levels=num_levels,
                                 overrides=overrides)
    env = FallRecoveryEnv(env_cfg)
    ep = run_episodes(env, ac.act_inference)
    type_of = env.info["terrain_types"].cpu().numpy()
    rows = []
    nominal = env.spec.nominal_height
    for k, name in enumerate(env.terrain.types):
        sel = type_of == k
        ok = sel & ep.success
        per_level = [(int((sel & (ep.levels == lv)).sum()), int((ok & (ep.levels == lv)).sum()))
                     for lv in range(env.terrain.num_levels)]
        rows.append(TerrainResult(
            name, int(sel.sum()), int(ok.sum()), [float(t) for t in ep.recovery_time[ok]], int(ep.upright[sel].sum()),
            [float(h) / nominal for h in ep.stance_height[ok]], [e for e, _ in per_level], [s for _, s in per_level]))
    result = EvalResult(env_cfg.robot, cfg.network.variant, rows, ep.torques,
                        dataclasses.asdict(env_cfg.success), randomization, [o.strip() for o in overrides])
    if out_dir is not None:
        write_result(result, out_dir, dt=env.policy_dt)
    return result


def level_table(evaluation: dict) -> str:
    """Successes / episodes per terrain and difficulty level of an ``evaluation.json``-schema evaluation
    (Markdown); empty when no terrain has two levels with episodes (``plots.has_levels``)."""
    if not has_levels(evaluation):
        return ""
    rows = evaluation["rows"]
    num_levels = max(len(r.get("levels", [])) for r in rows)
    lines = ["success by difficulty level (successes / episodes)",
             "| terrain | " + " | ".join(str(k) for k in range(num_levels)) + " |",
             "|---|" + "---|" * num_levels]
    for r in rows:
        cells = ["-"] * num_levels
        for v in r.get("levels", []):
            if v["episodes"]:
                cells[v["level"]] = f"{v['successes']}/{v['episodes']}"
        lines.append(f"| {r['terrain']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_result(result: EvalResult, out_dir, *, dt: float) -> list[Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    data = result.to_json()
    paths = [out / "evaluation.json"]
    paths[0].write_text(json.dumps(data, indent=2, allow_nan=False))
    levels = level_table(data)
    (out / "evaluation.md").write_text(result.table() + "\n" + (f"\n{levels}\n" if levels else ""))
    paths.append(out / "evaluation.md")
    if result.torques is not None and len(result.torques):
        csv = out / "torques.csv"
        np.savetxt(csv, result.torques, delimiter=",", header="torques [N m] per policy step, policy joint order")
        paths.append(csv)
        paths += torques_png(result.torques, dt, result.robot, out / "torques.png")
    paths += success_chart(data, out / "success.png")
    paths += level_chart(data, out / "success_by_level.png")
    return paths
