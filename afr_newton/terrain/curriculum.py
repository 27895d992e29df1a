"""The terrain curriculum as pure torch functions (any device, no host synchronisation, fixed shapes:
safe inside a captured CUDA graph when the generator lives on the same device).

Each world has a terrain type (its grid column, fixed for the whole run) and a level (its grid row).
When an episode ends, a world that recovered moves one level up, one that failed one level down
(not below 0), and a world that recovers on the top level is sent to a uniformly random level, so
the hardest terrains keep being revisited without every world piling up there.
"""

from __future__ import annotations

import torch

__all__ = ["update_levels", "level_stats", "initial_levels", "assign_types", "sample_spawn_points"]


def _check_num_levels(num_levels: int) -> int:
    if isinstance(num_levels, bool) or int(num_levels) != num_levels or num_levels < 1:
        raise ValueError(f"num_levels must be an integer >= 1, got {num_levels!r}")
    return int(num_levels)


def _randint(high: int, n: int, device, generator: torch.Generator | None) -> torch.Tensor:
    """n uniform integers in [0, high) on ``device``, drawn on the generator's device."""
    gen_device = generator.device if generator is not None else device
    return torch.randint(0, high, (n,), generator=generator, device=gen_device, dtype=torch.long).to(device)


def update_levels(levels: torch.Tensor, success: torch.Tensor, done: torch.Tensor, num_levels: int,
                  generator: torch.Generator | None = None) -> torch.Tensor:
    """New levels (N,) long after the episodes flagged in ``done`` (N,) bool ended.

    For done worlds: success -> level + 1; failure -> level - 1, clamped at 0; success on the top
    level (level + 1 == num_levels) -> a uniformly random level in [0, num_levels). Worlds not done
    keep their level. The input is not modified. Random draws use ``generator`` (None: torch's global
    one); one draw per world is made every call, used or not, so the stream does not depend on data."""
    num_levels = _check_num_levels(num_levels)
    if levels.shape != success.shape or levels.shape != done.shape or levels.dim() != 1:
        raise ValueError(f"update_levels: levels, success and done must be (N,) tensors of one shape, got "
                         f"{tuple(levels.shape)}, {tuple(success.shape)}, {tuple(done.shape)}")
    levels = levels.long()
    success = success.bool()
    done = done.bool()
    up = done & success
    down = done & ~success
    new = torch.where(up, levels + 1, levels)
    new = torch.where(down, (levels - 1).clamp(min=0), new)
    passed = up & (levels + 1 >= num_levels)
    random = _randint(num_levels, levels.shape[0], levels.device, generator)
    return torch.where(passed, random, new)


def level_stats(levels: torch.Tensor, types: torch.Tensor, success: torch.Tensor, done: torch.Tensor,
                num_types: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Per terrain type (num_types,) float: the mean level of all its worlds, and the success rate of
    its worlds whose episode ended (``done``). NaN where a type has no worlds / no finished episode."""
    if int(num_types) < 1:
        raise ValueError(f"num_types must be >= 1, got {num_types!r}")
    types = types.long()
    dev = levels.device
    f = torch.float32
    ones = torch.ones_like(levels, dtype=f)
    count = torch.zeros(num_types, dtype=f, device=dev).index_add_(0, types, ones)
    level_sum = torch.zeros(num_types, dtype=f, device=dev).index_add_(0, types, levels.to(f))
    done_f = done.to(f)
    n_done = torch.zeros(num_types, dtype=f, device=dev).index_add_(0, types, done_f)
    n_succ = torch.zeros(num_types, dtype=f, device=dev).index_add_(0, types, done_f * success.to(f))
    nan = torch.full_like(count, float("nan"))
    mean_level = torch.where(count > 0, level_sum / count.clamp(min=1.0), nan)
    success_rate = torch.where(n_done > 0, n_succ / n_done.clamp(min=1.0), nan)
    return mean_level, success_rate


def initial_levels(num_envs: int, max_init_level: int, num_levels: int, generator: torch.Generator | None = None,
                   device=None) -> torch.Tensor:
    """(num_envs,) long levels drawn uniformly in [0, min(max_init_level, num_levels - 1)]."""
    num_levels = _check_num_levels(num_levels)
    if int(max_init_level) < 0:
        raise ValueError(f"max_init_level must be >= 0, got {max_init_level!r}")
    top = min(int(max_init_level), num_levels - 1)
    device = torch.device(device) if device is not None else (generator.device if generator is not None
                                                              else torch.device("cpu"))
    return _randint(top + 1, int(num_envs), device, generator)


def assign_types(num_envs: int, num_types: int, device=None) -> torch.Tensor:
    """(num_envs,) long terrain type of each world, round robin (world i -> type i % num_types). Worlds
    keep their type for the whole run; only their level changes."""
    if int(num_types) < 1:
        raise ValueError(f"num_types must be >= 1, got {num_types!r}")
    return torch.arange(int(num_envs), dtype=torch.long, device=device) % int(num_types)


def sample_spawn_points(spawn_points: torch.Tensor, levels: torch.Tensor, types: torch.Tensor,
                        generator: torch.Generator | None = None) -> torch.Tensor:
    """(N, 3): for each world a uniformly random one of the S spawn points of its tile, from
    ``spawn_points`` (L, T, S, 3) (``TerrainGrid.spawn_points`` as a tensor on the worlds' device)."""
    if spawn_points.dim() != 4 or spawn_points.shape[-1] != 3:
        raise ValueError(f"spawn_points must be (L, T, S, 3), got {tuple(spawn_points.shape)}")
    n = levels.shape[0]
    k = _randint(spawn_points.shape[2], n, spawn_points.device, generator)
    return spawn_points[levels.long(), types.long(), k]
