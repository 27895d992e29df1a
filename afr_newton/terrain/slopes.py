"""Continuous ground: the rough slope (training) and uneven ground (evaluation only)."""

from __future__ import annotations

import math

import numpy as np

from .geometry import BoxSet, quat_from_axis_angle, quat_multiply
from .tile import Tile, check_difficulty, check_feature_height, check_tile_size, lerp, spawn_on_surface

__all__ = ["make_slope", "make_uneven"]

# --- slope: our choices (the paper gives only the angle range) --------------------------------------
SLOPE_SLAB_THICKNESS = 0.2  # m, thickness of each tilted slab (anything thicker than the plates)
# Roughness: thin plates lying parallel to the slope, randomly yawed about its normal, sticking out of
# it by a random 1-3 cm, so every walkable face keeps exactly the slope's angle.
SLOPE_PLATE_HALF_SIZE = (0.08, 0.25)  # m, random half side lengths of a plate
SLOPE_PLATE_PROTRUSION = (0.01, 0.03)  # m above the slope plane
SLOPE_PLATE_HALF_THICKNESS = 0.025  # m (5 cm plates: the part not sticking out is inside the slab)
SLOPE_PLATE_DENSITY = 1.25  # plates per m^2 of tile
SLOPE_PLATE_MARGIN = 0.06  # m kept free of plates along the slab edges (keeps them inside the tile)

# --- uneven: our choices around the paper's +-0.25 m ------------------------------------------------
UNEVEN_CELL_SIZE = (0.4, 0.5)  # m, the cell size of a tile is drawn in this range (cells divide the tile)
UNEVEN_MIN_TOP = 0.05  # m, lowest cell top at full amplitude: mean height = amplitude + this


def make_slope(difficulty: float, rng: np.random.Generator, tile_size: float, ranges, feature_height: float) -> Tile:
    """A rough ridge: two slabs tilted by the slope angle rise from z = 0 at the tile's x edges to a
    crest along the y axis at x = 0 (crest height (tile_size / 2) tan(angle)), each covered with
    thin roughness plates parallel to it. Angle = ``ranges.slope_deg`` at d. At 0 degrees only the
    plates remain (on the ground). Spawn points lie on the middle half of both slopes."""
    d = check_difficulty(difficulty)
    t = check_tile_size(tile_size)
    check_feature_height(feature_height)
    deg = lerp(ranges.slope_deg, d)
    if not (0.0 <= deg <= 45.0):
        raise ValueError(f"TerrainRanges.slope_deg must lie in [0, 45] degrees, got {ranges.slope_deg}")
    theta = math.radians(deg)
    half = 0.5 * t
    crest = half * math.tan(theta)
    length = half / math.cos(theta)  # slab length along the slope
    ey = np.array([0.0, 1.0, 0.0])
    n_plates = max(1, int(round(SLOPE_PLATE_DENSITY * half * t)))  # per face

    centers, halves, quats, spawn_xy = [], [], [], []
    for side in (-1.0, 1.0):  # -1: the face rising from x = -T/2 to the crest; +1: falling to x = +T/2
        phi = side * theta  # rotation about +y: local x along the face (towards +x), local z its normal
        q_face = quat_from_axis_angle([0.0, 1.0, 0.0], np.float64(phi))
        ex = np.array([math.cos(phi), 0.0, -math.sin(phi)])
        nz = np.array([math.sin(phi), 0.0, math.cos(phi)])
        mid = np.array([side * 0.5 * half, 0.0, 0.5 * crest])  # middle of the face's top
        if crest > 0.0:  # at 0 degrees the slab would lie under the ground plane: plates only
            centers.append(mid - 0.5 * SLOPE_SLAB_THICKNESS * nz)
            halves.append([0.5 * length, half, 0.5 * SLOPE_SLAB_THICKNESS])
            quats.append(q_face)
        # plates
        a = rng.uniform(*SLOPE_PLATE_HALF_SIZE, size=(n_plates, 2))
        r = np.hypot(a[:, 0], a[:, 1]) + SLOPE_PLATE_MARGIN
        u = rng.uniform(-1.0, 1.0, n_plates) * np.maximum(0.5 * length - r, 0.0)
        v = rng.uniform(-1.0, 1.0, n_plates) * np.maximum(half - r, 0.0)
        p = rng.uniform(*SLOPE_PLATE_PROTRUSION, n_plates)
        yaw = rng.uniform(0.0, math.pi, n_plates)
        lift = p - SLOPE_PLATE_HALF_THICKNESS  # plate centre above the slope plane, along its normal
        c = mid[None] + u[:, None] * ex[None] + v[:, None] * ey[None] + lift[:, None] * nz[None]
        centers.extend(c)
        halves.extend(np.column_stack([a, np.full(n_plates, SLOPE_PLATE_HALF_THICKNESS)]))
        quats.extend(quat_multiply(q_face[None], quat_from_axis_angle([0.0, 0.0, 1.0], yaw)))
        # spawn: the middle half of the face
        su = rng.uniform(-0.25, 0.25, 8) * length
        sv = rng.uniform(-0.25, 0.25, 8) * t
        sp = mid[None] + su[:, None] * ex[None] + sv[:, None] * ey[None]
        spawn_xy.extend(sp[:, :2])
    boxes = BoxSet(np.array(centers), np.array(halves), np.array(quats))
    spawn = spawn_on_surface(boxes, np.array(spawn_xy))
    features = {
        "slope_deg": deg,
        "crest_height": crest,
        "roughness": float(SLOPE_PLATE_PROTRUSION[1]),
    }
    return Tile("slope", d, t, boxes, spawn, features)


