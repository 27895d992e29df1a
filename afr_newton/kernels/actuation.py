"""Actions to joint targets, and the joint PD controller with randomized gains and motor strength."""

import warp as wp

from .state import JointMap, RobotConsts


@wp.kernel
def process_actions_kernel(
    actions_in: wp.array2d[float],
    # outputs
    actions: wp.array2d[float],
    actions_prev: wp.array2d[float],
    actions_prev2: wp.array2d[float],
    nonfinite_actions: wp.array[int],
):
    """Shift the action history (a_{t-2} <- a_{t-1} <- a_t) and take the new raw policy output a_t.
    Non-finite entries are zeroed and counted per world."""
    w, j = wp.tid()
    a = actions_in[w, j]
    actions_prev2[w, j] = actions_prev[w, j]
    actions_prev[w, j] = actions[w, j]
    if not wp.isfinite(a):
        a = 0.0
        wp.atomic_add(nonfinite_actions, w, 1)
    actions[w, j] = a


@wp.kernel
def hold_reference_kernel(
    joint_q: wp.array[float],
    joints: JointMap,
    robot: RobotConsts,
    # outputs
    q_ref: wp.array2d[float],
):
    """Action reference "current": q_ref[w] <- the joint angles at the start of the policy step, so that
    q* = q_t + s a for the whole step. A non-finite angle reads as q_init."""
    w, j = wp.tid()
    qv = joint_q[w * joints.coord_stride + joints.policy_to_coord[j]]
    if not wp.isfinite(qv):
        qv = robot.q_init[j]
    q_ref[w, j] = qv


@wp.func
def pd_torque(
    q_target: float, q: float, qd: float, kp: float, kd: float, strength: float, effort_limit: float
) -> float:
    """tau = strength * (kp (q* - q) - kd qd), clipped at the effort limit [N m]."""
    tau = strength * (kp * (q_target - q) - kd * qd)
    return wp.clamp(tau, -effort_limit, effort_limit)


@wp.kernel
def pd_control_kernel(
    joint_q: wp.array[float],
    joint_qd: wp.array[float],
    joints: JointMap,
    robot: RobotConsts,
    q_ref: wp.array2d[float],
    actions: wp.array2d[float],
    action_scale: float,
    gain_factors: wp.array2d[float],
    # outputs
    joint_f: wp.array[float],
    torques: wp.array2d[float],
):
    """One substep of the joint PD loop. q* = q_ref[w] + s sign a (q_ref: EnvCfg.action_reference; sign: the
    policy's sense of the joint, RobotSpec.joint_sign). ``gain_factors[w]``
    holds per leg (kp factor, kd factor, motor strength), 3 x 4 legs = the K_PD part of eta. Writes the generalized
    joint forces Newton applies and the applied torques (for rewards and torque plots)."""
    w, j = wp.tid()
    leg = j // 3
    dof = w * joints.dof_stride + joints.policy_to_dof[j]
    qv = joint_q[w * joints.coord_stride + joints.policy_to_coord[j]]
    qdv = joint_qd[dof]
    if not (wp.isfinite(qv) and wp.isfinite(qdv)):
        qv = robot.q_init[j]
        qdv = 0.0
    q_target = q_ref[w, j] + action_scale * robot.joint_sign[j] * actions[w, j]
    tau = pd_torque(
        q_target, qv, qdv,
        robot.kp[j] * gain_factors[w, 3 * leg + 0],
        robot.kd[j] * gain_factors[w, 3 * leg + 1],
        gain_factors[w, 3 * leg + 2],
        robot.effort_limit[j],
    )
    joint_f[dof] = tau
    torques[w, j] = tau
