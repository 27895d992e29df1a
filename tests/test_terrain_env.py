"""Go1 on the real terrain grid: supine starts on the hard features at top difficulty, random actions,
no fall-through and no contact overflow; and the terrain-relative height the rewards use."""

import numpy as np
import torch

from afr_newton.config import TERRAIN_TYPES, EnvCfg, ResetCfg, TerrainCfg
from afr_newton.env import FallRecoveryEnv
from afr_newton.scene import TERRAIN_FRICTION
from afr_newton.terrain import quat_to_matrix


def shape_centers(env) -> np.ndarray:
    """World positions (N, S, 3) of every robot collision shape's centre."""
    m = env.scene.model
    n, spw, rs = env.num_envs, env.scene.shapes_per_world, env.scene.robot_shapes
    bq = env.state_0.body_q.numpy()
    sb = m.shape_body.numpy()[: n * spw].reshape(n, spw)[:, :rs].ravel()
    st = m.shape_transform.numpy()[: n * spw].reshape(n, spw, 7)[:, :rs].reshape(-1, 7)
    rot = quat_to_matrix(bq[sb, 3:7])
    return (bq[sb, :3] + np.einsum("kij,kj->ki", rot, st[:, :3])).reshape(n, rs, 3)


def deepest_penetration(env) -> float:
    """How far [m] the deepest robot shape centre lies inside a terrain box or below the ground (0 if none)."""
    boxes = env.terrain.boxes
    p = shape_centers(env).reshape(-1, 3)
    rot = quat_to_matrix(boxes.quats)  # (K, 3, 3)
    local = np.einsum("kji,pkj->pki", rot, p[:, None, :] - boxes.centers[None])  # R^T (p - c)
    q = np.abs(local) - boxes.half_extents[None]
    sdf = np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(-1), 0.0)
    inside = np.maximum(-sdf.min(axis=1), 0.0)
    below = np.maximum(-p[:, 2], 0.0)
    return float(np.maximum(inside, below).max())


def test_no_fall_through_on_any_terrain_at_top_difficulty():
    cfg = EnvCfg(num_envs=2 * len(TERRAIN_TYPES), device="cpu", seed=3, reset=ResetCfg())  # the paper's supine starts
    cfg.terrain = TerrainCfg(types=("all",), num_levels=2, curriculum=False)
    env = FallRecoveryEnv(cfg)
    env.levels.fill_(1)  # the hardest row for every world
    env.reset()
    types = env.info["terrain_types"].numpy()
    assert sorted(set(types.tolist())) == list(range(len(TERRAIN_TYPES)))
    # spawned on the features of their tile: within the tile, near one of its spawn points
    pos = env.base_pos.numpy()
    spawn = env.terrain.spawn_points[1]  # (types, 16, 3)
    for w in range(env.num_envs):
        d = np.linalg.norm(spawn[types[w], :, :2] - pos[w, :2], axis=1).min()
        assert d < cfg.reset.spawn_xy_jitter * 1.5 + 0.05, (w, d)
    clear0 = env.lowest_clearance()
    assert np.all(clear0 > -1e-3) and np.all(clear0 < cfg.reset.max_drop + 1e-3)
    g = torch.Generator().manual_seed(0)
    worst = 0.0
    for step in range(100):  # 2 s
        _, _, r, done, info = env.step(torch.randn(env.num_envs, 12, generator=g))
        assert torch.isfinite(r).all()
        if step % 5 == 4:
            worst = max(worst, deepest_penetration(env))
    assert worst < 0.03, f"a robot shape sank {worst:.3f} m into the terrain"
    health = env.check_health()
    assert health["contact_overflow_substeps"] == 0 and health["nonfinite_worlds"] == 0
    # the check itself sees a robot that is inside the terrain
    tall = int(np.argmax(env.terrain.boxes.half_extents[:, 2]))
    env.set_pose([0], base_pos=[env.terrain.boxes.centers[tall]], base_quat=[[0, 0, 0, 1]],
                 joint_pos=[env.spec.q_stand])
    assert deepest_penetration(env) > 0.05


def test_base_height_is_relative_to_the_terrain_below():
    cfg = EnvCfg(num_envs=4, device="cpu", spawn_upright=True)
    cfg.terrain = TerrainCfg(types=("stairs",), num_levels=2, curriculum=False)
    env = FallRecoveryEnv(cfg)
    pos = env.base_pos.numpy()
    surface = env.terrain.surface_height(pos[:, :2])
    np.testing.assert_allclose(env.terrain_z.numpy(), surface, atol=2e-3)
    np.testing.assert_allclose(env.info["base_height"].numpy(), pos[:, 2] - surface, atol=2e-3)


