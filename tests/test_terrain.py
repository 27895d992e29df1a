"""Terrain: exact box geometry, the generators (measured from their boxes), the grid, export and the
curriculum. CPU only, numpy + trimesh + torch."""

from __future__ import annotations

import math
import struct
import zlib

import numpy as np
import pytest
import torch
import trimesh

from afr_newton.config import EVAL_TERRAIN_TYPES, TERRAIN_TYPES, TerrainCfg, TerrainRanges
from afr_newton.terrain import (
    TERRAIN_NAMES,
    BoxSet,
    TerrainGrid,
    Tile,
    assign_types,
    export_grid,
    initial_levels,
    level_stats,
    make_tile,
    overview_png,
    quat_from_axis_angle,
    quat_multiply,
    quat_to_matrix,
    sample_spawn_points,
    surface_height,
    update_levels,
)
from afr_newton.terrain import grid as grid_module

T = 4.0
H = 0.45
RANGES = TerrainRanges()
DS = (0.0, 0.25, 0.5, 0.75, 1.0)
TOL = 1e-3  # m
TOL_DEG = 0.5


def tile(name: str, d: float, seed: int = 0) -> Tile:
    return make_tile(name, d, np.random.default_rng(seed), T, RANGES, H)


@pytest.fixture(scope="module")
def full_grid() -> TerrainGrid:
    return TerrainGrid.build(TerrainCfg(types=TERRAIN_NAMES, num_levels=10, tile_size=T, seed=3))


# ---------------------------------------------------------------------------------------------------
# measuring the output boxes
# ---------------------------------------------------------------------------------------------------


def bounds(boxes: BoxSet):
    lo, hi = boxes.aabb()
    return lo, hi


def horizontal_size(boxes: BoxSet):
    """(K, 2) sorted (short, long) horizontal side lengths of yaw-only boxes."""
    return np.sort(2.0 * boxes.half_extents[:, :2], axis=1)


def walkable_angle_deg(boxes: BoxSet) -> float:
    """Area-weighted median angle from vertical of the mesh's walkable faces (normal z > 0.5)."""
    m = boxes.to_trimesh()
    tri = m.triangles
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    n = cross / (2.0 * area[:, None])
    walk = n[:, 2] > 0.5
    ang = np.degrees(np.arccos(np.clip(n[walk, 2], -1.0, 1.0)))
    a = area[walk]
    order = np.argsort(ang)
    c = np.cumsum(a[order])
    return float(ang[order][np.searchsorted(c, 0.5 * c[-1])])


def measure_slope(t: Tile) -> dict:
    return {"slope_deg": walkable_angle_deg(t.boxes)}


def measure_obstacles(t: Tile) -> dict:
    lo, hi = bounds(t.boxes)
    assert np.allclose(lo[:, 2], 0.0), "obstacles stand on the ground"
    assert hi[:, 2].min() >= 0.5 * hi[:, 2].max() - 1e-12
    return {"obstacle_height": hi[:, 2].max()}


def stair_profile(t: Tile):
    """Riser heights and the positions of the risers along +x from the centre (y = 0.0137)."""
    x = np.linspace(0.0, 0.5 * T - 1e-6, 16001)  # 0.125 mm steps
    z = surface_height(t.boxes, np.column_stack([x, np.full_like(x, 0.0137)]))
    dz = np.diff(z)
    jumps = np.flatnonzero(np.abs(dz) > 1e-6)
    return x, z, dz[jumps], 0.5 * (x[jumps] + x[jumps + 1])


def measure_stairs(t: Tile) -> dict:
    x, z, risers, pos = stair_profile(t)
    assert risers.size >= 3
    assert np.allclose(np.abs(risers), np.abs(risers[0]), atol=TOL), "all risers equal"
    assert (np.sign(risers) == np.sign(risers[0])).all(), "monotone stair run"
    treads = np.diff(pos)
    assert np.allclose(treads, treads[0], atol=TOL)
    # the outermost ring is one tread deep too: from the last riser out to the tile edge
    assert abs((0.5 * T - pos[-1]) - treads[0]) < TOL
    # boxes: every ring box is one tread wide (the up-pyramid's platform is the only square box)
    short = horizontal_size(t.boxes)[:, 0]
    ring = short < 2 * 0.5 - 1e-9
    assert np.allclose(short[ring], treads[0], atol=1e-9)
    return {"step_height": float(np.abs(risers).mean()), "step_depth": float(treads.mean())}


def ray_boxes_along_x(boxes: BoxSet):
    """Axis-aligned boxes crossed by the half-line y = 0, x > 0, sorted by their near x."""
    lo, hi = bounds(boxes)
    sel = (lo[:, 1] <= 0.0) & (hi[:, 1] >= 0.0) & (hi[:, 0] > 0.0)
    order = np.argsort(lo[sel, 0])
    return lo[sel][order], hi[sel][order]


