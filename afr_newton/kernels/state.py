"""The robot's per-world state: gathered from Newton's flat generalized coordinates into world-major arrays,
and the structs through which the kernels read it.

A struct holds array references (and scalars); the env builds each instance once, and a CUDA graph records
it by value, so a value that changes after capture lives in an array the struct points to.
"""

from types import SimpleNamespace

import warp as wp

#: ``nonfinite`` codes of a world after ``gather_robot_state_kernel`` (0: healthy).
NONFINITE = wp.constant(1)  # its state holds a non-finite number
DIVERGED = wp.constant(2)  # finite, but moving faster than the divergence bounds (SolverCfg)


@wp.struct
class StepState:
    """What a policy step leaves per world, in policy joint order: what rewards and terminations read."""

    gravity_b: wp.array[wp.vec3]  # unit gravity direction in the base frame
    base_height: wp.array[float]  # base height above the terrain below it [m]
    base_lin_vel: wp.array[wp.vec3]  # world frame [m/s]
    base_ang_vel: wp.array[wp.vec3]  # world frame [rad/s]
    q: wp.array2d[float]  # joint positions [rad]
    qd: wp.array2d[float]  # joint velocities [rad/s]
    qd_prev: wp.array2d[float]  # joint velocities of the step before [rad/s]
    torques: wp.array2d[float]  # applied joint torques of the last substep [N m]
    actions: wp.array2d[float]  # raw policy output a_t
    actions_prev: wp.array2d[float]  # a_{t-1}
    actions_prev2: wp.array2d[float]  # a_{t-2}
    foot_contact: wp.array2d[float]  # 1.0 per foot in contact, legs in RobotSpec order
    trunk_contact: wp.array[float]  # 1.0 where the trunk touches the terrain
    leg_contact: wp.array[float]  # 1.0 where a hip, thigh or calf touches the terrain
    nonfinite: wp.array[int]  # 0, NONFINITE or DIVERGED
    stance_height: wp.array[float]  # base height above the mean height of the four feet [m] (stance_kernel)
    plane_cos: wp.array[float]  # cos(trunk up axis, normal of the plane through the feet)


@wp.struct
class RobotConsts:
    """Per-joint constants of the robot (its RobotSpec), policy joint order."""

    q_init: wp.array[float]  # folded start pose, the observation's joint offset [rad]
    q_stand: wp.array[float]  # standing pose [rad]
    q_lower: wp.array[float]  # URDF position limits [rad]
    q_upper: wp.array[float]
    soft_lower: wp.array[float]  # RewardParams.soft_position_fraction of the URDF range [rad]
    soft_upper: wp.array[float]
    qd_max: wp.array[float]  # URDF velocity limits [rad/s]
    kp: wp.array[float]  # PD gains [N m / rad], [N m s / rad]
    kd: wp.array[float]
    effort_limit: wp.array[float]  # [N m]
    joint_sign: wp.array[float]  # the policy's sense of each joint against the robot's (RobotSpec) [1]
    nominal_height: float  # base height when standing in q_stand [m]


@wp.struct
class JointMap:
    """Where the policy-order joints sit in Newton's flat per-world coordinates and dofs."""

    policy_to_coord: wp.array[int]
    policy_to_dof: wp.array[int]
    coord_stride: int  # joint_q entries per world
    dof_stride: int  # joint_qd entries per world


@wp.struct
class DivergenceBounds:
    """Speeds past which a finite world counts as diverged (SolverCfg)."""

    joint_speed: float  # any joint [rad/s]
    base_speed: float  # [m/s]
    base_angular_speed: float  # [rad/s]


def make_struct(cls, **fields):
    """An instance of the ``@wp.struct`` ``cls`` with every field set (a missing array would be a null pointer)."""
    names = set(cls.vars)
    if set(fields) != names:
        missing, unknown = sorted(names - set(fields)), sorted(set(fields) - names)
        raise ValueError(f"{cls.key}: missing fields {missing}, unknown fields {unknown}")
    s = cls()
    for name, value in fields.items():
        setattr(s, name, value)
    return s


def struct_numpy(s) -> SimpleNamespace:
    """The fields of a struct instance as NumPy arrays (scalars as they are): the NumPy references' input."""
    return SimpleNamespace(**{name: (v.numpy() if isinstance(v, wp.array) else v)
                              for name in s._cls.vars for v in (getattr(s, name),)})


@wp.kernel
def gather_robot_state_kernel(
    joint_q: wp.array[float],
    joint_qd: wp.array[float],
    joints: JointMap,
    bounds: DivergenceBounds,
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
    angular speed is past ``bounds`` (a solver blow-up that is still finite)."""
    w = wp.tid()
    c0 = w * joints.coord_stride
    d0 = w * joints.dof_stride
    finite = bool(True)
    fast = bool(False)
    for k in range(7):
        if not wp.isfinite(joint_q[c0 + k]):
            finite = False
    for k in range(6):
        if not wp.isfinite(joint_qd[d0 + k]):
            finite = False
    for j in range(q.shape[1]):
        qd_j = joint_qd[d0 + joints.policy_to_dof[j]]
        if not (wp.isfinite(joint_q[c0 + joints.policy_to_coord[j]]) and wp.isfinite(qd_j)):
            finite = False
        elif wp.abs(qd_j) > bounds.joint_speed:
            fast = True
    if finite:
        v = wp.vec3(joint_qd[d0 + 0], joint_qd[d0 + 1], joint_qd[d0 + 2])
        omega = wp.vec3(joint_qd[d0 + 3], joint_qd[d0 + 4], joint_qd[d0 + 5])
        if wp.length(v) > bounds.base_speed or wp.length(omega) > bounds.base_angular_speed:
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
        q[w, j] = joint_q[c0 + joints.policy_to_coord[j]]
        qd[w, j] = joint_qd[d0 + joints.policy_to_dof[j]]

@wp.kernel
def stance_kernel(
    body_q: wp.array[wp.transform],
    bodies_per_world: int,
    foot_bodies: wp.array[int],
    foot_radius: float,
    base_pos: wp.array[wp.vec3],
    base_quat: wp.array[wp.quat],
    nonfinite: wp.array[int],
    # outputs
    foot_pos: wp.array2d[wp.vec3],
    stance_height: wp.array[float],
    plane_cos: wp.array[float],
):
    """Per world: the foot sphere centres [m] (world frame, leg order), the stance height [m] (base
    height above the mean of the four feet's lowest points, along gravity: negative for a robot on its back
    with its legs in the air), and the cosine between the trunk's up axis and the normal of the plane through the
    feet (cross product of the diagonals FR-RL and FL-RR; it is the terrain's plane where all four feet are
    loaded)."""
    w = wp.tid()
    if nonfinite[w] != 0:
        for f in range(4):
            foot_pos[w, f] = wp.vec3(0.0)
        stance_height[w] = 0.0
        plane_cos[w] = -1.0
        return
    mean = wp.vec3(0.0)
    for f in range(4):
        p = wp.transform_get_translation(body_q[w * bodies_per_world + foot_bodies[f]])
        foot_pos[w, f] = p
        mean += 0.25 * p
    up = wp.quat_rotate(base_quat[w], wp.vec3(0.0, 0.0, 1.0))
    stance_height[w] = base_pos[w][2] - mean[2] + foot_radius
    normal = wp.cross(foot_pos[w, 0] - foot_pos[w, 3], foot_pos[w, 1] - foot_pos[w, 2])
    length = wp.length(normal)
    plane_cos[w] = wp.where(length > 1.0e-6, wp.dot(up, normal) / length, -1.0)
