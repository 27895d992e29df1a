"""Blocks standing on the ground: discrete obstacles and pyramid stairs."""

from __future__ import annotations

import math

import numpy as np

from .geometry import BoxSet, quat_from_axis_angle
from .tile import Tile, check_difficulty, check_feature_height, check_tile_size, lerp, spawn_on_surface

__all__ = ["make_discrete_obstacles", "make_stairs"]

# --- discrete obstacles: our choices (the paper gives only the height range) ------------------------
OBSTACLE_DENSITY = 1.5  # obstacles per m^2 of tile (24 on a 4 m tile)
OBSTACLE_HALF_SIZE = (0.15, 0.5)  # m, random half side lengths (obstacles 0.3-1.0 m across)
OBSTACLE_MIN_HEIGHT_FRACTION = 0.5  # heights are drawn in [0.5 h, h]; the tallest is exactly h
SPAWN_EDGE_CLEARANCE = 0.6  # m: spawn points keep this far from the tile edge where the tile allows

# --- stairs: our choice ------------------------------------------------------------------------------
STAIR_MIN_PLATFORM_HALF = 0.5  # m, the central platform (top or bottom) is at least 1 m across


def make_discrete_obstacles(difficulty: float, rng: np.random.Generator, tile_size: float, ranges,
                            feature_height: float) -> Tile:
    """Randomly placed, randomly yawed rectangular blocks on the ground (they may overlap), 0.3-1 m
    across, heights drawn in [h/2, h] with the first exactly h; h = ``ranges.obstacle_height`` at d.
    Spawn points are the top centres of the (up to 16) obstacles nearest the tile centre."""
    d = check_difficulty(difficulty)
    t = check_tile_size(tile_size)
    check_feature_height(feature_height)
    h = lerp(ranges.obstacle_height, d)
    if not h > 0.0:
        raise ValueError(f"TerrainRanges.obstacle_height must be > 0 m, got {ranges.obstacle_height}")
    n = max(1, int(round(OBSTACLE_DENSITY * t * t)))
    a = rng.uniform(*OBSTACLE_HALF_SIZE, size=(n, 2))
    yaw = rng.uniform(0.0, math.pi, n)
    c, s = np.abs(np.cos(yaw)), np.abs(np.sin(yaw))
    ext = np.column_stack([c * a[:, 0] + s * a[:, 1], s * a[:, 0] + c * a[:, 1]])  # xy AABB half size
    ext = np.minimum(ext, 0.5 * t)
    xy = rng.uniform(-1.0, 1.0, size=(n, 2)) * (0.5 * t - ext)
    heights = rng.uniform(OBSTACLE_MIN_HEIGHT_FRACTION * h, h, n)
    heights[0] = h
    centers = np.column_stack([xy, 0.5 * heights])
    halves = np.column_stack([a, 0.5 * heights])
    boxes = BoxSet(centers, halves, quat_from_axis_angle([0.0, 0.0, 1.0], yaw))
    reach = max(0.5 * t - SPAWN_EDGE_CLEARANCE, 0.25 * t)
    inner = np.flatnonzero(np.abs(xy).max(axis=1) <= reach)
    if inner.size == 0:
        inner = np.arange(n)
    order = inner[np.argsort(np.hypot(xy[inner, 0], xy[inner, 1]), kind="stable")]
    spawn = spawn_on_surface(boxes, xy[order[:16]])
    features = {"obstacle_height": h, "num_obstacles": float(n)}
    return Tile("discrete_obstacles", d, t, boxes, spawn, features)


def make_stairs(difficulty: float, rng: np.random.Generator, tile_size: float, ranges, feature_height: float) -> Tile:
    """Pyramid stairs around the tile centre, going up to it or down into it (drawn by the rng).

    From the tile edge inwards there are m square rings of tread depth w, then a central platform of
    half size ``T/2 - m w`` (>= 0.5 m). Going up, ring k (k = 0 at the edge) stands h (k + 1) tall and
    the platform h (m + 1); going down, ring k stands h (m - k) tall and the platform is the ground.
    Every riser is h = ``ranges.stair_height`` at d, every ring's tread w = ``ranges.stair_depth``
    at d. Each ring is four non-overlapping boxes from the ground up. Spawn points lie at mid-tread of
    the rings 0.6 m to T/2 - 0.5 m from the centre, on all four sides."""
    d = check_difficulty(difficulty)
    t = check_tile_size(tile_size)
    check_feature_height(feature_height)
    h = lerp(ranges.stair_height, d)
    w = lerp(ranges.stair_depth, d)
    if not (h > 0.0 and w > 0.0):
        raise ValueError(f"TerrainRanges.stair_height and stair_depth must be > 0 m, got "
                         f"{ranges.stair_height}, {ranges.stair_depth}")
    half = 0.5 * t
    m = max(0, int(math.floor((half - STAIR_MIN_PLATFORM_HALF) / w + 1e-9)))
    up = bool(rng.integers(2))
    outer = half - w * np.arange(m + 1)  # outer[k]: outer half size of ring k; outer[m]: the platform's
    outer[0] = half
    lo, hi = [], []
    for k in range(m):
        top = h * (k + 1) if up else h * (m - k)
        a, b = outer[k], outer[k + 1]
        # two strips across the full ring width along x (at +y and -y), two between them (at +x, -x)
        lo += [[-a, b, 0.0], [-a, -a, 0.0], [b, -b, 0.0], [-a, -b, 0.0]]
        hi += [[a, a, top], [a, -b, top], [a, b, top], [-b, b, top]]
    platform = outer[m]
    if up:
        lo.append([-platform, -platform, 0.0])
        hi.append([platform, platform, h * (m + 1)])
    boxes = BoxSet.from_bounds(np.array(lo).reshape(-1, 3), np.array(hi).reshape(-1, 3))
    # spawn points: mid-tread of the middle rings, 4 sides, random positions along each side
    mids = outer[:m] - 0.5 * w
    rings = np.flatnonzero((mids >= 0.6) & (mids <= half - 0.5))
    if rings.size == 0:
        rings = np.arange(m)
    if rings.size:
        ring = rings[rng.integers(rings.size, size=16)]
        r = mids[ring]
        along = rng.uniform(-0.7, 0.7, 16) * outer[ring + 1]
        side = np.arange(16) % 4
        xy = np.where(side[:, None] == 0, np.column_stack([r, along]),
             np.where(side[:, None] == 1, np.column_stack([-along, r]),
             np.where(side[:, None] == 2, np.column_stack([-r, -along]), np.column_stack([along, -r]))))
    else:
        xy = np.zeros((1, 2))
    spawn = spawn_on_surface(boxes, xy)
    features = {"step_height": h, "step_depth": w, "num_steps": float(m + 1 if up else m),
                "direction": 1.0 if up else -1.0, "platform_half_size": float(platform)}
    return Tile("stairs", d, t, boxes, spawn, features)
