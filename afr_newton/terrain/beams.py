"""Beams: floating narrow beams (air beams), parallel beams from the ground (beams), and beams sticking
out of a support block over empty space (cantilever beams, evaluation only)."""

from __future__ import annotations

import math

import numpy as np

from .geometry import BoxSet
from .tile import Tile, check_difficulty, check_feature_height, check_tile_size, lerp, spawn_on_surface

__all__ = ["make_air_beams", "make_beams", "make_cantilever_beams"]

BEAM_EDGE_MARGIN = 0.05  # m kept free along the tile edges (no box touches a neighbouring tile)

# --- air beams: our choices (the paper gives width and height) ---------------------------------------
AIR_BEAM_THICKNESS = 0.06  # m; at most half the beam height, so there is always free space below
AIR_BEAM_PITCH = (0.8, 1.1)  # m between beam centre lines (free space beside each beam)

# --- beams: widths drawn in [w, 1.25 w] (the narrowest exactly w), spacings in [0.75 s, s] (the widest
# exactly s): "varying widths and spacings" while the hardest width/spacing is the range's value at d.
BEAM_WIDTH_SPREAD = 1.25
BEAM_SPACING_SPREAD = 0.75

# --- cantilever beams (evaluation only): our choices ---------------------------------------------------
CANTILEVER_BLOCK_DEPTH = 0.6  # m, the support block along the beams
CANTILEVER_EMBED = 0.2  # m of each beam inside the block (its top flush with the block's)
CANTILEVER_THICKNESS = 0.08  # m
CANTILEVER_PITCH = (0.9, 1.1)  # m between beam centre lines


def _parallel_offsets(rng, pitch_range, width, half):
    """Centre-line offsets k * pitch + shift of parallel beams of ``width`` that fit in |y| <= half."""
    pitch = rng.uniform(*pitch_range)
    shift = rng.uniform(-0.1, 0.1) * pitch
    kmax = int(math.ceil(half / pitch)) + 1
    off = np.arange(-kmax, kmax + 1) * pitch + shift
    return off[np.abs(off) + 0.5 * width <= half + 1e-12]


def _spawn_along(rng, offsets, x_range, count_beams):
    """16 points on the centre lines of the ``count_beams`` beams nearest the centre, x in x_range."""
    order = np.argsort(np.abs(offsets), kind="stable")[:count_beams]
    beam = order[np.arange(16) % order.size]
    x = rng.uniform(*x_range, 16)
    return np.column_stack([x, offsets[beam]])


def make_air_beams(difficulty: float, rng: np.random.Generator, tile_size: float, ranges,
                   feature_height: float) -> Tile:
    """Parallel floating beams across the tile (random direction, random pitch 0.8-1.1 m), each a box of
    width w = ``ranges.air_beam_width`` at d whose top is h = ``ranges.air_beam_height`` at d above
    the ground and whose bottom is min(6 cm, h/2) lower, so there is free space below and beside.
    Spawn points lie on the top centre lines of the two beams nearest the tile centre, |x| <= 1 m."""
    d = check_difficulty(difficulty)
    t = check_tile_size(tile_size)
    check_feature_height(feature_height)
    w = lerp(ranges.air_beam_width, d)
    h = lerp(ranges.air_beam_height, d)
    if not (w > 0.0 and h > 0.0):
        raise ValueError(f"TerrainRanges.air_beam_width and air_beam_height must be > 0 m, got "
                         f"{ranges.air_beam_width}, {ranges.air_beam_height}")
    half = 0.5 * t - BEAM_EDGE_MARGIN
    thick = min(AIR_BEAM_THICKNESS, 0.5 * h)
    off = _parallel_offsets(rng, AIR_BEAM_PITCH, w, half)
    n = off.size
    centers = np.column_stack([np.zeros(n), off, np.full(n, h - 0.5 * thick)])
    halves = np.column_stack([np.full(n, half), np.full(n, 0.5 * w), np.full(n, 0.5 * thick)])
    boxes = BoxSet.create(centers, halves)
    reach = min(1.0, half - 0.3)
    xy = _spawn_along(rng, off, (-reach, reach), 2)
    tile = Tile("air_beams", d, t, boxes, spawn_on_surface(boxes, xy),
                {"beam_width": w, "beam_height": h, "beam_thickness": thick, "num_beams": float(n)})
    return tile.quarter_turned(int(rng.integers(4)))


