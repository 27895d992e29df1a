"""The ``afr-newton`` command line: train, evaluate (play), view, export, plot, terrain.

    afr-newton train --robot go1 --terrain all --variant afr --num-envs 4096 --iterations 1500 --device cuda
    afr-newton train --resume runs/go1_afr_all_s0            # continue where it stopped
    afr-newton evaluate runs/.../model_1500.pt --terrain all --episodes 50
    afr-newton view runs/.../model_1500.pt --terrain stairs      # viser viewer on http://127.0.0.1:8080
    afr-newton export runs/.../model_1500.pt --out exported/
    afr-newton plot runs/go1_afr_all_s0 runs/go1_ppo_all_s0 eval/ --out plots/   # curves (Figs. 2, 3), Table III
    afr-newton terrain --out terrain_out/
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import shlex
import signal
import sys
from pathlib import Path

from . import quiet_warp


class StopRequest:
    """Ctrl-C (SIGINT) or SIGTERM during training: the first one lets the current iteration finish, then
    training saves a checkpoint of it and ends (``OnPolicyRunner.learn(stop=...)``); a second one aborts
    at once. Call it to ask whether a stop was requested."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.requested = False
        self._previous = {}

    def __call__(self) -> bool:
        return self.requested

    def __enter__(self):
        self._previous = {s: signal.signal(s, self._handle) for s in self.SIGNALS}
        return self

    def __exit__(self, *exc):
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        return False

    def _handle(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        print(f"\nafr-newton: {signal.Signals(signum).name}: saving a checkpoint after this iteration "
              "(send it again to abort without saving)", file=sys.stderr, flush=True)


def _device_default() -> str:
    import warp as wp

    return "cuda" if wp.is_cuda_available() else "cpu"


# Warp modules that every training run loads and that take the longest to compile (MuJoCo Warp's forward
# pass, Newton's collision pipeline); their names come with the pinned Newton and MuJoCo Warp.
FIRST_RUN_MODULES = ("mujoco_warp._src.forward", "newton._src.sim.collide")
# Measured on fresh machines: ~2 min on the 2-core CPU, 3-4.5 min on an H100 or H200 (16 host cores).
COMPILING = "compiling kernels (first run only: a few minutes)"


def kernel_cache_cold(device: str) -> bool:
    """True when Warp's kernel cache (``wp.config.kernel_cache_dir``, one folder per module and hash)
    holds no code of ``FIRST_RUN_MODULES`` compiled for ``device``'s kind (CPU or CUDA): the first run on
    a machine, where building the env and its first steps compile kernels for a few minutes. A look at
    folder names, without importing the modules."""
    import warp as wp

    wp.init()
    is_cpu = wp.get_device(device).is_cpu
    root = Path(wp.config.kernel_cache_dir)

    def compiled(f: Path) -> bool:
        return f.suffix == ".o" if is_cpu else (".sm" in f.name and f.suffix in (".cubin", ".ptx"))

    return not all(any(compiled(f) for d in root.glob(f"wp_{name}_*") if d.is_dir() for f in d.iterdir())
                   for name in FIRST_RUN_MODULES)


def _quoted(path) -> str:
    return shlex.quote(str(path))


def _longer(iteration: int) -> int:
    """An example --iterations that trains a finished run further: twice as long."""
    return max(2 * iteration, iteration + 1)


def next_steps(run_dir: Path, checkpoint: Path | None, cfg, iteration: int) -> list[str]:
    """What to run after training: the checkpoint, then evaluate / view / export / train further with the
    actual paths, and TensorBoard only when the run wrote event files."""
    if checkpoint is None:
        return [f"run folder: {run_dir} (no checkpoint saved)"]
    ckpt = _quoted(checkpoint)
    types = tuple(cfg.env.terrain.types)
    terrain = "" if types == ("all",) else f" --terrain {','.join(types)}"
    commands = [
        (f"afr-newton evaluate {ckpt}{terrain}", "success rate and recovery time"),
        (f"afr-newton view {ckpt}{terrain}", "watch it in the browser"),
        (f"afr-newton export {ckpt} --out {_quoted(run_dir / 'exported')}", "TorchScript + ONNX + policy.json"),
    ]
    if iteration < cfg.iterations:  # stopped early
        commands.append((f"afr-newton train --resume {_quoted(run_dir)}", f"go on to iteration {cfg.iterations}"))
    else:
        commands.append((f"afr-newton train --resume {_quoted(run_dir)} --iterations {_longer(iteration)}",
                         "train further (--iterations is the new total)"))
    if any(run_dir.glob("events.out.tfevents.*")):
        commands.append((f"tensorboard --logdir {_quoted(run_dir)}", "the training curves"))
    return [f"run folder: {run_dir}", f"checkpoint: {checkpoint}", "next:",
            *(f"  {c}  # {why}" for c, why in commands)]


def _check_runnable(cfg, device_flag: str | None) -> None:
    """What building the env would reject only after seconds of imports and model building."""
    import warp as wp

    from .robots import get_robot
    from .terrain import resolve_types

    get_robot(cfg.env.robot)  # a ValueError lists the known robots
    resolve_types(cfg.env.terrain.types)  # ... and the terrain names
    if cfg.env.device.startswith("cuda") and not wp.is_cuda_available():
        raise ValueError(f"--device {device_flag or cfg.env.device}: this machine has no CUDA GPU (or no NVIDIA "
                         "driver); use --device cpu")


def _terrain_types(arg: str) -> tuple[str, ...]:
    return tuple(t.strip() for t in arg.split(",") if t.strip())


# train's flags that set up a new run, and how a resumed run changes the same thing (None: it cannot)
_NEW_RUN_FLAGS = {"robot": None, "variant": None, "terrain": "env.terrain.types", "num_envs": "env.num_envs",
                  "seed": "env.seed", "randomization": "env.randomization.FIELD",
                  "steps_per_env": "ppo.num_steps_per_env", "log_dir": None, "run_name": None}


def _check_new_run_flags(args) -> None:
    """A resumed run takes its setup from the checkpoint: a new-run flag given with --resume is an error that says
    what to do, not a value silently ignored."""
    defaults = build_parser().parse_args(["train"])
    for name, path in _NEW_RUN_FLAGS.items():
        if getattr(args, name) != getattr(defaults, name):
            flag = "--" + name.replace("_", "-")
            fix = (f"change it with --set {path}=VALUE" if path else
                   "it is the checkpoint's; start a new run to change it" if name not in ("log_dir", "run_name") else
                   "a resumed run writes next to its checkpoint; copy the checkpoint to a new folder to fork it")
            raise ValueError(f"{flag} sets up a new run and is not read with --resume: {fix}")


def cmd_train(args) -> int:
    from . import distributed
    from .checkpoint import latest_checkpoint, load_checkpoint
    from .config import TrainCfg, apply_override, randomization_preset, train_cfg_from_dict

    resume_path, done, init_path = None, 0, None
    if args.init:
        if args.resume:
            raise ValueError("--init starts a new run from a policy's weights and --resume continues a run: give one")
        from .policies import resolve_policy

        init_path = resolve_policy(args.init)
    if args.resume:
        _check_new_run_flags(args)
        p = Path(args.resume)
        resume_path = latest_checkpoint(p) if p.is_dir() else p
        if resume_path is None:
            raise SystemExit(f"--resume {p}: no model_*.pt in that folder")
        data = load_checkpoint(resume_path)
        saved_cfg, done = train_cfg_from_dict(data["config"]), int(data["iteration"])
        cfg = copy.deepcopy(saved_cfg)  # the overrides below change cfg; saved_cfg stays the checkpoint's
        del data
        run_dir = resume_path.parent
        if args.iterations is not None:
            cfg.iterations = args.iterations
    else:
        cfg = TrainCfg()
        cfg.env.robot = args.robot
        cfg.env.num_envs = args.num_envs
        cfg.env.seed = args.seed
        cfg.env.terrain = dataclasses.replace(cfg.env.terrain, types=_terrain_types(args.terrain))
        cfg.env.randomization = randomization_preset(args.randomization)
        cfg.network = dataclasses.replace(cfg.network, variant=args.variant)
        if args.steps_per_env:
            cfg.ppo.num_steps_per_env = args.steps_per_env
        cfg.iterations = args.iterations if args.iterations is not None else 1500
        name = args.run_name or f"{args.robot}_{args.variant}_{args.terrain.replace(',', '+')}_s{args.seed}"
        run_dir = Path(args.log_dir) / name
    if args.save_interval is not None:  # a new run's or a resumed one's
        cfg.save_interval = args.save_interval
    for assignment in args.set or ():
        apply_override(cfg, assignment)  # a ValueError names the fields that exist
    dist_info = distributed.from_environment()
    device = args.device or _device_default()
    if device.startswith("cuda"):
        device = f"cuda:{dist_info.local_rank}" if dist_info.enabled else ("cuda:0" if device == "cuda" else device)
    cfg.env.device = device
    # the arguments and the config first: a bad one is reported as itself, not as "the run exists"
    cfg.validate()
    _check_runnable(cfg, args.device)
    if init_path is not None:  # before the env is built: a policy that does not fit fails at once
        from .runner import check_init_compatible

        init_data = load_checkpoint(init_path)
        check_init_compatible(train_cfg_from_dict(init_data["config"]), cfg, init_path)
    lead = dist_info.rank == 0
    if resume_path is not None and done >= cfg.iterations:
        if lead:
            state = (f"is complete ({done} iterations)" if done == cfg.iterations
                     else f"has trained {done} iterations, past --iterations {cfg.iterations}")
            print(f"{run_dir} {state}: nothing to train. To train it further, give --iterations the new "
                  f"total: afr-newton train --resume {_quoted(run_dir)} --iterations {_longer(done)}")
        return 0
    if resume_path is None:
        existing = latest_checkpoint(run_dir)
        if existing is not None:  # a new run would overwrite its checkpoints and log
            raise ValueError(f"{run_dir} already holds a run ({existing.name}): continue it with "
                             f"`afr-newton train --resume {run_dir}`, or start another with --run-name NAME")
    if lead and kernel_cache_cold(device):
        print(COMPILING, flush=True)
    import torch

    from .env import FallRecoveryEnv
    from .logger import TrainLogger
    from .runner import OnPolicyRunner, env_state_fits

    distributed.init(dist_info, device)
    env_cfg = dataclasses.replace(cfg.env, seed=cfg.env.seed + dist_info.rank)  # each rank its own worlds
    env = FallRecoveryEnv(env_cfg)
    runner = OnPolicyRunner(env, cfg, log_dir=run_dir, **distributed.hooks(dist_info))
    if resume_path is not None:
        same_env = env_state_fits(saved_cfg, cfg)
        runner.load(resume_path, load_env=same_env)
        print(f"resumed from {resume_path} at iteration {runner.iteration}" + ("" if same_env else
              " (weights and optimizer only: the worlds or terrain differ from the checkpoint's, so its worlds start "
              "afresh from this run's seed)"))
    else:
        if init_path is not None:
            runner.init_weights(init_data["model"], init_path)
            if lead:
                print(f"weights from {init_path}; a new run from iteration 0 (its own optimizer, worlds and "
                      "schedules)")
        if cfg.init_at_random_ep_len:
            env.randomize_episode_steps(seed=env_cfg.seed)
    if lead:
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "config.json").write_text(json.dumps(dataclasses.asdict(cfg), indent=2, default=str))
    remaining = max(cfg.iterations - runner.iteration, 0)
    logger = (TrainLogger(run_dir, total=cfg.iterations, start=runner.iteration, progress=not args.no_progress)
              if lead else None)
    try:
        with StopRequest() as stop:
            runner.learn(remaining, logger=logger, stop=stop)
    finally:
        if logger is not None:
            logger.close()
    if stop.requested and lead:
        print(f"stopped at iteration {runner.iteration}; continue with: afr-newton train --resume {run_dir}")
    if remaining == 0 and runner.iteration == 0:
        runner.save(run_dir / "model_0.pt")
    if lead:
        print("\n".join(next_steps(run_dir, latest_checkpoint(run_dir), cfg, runner.iteration)))
    del torch
    return 0


