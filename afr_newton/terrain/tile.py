"""One terrain tile: its boxes, where robots start on it, and the numbers that characterise it.

Also the small helpers every generator shares (difficulty check, linear range mapping, spawn points
on the exact surface) and the trivial ``flat`` generator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .geometry import BoxSet, surface_height

__all__ = ["Tile", "MAX_SPAWN_POINTS", "MIN_TILE_SIZE", "check_difficulty", "lerp", "spawn_on_surface", "make_flat"]

# Generators return at most this many spawn points per tile; the grid pads every tile to exactly
# this many (TerrainGrid.spawn_points has a fixed shape for the GPU side).
MAX_SPAWN_POINTS = 16

# Smallest tile the generators accept, m (our choice: a lying Go1 is ~0.7 m long; the features and a
# margin around them need about 2 m; EnvCfg.validate allows > 1 m, the terrain needs this much).
MIN_TILE_SIZE = 2.0


@dataclass
class Tile:
    """A square tile in tile-local coordinates: centre at x = y = 0, ground plane z = 0, every box
    inside the footprint ``|x|, |y| <= tile_size / 2``.

    - ``boxes``: the geometry (an empty set for flat ground).
    - ``spawn_points`` (S, 3), 1 <= S <= 16: points on the hard features (on a beam, at a gap edge, on
      stones, on a stair run, on the slope; the centre for flat) with z = the exact surface height.
    - ``features``: the characteristic numbers of the tile (e.g. ``step_height``), equal to the
      difficulty's value of the corresponding ``TerrainRanges`` entry and measurable from the boxes.
    """

    name: str
    difficulty: float
    tile_size: float
    boxes: BoxSet
    spawn_points: np.ndarray
    features: dict[str, float] = field(default_factory=dict)

    def quarter_turned(self, k: int) -> Tile:
        """The same tile rotated by k * 90 degrees about its centre (exact, see BoxSet.quarter_turned)."""
        k = int(k) % 4
        x, y, z = self.spawn_points[:, 0], self.spawn_points[:, 1], self.spawn_points[:, 2]
        xy = {0: (x, y), 1: (-y, x), 2: (-x, -y), 3: (y, -x)}[k]
        spawn = np.stack([xy[0], xy[1], z], axis=1)
        return Tile(self.name, self.difficulty, self.tile_size, self.boxes.quarter_turned(k), spawn,
                    dict(self.features))


def check_difficulty(difficulty) -> float:
    """``difficulty`` as a float in [0, 1], or a ValueError that says so."""
    try:
        d = float(difficulty)
    except (TypeError, ValueError):
        raise ValueError(f"terrain difficulty must be a number in [0, 1], got {difficulty!r}") from None
    if not (math.isfinite(d) and 0.0 <= d <= 1.0):
        raise ValueError(
            f"terrain difficulty must be in [0, 1] (0 = easiest end of the TerrainRanges entry, "
            f"1 = hardest), got {difficulty!r}"
        )
    return d


def lerp(value_range, d: float) -> float:
    """The range's first value at d = 0, its second at d = 1, linear in between (exact at the ends)."""
    a, b = (float(v) for v in value_range)
    return (1.0 - d) * a + d * b


def check_tile_size(tile_size) -> float:
    t = float(tile_size)
    if not (math.isfinite(t) and t >= MIN_TILE_SIZE):
        raise ValueError(
            f"TerrainCfg.tile_size must be >= {MIN_TILE_SIZE} m for the terrain generators, got {tile_size!r}"
        )
    return t


def check_feature_height(feature_height) -> float:
    h = float(feature_height)
    if not (math.isfinite(h) and h > 0.0):
        raise ValueError(f"TerrainCfg.feature_height must be > 0 m, got {feature_height!r}")
    return h


def spawn_on_surface(boxes: BoxSet, xy) -> np.ndarray:
    """(S, 3) points at ``xy`` (S, 2) with z = the exact surface height of ``boxes`` there; at most
    ``MAX_SPAWN_POINTS`` (the first ones are kept)."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)[:MAX_SPAWN_POINTS]
    if xy.shape[0] == 0:
        raise ValueError("a tile needs at least one spawn point")
    z = surface_height(boxes, xy)
    return np.concatenate([xy, z[:, None]], axis=1)


def make_flat(difficulty: float, rng: np.random.Generator, tile_size: float, ranges=None,
              feature_height: float = 0.0) -> Tile:
    """Flat ground: no boxes (the ground plane is the physics side's); one spawn point at the centre."""
    d = check_difficulty(difficulty)
    t = check_tile_size(tile_size)
    return Tile("flat", d, t, BoxSet.empty(), np.zeros((1, 3)), {})