def make_beams(difficulty: float, rng: np.random.Generator, tile_size: float, ranges, feature_height: float) -> Tile:
    """Parallel beams across the tile (random direction), boxes from the ground to ``feature_height``,
    with widths in [w, 1.25 w] and spacings in [0.75 s, s]: the narrowest beam is exactly
    w = ``ranges.beam_width`` at d and the widest spacing exactly s = ``ranges.beam_spacing`` at d. The
    pattern is centred with a random shift. Spawn points lie on the top centre lines of the four beams
    nearest the tile centre."""
    d = check_difficulty(difficulty)
    t = check_tile_size(tile_size)
    hgt = check_feature_height(feature_height)
    w = lerp(ranges.beam_width, d)
    s = lerp(ranges.beam_spacing, d)
    if not (w > 0.0 and s > 0.0):
        raise ValueError(f"TerrainRanges.beam_width and beam_spacing must be > 0 m, got "
                         f"{ranges.beam_width}, {ranges.beam_spacing}")
    half = 0.5 * t - BEAM_EDGE_MARGIN
    span = 2.0 * half
    nmax = int(math.ceil(span / (w + BEAM_SPACING_SPREAD * s))) + 2
    widths = rng.uniform(w, BEAM_WIDTH_SPREAD * w, nmax)
    gaps = rng.uniform(BEAM_SPACING_SPREAD * s, s, nmax)
    n = int(np.searchsorted(np.cumsum(widths + gaps) - gaps, span, side="right"))  # beams that fit
    while n >= 1:
        wn, gn = widths[:n].copy(), gaps[: n - 1].copy()
        wn[n // 2] = w
        if n >= 2:
            gn[(n - 1) // 2] = s
        extent = wn.sum() + gn.sum()
        if extent <= span + 1e-12:
            break
        n -= 1
    if n < 1:
        raise ValueError(f"beams: a {w:.2f} m beam does not fit a {t} m tile")
    shift = rng.uniform(-0.5, 0.5) * (span - extent)
    left = -0.5 * extent + shift + np.concatenate([[0.0], np.cumsum(wn[:-1] + gn)])
    off = left + 0.5 * wn
    centers = np.column_stack([np.zeros(n), off, np.full(n, 0.5 * hgt)])
    halves = np.column_stack([np.full(n, half), 0.5 * wn, np.full(n, 0.5 * hgt)])
    boxes = BoxSet.create(centers, halves)
    reach = min(1.0, half - 0.3)
    xy = _spawn_along(rng, off, (-reach, reach), 4)
    features = {"beam_width": w, "beam_spacing": s, "beam_height": hgt, "num_beams": float(n)}
    tile = Tile("beams", d, t, boxes, spawn_on_surface(boxes, xy), features)
    return tile.quarter_turned(int(rng.integers(4)))


def make_cantilever_beams(difficulty: float, rng: np.random.Generator, tile_size: float, ranges,
                          feature_height: float) -> Tile:
    """Evaluation only: a support block along one tile edge (0.6 m deep, ``feature_height`` tall, the
    full tile width) and parallel beams of width w = ``ranges.cantilever_width`` at d fixed in it
    (tops flush with the block's, 8 cm thick) that stick out over empty space to the opposite edge.
    The side the block is on is random. Spawn points lie on the free part of the two beams nearest
    the tile centre."""
    d = check_difficulty(difficulty)
    t = check_tile_size(tile_size)
    hgt = check_feature_height(feature_height)
    w = lerp(ranges.cantilever_width, d)
    if not w > 0.0:
        raise ValueError(f"TerrainRanges.cantilever_width must be > 0 m, got {ranges.cantilever_width}")
    half = 0.5 * t - BEAM_EDGE_MARGIN
    thick = min(CANTILEVER_THICKNESS, 0.5 * hgt)
    x_block = -half + CANTILEVER_BLOCK_DEPTH  # the block's free face
    off = _parallel_offsets(rng, CANTILEVER_PITCH, w, half)
    n = off.size
    x0 = x_block - CANTILEVER_EMBED
    lo = [[-half, -half, 0.0]] + [[x0, o - 0.5 * w, hgt - thick] for o in off]
    hi = [[x_block, half, hgt]] + [[half, o + 0.5 * w, hgt] for o in off]
    boxes = BoxSet.from_bounds(lo, hi)
    free = (x_block + 0.4, max(x_block + 0.4, min(x_block + 2.2, half - 0.3)))
    xy = _spawn_along(rng, off, free, 2)
    features = {"beam_width": w, "beam_height": hgt, "beam_thickness": thick, "overhang": float(half - x_block),
                "num_beams": float(n)}
    tile = Tile("cantilever_beams", d, t, boxes, spawn_on_surface(boxes, xy), features)
    return tile.quarter_turned(int(rng.integers(4)))
