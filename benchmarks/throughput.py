"""Throughput benchmark: raw physics vs the env vs end-to-end training, on one device.

For each terrain and world count, back to back on the same card:
  (a) raw physics: the same model, terrain and supine starts; PD + CollisionPipeline + SolverMuJoCo only,
      replaying the action sequence recorded in (b) so the contact load matches (the ceiling);
  (b) the env: ``step()`` with random actions (physics + observation, reward, termination, reset,
      randomization and height-map kernels), CUDA-graph captured;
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
import time

import torch
import warp as wp

wp.config.quiet = True
wp.config.log_level = max(wp.config.log_level, wp.LOG_WARNING)  # no per-module load lines

from afr_newton.config import TerrainCfg, TrainCfg  # noqa: E402
from afr_newton.env import FallRecoveryEnv  # noqa: E402
from afr_newton.runner import OnPolicyRunner  # noqa: E402


def card_name(device: str) -> str:
    if device.startswith("cuda"):
        return torch.cuda.get_device_name(0)
    return f"CPU ({platform.processor() or platform.machine()}, {os.cpu_count()} cores)"


def used_memory_gb(device: str) -> float:
    if not device.startswith("cuda"):
        return float("nan")
    free, total = torch.cuda.mem_get_info()
    return (total - free) / 2**30


def sync(device: str) -> None:
    wp.synchronize_device(device)
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def time_env(env, actions, device) -> float:
    env.reset()
    sync(device)
    t0 = time.perf_counter()
    for a in actions:
        env.step(a)
    sync(device)
    return time.perf_counter() - t0


def bench_one(terrain: str, n: int, device: str, steps: int, train_iters: int, ablate_notify: bool = False) -> dict:
    cfg = TrainCfg()
    cfg.env.num_envs = n
    cfg.env.device = device
    cfg.env.terrain = TerrainCfg(types=(terrain,))
    t0 = time.perf_counter()
    env = FallRecoveryEnv(cfg.env)
    build_s = time.perf_counter() - t0
    g = torch.Generator(device=env.torch_device).manual_seed(0)
    actions = [torch.randn(n, 12, generator=g, device=env.torch_device) for _ in range(steps)]
    # (b) env.step, after a warm-up that compiles and captures the graph
    for k in range(3):
        env.step(actions[k])
    sync(device)
    env_s = time_env(env, actions, device)
    mem_env = used_memory_gb(device)
    health = env.check_health(raise_on_overflow=False)

    # (a) raw physics on the same model and starts, replaying the same actions
    env.reset()
    sync(device)
    graph = None
    if env._use_graph:
        wp.copy(env.actions, wp.from_torch(actions[0]))
        env._physics()  # warm-up
        with wp.ScopedCapture(device=device) as cap:
            env._physics()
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
            env._physics()
    sync(device)
    phys_s = time.perf_counter() - t0

    no_notify_s = float("nan")
    if ablate_notify:  # profile aid: the env step without re-deriving MuJoCo's mass-dependent constants
        notify = env.scene.solver.notify_model_changed
        env.scene.solver.notify_model_changed = lambda flags: None
        env._graph = None
        for k in range(2):
            env.step(actions[k])
        no_notify_s = time_env(env, actions, device)
        env.scene.solver.notify_model_changed = notify
        env._graph = None
        for k in range(2):
            env.step(actions[k])

    # (c) end-to-end training
    env.reset()
    runner = OnPolicyRunner(env, cfg)
    runner.learn(1)  # warm-up: compiles the update path
    sync(device)
    t0 = time.perf_counter()
    runner.learn(train_iters)
    sync(device)
    train_s = time.perf_counter() - t0
    mem_peak = used_memory_gb(device)
    train_steps = n * cfg.ppo.num_steps_per_env * train_iters
    out = {
        "terrain": terrain, "num_envs": n, "boxes": int(len(env.terrain.boxes.centers)),
        "build_s": build_s,
        "physics_env_steps_per_s": n * steps / phys_s,
        "physics_substeps_per_s": n * steps * cfg.env.decimation / phys_s,
        "env_steps_per_s": n * steps / env_s,
        "env_steps_per_s_without_notify": n * steps / no_notify_s,
        "train_env_steps_per_s": train_steps / train_s,
        "mem_env_gb": mem_env, "mem_peak_gb": mem_peak,
        "contact_overflow_substeps": health["contact_overflow_substeps"],
        "solver_overflow": health["solver_overflow_world_substeps"],
        "nonfinite_worlds": health["nonfinite_worlds"],
    }
    out["b_over_a"] = out["env_steps_per_s"] / out["physics_env_steps_per_s"]
    out["c_over_a"] = out["train_env_steps_per_s"] / out["physics_env_steps_per_s"]
    del runner, env
    return out


def table(rows: list[dict], card: str) -> str:
    head = ("terrain", "worlds", "(a) physics env-steps/s", "substeps/s", "(b) env steps/s", "(c) train steps/s",
            "b/a", "c/a", "mem GB", "overflow")
    lines = [f"card: {card}", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lines.append(
            f"| {r['terrain']} | {r['num_envs']} | {r['physics_env_steps_per_s']:,.0f} | {r['physics_substeps_per_s']:,.0f} | "
            f"{r['env_steps_per_s']:,.0f} | {r['train_env_steps_per_s']:,.0f} | {r['b_over_a']:.2f} | {r['c_over_a']:.2f} | "
            f"{r['mem_peak_gb']:.1f} | {r['contact_overflow_substeps']}/{r['solver_overflow']} |"
        )
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, nargs="+", default=[4096, 8192])
    p.add_argument("--terrain", nargs="+", default=["flat", "all"])
    p.add_argument("--device", default="cuda:0" if wp.is_cuda_available() else "cpu")
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--train-iters", type=int, default=3)
    p.add_argument("--out", default=None, help="JSON file for the rows")
    p.add_argument("--ablate-notify", action="store_true", help="also time the env step without notify_model_changed")
    args = p.parse_args()
    card = card_name(args.device)
    rows = []
    for terrain in args.terrain:
        for n in args.num_envs:
            r = bench_one(terrain, n, args.device, args.steps, args.train_iters, args.ablate_notify)
            rows.append(r)
            print(json.dumps(r), flush=True)
    print(table(rows, card))
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"card": card, "date": datetime.date.today().isoformat(), "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main()
