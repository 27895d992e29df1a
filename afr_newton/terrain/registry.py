"""Terrain names -> generators, and the resolution of ``TerrainCfg.types``."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..config import EVAL_TERRAIN_TYPES, TERRAIN_TYPES, TerrainCfg, TerrainRanges
from .beams import make_air_beams, make_beams, make_cantilever_beams
from .blocks import make_discrete_obstacles, make_stairs
from .gaps import make_single_gaps
from .slopes import make_slope, make_uneven
from .stones import make_dense_stones, make_sparse_stones
from .tile import Tile, check_difficulty, make_flat

__all__ = ["GENERATORS", "TERRAIN_NAMES", "resolve_types", "make_tile"]

GENERATORS: dict[str, Callable[..., Tile]] = {
    "flat": make_flat,
    "slope": make_slope,
    "discrete_obstacles": make_discrete_obstacles,
    "stairs": make_stairs,
    "single_gaps": make_single_gaps,
    "air_beams": make_air_beams,
    "beams": make_beams,
    "sparse_stones": make_sparse_stones,
    "dense_stones": make_dense_stones,
    "uneven": make_uneven,
    "cantilever_beams": make_cantilever_beams,
}

# Every name a grid column may have, in a fixed order (also the order the per-tile seeds are keyed by).
TERRAIN_NAMES: tuple[str, ...] = ("flat",) + tuple(TERRAIN_TYPES) + tuple(EVAL_TERRAIN_TYPES)
assert set(TERRAIN_NAMES) == set(GENERATORS), "every terrain name needs a generator"


def _valid_names_message() -> str:
    return (f"valid names: 'all' (= {', '.join(TERRAIN_TYPES)}), 'flat', "
            f"{', '.join(repr(n) for n in TERRAIN_TYPES + EVAL_TERRAIN_TYPES)}")


def resolve_types(types) -> tuple[str, ...]:
    """``TerrainCfg.types`` as the tuple of grid columns: ``"all"`` expands in place to the eight
    training types (``TERRAIN_TYPES``); a plain string counts as one name. Raises ValueError for an
    empty list, an unknown name (listing the valid ones) or a name given twice."""
    if isinstance(types, str):
        types = (types,)
    try:
        names = list(types)
    except TypeError:
        raise ValueError(f"TerrainCfg.types must be a tuple of terrain names, got {types!r}; "
                         + _valid_names_message()) from None
    if not names:
        raise ValueError("TerrainCfg.types is empty; use ('flat',), ('all',) or names from TERRAIN_TYPES / "
                         "EVAL_TERRAIN_TYPES; " + _valid_names_message())
    out: list[str] = []
    for name in names:
        if name == "all":
            out.extend(TERRAIN_TYPES)
        elif isinstance(name, str) and name in GENERATORS:
            out.append(name)
        else:
            raise ValueError(f"unknown terrain type {name!r} in TerrainCfg.types; " + _valid_names_message())
    dupes = sorted({n for n in out if out.count(n) > 1})
    if dupes:
        raise ValueError(f"TerrainCfg.types names {', '.join(dupes)} more than once (note 'all' already "
                         f"contains {', '.join(TERRAIN_TYPES)}); list each terrain type once")
    return tuple(out)


def make_tile(name: str, difficulty: float, rng: np.random.Generator, tile_size: float,
              ranges: TerrainRanges | None = None, feature_height: float | None = None) -> Tile:
    """The tile of terrain ``name`` at ``difficulty`` in [0, 1] (see each ``make_<name>``).
    ``None`` means the ``TerrainCfg()`` default for ``ranges`` and ``feature_height``."""
    if name not in GENERATORS:
        raise ValueError(f"unknown terrain type {name!r}; " + _valid_names_message())
    check_difficulty(difficulty)
    default = TerrainCfg()
    return GENERATORS[name](difficulty, rng, tile_size, default.ranges if ranges is None else ranges,
                            default.feature_height if feature_height is None else feature_height)
