"""PNG figures: an evaluation beside the paper's Table III and by difficulty level, the torques of one recovery,
and training curves (the analogues of the paper's Figs. 2 and 3) from runs' progress.csv. matplotlib is optional
(the ``plots`` extra): without it every function here writes nothing and returns no paths."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from .config import PAPER_TABLE_III

__all__ = ["success_chart", "has_levels", "level_chart", "torques_png", "read_progress", "training_curves",
           "is_evaluation", "evaluation_charts"]


def _pyplot():
    """matplotlib.pyplot on the Agg backend, or None when matplotlib is not installed."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    return plt


def _save(plt, fig, path) -> Path:
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def success_chart(evaluation: dict, path) -> list[Path]:
    """Success rate (Wilson 95 % bars) and recovery time (mean +- std over successes) per terrain of an
    evaluation in the ``evaluation.json`` schema (``EvalResult.to_json``, any simulator's), with the paper's
    AFR and PPO columns beside the terrains Table III has."""
    plt = _pyplot()
    rows = evaluation.get("rows", [])
    if plt is None or not rows:
        return []
    names = [r["terrain"] for r in rows]
    x = np.arange(len(names))
    paper = [PAPER_TABLE_III.get(n) for n in names]
    has_paper = any(p is not None for p in paper)
    width = 0.27 if has_paper else 0.6
    fig, (ax_s, ax_t) = plt.subplots(2, 1, figsize=(max(6.0, 1.1 * len(names) + 2.0), 7.0), sharex=True)

    def value(v):
        return np.nan if v is None else v

    rate = np.array([r["success_rate"] for r in rows])
    ci = np.array([r["success_rate_wilson95"] for r in rows])
    ours = f"ours ({evaluation.get('variant', '?')}, {rows[0]['episodes']} episodes)"
    ax_s.bar(x, 100 * rate, width, yerr=100 * np.abs(ci.T - rate), capsize=3, label=ours, color="C0")
    mean = np.array([value(r["recovery_time_s"]["mean"]) for r in rows])
    std = np.array([value(r["recovery_time_s"]["std"]) for r in rows])
    ax_t.bar(x, mean, width, yerr=std, capsize=3, color="C0")
    if has_paper:
        for k, (label, color) in enumerate((("paper AFR", "C1"), ("paper PPO", "C2"))):
            s = [100 * (p.afr_success if k == 0 else p.ppo_success) if p else np.nan for p in paper]
            t = [(p.afr_time if k == 0 else p.ppo_time) if p else np.nan for p in paper]
            ax_s.bar(x + (k + 1) * width, s, width, label=label, color=color)
            ax_t.bar(x + (k + 1) * width, t, width, color=color)
    shift = width if has_paper else 0.0
    ax_s.set_ylabel("success rate [%]")
    ax_s.set_ylim(0, 118)
    ax_s.legend(fontsize=8, loc="upper center", ncol=3)
    ax_t.set_ylabel("recovery time [s]")
    ax_t.set_xticks(x + shift, [n.replace("_", "\n") for n in names], fontsize=8)
    fig.suptitle(f"{evaluation.get('robot', '?')}: success and recovery time per terrain "
                 f"(randomization {evaluation.get('randomization', '?')})")
    return [_save(plt, fig, path)]


def has_levels(evaluation: dict) -> bool:
    """Whether some terrain of an ``evaluation.json``-schema evaluation has episodes on two or more levels."""
    return any(sum(v["episodes"] > 0 for v in r.get("levels", [])) > 1 for r in evaluation.get("rows", []))


def level_chart(evaluation: dict, path) -> list[Path]:
    """Success rate per terrain (rows) and difficulty level (columns) of an ``evaluation.json``-schema
    evaluation, each cell annotated with successes / episodes; nothing when no terrain has two levels."""
    plt = _pyplot()
    rows = evaluation.get("rows", [])
    if plt is None or not has_levels(evaluation):
        return []
    num_levels = max(len(r.get("levels", [])) for r in rows)
    rate = np.full((len(rows), num_levels), np.nan)
    fig, ax = plt.subplots(figsize=(1.0 + 0.75 * num_levels, 1.0 + 0.5 * len(rows)))
    for i, r in enumerate(rows):
        for v in r.get("levels", []):
            if v["episodes"]:
                rate[i, v["level"]] = 100.0 * v["successes"] / v["episodes"]
                ax.text(v["level"], i, f"{v['successes']}/{v['episodes']}", ha="center", va="center", fontsize=7)
    image = ax.imshow(rate, vmin=0, vmax=100, cmap="RdYlGn", aspect="auto")
    fig.colorbar(image, ax=ax, label="success rate [%]")
    ax.set_xticks(range(num_levels))
    ax.set_yticks(range(len(rows)), [r["terrain"] for r in rows], fontsize=8)
    ax.set_xlabel("difficulty level")
    ax.set_title(f"{evaluation.get('robot', '?')} ({evaluation.get('variant', '?')}): success by level", fontsize=10)
    return [_save(plt, fig, path)]