def measure_gaps(t: Tile) -> dict:
    lo, hi = bounds(t.boxes)
    assert np.allclose(hi[:, 2], H) and np.allclose(lo[:, 2], 0.0)
    widths = []
    for k in range(4):
        lo_k, hi_k = ray_boxes_along_x(t.boxes.quarter_turned(k))
        assert lo_k.shape[0] == 2, "central platform, then the surrounding one"
        widths.append(lo_k[1, 0] - hi_k[0, 0])
        assert hi_k[1, 0] == pytest.approx(0.5 * T), "the surrounding platform reaches the tile edge"
    assert np.allclose(widths, widths[0], atol=1e-9), "the same gap on all four sides"
    # the gap is open down to the ground
    gap_mid = hi_k[0, 0] + 0.5 * widths[0]
    assert surface_height(t.boxes, [[gap_mid, 0.0], [0.0, gap_mid]]) == pytest.approx([0.0, 0.0])
    return {"gap_width": widths[0]}


def measure_air_beams(t: Tile) -> dict:
    lo, hi = bounds(t.boxes)
    size = horizontal_size(t.boxes)
    assert (lo[:, 2] > 0.0).all(), "free space below every beam"
    assert np.allclose(hi[:, 2], hi[0, 2]) and np.allclose(size[:, 0], size[0, 0])
    assert (size[:, 1] > 3.0).all(), "beams span the tile"
    # free space beside: neighbouring beams are far apart
    axis = 0 if size[0, 0] == pytest.approx(hi[0, 0] - lo[0, 0]) else 1
    c = np.sort(t.boxes.centers[:, axis])
    assert (np.diff(c) - size[0, 0] >= 0.5).all()
    return {"beam_width": size[0, 0], "beam_height": hi[0, 2]}


def measure_beams(t: Tile) -> dict:
    lo, hi = bounds(t.boxes)
    assert np.allclose(lo[:, 2], 0.0) and np.allclose(hi[:, 2], H)
    size = horizontal_size(t.boxes)
    along_x = np.allclose(hi[:, 0] - lo[:, 0], size[:, 1])
    a = 1 if along_x else 0  # the axis across the beams
    order = np.argsort(lo[:, a])
    gaps = lo[order[1:], a] - hi[order[:-1], a]
    w, s = size[:, 0].min(), gaps.max()
    assert size[:, 0].max() <= 1.25 * w + 1e-9 and gaps.min() >= 0.75 * s - 1e-9
    return {"beam_width": w, "beam_spacing": s}


def measure_stones(t: Tile) -> dict:
    lo, hi = bounds(t.boxes)
    assert np.allclose(lo[:, 2], 0.0)
    assert (np.abs(hi[:, 2] - H) <= 0.03 + 1e-12).all()
    sx, sy = hi[:, 0] - lo[:, 0], hi[:, 1] - lo[:, 1]
    assert np.allclose(sx, sx[0], atol=1e-9) and np.allclose(sy, sx[0], atol=1e-9), "square stones, one size"
    rows = np.unique(np.round(t.boxes.centers[:, 1], 9))
    row_gap = np.diff(rows) - sx[0]
    in_row = []
    for y in rows:
        sel = np.abs(t.boxes.centers[:, 1] - y) < 1e-9
        xs = np.sort(t.boxes.centers[sel, 0])
        in_row.append(np.diff(xs) - sx[0])
    in_row = np.concatenate(in_row)
    assert np.allclose(in_row, row_gap[0], atol=1e-9) and np.allclose(row_gap, row_gap[0], atol=1e-9)
    # the stones fill the tile: no row could take another stone
    assert rows.size * sx[0] + (rows.size + 1) * row_gap[0] > T - 0.1
    return {"stone_size": sx[0], "stone_gap": row_gap[0]}


def measure_uneven(t: Tile) -> dict:
    lo, hi = bounds(t.boxes)
    assert np.allclose(lo[:, 2], 0.0)
    size = 2.0 * t.boxes.half_extents[:, :2]
    assert (size >= 0.4 - 1e-9).all() and (size <= 0.5 + 1e-9).all()
    mean = RANGES.uneven_amplitude + 0.05
    amp = 0.5 * (hi[:, 2].max() - hi[:, 2].min())
    assert np.abs(hi[:, 2] - mean).max() == pytest.approx(amp, abs=1e-9)
    return {"amplitude": amp}


def measure_cantilever(t: Tile) -> dict:
    lo, hi = bounds(t.boxes)
    floating = lo[:, 2] > 0.0
    block = ~floating
    assert block.sum() == 1 and floating.sum() >= 2
    size = horizontal_size(t.boxes.subset(floating))
    assert np.allclose(size[:, 0], size[0, 0])
    assert np.allclose(hi[floating, 2], H) and hi[block, 2] == pytest.approx(H)
    blo, bhi = lo[block][0], hi[block][0]
    for i in np.flatnonzero(floating):
        inside = np.all((lo[i, :2] >= blo[:2] - 1e-9) & (lo[i, :2] <= bhi[:2] + 1e-9))
        inside |= np.all((hi[i, :2] >= blo[:2] - 1e-9) & (hi[i, :2] <= bhi[:2] + 1e-9))
        assert inside, "each beam is fixed in the support block at one end"
        assert size[:, 1].max() > 2.0, "and sticks out far over empty space"
    return {"beam_width": size[0, 0]}


