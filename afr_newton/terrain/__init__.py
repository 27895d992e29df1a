"""Terrain for fall-recovery training: exact box geometry, one generator per terrain type, the
difficulty x type grid, export, and the curriculum.

Everything here is numpy + trimesh (the curriculum: torch); nothing imports Newton or Warp. The
physics side adds the ground plane z = 0 and one static box shape per ``TerrainGrid.boxes`` entry;
``TerrainGrid.mesh()`` is the same geometry as triangles for the height-map ray casts.

    from afr_newton.config import TerrainCfg
    from afr_newton.terrain import TerrainGrid
    grid = TerrainGrid.build(TerrainCfg(types=("all",)))
    grid.boxes.centers, grid.boxes.half_extents, grid.boxes.quats   # (K, 3), (K, 3), (K, 4) xyzw
    grid.spawn_points                                               # (levels, types, 16, 3)
"""

from .beams import make_air_beams, make_beams, make_cantilever_beams
from .blocks import make_discrete_obstacles, make_stairs
from .curriculum import assign_types, initial_levels, level_stats, sample_spawn_points, update_levels
from .export import export_grid, overview_png, write_png
from .gaps import make_single_gaps
from .geometry import BoxRaycaster, BoxSet, quat_from_axis_angle, quat_multiply, quat_to_matrix, surface_height
from .grid import MAX_BOXES, MAX_TILES, MAX_TRIANGLES, SPAWN_POINTS_PER_TILE, TerrainGrid
from .registry import GENERATORS, TERRAIN_NAMES, make_tile, resolve_types
from .slopes import make_slope, make_uneven
from .stones import make_dense_stones, make_sparse_stones
from .tile import MAX_SPAWN_POINTS, MIN_TILE_SIZE, Tile, make_flat

__all__ = [
    "BoxSet", "BoxRaycaster", "surface_height", "quat_from_axis_angle", "quat_multiply", "quat_to_matrix",
    "Tile", "MAX_SPAWN_POINTS", "MIN_TILE_SIZE",
    "make_flat", "make_slope", "make_uneven", "make_discrete_obstacles", "make_stairs", "make_single_gaps",
    "make_air_beams", "make_beams", "make_cantilever_beams", "make_sparse_stones", "make_dense_stones",
    "GENERATORS", "TERRAIN_NAMES", "make_tile", "resolve_types",
    "TerrainGrid", "MAX_BOXES", "MAX_TRIANGLES", "MAX_TILES", "SPAWN_POINTS_PER_TILE",
    "export_grid", "overview_png", "write_png",
    "update_levels", "level_stats", "initial_levels", "assign_types", "sample_spawn_points",
]
