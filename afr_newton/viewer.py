"""Watch recoveries in the browser: a trained policy driving the env, drawn by Newton's viser viewer.

    afr-newton view runs/.../model_1500.pt --terrain all --num-envs 16     # then open http://127.0.0.1:8080

The viewer binds to 127.0.0.1 unless ``--host`` says otherwise (Newton's default, 0.0.0.0, would expose it
to the network). ``--record FILE.viser`` saves the playback for viser's offline player.
"""

from __future__ import annotations

import dataclasses
import time

import torch

from .config import TerrainCfg, randomization_preset
from .export import load_policy


def view(checkpoint, *, terrain=("all",), num_envs: int = 16, robot: str | None = None, device: str = "cpu",
         host: str = "127.0.0.1", port: int = 8080, steps: int | None = None, record: str | None = None,
         realtime: bool = True, seed: int = 2000) -> int:
    """Run the policy and stream the robots to a viser page. Returns the number of steps shown."""
    from newton.viewer import ViewerViser  # viser is imported only here

    from .env import FallRecoveryEnv

    ac, cfg = load_policy(checkpoint, device=device)
    env_cfg = dataclasses.replace(cfg.env, num_envs=num_envs, device=device, seed=seed, use_cuda_graph=True,
                                  randomization=randomization_preset("payload"),
                                  reset=dataclasses.replace(cfg.env.reset, standing_fraction=0.0))  # falls only
    if robot is not None:
        env_cfg.robot = robot
    # global terrain shapes: the viewer draws the model's shapes, and so the whole grid (a few worlds
    # step as fast either way; per-world slots would show only the boxes near each robot)
    env_cfg.terrain = TerrainCfg(types=tuple(terrain), curriculum=False, seed=seed, collision="global")
    env = FallRecoveryEnv(env_cfg)
    viewer = ViewerViser(host=host, port=port, record_to_viser=record, verbose=False)
    print(f"viewer on http://{host}:{port}", flush=True)
    viewer.set_model(env.scene.model)
    _, hist, _ = env.get_observations()
    shown, sim_time = 0, 0.0
    try:
        while steps is None or shown < steps:
            t0 = time.perf_counter()
            with torch.no_grad():
                _, _, _, _, info = env.step(ac.act_inference(hist))
            hist = info["obs_history"]
            sim_time += env.policy_dt
            viewer.begin_frame(sim_time)
            viewer.log_state(env.state_0)
            viewer.end_frame()
            shown += 1
            if realtime:
                time.sleep(max(0.0, env.policy_dt - (time.perf_counter() - t0)))
            if not viewer.is_running():
                break
    finally:
        if record is not None:
            viewer.save_recording()
        viewer.close()
    return shown