MEASURE = {
    "slope": (measure_slope, {"slope_deg": RANGES.slope_deg}),
    "discrete_obstacles": (measure_obstacles, {"obstacle_height": RANGES.obstacle_height}),
    "stairs": (measure_stairs, {"step_height": RANGES.stair_height, "step_depth": RANGES.stair_depth}),
    "single_gaps": (measure_gaps, {"gap_width": RANGES.gap_width}),
    "air_beams": (measure_air_beams, {"beam_width": RANGES.air_beam_width, "beam_height": RANGES.air_beam_height}),
    "beams": (measure_beams, {"beam_width": RANGES.beam_width, "beam_spacing": RANGES.beam_spacing}),
    "sparse_stones": (measure_stones, {"stone_size": RANGES.sparse_stone_size, "stone_gap": RANGES.sparse_stone_gap}),
    "dense_stones": (measure_stones, {"stone_size": RANGES.dense_stone_size, "stone_gap": RANGES.dense_stone_gap}),
    "uneven": (measure_uneven, {"amplitude": (0.0, RANGES.uneven_amplitude)}),
    "cantilever_beams": (measure_cantilever, {"beam_width": RANGES.cantilever_width}),
}


def test_every_terrain_has_a_measurement():
    assert set(MEASURE) == set(TERRAIN_TYPES) | set(EVAL_TERRAIN_TYPES)


@pytest.mark.parametrize("name", sorted(MEASURE))
def test_generator_geometry_matches_ranges(name):
    measure, expected = MEASURE[name]
    series = {key: [] for key in expected}
    for d in DS:
        for seed in (0, 1):
            t = tile(name, d, seed)
            got = measure(t)
            for key, rng in expected.items():
                want = (1.0 - d) * rng[0] + d * rng[1]
                tol = TOL_DEG if key.endswith("_deg") else TOL
                assert abs(got[key] - want) <= tol, f"{name} d={d} seed={seed}: {key} {got[key]} != {want}"
                assert t.features[key] == pytest.approx(want), f"{name}: features[{key!r}]"
                if seed == 0:
                    series[key].append(got[key])
    for key, rng in expected.items():
        steps = np.diff(series[key]) * np.sign(rng[1] - rng[0])
        assert (steps > 0).all(), f"{name}: {key} must move monotonically from {rng[0]} to {rng[1]}: {series[key]}"


def test_stairs_go_up_and_down():
    directions = set()
    for seed in range(12):
        t = tile("stairs", 0.5, seed)
        _, z, risers, _ = stair_profile(t)
        up = t.features["direction"] > 0
        directions.add(up)
        # up: the tile centre is the highest point; down: it is the ground
        assert (risers < 0).all() if up else (risers > 0).all()
        if not up:
            assert z[0] == 0.0
    assert directions == {True, False}


def test_slope_is_a_rough_ridge():
    t = tile("slope", 1.0)
    crest = 0.5 * T * math.tan(math.radians(RANGES.slope_deg[1]))
    z = surface_height(t.boxes, [[-0.5 * T + 1e-6, 0.3], [0.5 * T - 1e-6, -0.3], [0.0, 0.0]])
    assert z[0] < 0.04 and z[1] < 0.04, "the slabs meet the ground at the tile's x edges"
    assert z[2] == pytest.approx(crest, abs=0.031)
    # roughness plates stick out of the plane by 1-3 cm
    x = np.linspace(-1.9, -0.1, 400)
    plane = (x + 0.5 * T) * math.tan(math.radians(45.0))
    rough = surface_height(t.boxes, np.column_stack([x, np.full_like(x, 0.21)])) - plane
    assert rough.min() >= -1e-9 and rough.max() <= 0.03 / math.cos(math.radians(45.0)) + 1e-9


def test_flat_tile():
    t = tile("flat", 0.7)
    assert len(t.boxes) == 0 and t.spawn_points.tolist() == [[0.0, 0.0, 0.0]]


# ---------------------------------------------------------------------------------------------------
# spawn points
# ---------------------------------------------------------------------------------------------------


def local_xy(boxes: BoxSet, p: np.ndarray) -> np.ndarray:
    """(S, K, 3) spawn points in every box's local frame."""
    rot = quat_to_matrix(boxes.quats)
    return np.einsum("kji,skj->ski", rot, p[:, None, :] - boxes.centers[None])


def supporting_box(boxes: BoxSet, p: np.ndarray) -> np.ndarray:
    """Index of a box whose footprint contains the spawn point's xy and whose top is at its z."""
    lo, hi = bounds(boxes)
    out = []
    for q in p:
        inside = (lo[:, 0] <= q[0]) & (q[0] <= hi[:, 0]) & (lo[:, 1] <= q[1]) & (q[1] <= hi[:, 1])
        cand = np.flatnonzero(inside)
        tops = surface_height(boxes.subset(cand), np.repeat(q[None, :2], cand.size, 0)) if cand.size else []
        hit = [c for c, z in zip(cand, np.atleast_1d(tops), strict=True) if abs(z - q[2]) < 1e-9]
        out.append(hit[0] if hit else -1)
    return np.array(out)