POLICY_HELP = ("a model_*.pt, a run folder (its latest checkpoint), an export folder, or a shipped policy's name "
               "(assets/policies/, e.g. go1_flat)")


def cmd_evaluate(args) -> int:
    from .evaluate import evaluate_checkpoint

    device = args.device or _device_default()
    result = evaluate_checkpoint(
        args.policy, terrains=_terrain_types(args.terrain), episodes=args.episodes, robot=args.robot,
        device="cuda:0" if device == "cuda" else device, seed=args.seed, randomization=args.randomization,
        out_dir=args.out, overrides=args.set or (),
    )
    print(result.table())
    return 0


def cmd_export(args) -> int:
    from .export import export_policy

    paths = export_policy(args.policy, args.out, onnx=not args.no_onnx)
    for p in paths:
        print(p)
    return 0


def cmd_plot(args) -> int:
    from .plots import evaluation_charts, is_evaluation, training_curves

    kinds = [is_evaluation(p) for p in args.runs]
    evaluations = [p for p, ev in zip(args.runs, kinds, strict=True) if ev]
    runs = [p for p, ev in zip(args.runs, kinds, strict=True) if not ev]
    paths = (training_curves(runs, args.out) if runs else []) + evaluation_charts(evaluations, args.out)
    if not paths:
        print("afr-newton: error: plotting needs matplotlib; pip install -e '.[plots]'", file=sys.stderr)
        return 2
    for p in paths:
        print(p)
    return 0