def test_per_world_collision_zones_give_the_same_physics_as_global_terrain_shapes():
    """The same worlds on the same grid, once with every box a shared static shape and once with each
    world's own slots holding the boxes near it: identical trajectories (every contact is found both
    ways), and the robot never reaches beyond the bound the slots are chosen with."""
    runs = {}
    for mode in ("global", "per_world"):
        cfg = EnvCfg(num_envs=2 * len(TERRAIN_TYPES), device="cpu", seed=5, reset=ResetCfg())
        cfg.terrain = TerrainCfg(types=("all",), num_levels=2, curriculum=False, collision=mode)
        env = FallRecoveryEnv(cfg)
        g = torch.Generator().manual_seed(1)
        traj, reach = [], 0.0
        cells0 = env.zone_cell.numpy().copy() if mode == "per_world" else None
        for _ in range(40):
            env.step(torch.randn(env.num_envs, 12, generator=g))
            traj.append(env.joint_q().copy())
            c = shape_centers(env) - env.base_pos.numpy()[:, None]
            reach = max(reach, float(np.linalg.norm(c, axis=-1).max()))
        runs[mode] = (np.array(traj), env)
        assert env.check_health()["contact_overflow_substeps"] == 0
        if mode == "per_world":  # some bases crossed into another cell while stepping: slots were refilled
            assert (env.zone_cell.numpy() != cells0).any()
    (tg, eg), (tp, ep) = runs["global"], runs["per_world"]
    assert ep.scene.zone_slots > 0 and eg.scene.zone_slots == 0
    assert (ep.scene.model.shape_world.numpy() == -1).sum() == 1  # only the ground plane is shared
    assert np.isfinite(tg).all()
    np.testing.assert_allclose(tp, tg, atol=1e-4)
    assert np.abs(tg[-1] - tg[0]).max() > 0.05  # the robots moved, on and against the boxes
    assert reach < ep.scene.robot_reach
    # the slots keep the terrain's friction (the robot's randomized friction decides, MuJoCo takes the max)
    mu = ep.scene.model.shape_material_mu.numpy()[: ep.num_envs * ep.scene.shapes_per_world]
    np.testing.assert_allclose(mu.reshape(ep.num_envs, -1)[:, ep.scene.robot_shapes:], TERRAIN_FRICTION)
    # a world moved onto another cell gets that cell's boxes in its slots
    zones, sc = ep.scene.zones, ep.scene
    tall = int(np.argmax(ep.terrain.boxes.half_extents[:, 2]))
    target = ep.terrain.boxes.centers[tall] + np.array([0.0, 0.0, 1.5])
    ep.set_pose([3], base_pos=[target], base_quat=[[0, 0, 0, 1]], joint_pos=[ep.spec.q_stand])
    cell = zones.cell_of(target[:2])
    listed = zones.boxes[cell][zones.boxes[cell] >= 0]
    assert tall in listed
    slots = ep.scene.model.shape_transform.numpy().reshape(-1, 7)[: ep.num_envs * sc.shapes_per_world]
    slots = slots.reshape(ep.num_envs, sc.shapes_per_world, 7)[3, sc.robot_shapes:]
    np.testing.assert_allclose(slots[: len(listed), :3], ep.terrain.boxes.centers[listed], atol=1e-5)
    assert np.all(slots[len(listed):, 2] < -5.0)  # the rest parked below the ground


def test_supine_starts_on_stones_clear_the_stone_edges():
    """The spawn drop looks under each shape's whole footprint: a robot over a stone's edge is lifted clear
    of it instead of being dropped into it (it would leave the start spinning at tens of rad/s)."""
    cfg = EnvCfg(num_envs=32, device="cpu", seed=0, reset=ResetCfg())
    cfg.terrain = TerrainCfg(types=("sparse_stones", "dense_stones"), num_levels=2, curriculum=False)
    env = FallRecoveryEnv(cfg)
    env.levels.fill_(1)  # the hardest row
    env.reset()
    fastest = np.zeros(env.num_envs)
    for _ in range(3):
        env.step(torch.zeros(env.num_envs, 12))
        fastest = np.maximum(fastest, np.linalg.norm(env.base_ang_vel.numpy(), axis=1))
    fast = np.flatnonzero(fastest >= 10.0)
    assert fastest.max() < 10.0, f"worlds {fast} left their start at {fastest.max():.0f} rad/s"


def test_base_height_under_an_air_beam_is_above_the_ground_not_the_beam():
    cfg = EnvCfg(num_envs=4, device="cpu", spawn_upright=True)
    cfg.terrain = TerrainCfg(types=("air_beams",), num_levels=2, curriculum=False)
    env = FallRecoveryEnv(cfg)
    boxes = env.terrain.boxes
    high = np.flatnonzero(boxes.centers[:, 2] - boxes.half_extents[:, 2] > 0.35)  # beams a trunk fits under
    assert len(high) > 0
    c = boxes.centers[high[0]]
    env.set_pose([0], base_pos=[[c[0], c[1], 0.3]], base_quat=[[0, 0, 0, 1]], joint_pos=[env.spec.q_stand])
    below = float(env.terrain.surface_height(np.array([[c[0], c[1]]]), z_top=0.3)[0])  # the ground under the beam
    assert abs(float(env.info["base_height"][0]) - (0.3 - below)) < 0.02
