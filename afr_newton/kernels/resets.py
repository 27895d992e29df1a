"""Masked per-world resets: curriculum level, spawn point, supine pose, and the drop onto the terrain."""

import warp as wp

from .height_map import surface_z
from .state import JointMap, RobotConsts

GEO_SPHERE = wp.constant(3)
GEO_CAPSULE = wp.constant(4)
GEO_CYLINDER = wp.constant(6)
GEO_BOX = wp.constant(7)


@wp.struct
class PoseParams:
    """How a start pose is drawn (config.ResetCfg, EnvCfg.spawn_upright)."""

    joint_noise: float  # joints uniform within +-this of q_init [rad]
    max_tilt: float  # tilt of the upside-down base away from exactly supine, up to [rad]
    xy_jitter: float  # around the chosen spawn point [m]
    spawn_upright: int  # != 0: level, in q_stand (tests and play)
    standing_fraction: float  # probability that a start is level, in q_stand, as with spawn_upright


@wp.kernel
def curriculum_kernel(
    mask: wp.array[int],
    promote: wp.array[int],
    valid: wp.array[int],
    enabled: int,
    num_levels: int,
    seed: int,
    episode_index: wp.array[int],
    episode_start: wp.array[int],
    # outputs
    levels: wp.array[int],
):
    """An episode end flagged in ``promote`` (success, or what TerrainCfg.curriculum_promotion also
    counts: terminations.promotion_kernel) moves a world one level harder, any other one level easier
    (not below 0); a world promoted on the top level goes to a uniformly random level (Curriculum
    section; legged_gym's rule). A world reset for non-finite physics (``valid == 0``) keeps its level:
    its episode says nothing about the policy; nor does the unpromoted end of a first episode cut short
    by a start part-way (``episode_start > 0``)."""
    w = wp.tid()
    if mask[w] == 0 or enabled == 0 or valid[w] == 0:
        return
    if promote[w] == 0 and episode_start[w] > 0:
        return
    lvl = levels[w]
    if promote[w] != 0:
        lvl = lvl + 1
        if lvl >= num_levels:
            rng = wp.rand_init(seed + 7919 * episode_index[w], 2 * w)
            lvl = wp.int32(wp.randf(rng) * float(num_levels))
            lvl = wp.min(lvl, num_levels - 1)
    else:
        lvl = wp.max(lvl - 1, 0)
    levels[w] = lvl


@wp.kernel
def sample_pose_kernel(
    mask: wp.array[int],
    seed: int,
    episode_index: wp.array[int],
    levels: wp.array[int],
    types: wp.array[int],
    spawn_points: wp.array3d[wp.vec3],
    robot: RobotConsts,
    joints: JointMap,
    pose: PoseParams,
    # outputs
    joint_q: wp.array[float],
    joint_qd: wp.array[float],
    spawn_z: wp.array[float],
):
    """A fallen start: base upside down (rotated pi about its x axis), tilted by up to ``pose.max_tilt``
    [rad] about a random horizontal axis, random yaw; joints uniform within +-``pose.joint_noise`` of
    q_init, clipped to the limits; zero velocity. Placed 1 m above a random spawn point of the world's
    tile; ``drop_to_terrain_kernel`` then lowers it. With ``pose.spawn_upright`` the robot starts level in
    the pose q_stand instead (tests and play), and so does a start drawn with probability
    ``pose.standing_fraction``."""
    w = wp.tid()
    if mask[w] == 0:
        return
    rng = wp.rand_init(seed + 7919 * episode_index[w], 2 * w + 1000003)
    stand_rng = wp.rand_init(seed + 7919 * episode_index[w], 2 * w + 3000017)  # the fallen draws stay as they were
    standing = pose.spawn_upright != 0 or wp.randf(stand_rng) < pose.standing_fraction
    npts = spawn_points.shape[2]
    k = wp.min(wp.int32(wp.randf(rng) * float(npts)), npts - 1)
    p = spawn_points[levels[w], types[w], k]
    x = p[0] + pose.xy_jitter * (2.0 * wp.randf(rng) - 1.0)
    y = p[1] + pose.xy_jitter * (2.0 * wp.randf(rng) - 1.0)
    yaw = 2.0 * wp.pi * wp.randf(rng)
    tilt = pose.max_tilt * wp.randf(rng)
    axis_angle = 2.0 * wp.pi * wp.randf(rng)
    q_yaw = wp.quat_from_axis_angle(wp.vec3(0.0, 0.0, 1.0), yaw)
    q_tilt = wp.quat_from_axis_angle(wp.vec3(wp.cos(axis_angle), wp.sin(axis_angle), 0.0), tilt)
    q_flip = wp.quat_from_axis_angle(wp.vec3(1.0, 0.0, 0.0), wp.pi)
    rot = q_yaw * q_tilt * q_flip
    if standing:
        rot = q_yaw
    c0 = w * joints.coord_stride
    d0 = w * joints.dof_stride
    joint_q[c0 + 0] = x
    joint_q[c0 + 1] = y
    joint_q[c0 + 2] = p[2] + 1.0
    joint_q[c0 + 3] = rot[0]
    joint_q[c0 + 4] = rot[1]
    joint_q[c0 + 5] = rot[2]
    joint_q[c0 + 6] = rot[3]
    for k6 in range(6):
        joint_qd[d0 + k6] = 0.0
    for j in range(robot.q_init.shape[0]):
        u = 2.0 * wp.randf(rng) - 1.0
        qj = robot.q_init[j] + pose.joint_noise * u
        if standing:
            qj = robot.q_stand[j]
        joint_q[c0 + joints.policy_to_coord[j]] = wp.clamp(qj, robot.q_lower[j], robot.q_upper[j])
        joint_qd[d0 + joints.policy_to_dof[j]] = 0.0
    spawn_z[w] = p[2]


