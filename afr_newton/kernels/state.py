"""Gather each world's robot state from Newton's flat generalized coordinates into world-major arrays."""

import warp as wp

#: ``nonfinite`` codes of a world after ``gather_robot_state_kernel`` (0: healthy).
NONFINITE = wp.constant(1)  # its state holds a non-finite number
DIVERGED = wp.constant(2)  # finite, but moving faster than the divergence bounds (SolverCfg)


@wp.kernel
def gather_robot_state_kernel(
    joint_q: wp.array[float],
    joint_qd: wp.array[float],
    policy_to_coord: wp.array[int],
    policy_to_dof: wp.array[int],
    coord_stride: int,
    dof_stride: int,
    max_joint_speed: float,
    max_base_speed: float,
    max_base_angular_speed: float,
    # outputs
    base_pos: wp.array[wp.vec3],
    base_quat: wp.array[wp.quat],
    base_lin_vel: wp.array[wp.vec3],
    base_ang_vel: wp.array[wp.vec3],
    q: wp.array2d[float],
    qd: wp.array2d[float],
    nonfinite: wp.array[int],
):
    """Per world: base position [m], orientation (xyzw), world-frame linear [m/s] and angular [rad/s]
    velocity, joint positions [rad] and velocities [rad/s] in policy order. A world that has diverged gets
    a nonzero ``nonfinite`` and a harmless upright placeholder (never fed onward): ``NONFINITE`` when its
    state holds a non-finite number, ``DIVERGED`` when it is finite but a joint speed, base speed or base
    angular speed is past ``max_joint_speed`` [rad/s], ``max_base_speed`` [m/s] or
    ``max_base_angular_speed`` [rad/s] (a solver blow-up that is still finite)."""
    w = wp.tid()
    c0 = w * coord_stride
    d0 = w * dof_stride
    finite = bool(True)
    fast = bool(False)
    for k in range(7):
        if not wp.isfinite(joint_q[c0 + k]):
            finite = False
    for k in range(6):
        if not wp.isfinite(joint_qd[d0 + k]):
            finite = False
    for j in range(q.shape[1]):
        qd_j = joint_qd[d0 + policy_to_dof[j]]
        if not (wp.isfinite(joint_q[c0 + policy_to_coord[j]]) and wp.isfinite(qd_j)):
            finite = False
        elif wp.abs(qd_j) > max_joint_speed:
            fast = True
    if finite:
        v = wp.vec3(joint_qd[d0 + 0], joint_qd[d0 + 1], joint_qd[d0 + 2])
        omega = wp.vec3(joint_qd[d0 + 3], joint_qd[d0 + 4], joint_qd[d0 + 5])
        if wp.length(v) > max_base_speed or wp.length(omega) > max_base_angular_speed:
            fast = True
    if not finite or fast:
        nonfinite[w] = wp.where(finite, DIVERGED, NONFINITE)
        base_pos[w] = wp.vec3(0.0)
        base_quat[w] = wp.quat_identity()
        base_lin_vel[w] = wp.vec3(0.0)
        base_ang_vel[w] = wp.vec3(0.0)
        for j in range(q.shape[1]):
            q[w, j] = 0.0
            qd[w, j] = 0.0
        return
    nonfinite[w] = 0
    base_pos[w] = wp.vec3(joint_q[c0 + 0], joint_q[c0 + 1], joint_q[c0 + 2])
    quat = wp.normalize(wp.quat(joint_q[c0 + 3], joint_q[c0 + 4], joint_q[c0 + 5], joint_q[c0 + 6]))
    base_quat[w] = quat
    base_lin_vel[w] = wp.vec3(joint_qd[d0 + 0], joint_qd[d0 + 1], joint_qd[d0 + 2])
    base_ang_vel[w] = wp.vec3(joint_qd[d0 + 3], joint_qd[d0 + 4], joint_qd[d0 + 5])
    for j in range(q.shape[1]):
        q[w, j] = joint_q[c0 + policy_to_coord[j]]
        qd[w, j] = joint_qd[d0 + policy_to_dof[j]]