def cmd_view(args) -> int:
    from .viewer import view

    device = args.device or _device_default()
    n = view(args.policy, terrain=_terrain_types(args.terrain), num_envs=args.num_envs, robot=args.robot,
             device="cuda:0" if device == "cuda" else device, host=args.host, port=args.port, steps=args.steps,
             record=args.record, realtime=not args.fast)
    print(f"showed {n} steps")
    return 0


def cmd_terrain(args) -> int:
    from .config import TerrainCfg
    from .terrain import TerrainGrid, export_grid, overview_png

    cfg = TerrainCfg(types=_terrain_types(args.terrain), num_levels=args.levels, tile_size=args.tile_size,
                     seed=args.seed)
    grid = TerrainGrid.build(cfg)
    out = Path(args.out)
    paths = export_grid(grid, out, formats=tuple(args.formats.split(",")))
    paths += overview_png(grid, out / "overview.png")
    print(grid.summary())
    for p in paths:
        print(p)
    return 0


def build_parser() -> argparse.ArgumentParser:
    from .config import TrainCfg  # standard library only: cheap at start-up

    p = argparse.ArgumentParser(prog="afr-newton", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="train a fall-recovery policy")
    t.add_argument("--robot", default="go1")
    t.add_argument("--terrain", default="all", help="'all', 'flat' or comma-separated terrain names")
    t.add_argument("--variant", default="afr", choices=["afr", "afr_raw", "ppo"])
    t.add_argument("--num-envs", type=int, default=None)
    t.add_argument("--iterations", type=int, default=None)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--device", default=None, help="cuda or cpu (default: cuda if available)")
    t.add_argument("--randomization", default="payload", choices=["table2", "payload", "none"],
                   help="payload (default): nominal link masses; table2: every row of the paper's Table II")
    t.add_argument("--steps-per-env", type=int, default=None)
    t.add_argument("--save-interval", type=int, default=None,
                   help=f"iterations between checkpoints (default {TrainCfg.save_interval})")
    t.add_argument("--log-dir", default="runs")
    t.add_argument("--run-name", default="")
    t.add_argument("--resume", default=None, help="a run folder or a model_*.pt to continue from")
    t.add_argument("--init", default=None, metavar="POLICY",
                   help="start a new run from a policy's network weights (fine-tuning): " + POLICY_HELP)
    t.add_argument("--no-progress", action="store_true")
    t.add_argument("--set", action="append", metavar="PATH=VALUE",
                   help="override any config field, e.g. --set env.reward_params.upright_epsilon=0.5 "
                        "--set ppo.learning_rate=3e-4 (repeatable)")
    t.add_argument("--distributed", action="store_true",
                   help="data-parallel over torchrun's processes (also implied when WORLD_SIZE > 1)")
    t.set_defaults(func=cmd_train)

    e = sub.add_parser("evaluate", aliases=["play"], help="success rate and recovery time per terrain (Table III)")
    e.add_argument("policy", metavar="POLICY", help=POLICY_HELP)
    e.add_argument("--terrain", default="all")
    e.add_argument("--episodes", type=int, default=50)
    e.add_argument("--robot", default=None, help="zero-shot transfer: evaluate on another robot")
    e.add_argument("--randomization", default="payload", choices=["table2", "payload", "none"])
    e.add_argument("--device", default=None)
    e.add_argument("--seed", type=int, default=1000)
    e.add_argument("--out", default=None, help="folder for the JSON table and plots")
    e.add_argument("--set", action="append", metavar="PATH=VALUE",
                   help="change the evaluation env, e.g. --set env.terrain.feature_height=0.2 (repeatable; "
                        "recorded in evaluation.json as env_overrides)")
    e.set_defaults(func=cmd_evaluate)

    v = sub.add_parser("view", help="watch the policy recover in a viser web viewer")
    v.add_argument("policy", metavar="POLICY", help=POLICY_HELP)
    v.add_argument("--terrain", default="all")
    v.add_argument("--num-envs", type=int, default=16)
    v.add_argument("--robot", default=None)
    v.add_argument("--device", default=None)
    v.add_argument("--host", default="127.0.0.1", help="bind address (default local only)")
    v.add_argument("--port", type=int, default=8080)
    v.add_argument("--steps", type=int, default=None, help="stop after this many policy steps")
    v.add_argument("--record", default=None, help="save a .viser recording")
    v.add_argument("--fast", action="store_true", help="do not slow down to real time")
    v.set_defaults(func=cmd_view)

    x = sub.add_parser("export", help="TorchScript + ONNX + JSON deployment spec")
    x.add_argument("policy", metavar="POLICY", help=POLICY_HELP)
    x.add_argument("--out", required=True)
    x.add_argument("--no-onnx", action="store_true")
    x.set_defaults(func=cmd_export)

    pl = sub.add_parser("plot", help="PNGs: training curves of runs (reward, target posture, terrain level) and "
                                     "evaluations beside the paper's Table III and by level")
    pl.add_argument("runs", nargs="+", metavar="RUN_OR_EVALUATION",
                    help="run folders (runs/<name>) or their progress.csv; evaluation.json files or their folders")
    pl.add_argument("--out", default="plots", help="folder for the PNGs (default plots/)")
    pl.set_defaults(func=cmd_plot)

    g = sub.add_parser("terrain", help="export the terrain grid (OBJ/PLY) and a PNG overview")
    g.add_argument("--out", required=True)
    g.add_argument("--terrain", default="all")
    g.add_argument("--levels", type=int, default=10)
    g.add_argument("--tile-size", type=float, default=4.0)
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--formats", default="obj,ply")
    g.set_defaults(func=cmd_terrain)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    quiet_warp()
    if args.command == "train" and args.num_envs is None and not args.resume:
        args.num_envs = 4096 if _device_default() == "cuda" else 32
    if args.command == "train" and args.iterations is None and not args.resume:
        args.iterations = 1500 if _device_default() == "cuda" else 20
    try:
        return args.func(args)
    except (ValueError, RuntimeError) as exc:
        if type(exc).__name__ in ("CheckpointError", "ValueError"):
            print(f"afr-newton: error: {exc}", file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":
    sys.exit(main())
