"""Collision zones: which terrain boxes a robot standing anywhere in a cell of the grid can touch.

Newton's broad phase appends every shared static shape (world -1) to each world's candidate list, so
with the terrain as ~2,000 global boxes each of thousands of worlds sorts and sweeps all of them every
substep. With ``TerrainCfg.collision = "per_world"`` each world instead owns a few static box slots that
hold copies of the boxes near its robot (the env refreshes them when the robot's base enters another
cell). This module is the host-side table behind that: the grid's xy extent is cut into square cells
of ``cell_size``; cell c lists every box whose xy footprint comes within ``radius`` of the cell's
square (so of any base position inside it).

``radius`` must bound how far any part of the robot reaches from its base in xy (plus how far the
base may move between two refreshes); the env derives it from the robot model (``Scene.robot_reach``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import BoxSet, quat_to_matrix

__all__ = ["CollisionZones", "box_footprints", "build_collision_zones"]


@dataclass(frozen=True)
class CollisionZones:
    """``boxes[c, k]``: k-th box (index into the grid's ``BoxSet``) near cell c, -1 padding.
    Cell c = ix * ny + iy covers x in [x0 + ix * cell_size, x0 + (ix + 1) * cell_size) and the same in y."""

    x0: float
    y0: float
    cell_size: float
    nx: int
    ny: int
    radius: float
    boxes: np.ndarray  # (nx * ny, slots) int32

    @property
    def slots(self) -> int:
        """Box slots each world needs: the most boxes any cell lists (at least 1)."""
        return int(self.boxes.shape[1])

    def cell_of(self, xy) -> np.ndarray:
        """Cell index of each xy (..., 2); -1 outside the cells."""
        xy = np.asarray(xy, dtype=np.float64)
        ix = np.floor((xy[..., 0] - self.x0) / self.cell_size).astype(np.int64)
        iy = np.floor((xy[..., 1] - self.y0) / self.cell_size).astype(np.int64)
        inside = (ix >= 0) & (ix < self.nx) & (iy >= 0) & (iy < self.ny)
        return np.where(inside, ix * self.ny + iy, -1)


def box_footprints(boxes: BoxSet) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) (K, 2) corners of each box's axis-aligned xy footprint (rotation included)."""
    if len(boxes) == 0:
        return np.zeros((0, 2)), np.zeros((0, 2))
    rot = quat_to_matrix(boxes.quats)  # (K, 3, 3), columns are the box axes
    half = np.einsum("kij,kj->ki", np.abs(rot), boxes.half_extents)  # world half extents
    return boxes.centers[:, :2] - half[:, :2], boxes.centers[:, :2] + half[:, :2]


def build_collision_zones(boxes: BoxSet, extent: tuple[float, float, float, float], *, cell_size: float,
                          radius: float) -> CollisionZones:
    """Cells of ``cell_size`` [m] over ``extent`` (x_min, y_min, x_max, y_max; grown to hold every box's
    footprint) widened by ``radius``; each lists the boxes whose footprint lies within ``radius`` [m] of
    the cell's square. A point outside all cells has no box within ``radius``."""
    if not cell_size > 0.0:
        raise ValueError(f"collision zone cell_size must be > 0 m, got {cell_size}")
    if not radius > 0.0:
        raise ValueError(f"collision zone radius must be > 0 m, got {radius}")
    lo, hi = box_footprints(boxes)
    x_min, y_min, x_max, y_max = extent
    if len(boxes):  # cover every box even where it overhangs the extent
        x_min, y_min = min(x_min, lo[:, 0].min()), min(y_min, lo[:, 1].min())
        x_max, y_max = max(x_max, hi[:, 0].max()), max(y_max, hi[:, 1].max())
    x0, y0 = x_min - radius, y_min - radius
    nx = max(1, int(np.ceil((x_max + radius - x0) / cell_size)))
    ny = max(1, int(np.ceil((y_max + radius - y0) / cell_size)))
    ix, iy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    c_lo = np.stack([x0 + ix.ravel() * cell_size, y0 + iy.ravel() * cell_size], axis=-1)  # (C, 2)
    c_hi = c_lo + cell_size
    lists = []
    chunk = max(1, 4_000_000 // max(len(boxes), 1))  # bound the (cells x boxes) temporaries
    for s in range(0, len(c_lo), chunk):
        a_lo, a_hi = c_lo[s:s + chunk, None], c_hi[s:s + chunk, None]
        gap = np.maximum(0.0, np.maximum(lo[None] - a_hi, a_lo - hi[None]))  # (c, K, 2) per-axis separation
        near = np.hypot(gap[..., 0], gap[..., 1]) <= radius
        lists += [np.flatnonzero(row) for row in near]
    slots = max(1, max((len(li) for li in lists), default=0))
    table = np.full((len(lists), slots), -1, dtype=np.int32)
    for c, li in enumerate(lists):
        table[c, : len(li)] = li
    return CollisionZones(x0=float(x0), y0=float(y0), cell_size=float(cell_size), nx=nx, ny=ny,
                          radius=float(radius), boxes=table)
