"""Small ``@wp.func`` helpers shared by the kernels."""

import warp as wp


@wp.func
def is_finite_f(x: float) -> bool:
    return wp.isfinite(x)


@wp.func
def clampf(x: float, lo: float, hi: float) -> float:
    return wp.min(wp.max(x, lo), hi)


@wp.func
def yaw_of(q: wp.quat) -> float:
    """Heading [rad] of a base orientation: angle of the body x axis projected on the ground plane."""
    fwd = wp.quat_rotate(q, wp.vec3(1.0, 0.0, 0.0))
    return wp.atan2(fwd[1], fwd[0])
