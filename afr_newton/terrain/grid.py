"""The static terrain grid: rows are difficulty levels, columns terrain types.

Layout (world frame, metres, z up; the ground plane z = 0 is the physics side's and lies under all
of it): the tile of level ``r`` (row) and type ``c`` (column) is the square of side ``tile_size``
centred at

    x = (r + 0.5) * tile_size,   y = (c + 0.5) * tile_size,   z = 0,

so the grid covers ``[0, num_levels * tile_size] x [0, num_types * tile_size]``; difficulty grows
with x. Level r has difficulty ``d = r / (num_levels - 1)`` (``d = 0`` for a single level). Every
box of a tile lies inside its square. Tile (r, c) is generated from its own random stream, keyed by
``(cfg.seed, terrain name, r)``: the same seed gives the identical grid, and a tile does not change
when other columns are added or removed.
"""

from __future__ import annotations

import numpy as np

from ..config import TerrainCfg
from .geometry import BoxRaycaster, BoxSet
from .registry import GENERATORS, TERRAIN_NAMES, resolve_types
from .tile import MAX_SPAWN_POINTS, Tile, check_feature_height, check_tile_size

__all__ = ["TerrainGrid", "MAX_BOXES", "MAX_TRIANGLES", "MAX_TILES", "SPAWN_POINTS_PER_TILE"]

# Size limits (our choice): beyond these the physics' static shape count and the ray-cast mesh get
# slow for no training benefit; the default 8 x 10 grid has ~2,000 boxes.
MAX_BOXES = 200_000
MAX_TRIANGLES = 2_000_000
MAX_TILES = 10_000
SPAWN_POINTS_PER_TILE = MAX_SPAWN_POINTS  # every tile's spawn list is padded to exactly this many


def _tile_rng(seed: int, name: str, level: int) -> np.random.Generator:
    entropy = int(seed) % (1 << 64)  # SeedSequence needs a non-negative integer
    return np.random.default_rng(np.random.SeedSequence(entropy, spawn_key=(TERRAIN_NAMES.index(name), int(level))))


def _too_large(boxes: int, what: str, num_levels: int, num_types: int, tile_size: float) -> ValueError:
    return ValueError(
        f"terrain grid too large: {what} {boxes:,} boxes = {12 * boxes:,} triangles (limits: {MAX_BOXES:,} "
        f"boxes, {MAX_TRIANGLES:,} triangles); reduce TerrainCfg.num_levels ({num_levels}), the number of "
        f"terrain types ({num_types}) or TerrainCfg.tile_size ({tile_size} m)"
    )


def _over_limit(num_boxes: float) -> bool:
    return num_boxes > MAX_BOXES or 12 * num_boxes > MAX_TRIANGLES