@pytest.mark.parametrize("name", TERRAIN_NAMES)
@pytest.mark.parametrize("d", (0.0, 0.5, 1.0))
def test_spawn_points_on_surface_and_features(name, d):
    t = tile(name, d, seed=5)
    p = t.spawn_points
    assert p.ndim == 2 and p.shape[1] == 3 and 1 <= len(p) <= 16
    assert (np.abs(p[:, :2]) < 0.5 * T).all()
    assert np.allclose(p[:, 2], surface_height(t.boxes, p[:, :2]), atol=1e-12, rtol=0)
    if name == "flat":
        return
    lo, hi = bounds(t.boxes)
    sup = supporting_box(t.boxes, p)
    if name != "slope":
        assert (sup >= 0).all(), f"{name}: every spawn point stands on a box top"
    if name in ("air_beams", "cantilever_beams"):
        assert (lo[sup, 2] > 0.0).all(), "on a floating beam"
        want = (1 - d) * RANGES.air_beam_height[0] + d * RANGES.air_beam_height[1] if name == "air_beams" else H
        assert np.allclose(p[:, 2], want)
    if name == "cantilever_beams":
        block = np.flatnonzero(lo[:, 2] == 0.0)[0]
        over_block = ((lo[block, 0] <= p[:, 0]) & (p[:, 0] <= hi[block, 0]) & (lo[block, 1] <= p[:, 1])
                      & (p[:, 1] <= hi[block, 1]))
        assert not over_block.any(), "on the free part of the beams"
    if name == "single_gaps":
        p_half = t.features["platform_half_size"]
        r = np.abs(p[:, :2]).max(axis=1)  # the gap is a square ring between r = p and r = p + g
        edge = np.minimum(np.abs(r - p_half), np.abs(r - p_half - t.features["gap_width"]))
        assert (edge <= 0.3).all() and np.allclose(p[:, 2], H)
    if name == "stairs":
        square = np.isclose(hi[:, 0] - lo[:, 0], hi[:, 1] - lo[:, 1])
        assert not square[sup].any(), "on the stair run, not on the central platform"
        assert (p[:, 2] > 0.0).all()
    if name in ("beams", "sparse_stones", "dense_stones"):
        assert (np.abs(p[:, 2] - H) <= 0.03 + 1e-12).all()
    if name == "slope":
        assert (np.abs(p[:, 0]) > 0.1 * T).all() and (np.abs(p[:, 0]) < 0.4 * T).all(), "on a face"
        if d > 0:
            assert (p[:, 2] > 0.0).all()


def test_grid_spawn_points(full_grid):
    g = full_grid
    sp = g.spawn_points
    assert sp.shape == (g.num_levels, g.num_types, 16, 3)
    assert np.array_equal(sp[..., 2], g.surface_height(sp[..., :2])), "exactly on the surface"
    lvl, typ = g.tile_at(sp[..., :2])
    assert np.array_equal(lvl, np.broadcast_to(np.arange(g.num_levels)[:, None, None], lvl.shape))
    assert np.array_equal(typ, np.broadcast_to(np.arange(g.num_types)[None, :, None], typ.shape))
    # padding repeats the tile's own points cyclically
    for i, j in [(0, 0), (3, g.type_index("single_gaps")), (9, g.type_index("stairs"))]:
        s = g.spawn_counts[i, j]
        local = g.tiles[i][j].spawn_points
        assert np.allclose(sp[i, j, :, :2] - g.origins[i, j, :2], local[np.arange(16) % s, :2])


# ---------------------------------------------------------------------------------------------------
# meshes and the exact height function
# ---------------------------------------------------------------------------------------------------


def test_mesh_valid(full_grid):
    g = full_grid
    m = g.mesh()
    assert m is g.mesh(), "cached"
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    k = g.num_boxes
    assert v.shape == (8 * k, 3) and f.shape == (12 * k, 3)
    tri = v[f]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    assert area.min() > 1e-8, "no degenerate triangles"
    # every box is its own closed component: faces 12k..12k+11 use only vertices 8k..8k+7, and each
    # directed edge appears once with its reverse also present (closed, consistently wound)
    owner = np.repeat(np.arange(k), 12)
    assert (f // 8 == owner[:, None]).all()
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    code = e[:, 0] * (8 * k) + e[:, 1]
    rev = e[:, 1] * (8 * k) + e[:, 0]
    assert np.unique(code).size == code.size
    assert np.isin(rev, code).all()
    # outward winding: each box's signed volume is its volume
    signed = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])) / 6.0
    vol = np.bincount(owner, weights=signed, minlength=k)
    assert np.allclose(vol, g.boxes.volumes(), rtol=1e-9, atol=1e-12)
    # walkable faces (normal z > 0.5) point up and are counter-clockwise seen from above
    n = cross / (2 * area[:, None])
    walk = n[:, 2] > 0.5
    assert walk.sum() >= 2 * k
    xy_area = 0.5 * (cross[:, 2])
    assert (xy_area[walk] > 0).all()
    # every face (walkable ones included) faces away from its box's centre: outward, per face
    centroid = tri.mean(axis=1)
    assert (np.einsum("ij,ij->i", centroid - g.boxes.centers[owner], n) > 0).all()
    # the top face (largest normal z) of every box is walkable: nothing walkable faces down
    top = n[:, 2].reshape(k, 12).max(axis=1)
    assert (top > 0.5).all()
    # trimesh agrees for a sample of single boxes
    for i in np.linspace(0, k - 1, 20).astype(int):
        sub = g.boxes.subset([i]).to_trimesh()
        assert sub.is_watertight and sub.is_winding_consistent and sub.volume > 0