def torques_png(torques: np.ndarray, dt: float, robot: str, path) -> list[Path]:
    """Hip, thigh and calf torques of the four legs against time, (T, 12) in policy joint order."""
    plt = _pyplot()
    if plt is None:
        return []
    t = np.arange(len(torques)) * dt
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for j, name in enumerate(("hip", "thigh", "calf")):
        for leg in range(4):
            axes[j].plot(t, torques[:, 3 * leg + j], label=f"leg {leg}")
        axes[j].set_ylabel(f"{name} [N m]")
    axes[0].legend(ncol=4, fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"Joint torques during one recovery ({robot})")
    return [_save(plt, fig, path)]


def read_progress(run) -> tuple[str, dict[str, np.ndarray]]:
    """(label, columns) of a run folder (its progress.csv, its variant from config.json) or a progress.csv.
    Empty cells read as NaN; ``wall_min`` is the cumulative collection + learning time in minutes."""
    p = Path(run)
    csv_path = p / "progress.csv" if p.is_dir() else p
    if not csv_path.is_file():
        raise ValueError(f"{run}: no progress.csv there; give a run folder (runs/<name>) or its progress.csv")
    with open(csv_path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{csv_path}: no iterations logged yet")
    if "iteration" not in rows[0]:
        raise ValueError(f"{csv_path}: not a progress.csv (no iteration column); give a run folder or its progress.csv")

    def num(v):
        try:
            return float(v)
        except (TypeError, ValueError):
            return math.nan

    cols = {k: np.array([num(r.get(k)) for r in rows]) for k in rows[0]}
    step_s = np.nan_to_num(cols.get("collection_s", 0.0)) + np.nan_to_num(cols.get("learning_s", 0.0))
    cols["wall_min"] = np.cumsum(np.broadcast_to(step_s, (len(rows),))) / 60.0
    label = csv_path.parent.name if csv_path.name == "progress.csv" else csv_path.stem
    cfg = csv_path.parent / "config.json"
    if cfg.is_file():
        variant = json.loads(cfg.read_text()).get("network", {}).get("variant")
        if variant:
            label = f"{label} ({variant})"
    return label, cols


#: figure file -> (progress.csv column, y-axis label): the paper's Fig. 2 (reward) and Fig. 3 (target posture),
#: and the curriculum's mean level.
CURVES: dict[str, tuple[str, str]] = {
    "reward.png": ("mean_reward", "mean reward per step"),
    "target_posture.png": ("reward/target_posture", "target posture reward per episode"),
    "terrain_level.png": ("mean_level", "mean terrain level"),
}


def training_curves(runs, out_dir) -> list[Path]:
    """One PNG per entry of ``CURVES``: every run's column against iterations (left) and wall time (right)."""
    data = [read_progress(r) for r in runs]
    plt = _pyplot()
    if plt is None:
        return []
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for fname, (column, ylabel) in CURVES.items():
        fig, (ax_i, ax_w) = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
        for label, cols in data:
            if column not in cols:
                continue
            ax_i.plot(cols["iteration"], cols[column], label=label)
            ax_w.plot(cols["wall_min"], cols[column], label=label)
        ax_i.set_xlabel("iteration")
        ax_w.set_xlabel("training wall time [min]")
        ax_i.set_ylabel(ylabel)
        if ax_i.get_legend_handles_labels()[0]:
            ax_i.legend(fontsize=8)
        paths.append(_save(plt, fig, out / fname))
    return paths


def is_evaluation(path) -> bool:
    """An ``evaluation.json``-schema file, or a folder holding ``evaluation.json`` and no progress.csv."""
    p = Path(path)
    if p.is_dir():
        return (p / "evaluation.json").is_file() and not (p / "progress.csv").is_file()
    return p.suffix == ".json"


def evaluation_charts(paths, out_dir) -> list[Path]:
    """``success_<name>.png`` (``success_chart``) and ``success_by_level_<name>.png`` (``level_chart``, where it
    has levels) per evaluation: name is the file's stem, or its folder's name for a file called evaluation.json."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for path in paths:
        p = Path(path)
        f = p / "evaluation.json" if p.is_dir() else p
        try:
            evaluation = json.loads(f.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"{f}: not a readable evaluation.json ({exc}); give the file `afr-newton evaluate "
                             f"--out DIR` wrote") from None
        if not isinstance(evaluation, dict) or "rows" not in evaluation:
            raise ValueError(f"{f}: no 'rows' in it; give the evaluation.json that `afr-newton evaluate` wrote")
        name = f.parent.name if f.name == "evaluation.json" else f.stem
        written += success_chart(evaluation, out / f"success_{name}.png")
        written += level_chart(evaluation, out / f"success_by_level_{name}.png")
    return written
