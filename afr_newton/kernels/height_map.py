"""The 187-point height map (17 x 11 grid at 0.1 m, yaw-aligned, the legged_gym layout) and the terrain
height under the base, by ray casts straight down against the terrain mesh."""

import numpy as np
import warp as wp

HEIGHT_POINTS_X = 17  # along the base heading, -0.8 .. 0.8 m
HEIGHT_POINTS_Y = 11  # sideways, -0.5 .. 0.5 m
HEIGHT_SPACING = 0.1  # m


def height_map_points() -> np.ndarray:
    """(187, 2) sample offsets [m] in the yaw frame, x-major (index = ix * 11 + iy)."""
    xs = (np.arange(HEIGHT_POINTS_X) - (HEIGHT_POINTS_X - 1) / 2) * HEIGHT_SPACING
    ys = (np.arange(HEIGHT_POINTS_Y) - (HEIGHT_POINTS_Y - 1) / 2) * HEIGHT_SPACING
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    return np.stack([gx.ravel(), gy.ravel()], axis=1).astype(np.float32)


@wp.func
def surface_z(mesh: wp.uint64, has_mesh: int, x: float, y: float, z_top: float, ray_length: float) -> float:
    """Height [m] of the first terrain surface below (x, y, z_top); the ground plane z = 0 if none."""
    z = float(0.0)
    if has_mesh != 0:
        hit = wp.mesh_query_ray(mesh, wp.vec3(x, y, z_top), wp.vec3(0.0, 0.0, -1.0), ray_length)
        if hit.result:
            z = wp.max(z_top - hit.t, 0.0)
    return z


@wp.kernel
def height_map_kernel(
    mesh: wp.uint64,
    has_mesh: int,
    base_pos: wp.array[wp.vec3],
    base_yaw: wp.array[float],
    points: wp.array[wp.vec2],
    ray_height: float,
    clip: float,
    scale: float,
    mask: wp.array[int],
    use_mask: int,
    # outputs
    heights: wp.array2d[float],
):
    """heights[w, i] = scale * clip(surface(p_i) - z_base, -clip, clip) for the yaw-rotated sample
    point p_i around the base. Rays start ``ray_height`` above the base."""
    w, i = wp.tid()
    if use_mask != 0 and mask[w] == 0:
        return
    p = base_pos[w]
    yaw = base_yaw[w]
    c = wp.cos(yaw)
    s = wp.sin(yaw)
    o = points[i]
    x = p[0] + c * o[0] - s * o[1]
    y = p[1] + s * o[0] + c * o[1]
    z_top = p[2] + ray_height
    h = surface_z(mesh, has_mesh, x, y, z_top, z_top + ray_height + 10.0)
    heights[w, i] = scale * wp.clamp(h - p[2], -clip, clip)


@wp.kernel
def terrain_height_kernel(
    mesh: wp.uint64,
    has_mesh: int,
    base_pos: wp.array[wp.vec3],
    ray_height: float,
    # outputs
    base_height: wp.array[float],
    terrain_z: wp.array[float],
):
    """Base height above the first terrain surface below the base [m] (the literal target-height reward).
    The ray starts ``ray_height`` [m] above the base: 0, so that a beam over the robot is not taken for
    the ground."""
    w = wp.tid()
    p = base_pos[w]
    z_top = p[2] + ray_height
    tz = surface_z(mesh, has_mesh, p[0], p[1], z_top, z_top + ray_height + 10.0)
    terrain_z[w] = tz
    base_height[w] = p[2] - tz