def mesh_heights(mesh: trimesh.Trimesh, xy: np.ndarray) -> np.ndarray:
    """First hit z of vertical rays down onto the mesh's triangles (own ray-triangle test), 0 if none."""
    tri = np.asarray(mesh.triangles)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    den = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    keep = np.abs(den) > 1e-12  # vertical faces are never the first hit of a vertical ray
    a, b, c, den = a[keep], b[keep], c[keep], den[keep]
    lo, hi = tri[keep, :, :2].min(axis=1), tri[keep, :, :2].max(axis=1)
    out = np.zeros(len(xy))
    for i, (x, y) in enumerate(xy):
        sel = np.flatnonzero((lo[:, 0] <= x) & (x <= hi[:, 0]) & (lo[:, 1] <= y) & (y <= hi[:, 1]))
        if sel.size == 0:
            continue
        aa, bb, cc, dd = a[sel], b[sel], c[sel], den[sel]
        u = ((x - aa[:, 0]) * (cc[:, 1] - aa[:, 1]) - (cc[:, 0] - aa[:, 0]) * (y - aa[:, 1])) / dd
        v = ((bb[:, 0] - aa[:, 0]) * (y - aa[:, 1]) - (x - aa[:, 0]) * (bb[:, 1] - aa[:, 1])) / dd
        inside = (u >= -1e-12) & (v >= -1e-12) & (u + v <= 1 + 1e-12)
        if inside.any():
            a2, b2, c2 = aa[inside, 2], bb[inside, 2], cc[inside, 2]
            z = a2 + u[inside] * (b2 - a2) + v[inside] * (c2 - a2)
            out[i] = max(z.max(), 0.0)
    return out


def test_boxes_and_mesh_agree(full_grid):
    g = full_grid
    rng = np.random.default_rng(11)
    x0, y0, x1, y1 = g.extent
    xy = rng.uniform([x0, y0], [x1, y1], size=(500, 2))
    # plus points on the features: near spawn points
    sp = g.spawn_points.reshape(-1, 3)[rng.choice(g.spawn_points[..., 0].size, 100, replace=False), :2]
    xy = np.concatenate([xy, sp + rng.uniform(-0.05, 0.05, sp.shape)])
    z_boxes = g.surface_height(xy)
    z_mesh = mesh_heights(g.mesh(), xy)
    assert np.abs(z_boxes - z_mesh).max() < 1e-6
    assert (z_boxes > 0).mean() > 0.4, "the sample hits terrain, not only ground"


def test_surface_height_reference():
    # a box tilted 30 deg about y, top plane through (0, 0, 0.1 / cos 30)
    q = quat_from_axis_angle([0.0, 1.0, 0.0], np.radians(30.0))
    b = BoxSet(np.array([[0.0, 0.0, 0.0]]), np.array([[1.0, 1.0, 0.1]]), q[None])
    x = np.array([-0.5, 0.0, 0.3])
    z = surface_height(b, np.column_stack([x, np.zeros(3)]))
    want = 0.1 / math.cos(math.radians(30.0)) - x * math.tan(math.radians(30.0))
    assert np.allclose(z, np.maximum(want, 0.0))
    # shapes, misses, ground, and a ray starting inside a box (exit face, as a mesh ray cast)
    a = BoxSet.from_bounds([[0, 0, 0], [0, 0, 1.0]], [[1, 1, 0.5], [1, 1, 1.2]])
    assert surface_height(a, np.zeros((2, 3, 2))).shape == (2, 3)
    assert surface_height(a, [[0.5, 0.5], [2.0, 2.0], [np.nan, 0.0]]) == pytest.approx([1.2, 0.0, 0.0], abs=1e-15)
    assert surface_height(a, [[0.5, 0.5]], z_top=0.4)[0] == 0.0
    assert surface_height(a, [[0.5, 0.5]], z_top=1.1)[0] == pytest.approx(1.0)
    assert surface_height(a, [[0.5, 0.5]], z_top=0.8)[0] == pytest.approx(0.5)
    assert surface_height(BoxSet.empty(), [[0.0, 0.0]]).tolist() == [0.0]


def test_surface_height_matches_brute_force(full_grid):
    g = full_grid
    rng = np.random.default_rng(2)
    xy = rng.uniform(0, [g.extent[2], g.extent[3]], size=(300, 2))
    # brute force: every box against every point, no spatial index
    from afr_newton.terrain.geometry import BoxRaycaster

    rc = BoxRaycaster(g.boxes, cell_size=1e4)  # one cell: every box is a candidate
    assert np.array_equal(rc.surface_height(xy), g.surface_height(xy))


# ---------------------------------------------------------------------------------------------------
# grid
# ---------------------------------------------------------------------------------------------------