@wp.func
def shape_bottom_z(geo: int, scale: wp.vec3, xf: wp.transform, radius: float) -> float:
    """Lowest z [m] of a collision primitive posed at ``xf`` (world frame)."""
    c = wp.transform_get_translation(xf)
    r = wp.transform_get_rotation(xf)
    if geo == GEO_SPHERE:
        return c[2] - scale[0]
    if geo == GEO_CAPSULE:
        axis = wp.quat_rotate(r, wp.vec3(0.0, 0.0, 1.0))
        return c[2] - wp.abs(axis[2]) * scale[1] - scale[0]
    if geo == GEO_CYLINDER:
        axis = wp.quat_rotate(r, wp.vec3(0.0, 0.0, 1.0))
        return c[2] - wp.abs(axis[2]) * scale[1] - scale[0] * wp.sqrt(wp.max(1.0 - axis[2] * axis[2], 0.0))
    if geo == GEO_BOX:
        ex = wp.quat_rotate(r, wp.vec3(1.0, 0.0, 0.0))
        ey = wp.quat_rotate(r, wp.vec3(0.0, 1.0, 0.0))
        ez = wp.quat_rotate(r, wp.vec3(0.0, 0.0, 1.0))
        return c[2] - wp.abs(ex[2]) * scale[0] - wp.abs(ey[2]) * scale[1] - wp.abs(ez[2]) * scale[2]
    return c[2] - radius


@wp.func
def shape_half_extents(geo: int, scale: wp.vec3, radius: float) -> wp.vec3:
    """Half extents [m] of a collision primitive's bounding box in its own frame (z: a capsule's axis)."""
    if geo == GEO_SPHERE:
        return wp.vec3(scale[0])
    if geo == GEO_CAPSULE:
        return wp.vec3(scale[0], scale[0], scale[1] + scale[0])
    if geo == GEO_CYLINDER:
        return wp.vec3(scale[0], scale[0], scale[1])
    if geo == GEO_BOX:
        return scale
    return wp.vec3(radius)


@wp.kernel
def clearance_kernel(
    mask: wp.array[int],
    mesh: wp.uint64,
    has_mesh: int,
    first_shape: int,
    shapes_per_world: int,
    shape_body: wp.array[int],
    shape_type: wp.array[int],
    shape_scale: wp.array[wp.vec3],
    shape_transform: wp.array[wp.transform],
    shape_radius: wp.array[float],
    body_q: wp.array[wp.transform],
    # outputs
    clearance: wp.array[float],
):
    """Smallest gap [m] between any robot collision shape and the highest terrain surface below its
    footprint (27 points of its local bounding box, so a shape over a stone's edge sees the stone).
    ``clearance`` must be set to a large value first. dim = (worlds, shapes per world)."""
    w, s = wp.tid()
    if mask[w] == 0:
        return
    i = first_shape + w * shapes_per_world + s
    b = shape_body[i]
    xf = body_q[b] * shape_transform[i]
    c = wp.transform_get_translation(xf)
    bottom = shape_bottom_z(shape_type[i], shape_scale[i], xf, shape_radius[i])
    half = shape_half_extents(shape_type[i], shape_scale[i], shape_radius[i])
    terrain = float(-1.0e6)
    for k in range(27):  # the corners, edge and face centres and centre of the shape's local bounding box
        corner = wp.vec3(float(k % 3 - 1), float((k // 3) % 3 - 1), float(k // 9 - 1))
        p = wp.transform_point(xf, wp.cw_mul(half, corner))
        terrain = wp.max(terrain, surface_z(mesh, has_mesh, p[0], p[1], c[2] + 0.5, 20.0))
    wp.atomic_min(clearance, w, bottom - terrain)


@wp.kernel
def drop_to_terrain_kernel(
    mask: wp.array[int],
    seed: int,
    episode_index: wp.array[int],
    max_drop: float,
    coord_stride: int,
    # outputs
    clearance: wp.array[float],
    joint_q: wp.array[float],
):
    """Lower (or raise) the base so that the robot's lowest point ends a random 0..``max_drop`` [m]
    above the terrain: a fall that recovery time should not count."""
    w = wp.tid()
    if mask[w] == 0:
        return
    rng = wp.rand_init(seed + 7919 * episode_index[w], 2 * w + 2000003)
    drop = max_drop * wp.randf(rng)
    joint_q[w * coord_stride + 2] = joint_q[w * coord_stride + 2] - clearance[w] + drop
    clearance[w] = 1.0e6


@wp.kernel
def clear_episode_kernel(
    mask: wp.array[int],
    # outputs
    episode_step: wp.array[int],
    stand_count: wp.array[int],
    actions: wp.array2d[float],
    actions_prev: wp.array2d[float],
    actions_prev2: wp.array2d[float],
    episode_sums: wp.array2d[float],
    episode_index: wp.array[int],
    episode_start: wp.array[int],
):
    """Zero the per-episode buffers of reset worlds and advance their episode counter (the RNG stream)."""
    w = wp.tid()
    if mask[w] == 0:
        return
    episode_step[w] = 0
    episode_start[w] = 0
    stand_count[w] = 0
    for j in range(actions.shape[1]):
        actions[w, j] = 0.0
        actions_prev[w, j] = 0.0
        actions_prev2[w, j] = 0.0
    for k in range(episode_sums.shape[1]):
        episode_sums[w, k] = 0.0
    episode_index[w] = episode_index[w] + 1
