"""The 13 reward terms of Table I, one ``@wp.func`` each, composed by one kernel.

``reward_kernel`` writes the weighted (and, with ``RewardParams.scale_by_dt``, dt-scaled) contribution
of each term into ``terms[w, k]`` in the order of ``config.REWARD_TERMS`` and their sum into ``reward``
(clipped at zero with ``RewardParams.only_positive_rewards``; ``terms`` and the episode sums stay unclipped).
"""

import warp as wp

from .contacts import feet_in_contact

NUM_TERMS = 13


@wp.func
def base_orientation(g: wp.vec3) -> float:
    """g_xy^2: penalises tilt of the base."""
    return g[0] * g[0] + g[1] * g[1]


@wp.func
def upright_orientation(g: wp.vec3, eps: float) -> float:
    """exp(-(g_z + 1)^2 / (2 eps^2)): 1 when the base is level and right side up."""
    d = g[2] + 1.0
    return wp.exp(-d * d / (2.0 * eps * eps))


@wp.func
def target_height(h: float, h_target: float, sigma: float) -> float:
    """exp(-((h_target - h) / sigma)^2); sigma = 1 m is the paper's form."""
    d = (h_target - h) / sigma
    return wp.exp(-d * d)


@wp.func
def upright_gate(g: wp.vec3, eps: float) -> bool:
    return wp.abs(g[2] + 1.0) < eps


@wp.kernel
def reward_kernel(
    gravity_b: wp.array[wp.vec3],
    base_height: wp.array[float],
    foot_contact: wp.array2d[float],
    trunk_contact: wp.array[float],
    q: wp.array2d[float],
    qd: wp.array2d[float],
    qd_prev: wp.array2d[float],
    torques: wp.array2d[float],
    actions: wp.array2d[float],
    actions_prev: wp.array2d[float],
    actions_prev2: wp.array2d[float],
    q_stand: wp.array[float],
    soft_lower: wp.array[float],
    soft_upper: wp.array[float],
    qd_max: wp.array[float],
    weights: wp.array[float],
    eps: float,
    h_target: float,
    height_sigma: float,
    posture_sigma: float,
    vel_soft_fraction: float,
    vel_excess_clip: float,
    dt: float,
    reward_scale: float,
    only_positive: int,
    valid: wp.array[int],
    # outputs
    terms: wp.array2d[float],
    reward: wp.array[float],
    episode_sums: wp.array2d[float],
):
    """``dt`` is the policy step [s] (for the joint acceleration); ``reward_scale`` multiplies every
    weighted term (dt or 1). With ``only_positive`` != 0 the total (not the terms) is clipped at zero
    (``RewardParams.only_positive_rewards``). A world with ``valid[w] == 0`` (non-finite physics) gets zeros."""
    w = wp.tid()
    if valid[w] == 0:
        for k in range(NUM_TERMS):
            terms[w, k] = 0.0
        reward[w] = 0.0
        return
    g = gravity_b[w]
    n = q.shape[1]
    feet = feet_in_contact(foot_contact, w)
    posture_sq = float(0.0)
    act_sq = float(0.0)
    tau_sq = float(0.0)
    acc_sq = float(0.0)
    vel_sq = float(0.0)
    limits = float(0.0)
    vel_excess = float(0.0)
    smooth = float(0.0)
    for j in range(n):
        dq = q[w, j] - q_stand[j]
        posture_sq += dq * dq
        a = actions[w, j]
        act_sq += a * a
        tau_sq += torques[w, j] * torques[w, j]
        acc = (qd[w, j] - qd_prev[w, j]) / dt
        acc_sq += acc * acc
        vel_sq += qd[w, j] * qd[w, j]
        if q[w, j] < soft_lower[j] or q[w, j] > soft_upper[j]:
            limits += 1.0
        vel_excess += wp.clamp(wp.abs(qd[w, j]) - vel_soft_fraction * qd_max[j], 0.0, vel_excess_clip)
        d1 = a - actions_prev[w, j]
        d2 = a - 2.0 * actions_prev[w, j] + actions_prev2[w, j]
        smooth += d1 * d1 + d2 * d2
    posture = float(0.0)
    if upright_gate(g, eps):
        posture = wp.exp(-posture_sq / (posture_sigma * posture_sigma))

    values = wp.vector(
        base_orientation(g),
        upright_orientation(g, eps),
        target_height(base_height[w], h_target, height_sigma),
        feet,
        posture,
        act_sq,
        tau_sq,
        acc_sq,
        vel_sq,
        trunk_contact[w],
        limits,
        vel_excess,
        smooth,
        length=13,
        dtype=float,
    )
    total = float(0.0)
    for k in range(NUM_TERMS):
        c = weights[k] * values[k] * reward_scale
        terms[w, k] = c
        episode_sums[w, k] = episode_sums[w, k] + c
        total += c
    if only_positive != 0:
        total = wp.max(total, 0.0)
    reward[w] = total