def test_grid_layout(full_grid):
    g = full_grid
    assert g.types == TERRAIN_NAMES and g.num_levels == 10 and g.tile_size == T
    assert np.allclose(g.difficulties, np.arange(10) / 9)
    r, c = np.meshgrid(np.arange(10), np.arange(len(TERRAIN_NAMES)), indexing="ij")
    assert np.allclose(g.origins[..., 0], (r + 0.5) * T) and np.allclose(g.origins[..., 1], (c + 0.5) * T)
    assert np.all(g.origins[..., 2] == 0.0)
    lo, hi = g.boxes.aabb()
    o = g.origins[g.box_tile[:, 0], g.box_tile[:, 1]]
    assert (lo[:, :2] >= o[:, :2] - 0.5 * T - 1e-9).all() and (hi[:, :2] <= o[:, :2] + 0.5 * T + 1e-9).all(), \
        "every box inside its tile"
    assert (hi[:, 2] > 0).all()
    assert g.type_index("stairs") == TERRAIN_NAMES.index("stairs")
    with pytest.raises(ValueError, match="not in this grid"):
        TerrainGrid.build(TerrainCfg(types=("flat",), num_levels=1)).type_index("stairs")
    assert g.features[9][g.type_index("single_gaps")]["gap_width"] == pytest.approx(RANGES.gap_width[1])
    fa = g.feature_array("gap_width")
    assert np.isnan(fa[:, 0]).all() and np.allclose(fa[:, g.type_index("single_gaps")],
                                                    np.linspace(*RANGES.gap_width, 10))
    counts = np.bincount(g.box_tile[:, 0] * g.num_types + g.box_tile[:, 1], minlength=g.num_levels * g.num_types)
    assert np.array_equal(counts.reshape(g.num_levels, g.num_types),
                          [[len(t.boxes) for t in row] for row in g.tiles])


def test_grid_types_and_seed():
    g = TerrainGrid.build(TerrainCfg())
    assert g.types == ("flat",) and g.num_boxes == 0 and g.spawn_points.shape == (10, 1, 16, 3)
    assert np.allclose(g.spawn_points[..., :2], g.origins[:, :, None, :2]) and np.all(g.spawn_points[..., 2] == 0)
    assert TerrainGrid.build(TerrainCfg(types=("all",))).types == TERRAIN_TYPES
    assert TerrainGrid.build(TerrainCfg(types=("all", "uneven"), num_levels=2)).types == TERRAIN_TYPES + ("uneven",)
    one = TerrainGrid.build(TerrainCfg(types=("stairs", "beams"), num_levels=1))
    assert one.difficulties.tolist() == [0.0]
    a = TerrainGrid.build(TerrainCfg(types=("all",), num_levels=4, seed=7))
    b = TerrainGrid.build(TerrainCfg(types=("all",), num_levels=4, seed=7))
    c = TerrainGrid.build(TerrainCfg(types=("all",), num_levels=4, seed=8))
    for x, y in [(a.boxes.centers, b.boxes.centers), (a.boxes.half_extents, b.boxes.half_extents),
                 (a.boxes.quats, b.boxes.quats), (a.spawn_points, b.spawn_points)]:
        assert np.array_equal(x, y)
    assert a.num_boxes != c.num_boxes or not np.array_equal(a.boxes.centers, c.boxes.centers)
    # a tile does not depend on the other columns
    d = TerrainGrid.build(TerrainCfg(types=("beams",), num_levels=4, seed=7))
    j = a.type_index("beams")
    assert np.array_equal(d.tiles[2][0].boxes.centers, a.tiles[2][j].boxes.centers)


def test_default_grid_size():
    g = TerrainGrid.build(TerrainCfg(types=("all",)))
    assert g.num_boxes < 5000 and g.num_triangles == 12 * g.num_boxes


# ---------------------------------------------------------------------------------------------------
# errors
# ---------------------------------------------------------------------------------------------------


def test_errors():
    with pytest.raises(ValueError, match="unknown terrain type 'lava'.*slope"):
        TerrainGrid.build(TerrainCfg(types=("slope", "lava")))
    with pytest.raises(ValueError, match="unknown terrain type"):
        make_tile("lava", 0.5, np.random.default_rng(0), T)
    with pytest.raises(ValueError, match="empty"):
        TerrainGrid.build(TerrainCfg(types=()))
    with pytest.raises(ValueError, match="more than once"):
        TerrainGrid.build(TerrainCfg(types=("all", "stairs")))
    with pytest.raises(ValueError, match="num_levels"):
        TerrainGrid.build(TerrainCfg(num_levels=0))
    with pytest.raises(ValueError, match="tile_size"):
        TerrainGrid.build(TerrainCfg(types=("all",), tile_size=1.5))
    for name in TERRAIN_NAMES:
        for d in (-0.01, 1.01, float("nan")):
            with pytest.raises(ValueError, match=r"difficulty must be in \[0, 1\]"):
                make_tile(name, d, np.random.default_rng(0), T, RANGES, H)


