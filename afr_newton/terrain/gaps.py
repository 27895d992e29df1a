"""Platforms separated by a gap down to the ground plane."""

from __future__ import annotations

import numpy as np

from .geometry import BoxSet
from .tile import Tile, check_difficulty, check_feature_height, check_tile_size, lerp, spawn_on_surface

__all__ = ["make_single_gaps"]

# Our choices (the paper gives only the gap width range):
GAP_PLATFORM_HALF_FRACTION = (0.15, 0.25)  # central platform half size, as a fraction of the tile size
GAP_MIN_PLATFORM_HALF = 0.2  # m
GAP_MIN_OUTER_WIDTH = 0.3  # m, the surrounding platform is at least this wide
GAP_SPAWN_EDGE_DISTANCE = 0.15  # m from a gap edge, on the platform


def make_single_gaps(difficulty: float, rng: np.random.Generator, tile_size: float, ranges,
                     feature_height: float) -> Tile:
    """A square central platform (random half size p, 0.15-0.25 of the tile size) and a surrounding
    platform out to the tile edge, both boxes from the ground to ``feature_height``, with a ring gap of
    width g = ``ranges.gap_width`` at d between them on all four sides (5 boxes). Spawn points lie
    0.15 m from a gap edge, 8 on the central platform and 8 on the surrounding one."""
    d = check_difficulty(difficulty)
    t = check_tile_size(tile_size)
    hgt = check_feature_height(feature_height)
    g = lerp(ranges.gap_width, d)
    if not g > 0.0:
        raise ValueError(f"TerrainRanges.gap_width must be > 0 m, got {ranges.gap_width}")
    half = 0.5 * t
    p = rng.uniform(*GAP_PLATFORM_HALF_FRACTION) * t
    p = max(GAP_MIN_PLATFORM_HALF, min(p, half - g - GAP_MIN_OUTER_WIDTH))
    a = p + g  # inner half size of the surrounding platform
    if a >= half:
        raise ValueError(f"single_gaps: a {g:.2f} m gap does not fit a {t} m tile; use a larger tile_size")
    lo = [[-p, -p, 0.0], [-half, a, 0.0], [-half, -half, 0.0], [a, -a, 0.0], [-half, -a, 0.0]]
    hi = [[p, p, hgt], [half, half, hgt], [half, -a, hgt], [half, a, hgt], [-a, a, hgt]]
    boxes = BoxSet.from_bounds(lo, hi)
    e = min(GAP_SPAWN_EDGE_DISTANCE, 0.5 * p, 0.5 * (half - a))
    along = rng.uniform(-0.6, 0.6, 16) * p
    dist = np.where(np.arange(16) < 8, p - e, a + e)  # 8 inside the gap, 8 outside it
    side = np.arange(16) % 4
    cs = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])[side]  # outward normal of the side
    xy = cs * dist[:, None] + cs[:, ::-1] * np.array([1.0, -1.0]) * along[:, None]
    spawn = spawn_on_surface(boxes, xy)
    features = {"gap_width": g, "platform_half_size": float(p), "platform_height": hgt}
    return Tile("single_gaps", d, t, boxes, spawn, features)
