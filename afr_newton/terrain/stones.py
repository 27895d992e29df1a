"""Stepping stones: square prisms from the ground up, in staggered rows filling the tile."""

from __future__ import annotations

import math

import numpy as np

from .geometry import BoxSet
from .tile import Tile, check_difficulty, check_feature_height, check_tile_size, lerp, spawn_on_surface

__all__ = ["make_sparse_stones", "make_dense_stones"]

# Our choices (the paper gives sizes and gaps):
STONE_HEIGHT_JITTER = 0.03  # m, stone tops are feature_height + U(-0.03, 0.03)
STONE_EDGE_MARGIN = 0.05  # m kept free along the tile edges


def _stones(name: str, difficulty, rng, tile_size, size_range, gap_range, feature_height) -> Tile:
    d = check_difficulty(difficulty)
    t = check_tile_size(tile_size)
    hgt = check_feature_height(feature_height)
    s = lerp(size_range, d)
    g = lerp(gap_range, d)
    if not (s > 0.0 and g > 0.0):
        raise ValueError(f"{name}: stone size and gap ranges must be > 0 m, got {size_range}, {gap_range}")
    if hgt <= STONE_HEIGHT_JITTER:
        raise ValueError(f"{name}: feature_height must exceed the stone height jitter ({STONE_HEIGHT_JITTER} m)")
    pitch = s + g
    half = 0.5 * t - STONE_EDGE_MARGIN
    rows = int(math.floor((2.0 * half + g) / pitch + 1e-9))
    if rows < 1:
        raise ValueError(f"{name}: {s:.2f} m stones do not fit a {t} m tile")
    row_y = (np.arange(rows) - 0.5 * (rows - 1)) * pitch
    xs, ys = [], []
    k = np.arange(int(math.ceil(2.0 * half / pitch)) + 2)
    for y in row_y:
        # Each row is shifted along x by a random fraction of the pitch ("xy jitter" that keeps every
        # gap between neighbours in a row, and between rows, exactly g).
        x = -half + 0.5 * s + (rng.uniform(0.0, 1.0) - 1.0) * pitch + k * pitch
        x = x[(x - 0.5 * s >= -half - 1e-12) & (x + 0.5 * s <= half + 1e-12)]
        xs.append(x)
        ys.append(np.full(x.size, y))
    x = np.concatenate(xs)
    y = np.concatenate(ys)
    n = x.size
    tops = hgt + rng.uniform(-STONE_HEIGHT_JITTER, STONE_HEIGHT_JITTER, n)
    boxes = BoxSet.create(np.column_stack([x, y, 0.5 * tops]),
                          np.column_stack([np.full(n, 0.5 * s), np.full(n, 0.5 * s), 0.5 * tops]))
    nearest = np.argsort(np.hypot(x, y), kind="stable")[:16]
    spawn = spawn_on_surface(boxes, np.column_stack([x[nearest], y[nearest]]))
    features = {"stone_size": s, "stone_gap": g, "stone_height": hgt, "num_stones": float(n)}
    return Tile(name, d, t, boxes, spawn, features)


def make_sparse_stones(difficulty: float, rng: np.random.Generator, tile_size: float, ranges,
                       feature_height: float) -> Tile:
    """Square stones s across (``ranges.sparse_stone_size`` at d) with gaps g (``ranges.sparse_stone_gap``
    at d) to their row neighbours and between rows; rows centred on the tile, each shifted along x by
    a random fraction of the pitch; tops at ``feature_height`` +- 3 cm. Spawn points are the top
    centres of the 16 stones nearest the tile centre."""
    return _stones("sparse_stones", difficulty, rng, tile_size, ranges.sparse_stone_size,
                   ranges.sparse_stone_gap, feature_height)


def make_dense_stones(difficulty: float, rng: np.random.Generator, tile_size: float, ranges,
                      feature_height: float) -> Tile:
    """As ``make_sparse_stones`` with ``ranges.dense_stone_size`` and ``ranges.dense_stone_gap``."""
    return _stones("dense_stones", difficulty, rng, tile_size, ranges.dense_stone_size,
                   ranges.dense_stone_gap, feature_height)
