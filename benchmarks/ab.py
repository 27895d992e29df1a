"""A/B of training settings, the way RESULTS.md reports them: every arm x seed is an `afr-newton train` run, then
`afr-newton evaluate` of its last checkpoint; the table compares the arms per terrain, per seed and pooled.

Each ``--arm`` is ``name`` (the defaults) or ``name:path=value;path=value`` (any config field, as ``--set``).
Up to ``--jobs`` runs go at once: on the CPU one per core, each with OMP_NUM_THREADS=1; on one GPU 1 (without MPS,
processes on a GPU take turns; two at once there are not measured to be faster). Run it again with the same
arguments to go on after a stop: finished runs and evaluations are kept, a cut-off run resumes from its last
checkpoint (``afr-newton train --resume``). Ctrl-C (or SIGTERM to the process group) makes every run save a
checkpoint and stop.

    python benchmarks/ab.py --out ab/decay --arm defaults --arm dec100:ppo.noise_correlation_decay=100 \\
        --seeds 0 1 --jobs 1 --device cuda --num-envs 4096 --terrain all --iterations 1500 --episodes 200
    python benchmarks/ab.py --out ab/flat --arm defaults --seeds 0 1 2 --jobs 2 --device cpu --num-envs 64 \\
        --terrain flat --iterations 1000 --episodes 64
    python benchmarks/ab.py --out ab/ft --init go1_afr --arm defaults --arm uniform:env.terrain.curriculum=false \\
        --seeds 0 1 --device cuda --num-envs 4096 --terrain all --iterations 300 --episodes 200

It writes ``<out>/<arm>_s<seed>/`` (the run, with ``eval_<iterations>/evaluation.json``), ``<out>/logs/`` (each
command's output) and, after every finished run, ``<out>/ab.md`` and ``<out>/ab.json`` (the table, the
commands, the card, the date).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import shlex
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from afr_newton.config import PAPER_TABLE_III
from afr_newton.evaluate import wilson_interval
from afr_newton.policies import resolve_policy

CLI = [sys.executable, "-m", "afr_newton.cli"]


@dataclass
class Job:
    arm: str
    sets: list[str]
    seed: int
    run_dir: Path
    iterations: int
    status: str = "waiting"  # waiting, training, evaluating, done, failed
    error: str = ""
    seconds: float = 0.0
    commands: list[list[str]] = field(default_factory=list)

    @property
    def name(self) -> str:
        return f"{self.arm}_s{self.seed}"

    @property
    def checkpoint(self) -> Path:
        return self.run_dir / f"model_{self.iterations}.pt"

    @property
    def evaluation(self) -> Path:
        return self.run_dir / f"eval_{self.iterations}" / "evaluation.json"


def parse_arm(text: str) -> tuple[str, list[str]]:
    name, _, sets = text.partition(":")
    if not name or "=" in name or "/" in name or " " in name:
        raise SystemExit(f"--arm {text!r}: write name or name:path=value;path=value (name without '=', '/', ' ')")
    return name, [s.strip() for s in sets.split(";") if s.strip()]


def train_command(args, job: Job) -> list[str]:
    """A new run, or ``--resume`` of one that has checkpoints but not the last."""
    if any(job.run_dir.glob("model_*.pt")):
        return CLI + ["train", "--resume", str(job.run_dir), "--iterations", str(job.iterations), "--no-progress"]
    cmd = CLI + ["train", "--device", args.device, "--num-envs", str(args.num_envs), "--terrain", args.terrain,
                 "--iterations", str(job.iterations), "--seed", str(job.seed), "--variant", args.variant,
                 "--log-dir", str(job.run_dir.parent), "--run-name", job.run_dir.name, "--no-progress"]
    if args.init:
        cmd += ["--init", args.init]
    for s in job.sets:
        cmd += ["--set", s]
    return cmd


def evaluate_command(args, job: Job) -> list[str]:
    return CLI + ["evaluate", str(job.checkpoint), "--terrain", args.terrain, "--episodes", str(args.episodes),
                  "--device", args.device, "--out", str(job.evaluation.parent)]


def last_iteration(run_dir: Path) -> int | None:
    """The last iteration logged in a run's progress.csv (None before the first)."""
    try:
        lines = (run_dir / "progress.csv").read_text().splitlines()
    except OSError:
        return None
    if len(lines) < 2:
        return None
    try:
        return int(lines[-1].split(",", 1)[0])
    except ValueError:
        return None