class TerrainGrid:
    """A grid of terrain tiles in world coordinates (see the module docstring for the layout).

    Attributes
    - ``types`` (tuple of names, the columns), ``num_levels`` (rows), ``tile_size`` [m], ``seed``
    - ``difficulties`` (L,) float: d of each level
    - ``origins`` (L, T, 3): world positions of the tile centres (z = 0)
    - ``tiles`` [level][type]: the ``Tile`` objects (tile-local coordinates)
    - ``boxes``: ``BoxSet`` of all tiles in world coordinates, tile by tile (level-major, then type)
    - ``box_tile`` (K, 2) int64: (level, type) of each box
    - ``spawn_points`` (L, T, 16, 3) world coordinates; a tile with S < 16 points repeats them
      cyclically (entry i is point i % S); ``spawn_counts`` (L, T) holds S. Every z equals
      ``surface_height`` at its xy exactly.
    - ``features`` [level][type]: the tile's characteristic numbers (dict, see each generator)
    """

    def __init__(self, tiles, tile_size: float, seed: int | None = None) -> None:
        tiles = tuple(tuple(row) for row in tiles)
        if not tiles or not tiles[0]:
            raise ValueError("TerrainGrid needs at least one level and one terrain type")
        types = tuple(t.name for t in tiles[0])
        for row in tiles:
            if tuple(t.name for t in row) != types:
                raise ValueError("TerrainGrid: every level must have the same terrain types in the same order")
        self.types: tuple[str, ...] = types
        self.num_levels = len(tiles)
        self.tile_size = float(tile_size)
        self.seed = seed
        self.tiles = tiles
        nl, nt = self.num_levels, len(types)
        self.difficulties = np.array([row[0].difficulty for row in tiles], dtype=np.float64)
        r, c = np.meshgrid(np.arange(nl), np.arange(nt), indexing="ij")
        self.origins = np.stack([(r + 0.5) * self.tile_size, (c + 0.5) * self.tile_size, np.zeros_like(r, float)],
                                axis=-1).astype(np.float64)
        total = sum(len(t.boxes) for row in tiles for t in row)
        if _over_limit(total):
            raise _too_large(total, "it has", nl, nt, self.tile_size)
        sets, owner = [], []
        for i, row in enumerate(tiles):
            for j, t in enumerate(row):
                if len(t.boxes):
                    sets.append(t.boxes.translated(self.origins[i, j]))
                    owner.append(np.tile([i, j], (len(t.boxes), 1)))
        self.boxes = BoxSet.concatenate(sets)
        self.box_tile = (np.concatenate(owner).astype(np.int64) if owner else np.zeros((0, 2), np.int64))
        self._raycaster = BoxRaycaster(self.boxes)
        self._mesh = {}
        # spawn points: world xy, z re-evaluated on the world boxes (exactly surface_height there)
        self.spawn_counts = np.array([[min(len(t.spawn_points), SPAWN_POINTS_PER_TILE) for t in row] for row in tiles],
                                     dtype=np.int64)
        spawn = np.empty((nl, nt, SPAWN_POINTS_PER_TILE, 3))
        for i, row in enumerate(tiles):
            for j, t in enumerate(row):
                s = t.spawn_points[:SPAWN_POINTS_PER_TILE]
                spawn[i, j] = s[np.arange(SPAWN_POINTS_PER_TILE) % len(s)] + self.origins[i, j]
        spawn[..., 2] = self._raycaster.surface_height(spawn[..., :2])
        self.spawn_points = spawn
        self.features = tuple(tuple(dict(t.features) for t in row) for row in tiles)

    # -- construction -------------------------------------------------------------------------------

    @classmethod
    def build(cls, cfg: TerrainCfg) -> TerrainGrid:
        """Generate the grid of ``cfg`` (types, num_levels, tile_size, seed, ranges, feature_height).
        Raises ValueError for unknown or repeated type names, an empty type list, fewer than one
        level, a tile under 2 m, or a grid over the size limits (checked early from the easiest and
        hardest level, and exactly while building)."""
        types = resolve_types(cfg.types)
        nl = cfg.num_levels
        if isinstance(nl, bool) or not isinstance(nl, (int, np.integer)) or nl < 1:
            raise ValueError(f"TerrainCfg.num_levels must be an integer >= 1, got {nl!r}")
        nl = int(nl)
        tile_size = check_tile_size(cfg.tile_size)
        check_feature_height(cfg.feature_height)
        nt = len(types)
        if nl * nt > MAX_TILES:
            raise ValueError(f"terrain grid too large: {nl} levels x {nt} types = {nl * nt:,} tiles "
                             f"(limit {MAX_TILES:,}); reduce TerrainCfg.num_levels or the number of types")
        seed = int(cfg.seed)

        def make(level: int, name: str) -> Tile:
            d = level / (nl - 1) if nl > 1 else 0.0
            return GENERATORS[name](d, _tile_rng(seed, name, level), tile_size, cfg.ranges, cfg.feature_height)

        grid: list[list[Tile | None]] = [[None] * nt for _ in range(nl)]
        # Early estimate from the two end levels, before generating the rest.
        estimate = 0
        for j, name in enumerate(types):
            ends = {0, nl - 1}
            for i in ends:
                grid[i][j] = make(i, name)
            estimate += max(len(grid[i][j].boxes) for i in ends) * nl
        if _over_limit(estimate / 1.1):
            raise _too_large(int(estimate), "it would have about", nl, nt, tile_size)
        total = sum(len(t.boxes) for row in grid for t in row if t is not None)
        for i in range(nl):
            for j, name in enumerate(types):
                if grid[i][j] is None:
                    grid[i][j] = make(i, name)
                    total += len(grid[i][j].boxes)
                    if _over_limit(total):
                        raise _too_large(total, "it would have more than", nl, nt, tile_size)
        return cls(grid, tile_size, seed)

    # -- queries --------------------------------------------------------------------------------------

    @property
    def num_types(self) -> int:
        return len(self.types)

    @property
    def num_boxes(self) -> int:
        return len(self.boxes)

    @property
    def num_triangles(self) -> int:
        return 12 * len(self.boxes)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) of the grid [m]."""
        return 0.0, 0.0, self.num_levels * self.tile_size, self.num_types * self.tile_size

    def type_index(self, name: str) -> int:
        """Column of terrain type ``name``; ValueError listing the grid's types if it has none."""
        if name not in self.types:
            raise ValueError(f"terrain type {name!r} is not in this grid; its types are {', '.join(self.types)}")
        return self.types.index(name)

    def tile_at(self, xy) -> tuple[np.ndarray, np.ndarray]:
        """(level, type) index arrays of the tiles containing ``xy`` (..., 2); -1 outside the grid."""
        xy = np.asarray(xy, dtype=np.float64)
        ij = np.floor(xy / self.tile_size).astype(np.int64)
        inside = (ij[..., 0] >= 0) & (ij[..., 0] < self.num_levels) & (ij[..., 1] >= 0) & (ij[..., 1] < self.num_types)
        return np.where(inside, ij[..., 0], -1), np.where(inside, ij[..., 1], -1)

    def surface_height(self, xy, z_top: float = 50.0) -> np.ndarray:
        """Exact terrain height under ``xy`` (..., 2) (see ``geometry.surface_height``); 0 off the boxes."""
        return self._raycaster.surface_height(xy, z_top)

    def feature_array(self, key: str) -> np.ndarray:
        """(L, T) float array of feature ``key`` of every tile, NaN where a tile has no such feature."""
        return np.array([[f.get(key, np.nan) for f in row] for row in self.features], dtype=np.float64)

    def mesh(self, with_ground: bool = False):
        """The ``trimesh.Trimesh`` of all boxes (``BoxSet.to_trimesh``: box k owns vertices 8k..8k+7
        and faces 12k..12k+11), cached: the same object on every call, do not modify it. With
        ``with_ground`` two more triangles (facing up) cover the grid at z = 0 (for viewing; the physics
        adds its own ground plane)."""
        key = bool(with_ground)
        if key not in self._mesh:
            import trimesh

            vertices, faces = self.boxes.mesh_arrays()
            if key:
                x0, y0, x1, y1 = self.extent
                base = len(vertices)
                vertices = np.concatenate([vertices, [[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]]])
                faces = np.concatenate([faces, [[base, base + 1, base + 2], [base, base + 2, base + 3]]])
            self._mesh[key] = trimesh.Trimesh(vertices=vertices, faces=faces, process=False, validate=False)
        return self._mesh[key]

    def summary(self) -> str:
        """A short text description: types, levels, tile size, box and triangle counts."""
        per_type = {name: int((self.box_tile[:, 1] == j).sum()) for j, name in enumerate(self.types)}
        lines = [f"TerrainGrid: {self.num_levels} levels x {self.num_types} types, tile {self.tile_size} m, "
                 f"{self.num_boxes:,} boxes, {self.num_triangles:,} triangles"]
        lines += [f"  {name}: {n} boxes" for name, n in per_type.items()]
        return "\n".join(lines)

    def __repr__(self) -> str:
        return (f"TerrainGrid(types={self.types}, num_levels={self.num_levels}, tile_size={self.tile_size}, "
                f"boxes={self.num_boxes})")