def test_too_large_grid():
    with pytest.raises(ValueError, match="too large.*num_levels"):
        TerrainGrid.build(TerrainCfg(types=("all",), num_levels=1000))
    with pytest.raises(ValueError, match="too large.*tiles"):
        TerrainGrid.build(TerrainCfg(types=("all",), num_levels=2000))
    with pytest.raises(ValueError, match="too large.*triangles"):
        TerrainGrid.build(TerrainCfg(types=("dense_stones",), num_levels=10, tile_size=70.0))
    # exact limit while building, when the end levels under-estimate
    old = grid_module.MAX_BOXES
    try:
        grid_module.MAX_BOXES = 100
        with pytest.raises(ValueError, match="too large"):
            TerrainGrid.build(TerrainCfg(types=("dense_stones",), num_levels=3))
    finally:
        grid_module.MAX_BOXES = old


def test_boxset_validation():
    with pytest.raises(ValueError, match="half extents must be > 0"):
        BoxSet.create([[0, 0, 0]], [[1, 0, 1]])
    with pytest.raises(ValueError, match="unit quaternions"):
        BoxSet.create([[0, 0, 0]], [[1, 1, 1]], [[0, 0, 0, 2.0]])
    with pytest.raises(ValueError, match=r"\(K, 3\)"):
        BoxSet(np.zeros((2, 3)), np.ones((3, 3)), np.zeros((2, 4)))
    b = BoxSet.from_bounds([[0, 0, 0]], [[2, 1, 1]])
    t = b.quarter_turned(1)
    assert np.allclose(t.aabb()[0], [[-1, 0, 0]]) and np.allclose(t.aabb()[1], [[0, 2, 1]])
    r = b.rotated_z(np.pi / 2)
    assert np.allclose(r.aabb()[0], t.aabb()[0]) and np.allclose(r.aabb()[1], t.aabb()[1])
    assert len(BoxSet.concatenate([b, t, BoxSet.empty()])) == 2


# ---------------------------------------------------------------------------------------------------
# export
# ---------------------------------------------------------------------------------------------------


def png_size(data: bytes) -> tuple[int, int]:
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def test_export(tmp_path):
    g = TerrainGrid.build(TerrainCfg(types=("stairs", "air_beams"), num_levels=2))
    paths = export_grid(g, tmp_path / "out")
    assert [p.suffix for p in paths] == [".obj", ".ply"]
    for p in paths:
        m = trimesh.load(p, force="mesh", process=False)
        assert len(m.faces) == g.num_triangles
        assert np.allclose(m.bounds, g.mesh().bounds, atol=1e-5)
    ground = export_grid(g, tmp_path / "g", formats=("stl",), with_ground=True)
    assert len(trimesh.load(ground[0], force="mesh").faces) == g.num_triangles + 2
    with pytest.raises(ValueError, match="unsupported"):
        export_grid(g, tmp_path, formats=("xyz",))
    with pytest.raises(ValueError, match="no boxes"):
        export_grid(TerrainGrid.build(TerrainCfg(num_levels=1)), tmp_path)


def test_overview_png_plain(tmp_path):
    g = TerrainGrid.build(TerrainCfg(types=("stairs", "single_gaps"), num_levels=2))
    paths = overview_png(g, tmp_path / "overview.png", resolution=0.05, use_matplotlib=False)
    assert len(paths) == 2 and paths[1].name == "overview.png.txt"
    data = paths[0].read_bytes()
    w, h = png_size(data)
    assert (w, h) == (160, 160)
    # decode: the single IDAT holds h rows of (filter byte + 3 w bytes)
    n = struct.unpack(">I", data[33:37])[0]
    raw = zlib.decompress(data[41:41 + n])
    assert len(raw) == h * (1 + 3 * w)
    legend = paths[1].read_text()
    assert "single_gaps" in legend and "stairs" in legend and "gap_width=0.5" in legend


def test_overview_png_matplotlib(tmp_path):
    pytest.importorskip("matplotlib")
    g = TerrainGrid.build(TerrainCfg(types=("beams",), num_levels=2))
    paths = overview_png(g, tmp_path / "o.png", resolution=0.05, use_matplotlib=True)
    assert paths == [tmp_path / "o.png"]
    png_size(paths[0].read_bytes())


# ---------------------------------------------------------------------------------------------------
# curriculum
# ---------------------------------------------------------------------------------------------------


def test_update_levels():
    levels = torch.tensor([0, 0, 3, 3, 5, 9, 9, 4, 9])
    success = torch.tensor([True, False, True, False, True, True, False, True, True])
    done = torch.tensor([True, True, True, True, False, True, True, False, False])
    before = levels.clone()
    gen = torch.Generator().manual_seed(0)
    new = update_levels(levels, success, done, 10, gen)
    assert torch.equal(levels, before), "input untouched"
    assert new.dtype == torch.long
    assert new[[0, 1, 2, 3, 4, 6, 7, 8]].tolist() == [1, 0, 4, 2, 5, 8, 4, 9]
    assert 0 <= int(new[5]) < 10
    # the top level: successes go to a uniformly random level
    n = 20000
    top = torch.full((n,), 9)
    out = update_levels(top, torch.ones(n, dtype=torch.bool), torch.ones(n, dtype=torch.bool), 10,
                        torch.Generator().manual_seed(1))
    hist = torch.bincount(out, minlength=10).float() / n
    assert out.min() >= 0 and out.max() <= 9 and (hist - 0.1).abs().max() < 0.02
    # failures at the top go down one; a single level stays 0
    fail = update_levels(top[:3], torch.zeros(3, dtype=torch.bool), torch.ones(3, dtype=torch.bool), 10)
    assert fail.tolist() == [8] * 3
    assert update_levels(torch.zeros(4, dtype=torch.long), torch.tensor([True, False, True, False]),
                         torch.ones(4, dtype=torch.bool), 1).tolist() == [0] * 4
    # deterministic with a generator
    a = update_levels(top, torch.ones(n, dtype=torch.bool), torch.ones(n, dtype=torch.bool), 10,
                      torch.Generator().manual_seed(1))
    assert torch.equal(a, out)
    with pytest.raises(ValueError):
        update_levels(levels, success[:3], done, 10)
    with pytest.raises(ValueError):
        update_levels(levels, success, done, 0)