def run_job(args, job: Job, log_dir: Path, stopping: threading.Event) -> Job:
    t0 = time.perf_counter()
    env = dict(os.environ)
    if args.device == "cpu":
        env.setdefault("OMP_NUM_THREADS", "1")
    steps = []
    if not job.checkpoint.exists():
        steps.append(("training", train_command(args, job)))
    if not job.evaluation.exists():
        steps.append(("evaluating", evaluate_command(args, job)))
    with open(log_dir / f"{job.name}.log", "a") as log:
        for status, cmd in steps:
            if stopping.is_set():
                job.status, job.error = "failed", f"stopped before {status}"
                return job
            job.status = status
            job.commands.append(cmd)
            log.write(f"\n$ {shlex.join(cmd)}\n")
            log.flush()
            try:
                rc = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, env=env).returncode
            except OSError as exc:
                job.status, job.error = "failed", f"{status} could not start: {exc}"
                break
            if rc != 0:
                job.status, job.error = "failed", f"{status} exited with {rc}; see logs/{job.name}.log"
                break
            if status == "training" and not job.checkpoint.exists():  # stopped early, its checkpoint saved
                job.status = "failed"
                job.error = f"training stopped at iteration {last_iteration(job.run_dir)}; run again to go on"
                break
        else:
            job.status = "done"
    job.seconds += time.perf_counter() - t0
    return job


# --------------------------------------------------------------------------------------------------
# The table
# --------------------------------------------------------------------------------------------------