def make_uneven(difficulty: float, rng: np.random.Generator, tile_size: float, ranges, feature_height: float) -> Tile:
    """Evaluation-only uneven ground: the tile is divided into n x n square cells of 0.4-0.5 m (n drawn
    per tile), each a box from z = 0 to a random top ``mean + U(-a, a)``, with one cell exactly at
    ``mean + a`` and one at ``mean - a``. Amplitude a = d * ``ranges.uneven_amplitude`` (0 at d = 0,
    the paper's +-0.25 m at d = 1); mean = uneven_amplitude + 5 cm, the same at every d."""
    d = check_difficulty(difficulty)
    t = check_tile_size(tile_size)
    check_feature_height(feature_height)
    full = float(ranges.uneven_amplitude)
    if not (math.isfinite(full) and full >= 0.0):
        raise ValueError(f"TerrainRanges.uneven_amplitude must be >= 0 m, got {full!r}")
    amp = lerp((0.0, full), d)
    mean = full + UNEVEN_MIN_TOP
    n_lo = math.ceil(t / UNEVEN_CELL_SIZE[1] - 1e-9)
    n_hi = math.floor(t / UNEVEN_CELL_SIZE[0] + 1e-9)
    n = int(rng.integers(n_lo, max(n_hi, n_lo) + 1))
    cell = t / n
    tops = mean + rng.uniform(-amp, amp, size=(n, n))
    if amp > 0.0:
        flat = tops.ravel()
        hi, lo = int(np.argmax(flat)), int(np.argmin(flat))
        if hi == lo:
            lo = (hi + 1) % flat.size
        flat[hi], flat[lo] = mean + amp, mean - amp
        tops = flat.reshape(n, n)
    edges = -0.5 * t + cell * np.arange(n + 1)
    edges[-1] = 0.5 * t
    ix, iy = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    lo = np.column_stack([edges[ix.ravel()], edges[iy.ravel()], np.zeros(n * n)])
    hi = np.column_stack([edges[ix.ravel() + 1], edges[iy.ravel() + 1], tops.ravel()])
    boxes = BoxSet.from_bounds(lo, hi)
    reach = min(1.0, 0.25 * t)
    spawn = spawn_on_surface(boxes, rng.uniform(-reach, reach, size=(16, 2)))
    features = {"amplitude": amp, "cell_size": cell, "mean_height": mean}
    return Tile("uneven", d, t, boxes, spawn, features)
