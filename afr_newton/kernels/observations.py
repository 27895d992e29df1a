"""Observation o_t, its history, and the critic state.

o_t (42) = [omega_b (3) * ang_vel, g_b (3) * gravity, (q - q_init) (12) * dof_pos, qd (12) * dof_vel,
a_{t-1} (12) * action], omega and g in the base frame (Problem Formulation section).
Critic state (265) = [o_t (42), eta (36), height map (187)], eta = [m (4), K_PD (12), CoM offset (3),
mu (1), foot contacts (4), foot forces (12)].
"""

import warp as wp

OBS_DIM = 42
ETA_DIM = 36
HEIGHT_DIM = 187
CRITIC_DIM = OBS_DIM + ETA_DIM + HEIGHT_DIM


@wp.struct
class ObservationScales:
    """The factors o_t's parts are multiplied by (config.ObsScales)."""

    ang_vel: float
    gravity: float
    dof_pos: float
    dof_vel: float
    action: float


@wp.func
def projected_gravity(quat: wp.quat) -> wp.vec3:
    """Unit gravity direction (0, 0, -1) seen in the base frame."""
    return wp.quat_rotate_inv(quat, wp.vec3(0.0, 0.0, -1.0))


@wp.kernel
def observation_kernel(
    base_quat: wp.array[wp.quat],
    base_ang_vel: wp.array[wp.vec3],
    q: wp.array2d[float],
    qd: wp.array2d[float],
    actions: wp.array2d[float],
    q_init: wp.array[float],
    joint_sign: wp.array[float],
    scales: ObservationScales,
    mask: wp.array[int],
    use_mask: int,
    # outputs
    obs: wp.array2d[float],
    gravity_b: wp.array[wp.vec3],
):
    """Write o_t. ``actions`` is the last applied raw action a_{t-1}; joint angles and speeds are read in the
    policy's sense of each joint (``joint_sign``, RobotSpec). With ``use_mask`` only worlds whose mask is set are
    written (the post-reset pass)."""
    w = wp.tid()
    if use_mask != 0 and mask[w] == 0:
        return
    quat = base_quat[w]
    omega = wp.quat_rotate_inv(quat, base_ang_vel[w])
    g = projected_gravity(quat)
    gravity_b[w] = g
    for k in range(3):
        obs[w, k] = omega[k] * scales.ang_vel
        obs[w, 3 + k] = g[k] * scales.gravity
    n = q.shape[1]
    for j in range(n):
        obs[w, 6 + j] = joint_sign[j] * (q[w, j] - q_init[j]) * scales.dof_pos
        obs[w, 6 + n + j] = joint_sign[j] * qd[w, j] * scales.dof_vel
        obs[w, 6 + 2 * n + j] = actions[w, j] * scales.action


@wp.kernel
def history_kernel(
    obs: wp.array2d[float],
    reset: wp.array[int],
    # outputs
    history: wp.array3d[float],
):
    """history[w] holds the last H observations, oldest first. A world flagged in ``reset`` has its
    whole history filled with the current (first) observation of the new episode."""
    w, k = wp.tid()
    H = history.shape[1]
    if reset[w] != 0:
        for h in range(H):
            history[w, h, k] = obs[w, k]
    else:
        for h in range(H - 1):
            history[w, h, k] = history[w, h + 1, k]
        history[w, H - 1, k] = obs[w, k]


@wp.kernel
def critic_state_kernel(
    obs: wp.array2d[float],
    masses: wp.array2d[float],
    gain_factors: wp.array2d[float],
    com_offset: wp.array[wp.vec3],
    friction: wp.array[float],
    foot_contact: wp.array2d[float],
    foot_force: wp.array2d[wp.vec3],
    heights: wp.array2d[float],
    mask: wp.array[int],
    use_mask: int,
    # outputs
    critic: wp.array2d[float],
):
    """Assemble s_t = (o_t, eta_t, h_t) row by row."""
    w = wp.tid()
    if use_mask != 0 and mask[w] == 0:
        return
    no = obs.shape[1]
    for k in range(no):
        critic[w, k] = obs[w, k]
    o = no
    for k in range(4):
        critic[w, o + k] = masses[w, k]
    o += 4
    for k in range(12):
        critic[w, o + k] = gain_factors[w, k]
    o += 12
    c = com_offset[w]
    for k in range(3):
        critic[w, o + k] = c[k]
    o += 3
    critic[w, o] = friction[w]
    o += 1
    for f in range(4):
        critic[w, o + f] = foot_contact[w, f]
    o += 4
    for f in range(4):
        fv = foot_force[w, f]
        for k in range(3):
            critic[w, o + 3 * f + k] = fv[k]
    o += 12
    for k in range(heights.shape[1]):
        critic[w, o + k] = heights[w, k]