def summarize(evaluations: dict[str, dict[int, dict]]) -> dict:
    """{arm: {seed: evaluation.json}} -> per arm: per seed and pooled successes / episodes per terrain, the
    mean recovery time over successes and the median stance height over terrains."""
    out = {}
    for arm, by_seed in evaluations.items():
        terrains = []
        for ev in by_seed.values():
            terrains += [r["terrain"] for r in ev["rows"] if r["terrain"] not in terrains]
        seeds = {}
        pooled = {t: [0, 0] for t in terrains}
        for seed, ev in sorted(by_seed.items()):
            rows = {r["terrain"]: r for r in ev["rows"]}
            times = [(r["successes"], r["recovery_time_s"]["mean"]) for r in ev["rows"]
                     if r["recovery_time_s"]["mean"] is not None]
            heights = [r["stance_height_fraction"] for r in ev["rows"] if r["stance_height_fraction"] is not None]
            n_success = sum(n for n, _ in times)
            seeds[seed] = {
                "terrains": {t: [rows[t]["successes"], rows[t]["episodes"]] for t in terrains if t in rows},
                "recovery_time_s": sum(n * t for n, t in times) / n_success if n_success else None,
                "stance_height_fraction": sorted(heights)[len(heights) // 2] if heights else None,
            }
            for t in terrains:
                if t in rows:
                    pooled[t][0] += rows[t]["successes"]
                    pooled[t][1] += rows[t]["episodes"]
        out[arm] = {"seeds": seeds, "pooled": pooled}
    return out


def _cell(successes: int, episodes: int, interval: bool = False) -> str:
    if not episodes:
        return "-"
    text = f"{100 * successes / episodes:.0f}"
    if interval:
        lo, hi = wilson_interval(successes, episodes)
        text += f" ({100 * lo:.0f}-{100 * hi:.0f})"
    return text


def table(summary: dict, paper: dict | None = None) -> str:
    """Markdown: success [%] per terrain for each arm and seed, each arm pooled over its seeds (Wilson 95 %),
    and the paper's Table III where it has the terrain."""
    terrains = []
    for arm in summary.values():
        terrains += [t for t in arm["pooled"] if t not in terrains]
    head = "| arm | seed | " + " | ".join(terrains) + " | all | recovery time [s] | stance height |"
    lines = [head, "|---|---|" + "---|" * (len(terrains) + 3)]
    for arm, s in summary.items():
        for seed, row in s["seeds"].items():
            cells = [_cell(*row["terrains"].get(t, (0, 0))) for t in terrains]
            total = [sum(v[i] for v in row["terrains"].values()) for i in (0, 1)]
            rt, sh = row["recovery_time_s"], row["stance_height_fraction"]
            lines.append(f"| {arm} | {seed} | " + " | ".join(cells) + f" | {_cell(*total)} | "
                         f"{'-' if rt is None else f'{rt:.2f}'} | {'-' if sh is None else f'{sh:.2f}'} |")
        if len(s["seeds"]) > 1:
            cells = [_cell(*s["pooled"][t], interval=True) for t in terrains]
            total = [sum(v[i] for v in s["pooled"].values()) for i in (0, 1)]
            lines.append(f"| **{arm}** | pooled | " + " | ".join(cells) + f" | {_cell(*total, interval=True)} | | |")
    if paper and any(t in paper for t in terrains):
        for label, key in (("paper PPO", "ppo_success"), ("paper AFR", "afr_success")):
            cells = [f"{100 * getattr(paper[t], key):.0f}" if t in paper else "-" for t in terrains]
            lines.append(f"| {label} | | " + " | ".join(cells) + " | | | |")
    return "\n".join(lines)


def card(device: str) -> str:
    if device.startswith("cuda"):
        try:
            import torch

            return torch.cuda.get_device_name(0)
        except Exception as exc:
            return f"cuda ({exc.__class__.__name__})"
    model = platform.processor() or platform.machine()
    try:
        model = next(line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                     if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"CPU, {os.cpu_count()} cores ({model})"


def write_summary(args, jobs: list[Job], out: Path, started: str, device_card: str) -> None:
    evaluations: dict[str, dict[int, dict]] = {}
    for job in jobs:
        if job.evaluation.exists():
            evaluations.setdefault(job.arm, {})[job.seed] = json.loads(job.evaluation.read_text())
    summary = summarize(evaluations)
    runs = [{"run": job.name, "arm": job.arm, "sets": job.sets, "seed": job.seed, "status": job.status,
             "error": job.error, "seconds": round(job.seconds, 1), "commands": [shlex.join(c) for c in job.commands]}
            for job in jobs]
    data = {"started": started, "card": device_card, "command": shlex.join([sys.executable] + sys.argv),
            "args": {k: v for k, v in vars(args).items() if k != "arm"}, "arms": {job.arm: job.sets for job in jobs},
            "runs": runs, "summary": summary}
    (out / "ab.json").write_text(json.dumps(data, indent=2, allow_nan=False))
    start = f" from {args.init}'s weights" if args.init else ""
    lines = [f"A/B started {started} on {device_card}: {args.variant}{start}, {args.num_envs} worlds, "
             f"terrain {args.terrain}, {args.iterations} iterations, seeds {' '.join(map(str, args.seeds))}; "
             "`afr-newton evaluate "
             f"<run>/model_{args.iterations}.pt --terrain {args.terrain} --episodes {args.episodes}`",
             "", f"`{data['command']}`", "", "success [%] (Wilson 95 % where pooled)", "",
             table(summary, PAPER_TABLE_III) if summary else "(no run has finished its evaluation yet)", "",
             "| arm | changes |", "|---|---|"]
    lines += [f"| {name} | {'; '.join(f'`{s}`' for s in sets) or 'the defaults'} |"
              for name, sets in data["arms"].items()]
    failed = [job for job in jobs if job.status == "failed"]
    if failed:
        lines += ["", "not finished: " + ", ".join(f"{job.name} ({job.error})" for job in failed)]
    (out / "ab.md").write_text("\n".join(lines) + "\n")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--arm", action="append", required=True, help="name or name:path=value;path=value")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    p.add_argument("--jobs", type=int, default=None, help="runs at once (default: 2 on the CPU, 1 on a GPU)")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--terrain", default="flat", help="as `afr-newton train --terrain`")
    p.add_argument("--variant", default="afr", choices=["afr", "afr_raw", "ppo"])
    p.add_argument("--iterations", type=int, default=1000)
    p.add_argument("--init", default=None, metavar="POLICY",
                   help="every run starts from this policy's weights (`afr-newton train --init`): a fine-tune A/B")
    p.add_argument("--episodes", type=int, default=64, help="evaluation episodes per terrain")
    p.add_argument("--status-every", type=float, default=60.0, help="seconds between progress lines")
    p.add_argument("--out", required=True, help="folder for the runs, the logs and ab.md / ab.json")
    args = p.parse_args(argv)
    if args.jobs is None:
        args.jobs = 1 if args.device.startswith("cuda") else 2
    arms = [parse_arm(text) for text in args.arm]
    names = [name for name, _ in arms]
    if len(set(names)) != len(names):
        raise SystemExit(f"--arm names must differ, got {', '.join(names)}")
    if args.jobs < 1 or args.iterations < 1 or args.episodes < 1:
        raise SystemExit("--jobs, --iterations and --episodes must be >= 1")
    if args.init:
        try:
            args.init = str(resolve_policy(args.init))  # before any run starts; every run reads this file
        except ValueError as exc:
            raise SystemExit(f"--init: {exc}") from None
    out = Path(args.out)
    (out / "logs").mkdir(parents=True, exist_ok=True)
    jobs = [Job(name, sets, seed, out / f"{name}_s{seed}", args.iterations) for name, sets in arms
            for seed in args.seeds]
    started = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    device_card = card(args.device)
    print(f"{len(jobs)} runs, {args.jobs} at a time, on {device_card}; logs in {out / 'logs'}", flush=True)
    stopping = threading.Event()
    lock = threading.Lock()

    def stop(signum, frame) -> None:  # the runs got the same signal (one process group): they save and stop
        if not stopping.is_set():
            print(f"ab: {signal.Signals(signum).name}: every run saves a checkpoint and stops; run the same "
                  "command again to go on", flush=True)
        stopping.set()

    # explicit handlers: a shell starts background jobs with SIGINT ignored, and Python then raises no
    # KeyboardInterrupt
    previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}

    def finished(future) -> None:
        job = future.result()
        with lock:
            print(f"{job.name}: {job.status} after {job.seconds / 60:.1f} min {job.error}".rstrip(), flush=True)
            write_summary(args, jobs, out, started, device_card)

    with ThreadPoolExecutor(args.jobs) as pool:
        futures = [pool.submit(run_job, args, job, out / "logs", stopping) for job in jobs]
        for future in futures:
            future.add_done_callback(finished)
        try:
            last = time.monotonic()
            while not all(f.done() for f in futures):
                time.sleep(1.0)
                if time.monotonic() - last >= args.status_every:
                    last = time.monotonic()
                    running = [f"{j.name} {j.status} it {last_iteration(j.run_dir) or 0}/{j.iterations}"
                               for j in jobs if j.status in ("training", "evaluating")]
                    if running:
                        print(time.strftime("%H:%M:%S ") + "; ".join(running), flush=True)
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
    write_summary(args, jobs, out, started, device_card)
    print((out / "ab.md").read_text())
    return 0 if all(job.status == "done" for job in jobs) else 1


if __name__ == "__main__":
    sys.exit(main())
