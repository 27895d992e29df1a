"""Domain randomization drawn per world at reset (Table II), written into the Newton model so that
the sampled values really change the simulated dynamics, and kept for the privileged eta."""

import warp as wp

GROUP_TRUNK = wp.constant(0)
GROUP_HIP = wp.constant(1)
GROUP_THIGH = wp.constant(2)
GROUP_CALF = wp.constant(3)


@wp.struct
class RandomizationRanges:
    """Bounds of Table II (+ friction). A mass range with ``use_* == 0`` keeps the nominal mass."""

    payload: wp.vec2
    kp_factor: wp.vec2
    kd_factor: wp.vec2
    motor_strength: wp.vec2
    com_shift: wp.vec2
    trunk_mass: wp.vec2
    hip_mass: wp.vec2
    thigh_mass: wp.vec2
    calf_mass: wp.vec2
    friction: wp.vec2
    use_trunk: int
    use_hip: int
    use_thigh: int
    use_calf: int


@wp.struct
class NominalBodies:
    """The robot's links as built, one entry per body of a world: what randomized masses scale."""

    group: wp.array[int]  # GROUP_* of each body, -1 for a body that is not randomized
    mass: wp.array[float]  # [kg]
    inertia: wp.array[wp.mat33]  # [kg m^2]
    com: wp.array[wp.vec3]  # [m], body frame


@wp.func
def lerp_range(u: float, r: wp.vec2) -> float:
    """Map u in [0, 1) onto [r0, r1]. (Random draws stay in the kernel body: Warp passes the RNG state
    to functions by value.)"""
    return r[0] + (r[1] - r[0]) * u


@wp.kernel
def sample_randomization_kernel(
    mask: wp.array[int],
    seed: int,
    episode_index: wp.array[int],
    ranges: RandomizationRanges,
    nominal_masses: wp.vec4,
    rigid: int,
    # outputs
    masses: wp.array2d[float],
    link_masses: wp.array2d[float],
    gain_factors: wp.array2d[float],
    com_offset: wp.array[wp.vec3],
    friction: wp.array[float],
):
    """Draw a world's parameters. ``masses`` (eta's m) = [trunk + payload, hip, thigh, calf] [kg];
    ``link_masses`` = the simulated mass per link group (the trunk with its payload); gains per leg
    (kp, kd, strength) x 4; CoM offset [m]; friction coefficient. With ``rigid == 0`` only the gains are
    written (the rigid-body draws of the world's last episode stay); the same random numbers are drawn
    either way."""
    w = wp.tid()
    if mask[w] == 0:
        return
    rng = wp.rand_init(seed + 7919 * episode_index[w], 2 * w + 1)
    payload = lerp_range(wp.randf(rng), ranges.payload)
    trunk = nominal_masses[0]
    hip = nominal_masses[1]
    thigh = nominal_masses[2]
    calf = nominal_masses[3]
    t = lerp_range(wp.randf(rng), ranges.trunk_mass)
    h = lerp_range(wp.randf(rng), ranges.hip_mass)
    th = lerp_range(wp.randf(rng), ranges.thigh_mass)
    c = lerp_range(wp.randf(rng), ranges.calf_mass)
    if ranges.use_trunk != 0:
        trunk = t
    if ranges.use_hip != 0:
        hip = h
    if ranges.use_thigh != 0:
        thigh = th
    if ranges.use_calf != 0:
        calf = c
    if rigid != 0:
        masses[w, 0] = trunk + payload
        masses[w, 1] = hip
        masses[w, 2] = thigh
        masses[w, 3] = calf
        link_masses[w, 0] = trunk + payload
        link_masses[w, 1] = hip
        link_masses[w, 2] = thigh
        link_masses[w, 3] = calf
    for leg in range(4):
        gain_factors[w, 3 * leg + 0] = lerp_range(wp.randf(rng), ranges.kp_factor)
        gain_factors[w, 3 * leg + 1] = lerp_range(wp.randf(rng), ranges.kd_factor)
        gain_factors[w, 3 * leg + 2] = lerp_range(wp.randf(rng), ranges.motor_strength)
    com = wp.vec3(lerp_range(wp.randf(rng), ranges.com_shift), lerp_range(wp.randf(rng), ranges.com_shift), lerp_range(wp.randf(rng), ranges.com_shift))
    mu = lerp_range(wp.randf(rng), ranges.friction)
    if rigid != 0:
        com_offset[w] = com
        friction[w] = mu


@wp.kernel
def apply_randomization_kernel(
    mask: wp.array[int],
    bodies_per_world: int,
    nominal: NominalBodies,
    link_masses: wp.array2d[float],
    com_offset: wp.array[wp.vec3],
    # outputs
    body_mass: wp.array[float],
    body_inv_mass: wp.array[float],
    body_inertia: wp.array[wp.mat33],
    body_inv_inertia: wp.array[wp.mat33],
    body_com: wp.array[wp.vec3],
):
    """Write each link's randomized mass into the model; its inertia scales with the mass (same shape,
    uniform density). The trunk's centre of mass moves by the CoM offset. dim = (worlds, bodies)."""
    w, b = wp.tid()
    if mask[w] == 0:
        return
    grp = nominal.group[b]
    i = w * bodies_per_world + b
    if grp < 0:
        return
    m = link_masses[w, grp]
    ratio = m / nominal.mass[b]
    inertia = nominal.inertia[b] * ratio
    body_mass[i] = m
    body_inv_mass[i] = 1.0 / m
    body_inertia[i] = inertia
    body_inv_inertia[i] = wp.inverse(inertia)
    if grp == GROUP_TRUNK:
        body_com[i] = nominal.com[b] + com_offset[w]


@wp.kernel
def apply_friction_kernel(
    mask: wp.array[int],
    shapes_per_world: int,
    first_shape: int,
    friction: wp.array[float],
    # outputs
    shape_mu: wp.array[float],
):
    """Every robot shape of a world gets the world's friction coefficient. dim = (worlds, shapes)."""
    w, s = wp.tid()
    if mask[w] == 0:
        return
    shape_mu[first_shape + w * shapes_per_world + s] = friction[w]
