"""Foot contacts and forces, trunk-terrain and leg-terrain contact, and contact-buffer overflow, from Newton's
CollisionPipeline contacts and the solver's per-contact forces."""

import warp as wp

ROLE_NONE = wp.constant(-1)
ROLE_TRUNK = wp.constant(4)  # roles 0..3 are the feet in leg order
ROLE_LEG = wp.constant(5)  # a shape on a hip, thigh or calf (RobotSpec.link_groups)


@wp.kernel
def clear_contact_sensing_kernel(
    # outputs
    foot_force: wp.array2d[wp.vec3],
    trunk_force: wp.array[float],
    leg_force: wp.array[float],
):
    w = wp.tid()
    for f in range(4):
        foot_force[w, f] = wp.vec3(0.0)
    trunk_force[w] = 0.0
    leg_force[w] = 0.0


@wp.kernel
def accumulate_contact_forces_kernel(
    contact_count: wp.array[wp.int32],
    contact_max: int,
    shape0: wp.array[wp.int32],
    shape1: wp.array[wp.int32],
    contact_f: wp.array[wp.spatial_vector],
    shape_world: wp.array[wp.int32],
    shape_role: wp.array[wp.int32],
    # outputs
    foot_force: wp.array2d[wp.vec3],
    trunk_force: wp.array[float],
    leg_force: wp.array[float],
):
    """Sum the world-frame contact force [N] on each foot, and the force magnitudes on the trunk and on the
    other leg links. The force of a contact acts on shape0 (+f) and shape1 (-f)."""
    i = wp.tid()
    if i >= wp.min(contact_count[0], contact_max):
        return
    s0 = shape0[i]
    s1 = shape1[i]
    if s0 < 0 or s1 < 0:
        return
    f = wp.spatial_top(contact_f[i])
    r0 = shape_role[s0]
    r1 = shape_role[s1]
    if r0 >= 0:
        w = shape_world[s0]
        if r0 == ROLE_TRUNK:
            wp.atomic_add(trunk_force, w, wp.length(f))
        elif r0 == ROLE_LEG:
            wp.atomic_add(leg_force, w, wp.length(f))
        else:
            wp.atomic_add(foot_force, w, r0, f)
    if r1 >= 0:
        w = shape_world[s1]
        if r1 == ROLE_TRUNK:
            wp.atomic_add(trunk_force, w, wp.length(f))
        elif r1 == ROLE_LEG:
            wp.atomic_add(leg_force, w, wp.length(f))
        else:
            wp.atomic_add(foot_force, w, r1, -f)


@wp.kernel
def contact_states_kernel(
    foot_force: wp.array2d[wp.vec3],
    trunk_force: wp.array[float],
    leg_force: wp.array[float],
    threshold: float,
    # outputs
    foot_contact: wp.array2d[float],
    trunk_contact: wp.array[float],
    leg_contact: wp.array[float],
):
    """1.0 where the force magnitude exceeds ``threshold`` [N]."""
    w = wp.tid()
    for f in range(4):
        foot_contact[w, f] = wp.where(wp.length(foot_force[w, f]) > threshold, 1.0, 0.0)
    trunk_contact[w] = wp.where(trunk_force[w] > threshold, 1.0, 0.0)
    leg_contact[w] = wp.where(leg_force[w] > threshold, 1.0, 0.0)


@wp.func
def feet_in_contact(foot_contact: wp.array2d[float], w: int) -> float:
    """How many of world ``w``'s feet are in contact (the sum of its 0/1 flags)."""
    feet = float(0.0)
    for f in range(foot_contact.shape[1]):
        feet += foot_contact[w, f]
    return feet


# Bits of SolverMuJoCo's per-world overflow mask that mean lost data: MuJoCo Warp's NEFC, NJMAX_NNZ,
# BROADPHASE and NARROWPHASE buffers and Newton's CONTACT_PIPELINE / SOLVER_NCONMAX. The iteration
# limits (ITERATIONS, LS_ITERATIONS) are expected with the few iterations RL uses and counted apart.
CAPACITY_OVERFLOW_BITS = wp.constant(1 | 2 | 4 | 8 | (1 << 16) | (1 << 17))
ITERATION_LIMIT_BITS = wp.constant(512 | 1024)

# Slots of the env's health counters (FallRecoveryEnv.counters; check_health() reads them by these names).
COUNTER_CONTACT_OVERFLOW = wp.constant(0)  # substeps whose contacts or broad-phase pairs overflowed
COUNTER_SOLVER_OVERFLOW = wp.constant(1)  # world-substeps with a solver capacity overflow
COUNTER_NONFINITE = wp.constant(2)  # worlds reset for a non-finite state (the env's masks kernel)
COUNTER_ITERATION_LIMIT = wp.constant(3)  # world-substeps that hit the solver's iteration limits
COUNTER_DIVERGED = wp.constant(4)  # worlds reset for moving past the divergence bounds (the env's masks kernel)
NUM_COUNTERS = 5


@wp.kernel
def count_overflow_kernel(
    contact_count: wp.array[wp.int32],
    contact_max: int,
    pair_count: wp.array[wp.int32],
    pair_max: int,
    solver_overflow: wp.array[wp.int32],
    # outputs
    overflow_counter: wp.array[wp.int32],
):
    """Count, on the device, substeps in which the collision pipeline produced more contacts than its
    buffer holds, or its broad phase more candidate pairs than it has room for (Newton drops both
    silently; ``COUNTER_CONTACT_OVERFLOW``), world-substeps in which the solver reported a capacity
    overflow (``COUNTER_SOLVER_OVERFLOW``) and world-substeps that hit the solver's iteration limits
    (``COUNTER_ITERATION_LIMIT``). Launched with dim = world count."""
    w = wp.tid()
    if w == 0 and (contact_count[0] > contact_max or pair_count[0] > pair_max):
        wp.atomic_add(overflow_counter, COUNTER_CONTACT_OVERFLOW, 1)
    bits = solver_overflow[w]
    if (bits & CAPACITY_OVERFLOW_BITS) != 0:
        wp.atomic_add(overflow_counter, COUNTER_SOLVER_OVERFLOW, 1)
    if (bits & ITERATION_LIMIT_BITS) != 0:
        wp.atomic_add(overflow_counter, COUNTER_ITERATION_LIMIT, 1)
