"""Throughput benchmark: raw physics vs the env vs end-to-end training, on one device.

For each terrain and world count, back to back on the same card:
  (a) raw physics: the same model, terrain and supine starts; PD + CollisionPipeline + SolverMuJoCo only,
      replaying the action sequence recorded in (b) so the contact load matches (the ceiling);
  (b) the env: ``step()`` with random actions (physics + observation, reward, termination, reset,
      randomization and height-map kernels), CUDA-graph captured, with the episode counters spread as
      training starts them (``init_at_random_ep_len``), so that about num_envs / 350 worlds reset per step;
  (c) training: rollout + PPO update (24 steps per env), in env-steps per second of wall time.
Prints a table with each figure, b/a, c/a, the device memory in use at the peak, and the card's name.

    python benchmarks/throughput.py --num-envs 4096 8192 --terrain flat all
    python benchmarks/throughput.py --device cpu --num-envs 64 --terrain flat --steps 20 --train-iters 1
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import platform
import subprocess
import sys
import tempfile
import time

import torch
import warp as wp

from afr_newton import quiet_warp

quiet_warp()

from afr_newton.config import TrainCfg, apply_override  # noqa: E402
from afr_newton.env import FallRecoveryEnv  # noqa: E402
from afr_newton.runner import OnPolicyRunner  # noqa: E402


def card_name(device: str) -> str:
    if device.startswith("cuda"):
        return torch.cuda.get_device_name(0)
    return f"CPU ({platform.processor() or platform.machine()}, {os.cpu_count()} cores)"


def used_memory_gb(device: str) -> float:
    """Device memory in use by everything (driver context, Warp's pool, torch's cache) [GiB]."""
    if not device.startswith("cuda"):
        return float("nan")
    free, total = torch.cuda.mem_get_info()
    return (total - free) / 2**30


def allocated_peak_gb(device: str) -> float:
    """Peak of the memory our process allocated: Warp's pool high-water mark + torch's [GiB]."""
    if not device.startswith("cuda"):
        return float("nan")
    return (wp.get_mempool_used_mem_high(device) + torch.cuda.max_memory_allocated()) / 2**30


def phase(message: str) -> None:
    """Each figure as soon as it is measured (stderr), so a call cut short still shows what it had."""
    print(f"[{time.strftime('%H:%M:%S')}] {message}", file=sys.stderr, flush=True)


def sync(device: str) -> None:
    wp.synchronize_device(device)
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def warm_graphs(env, actions) -> None:
    """Step until the env has compiled and recorded every CUDA graph variant it uses (with and without
    new rigid-body draws), so that no capture happens inside a timed loop."""
    want = 2 if env.cfg.randomization.rigid_body_interval > 1 else 1
    k = 0
    env.step(actions[0])
    while env._use_graph and len(env._graphs) < want and k < 50 * env.cfg.randomization.rigid_body_interval:
        k += 1
        env.step(actions[k % len(actions)])


def time_env(env, actions, device) -> float:
    env.reset()
    env.randomize_episode_steps()  # steady state: about num_envs / 350 worlds reset on every step
    sync(device)
    t0 = time.perf_counter()
    for a in actions:
        env.step(a)
    sync(device)
    return time.perf_counter() - t0


def profile_stages(env, actions, device) -> dict:
    """Seconds per policy step spent in each stage, measured without the CUDA graph by synchronising
    around Newton's collision, MuJoCo's step and the reset path (the rest is our kernels)."""
    sc = env.scene
    spent = {"collide": 0.0, "solver": 0.0, "notify_model_changed": 0.0, "reset_path": 0.0}
    originals = {}

    def timed(obj, name, key):
        fn = getattr(obj, name)
        originals[(obj, name)] = fn

        def wrapper(*a, **k):
            sync(device)
            t = time.perf_counter()
            out = fn(*a, **k)
            sync(device)
            spent[key] += time.perf_counter() - t
            return out

        setattr(obj, name, wrapper)

    timed(sc.pipeline, "collide", "collide")
    timed(sc.solver, "step", "solver")
    timed(sc.solver, "notify_model_changed", "notify_model_changed")
    timed(env, "_reset_done_worlds", "reset_path")
    env.reset()
    env.randomize_episode_steps()
    sync(device)
    spent.update({k: 0.0 for k in spent})  # count the steps only, not the reset before them
    use_graph, env._use_graph = env._use_graph, False  # env.step() without its graph
    t0 = time.perf_counter()
    for a in actions:
        env.step(a)
    sync(device)
    total = time.perf_counter() - t0
    env._use_graph = use_graph
    for (obj, name) in originals:
        delattr(obj, name)  # the wrappers were instance attributes: the class methods show through again
    steps = len(actions)
    out = {k: v / steps for k, v in spent.items()}
    out["total"] = total / steps
    out["our_kernels"] = out["total"] - out["collide"] - out["solver"] - out["reset_path"]
    return out


def bench_one(terrain: str, n: int, device: str, steps: int, train_iters: int, ablate_notify: bool = False,
              profile: bool = False, collision: str | None = None, overrides: tuple[str, ...] = ()) -> dict:
    cfg = TrainCfg()
    for assignment in overrides:
        apply_override(cfg, assignment)
    cfg.env.num_envs = n
    cfg.env.device = device
    cfg.env.terrain = dataclasses.replace(cfg.env.terrain, types=(terrain,))  # keeps --set env.terrain.*
    if collision is not None:
        cfg.env.terrain.collision = collision
    t0 = time.perf_counter()
    env = FallRecoveryEnv(cfg.env)
    build_s = time.perf_counter() - t0
    phase(f"{terrain} x {n}: built in {build_s:.1f} s")
    g = torch.Generator(device=env.torch_device).manual_seed(0)
    actions = [torch.randn(n, 12, generator=g, device=env.torch_device) for _ in range(steps)]
    # (b) env.step, after a warm-up that compiles and captures the graph
    warm_graphs(env, actions)
    sync(device)
    env_s = time_env(env, actions, device)
    mem_env = used_memory_gb(device)
    phase(f"{terrain} x {n}: (b) env {n * steps / env_s:,.0f} env-steps/s")
    health = env.check_health(raise_on_overflow=False)

    # (a) raw physics on the same model and starts, replaying the same actions; with per-world terrain
    # zones it refreshes them as the env does (the terrain the robots collide with must follow them)
    def physics_step():
        env._physics()
        if env.scene.zones is not None:
            env._gather()
            env._refresh_collision_zones()

    env.reset()
    sync(device)
    graph = None
    if env._use_graph:
        wp.copy(env.actions, wp.from_torch(actions[0]))
        with wp.ScopedDevice(env.device):
            physics_step()  # warm-up
            with wp.ScopedCapture(device=device) as cap:
                physics_step()
        graph = cap.graph
        env.reset()
    sync(device)
    t0 = time.perf_counter()
    for a in actions:
        env.actions_in_t.copy_(a)
        wp.copy(env.actions, env.actions_in)
        if graph is not None:
            wp.capture_launch(graph)
        else:
            with wp.ScopedDevice(env.device):
                physics_step()
    sync(device)
    phys_s = time.perf_counter() - t0
    phase(f"{terrain} x {n}: (a) physics {n * steps / phys_s:,.0f} env-steps/s")

    no_notify_s = float("nan")
    if ablate_notify:  # profile aid: the env step without re-deriving MuJoCo's mass-dependent constants
        env.scene.solver.notify_model_changed = lambda flags: None
        env._graphs.clear()
        warm_graphs(env, actions)
        no_notify_s = time_env(env, actions, device)
        del env.scene.solver.notify_model_changed  # the class method shows through again
        env._graphs.clear()
        warm_graphs(env, actions)
    stages = profile_stages(env, actions[: min(steps, 20)], device) if profile else None

    # (c) end-to-end training, from the steady state of resets as `afr-newton train` starts
    env.reset()
    env.randomize_episode_steps()
    runner = OnPolicyRunner(env, cfg)
    runner.learn(1)  # warm-up: compiles the update path
    sync(device)
    t0 = time.perf_counter()
    rows = runner.learn(train_iters)
    sync(device)
    train_s = time.perf_counter() - t0
    last = rows[-train_iters:]
    train_steps = n * cfg.ppo.num_steps_per_env * train_iters
    phase(f"{terrain} x {n}: (c) train {train_steps / train_s:,.0f} env-steps/s")
    out = {
        "terrain": terrain, "num_envs": n, "collision": env.cfg.terrain.collision,
        "boxes": int(len(env.terrain.boxes.centers)), "shapes": int(env.scene.model.shape_count),
        "build_s": build_s,
        "physics_env_steps_per_s": n * steps / phys_s,
        "physics_substeps_per_s": n * steps * cfg.env.decimation / phys_s,
        "env_steps_per_s": n * steps / env_s,
        "env_steps_per_s_without_notify": n * steps / no_notify_s,
        "train_env_steps_per_s": train_steps / train_s,
        "collection_s_per_iter": sum(r["collection_s"] for r in last) / train_iters,
        "learning_s_per_iter": sum(r["learning_s"] for r in last) / train_iters,
        "mem_env_gb": mem_env, "mem_in_use_gb": used_memory_gb(device),
        "mem_allocated_peak_gb": allocated_peak_gb(device),
        "contact_overflow_substeps": health["contact_overflow_substeps"],
        "solver_overflow": health["solver_overflow_world_substeps"],
        "nonfinite_worlds": health["nonfinite_worlds"], "diverged_worlds": health["diverged_worlds"],
        "graph": bool(env._use_graph), "reset_gated": {str(k): v for k, v in env.reset_gated.items()},
        "rigid_body_interval": cfg.env.randomization.rigid_body_interval,
        "collision_interval": cfg.env.contacts.collision_interval,
        "solver_iterations": cfg.env.solver.iterations, "ls_iterations": cfg.env.solver.ls_iterations,
        "solver_iteration_limit_world_substeps": health["solver_iteration_limit_world_substeps"],
        "update_graph_recorded": runner.alg._graph is not None, "matmul_precision": cfg.ppo.matmul_precision,
        "rollout_graph_recorded": runner._step_graphs is not None,
        "overrides": list(overrides),
    }
    if stages is not None:
        out["stage_ms_per_step"] = {k: 1e3 * v for k, v in stages.items()}
    out["b_over_a"] = out["env_steps_per_s"] / out["physics_env_steps_per_s"]
    out["c_over_a"] = out["train_env_steps_per_s"] / out["physics_env_steps_per_s"]
    return out


def graph_word(recorded: bool) -> str:
    return "graph" if recorded else "eager"


def table(rows: list[dict], card: str) -> str:
    head = ("terrain", "collision", "worlds", "collide every / solver it. / rigid interval", "(a) physics env-steps/s",
            "substeps/s", "(b) env steps/s", "(c) train steps/s", "rollout + update s/iter", "rollout / update, matmul",
            "b/a", "c/a", "mem in use GB", "overflow")
    lines = [f"card: {card}", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['terrain']} | {r.get('collision', '')} | {r['num_envs']} | failed: {r['error']} |")
            continue
        lines.append(
            f"| {r['terrain']} | {r['collision']} | {r['num_envs']} | {r['collision_interval']} / "
            f"{r['solver_iterations']},{r['ls_iterations']} / {r['rigid_body_interval']} | "
            f"{r['physics_env_steps_per_s']:,.0f} | {r['physics_substeps_per_s']:,.0f} | {r['env_steps_per_s']:,.0f} | "
            f"{r['train_env_steps_per_s']:,.0f} | "
            f"{r['collection_s_per_iter']:.3f} + {r['learning_s_per_iter']:.3f} | "
            f"{graph_word(r['rollout_graph_recorded'])} / {graph_word(r['update_graph_recorded'])}, "
            f"{r['matmul_precision']} | "
            f"{r['b_over_a']:.2f} | {r['c_over_a']:.2f} | {r['mem_in_use_gb']:.1f} | "
            f"{r['contact_overflow_substeps']}/{r['solver_overflow']} |"
        )
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, nargs="+", default=[4096, 8192])
    p.add_argument("--terrain", nargs="+", default=["flat", "all"])
    p.add_argument("--collision", nargs="+", default=[None],
                   help="terrain collision representations to compare (TerrainCfg.collision); default: the config's")
    p.add_argument("--device", default="cuda:0" if wp.is_cuda_available() else "cpu")
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--train-iters", type=int, default=3)
    p.add_argument("--out", default=None, help="JSON file for the rows (rewritten after every row)")
    p.add_argument("--ablate-notify", action="store_true", help="also time the env step without notify_model_changed")
    p.add_argument("--profile", action="store_true", help="also time collision, solver, reset path and our kernels")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="PATH=VALUE",
                   help="config override for every row, as in `afr-newton train --set` (repeatable), e.g. "
                        "env.randomization.rigid_body_interval=1, env.contacts.collision_interval=1, "
                        "env.solver.iterations=5")
    p.add_argument("--in-process", action="store_true",
                   help="run every row in this process (default: one subprocess per row, so that each row's "
                        "memory figure is its own and a failing row does not stop the others)")
    p.add_argument("--row-json", default=None, help=argparse.SUPPRESS)  # internal: child process output
    args = p.parse_args()
    card = card_name(args.device)
    combos = [(t, c, n) for t in args.terrain for c in args.collision for n in args.num_envs]
    if args.row_json is not None:  # child: exactly one row
        (t, c, n), = combos
        r = bench_one(t, n, args.device, args.steps, args.train_iters, args.ablate_notify, args.profile, c,
                      tuple(args.overrides))
        with open(args.row_json, "w") as f:
            json.dump(r, f)
        return
    rows = []
    for t, c, n in combos:
        if args.in_process:
            r = bench_one(t, n, args.device, args.steps, args.train_iters, args.ablate_notify, args.profile, c,
                          tuple(args.overrides))
        else:
            r = run_child(args, t, c, n)
        rows.append(r)
        print(json.dumps(r), flush=True)
        if args.out:
            with open(args.out, "w") as f:
                json.dump({"card": card, "date": datetime.date.today().isoformat(), "rows": rows}, f, indent=2)
    print(table(rows, card))


def run_child(args, terrain: str, collision: str | None, n: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "row.json")
        cmd = [sys.executable, os.path.abspath(__file__), "--num-envs", str(n), "--terrain", terrain,
               "--device", args.device, "--steps", str(args.steps), "--train-iters", str(args.train_iters),
               "--row-json", path]
        if collision is not None:
            cmd += ["--collision", collision]
        cmd += ["--ablate-notify"] * args.ablate_notify + ["--profile"] * args.profile
        for assignment in args.overrides:
            cmd += ["--set", assignment]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0 or not os.path.exists(path):
            lines = (proc.stderr or proc.stdout).strip().splitlines()
            return {"terrain": terrain, "collision": collision, "num_envs": n,
                    "error": lines[-1] if lines else f"exit status {proc.returncode}"}
        with open(path) as f:
            return json.load(f)


if __name__ == "__main__":
    main()