def test_level_stats_and_init():
    levels = torch.tensor([0, 2, 4, 1, 1, 7])
    types = torch.tensor([0, 0, 0, 1, 1, 1])
    success = torch.tensor([True, False, True, True, True, False])
    done = torch.tensor([True, True, False, False, False, True])
    mean, rate = level_stats(levels, types, success, done, 3)
    assert torch.allclose(mean[:2], torch.tensor([2.0, 3.0])) and torch.isnan(mean[2])
    assert torch.allclose(rate[:2], torch.tensor([0.5, 0.0])) and torch.isnan(rate[2])
    init = initial_levels(1000, 3, 10, torch.Generator().manual_seed(0))
    assert init.dtype == torch.long and init.min() == 0 and init.max() == 3
    assert initial_levels(50, 3, 2).max() <= 1
    assert assign_types(7, 3).tolist() == [0, 1, 2, 0, 1, 2, 0]


def test_sample_spawn_points(full_grid):
    g = full_grid
    sp = torch.as_tensor(g.spawn_points, dtype=torch.float32)
    levels = torch.tensor([0, 5, 9, 9])
    types = torch.tensor([1, 2, 3, 10])
    p = sample_spawn_points(sp, levels, types, torch.Generator().manual_seed(0))
    assert p.shape == (4, 3)
    lvl, typ = g.tile_at(p[:, :2].double().numpy())
    assert lvl.tolist() == levels.tolist() and typ.tolist() == types.tolist()


def test_collision_zones_list_every_box_within_reach_of_any_point_of_a_cell():
    from afr_newton.terrain.zones import box_footprints, build_collision_zones

    rng = np.random.default_rng(7)
    k = 300
    angles = rng.uniform(0, np.pi, size=k)
    quats = np.stack([np.zeros(k), np.zeros(k), np.sin(angles / 2), np.cos(angles / 2)], axis=1)
    tilt = rng.uniform(-0.5, 0.5, size=k)  # some boxes tilted about x as well (slopes)
    qx = np.stack([np.sin(tilt / 2), np.zeros(k), np.zeros(k), np.cos(tilt / 2)], axis=1)
    quats = np.array([quat_multiply(a, b) for a, b in zip(quats, qx, strict=True)])
    boxes = BoxSet(rng.uniform(0, 8, size=(k, 3)), rng.uniform(0.02, 0.5, size=(k, 3)), quats)
    radius, cell = 0.9, 0.5
    zones = build_collision_zones(boxes, (0.0, 0.0, 8.0, 8.0), cell_size=cell, radius=radius)
    # the footprint holds every corner of the box
    lo, hi = box_footprints(boxes)
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
    corners = boxes.centers[:, None] + np.einsum("kij,ckj->kci", quat_to_matrix(boxes.quats),
                                                 signs[:, None] * boxes.half_extents[None])
    assert np.all(corners[..., :2] >= lo[:, None] - 1e-9) and np.all(corners[..., :2] <= hi[:, None] + 1e-9)
    # complete: a point anywhere (even off the grid) sees, in its cell's list, every box whose footprint is
    # within the radius; sound: no listed box is farther than the radius plus the cell's diagonal
    pts = rng.uniform(-2.5, 10.5, size=(3000, 2))
    cells = zones.cell_of(pts)
    gap = np.maximum(0.0, np.maximum(lo[None] - pts[:, None], pts[:, None] - hi[None]))
    dist = np.hypot(gap[..., 0], gap[..., 1])  # (points, boxes)
    outside = cells < 0
    assert 100 < outside.sum() < len(pts) - 1000
    assert np.all(dist[outside] > radius)  # no cell: no box within reach either
    for p in np.flatnonzero(~outside):
        listed = set(zones.boxes[cells[p]][zones.boxes[cells[p]] >= 0].tolist())
        assert set(np.flatnonzero(dist[p] <= radius).tolist()) <= listed
        assert all(dist[p, b] <= radius + cell * np.sqrt(2) + 1e-9 for b in listed)
    assert zones.slots == max(1, (zones.boxes >= 0).sum(1).max())
    assert zones.cell_of(np.array([[-50.0, 0.0]]))[0] == -1
    with pytest.raises(ValueError, match="cell_size"):
        build_collision_zones(boxes, (0.0, 0.0, 8.0, 8.0), cell_size=0.0, radius=radius)
