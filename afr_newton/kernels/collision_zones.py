"""Per-world terrain collision zones (``TerrainCfg.collision = "per_world"``): each world's static box
slots hold copies of the terrain boxes listed for the cell its base is in (``terrain.zones``).

Two launches after every policy step (and after resets): ``zone_cell_kernel`` finds each world's cell,
``fill_zone_kernel`` rewrites the slots of the worlds whose cell changed, then ``commit_zone_kernel``
records the new cells. Slots without a box are parked under the ground plane with a tiny size.
"""

from __future__ import annotations

import warp as wp


@wp.kernel
def zone_cell_kernel(
    base_pos: wp.array[wp.vec3],
    x0: float,
    y0: float,
    cell_size: float,
    nx: int,
    ny: int,
    # outputs
    new_cell: wp.array[int],
):
    """Cell index ix * ny + iy of each world's base xy; -1 outside the cells (or non-finite). dim = worlds."""
    w = wp.tid()
    p = base_pos[w]
    fx = wp.floor((p[0] - x0) / cell_size)
    fy = wp.floor((p[1] - y0) / cell_size)
    c = int(-1)
    if wp.isfinite(fx) and wp.isfinite(fy) and fx >= 0.0 and fy >= 0.0 and fx < float(nx) and fy < float(ny):
        c = int(fx) * ny + int(fy)
    new_cell[w] = c


@wp.kernel
def fill_zone_kernel(
    new_cell: wp.array[int],
    zone_cell: wp.array[int],
    cell_boxes: wp.array2d[int],
    box_xform: wp.array[wp.transform],
    box_half: wp.array[wp.vec3],
    first_slot: int,
    shapes_per_world: int,
    parked_z: float,
    parked_half: float,
    # outputs
    shape_transform: wp.array[wp.transform],
    shape_scale: wp.array[wp.vec3],
    shape_radius: wp.array[float],
):
    """Slot k of world w = box ``cell_boxes[cell, k]`` (or parked) where the world's cell changed.
    ``first_slot`` is the model index of world 0's first slot. dim = (worlds, slots)."""
    w, k = wp.tid()
    c = new_cell[w]
    if c == zone_cell[w]:
        return
    b = int(-1)
    if c >= 0:
        b = cell_boxes[c, k]
    i = first_slot + w * shapes_per_world + k
    if b >= 0:
        h = box_half[b]
        shape_transform[i] = box_xform[b]
        shape_scale[i] = h
        shape_radius[i] = wp.length(h)
    else:
        shape_transform[i] = wp.transform(wp.vec3(0.0, 0.0, parked_z), wp.quat_identity())
        shape_scale[i] = wp.vec3(parked_half, parked_half, parked_half)
        shape_radius[i] = wp.sqrt(3.0) * parked_half


@wp.kernel
def commit_zone_kernel(new_cell: wp.array[int], zone_cell: wp.array[int]):
    w = wp.tid()
    zone_cell[w] = new_cell[w]
