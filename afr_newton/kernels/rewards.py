"""The reward terms of Table I, declared once in ``TERMS``; one kernel generated from the table composes them.

A term is a ``@wp.func`` ``(s: StepState, c: RobotConsts, p: RewardCoeffs, w: int) -> float`` that returns the
unweighted value of world ``w`` (a term over the joints does its own loop), plus one ``RewardTerm`` entry in
``TERMS``: its name, the function, its NumPy reference and whether the penalty curriculum scales it. The term
count, the weights vector, the log names (``REWARD_TERMS``, ``PENALTY_CURRICULUM_TERMS``), the kernel body
(``reward_kernel_for``) and the NumPy reference (``reference_rewards``) all come from the table.

Adding a term: write its ``@wp.func`` and NumPy reference, append its entry to ``TERMS`` and give it a weight:
a field of the same name in ``config.RewardWeights`` (a Table I term, set by the user's config), or, for a term
``RewardWeights`` has no field for (an experiment), the entry's ``weight``. Nothing else changes: the env, its
logs and the tests read the table. A new input is one field of a struct (``state.StepState``,
``state.RobotConsts`` or ``RewardCoeffs``) and the line of the env that fills it.

The kernel writes the weighted (and, with ``RewardParams.scale_by_dt``, dt-scaled) contribution of each term into
``terms[w, k]`` in table order and their sum into ``reward`` (clipped at zero with
``RewardParams.only_positive_rewards``; ``terms`` and the episode sums stay unclipped).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence
from types import SimpleNamespace

import numpy as np
import warp as wp

from .contacts import feet_in_contact
from .state import RobotConsts, StepState


@wp.struct
class RewardCoeffs:
    """The weights and the constants inside the term formulas (config.RewardParams)."""

    weights: wp.array[float]  # w_k per term in table order, penalty curriculum applied (written in place)
    upright_epsilon: float  # eps on |g_z + 1|
    target_height_sigma: float  # [m]
    target_posture_sigma: float  # [rad]
    joint_velocity_soft_fraction: float  # of the URDF velocity limit
    joint_velocity_excess_clip: float  # [rad/s] per joint
    dt: float  # policy step, for the joint acceleration [s]
    scale: float  # multiplies every weighted term (dt, or 1)
    only_positive: int  # != 0: the total is clipped at zero
    still_lin_speed: float  # stand_still's speed scale [m/s] (SuccessCfg.max_lin_speed)
    still_ang_speed: float  # stand_still's angular speed scale [rad/s] (SuccessCfg.max_ang_speed)
    still_min_height: float  # stand_still pays only from this stance height up [m] (0: at any height)


@wp.func
def row_sum_sq(x: wp.array2d[float], w: int) -> float:
    """sum_j x[w, j]^2, the squared norm of world ``w``'s row."""
    sq = float(0.0)
    for j in range(x.shape[1]):
        sq += x[w, j] * x[w, j]
    return sq


@wp.func
def upright_gate(g: wp.vec3, eps: float) -> bool:
    """|g_z + 1| < eps: the base is nearly level and right side up."""
    return wp.abs(g[2] + 1.0) < eps


@wp.func
def base_orientation(s: StepState, c: RobotConsts, p: RewardCoeffs, w: int) -> float:
    """g_xy^2: penalises tilt of the base."""
    g = s.gravity_b[w]
    return g[0] * g[0] + g[1] * g[1]


@wp.func
def upright_orientation(s: StepState, c: RobotConsts, p: RewardCoeffs, w: int) -> float:
    """exp(-(g_z + 1)^2 / (2 eps^2)): 1 when the base is level and right side up."""
    d = s.gravity_b[w][2] + 1.0
    return wp.exp(-d * d / (2.0 * p.upright_epsilon * p.upright_epsilon))


@wp.func
def target_height(s: StepState, c: RobotConsts, p: RewardCoeffs, w: int) -> float:
    """exp(-((h_target - h) / sigma)^2), h_target the nominal standing height [m]."""
    d = (c.nominal_height - s.base_height[w]) / p.target_height_sigma
    return wp.exp(-d * d)


@wp.func
def feet_on_ground(s: StepState, c: RobotConsts, p: RewardCoeffs, w: int) -> float:
    """sum_i 1[foot i in contact]."""
    return feet_in_contact(s.foot_contact, w)


@wp.func
def posture_error_sq(s: StepState, c: RobotConsts, w: int) -> float:
    """||q - q_stand||^2 [rad^2]."""
    sq = float(0.0)
    for j in range(s.q.shape[1]):
        dq = s.q[w, j] - c.q_stand[j]
        sq += dq * dq
    return sq


@wp.func
def target_posture(s: StepState, c: RobotConsts, p: RewardCoeffs, w: int) -> float:
    """exp(-||q - q_stand||^2 / sigma^2) while |g_z + 1| < eps, else 0."""
    if not upright_gate(s.gravity_b[w], p.upright_epsilon):
        return 0.0
    sq = posture_error_sq(s, c, w)
    return wp.exp(-sq / (p.target_posture_sigma * p.target_posture_sigma))


@wp.func
def action(s: StepState, c: RobotConsts, p: RewardCoeffs, w: int) -> float:
    """||a_t||^2."""
    return row_sum_sq(s.actions, w)


@wp.func
def joint_torques(s: StepState, c: RobotConsts, p: RewardCoeffs, w: int) -> float:
    """||tau||^2 [N^2 m^2]."""
    return row_sum_sq(s.torques, w)


@wp.func
def joint_acceleration(s: StepState, c: RobotConsts, p: RewardCoeffs, w: int) -> float:
    """||(qd - qd_prev) / dt||^2 [rad^2/s^4]."""
    sq = float(0.0)
    for j in range(s.qd.shape[1]):
        acc = (s.qd[w, j] - s.qd_prev[w, j]) / p.dt
        sq += acc * acc
    return sq


@wp.func
def joint_velocity(s: StepState, c: RobotConsts, p: RewardCoeffs, w: int) -> float:
    """||qd||^2 [rad^2/s^2]."""
    return row_sum_sq(s.qd, w)


@wp.func
def base_ground_contact(s: StepState, c: RobotConsts, p: RewardCoeffs, w: int) -> float:
    """1[trunk touches the terrain]."""
    return s.trunk_contact[w]


@wp.func
def leg_contact(s: StepState, c: RobotConsts, p: RewardCoeffs, w: int) -> float:
    """1[a hip, thigh or calf touches the terrain] while upright: standing on the leg links, not the feet."""
    if not upright_gate(s.gravity_b[w], p.upright_epsilon):
        return 0.0
    return s.leg_contact[w]


@wp.func
def position_limits(s: StepState, c: RobotConsts, p: RewardCoeffs, w: int) -> float:
    """The number of joints outside the soft position limits."""
    n = float(0.0)
    for j in range(s.q.shape[1]):
        if s.q[w, j] < c.soft_lower[j] or s.q[w, j] > c.soft_upper[j]:
            n += 1.0
    return n


@wp.func
def angular_velocity_limit(s: StepState, c: RobotConsts, p: RewardCoeffs, w: int) -> float:
    """sum_j clip(|qd_j| - fraction qd_max_j, 0, clip) [rad/s] (the "soft_limit" reading)."""
    excess = float(0.0)
    for j in range(s.qd.shape[1]):
        over = wp.abs(s.qd[w, j]) - p.joint_velocity_soft_fraction * c.qd_max[j]
        excess += wp.clamp(over, 0.0, p.joint_velocity_excess_clip)
    return excess


@wp.func
def action_smoothing(s: StepState, c: RobotConsts, p: RewardCoeffs, w: int) -> float:
    """||a_t - a_{t-1}||^2 + ||a_t - 2 a_{t-1} + a_{t-2}||^2."""
    smooth = float(0.0)
    for j in range(s.actions.shape[1]):
        a = s.actions[w, j]
        d1 = a - s.actions_prev[w, j]
        d2 = a - 2.0 * s.actions_prev[w, j] + s.actions_prev2[w, j]
        smooth += d1 * d1 + d2 * d2
    return smooth


@wp.func
def base_tilt(s: StepState, c: RobotConsts, p: RewardCoeffs, w: int) -> float:
    """1 + g_z |g_z|: g_xy^2 while right side up, 2 - g_xy^2 upside down, so it falls over the whole roll."""
    gz = s.gravity_b[w][2]
    return 1.0 + gz * wp.abs(gz)


@wp.func
def height_ramp(h: float, h_target: float) -> float:
    """clip(h / h_target, 0, 1): rises linearly up to the desired height, flat above it."""
    return wp.clamp(h / h_target, 0.0, 1.0)


@wp.func
def target_height_ramp(s: StepState, c: RobotConsts, p: RewardCoeffs, w: int) -> float:
    """clip(h / h_target, 0, 1), h the base's height above the mean of its feet [m] (0 on the back or side)."""
    return height_ramp(s.stance_height[w], c.nominal_height)


@wp.func
def target_posture_norm(s: StepState, c: RobotConsts, p: RewardCoeffs, w: int) -> float:
    """exp(-||q - q_stand|| / sigma) while |g_z + 1| < eps, else 0."""
    if not upright_gate(s.gravity_b[w], p.upright_epsilon):
        return 0.0
    return wp.exp(-wp.sqrt(posture_error_sq(s, c, w)) / p.target_posture_sigma)


@wp.func
def angular_velocity_limit_norm(s: StepState, c: RobotConsts, p: RewardCoeffs, w: int) -> float:
    """max(||qd|| - 0.8, 0) [rad/s], Table I as printed."""
    return wp.max(wp.sqrt(row_sum_sq(s.qd, w)) - 0.8, 0.0)


@wp.func
def stand_still(s: StepState, c: RobotConsts, p: RewardCoeffs, w: int) -> float:
    """clip(h / h_target, 0, 1) exp(-(|v| / v_s)^2 - (|omega| / w_s)^2) while upright, on four feet, trunk free
    and h >= still_min_height, else 0: the stillness the success rule asks for, paid more the taller the stance."""
    if not upright_gate(s.gravity_b[w], p.upright_epsilon):
        return 0.0
    if feet_in_contact(s.foot_contact, w) < 4.0 or s.trunk_contact[w] >= 0.5:
        return 0.0
    if s.stance_height[w] < p.still_min_height:
        return 0.0
    a = wp.length(s.base_lin_vel[w]) / p.still_lin_speed
    b = wp.length(s.base_ang_vel[w]) / p.still_ang_speed
    return height_ramp(s.stance_height[w], c.nominal_height) * wp.exp(-a * a - b * b)


# NumPy references, one per term: (s, c, p) are the structs' fields as arrays (state.struct_numpy), -> (N,).
def _gate_np(s, p):
    return np.abs(s.gravity_b[:, 2] + 1.0) < p.upright_epsilon


def _upright_orientation_np(s, c, p):
    return np.exp(-((s.gravity_b[:, 2] + 1.0) ** 2) / (2 * p.upright_epsilon**2))


def _target_posture_np(s, c, p):
    sq = ((s.q - c.q_stand) ** 2).sum(1)
    return np.where(_gate_np(s, p), np.exp(-sq / p.target_posture_sigma**2), 0.0)


def _angular_velocity_limit_np(s, c, p):
    over = np.abs(s.qd) - p.joint_velocity_soft_fraction * c.qd_max
    return np.clip(over, 0.0, p.joint_velocity_excess_clip).sum(1)


def _action_smoothing_np(s, c, p):
    a, a1, a2 = s.actions, s.actions_prev, s.actions_prev2
    return ((a - a1) ** 2).sum(1) + ((a - 2 * a1 + a2) ** 2).sum(1)


def _target_posture_norm_np(s, c, p):
    norm = np.sqrt(((s.q - c.q_stand) ** 2).sum(1))
    return np.where(_gate_np(s, p), np.exp(-norm / p.target_posture_sigma), 0.0)


def _height_ramp_np(s, c):
    return np.clip(s.stance_height / c.nominal_height, 0.0, 1.0)


def _stand_still_np(s, c, p):
    ok = _gate_np(s, p) & (s.foot_contact.sum(1) >= 4) & (s.trunk_contact < 0.5)
    ok &= s.stance_height >= p.still_min_height
    a = np.linalg.norm(s.base_lin_vel, axis=1) / p.still_lin_speed
    b = np.linalg.norm(s.base_ang_vel, axis=1) / p.still_ang_speed
    return np.where(ok, _height_ramp_np(s, c) * np.exp(-a * a - b * b), 0.0)


@dataclasses.dataclass(frozen=True)
class RewardTerm:
    """One row of the term table."""

    name: str  # its RewardWeights field and its log name (reward/<name>)
    func: wp.Function  # (s: StepState, c: RobotConsts, p: RewardCoeffs, w: int) -> float, unweighted
    reference: Callable[[SimpleNamespace, SimpleNamespace, SimpleNamespace], np.ndarray]  # the same in NumPy
    penalty: bool = False  # scaled by the penalty curriculum (RewardParams.penalty_curriculum_*)
    weight: float | None = None  # only for a term RewardWeights has no field for; else the config's


#: Table I, in the column order of ``info["reward_terms"]``. The Motor Control and Motion Smoothness terms are
#: the penalty curriculum's group.
TERMS: tuple[RewardTerm, ...] = (
    RewardTerm("base_orientation", base_orientation, lambda s, c, p: s.gravity_b[:, 0] ** 2 + s.gravity_b[:, 1] ** 2),
    RewardTerm("upright_orientation", upright_orientation, _upright_orientation_np),
    RewardTerm("target_height", target_height,
               lambda s, c, p: np.exp(-(((c.nominal_height - s.base_height) / p.target_height_sigma) ** 2))),
    RewardTerm("feet_on_ground", feet_on_ground, lambda s, c, p: s.foot_contact.sum(1)),
    RewardTerm("target_posture", target_posture, _target_posture_np),
    RewardTerm("action", action, lambda s, c, p: (s.actions**2).sum(1), penalty=True),
    RewardTerm("joint_torques", joint_torques, lambda s, c, p: (s.torques**2).sum(1), penalty=True),
    RewardTerm("joint_acceleration", joint_acceleration,
               lambda s, c, p: (((s.qd - s.qd_prev) / p.dt) ** 2).sum(1), penalty=True),
    RewardTerm("joint_velocity", joint_velocity, lambda s, c, p: (s.qd**2).sum(1), penalty=True),
    RewardTerm("base_ground_contact", base_ground_contact, lambda s, c, p: s.trunk_contact),
    RewardTerm("position_limits", position_limits,
               lambda s, c, p: ((s.q < c.soft_lower) | (s.q > c.soft_upper)).sum(1)),
    RewardTerm("angular_velocity_limit", angular_velocity_limit, _angular_velocity_limit_np, penalty=True),
    RewardTerm("action_smoothing", action_smoothing, _action_smoothing_np, penalty=True),
    RewardTerm("stand_still", stand_still, _stand_still_np),  # ours, an addition to Table I
    RewardTerm("leg_contact", leg_contact, lambda s, c, p: np.where(_gate_np(s, p), s.leg_contact, 0.0)),  # ours
)

#: The readings of a term, chosen by ``RewardParams.<term>_form`` (config.REWARD_FORMS): "literal" is the
#: formula as Table I prints it (its entry in ``TERMS``); the others are ours.
READINGS: dict[str, dict[str, RewardTerm]] = {
    "base_orientation": {"literal": TERMS[0], "tilt": RewardTerm(
        "base_orientation", base_tilt, lambda s, c, p: 1.0 + s.gravity_b[:, 2] * np.abs(s.gravity_b[:, 2]))},
    "target_height": {"literal": TERMS[2], "ramp": RewardTerm(
        "target_height", target_height_ramp, lambda s, c, p: _height_ramp_np(s, c))},
    "target_posture": {"literal": TERMS[4], "norm": RewardTerm(
        "target_posture", target_posture_norm, _target_posture_norm_np)},
    "angular_velocity_limit": {
        "literal": RewardTerm("angular_velocity_limit", angular_velocity_limit_norm,
                              lambda s, c, p: np.maximum(np.sqrt((s.qd**2).sum(1)) - 0.8, 0.0), penalty=True),
        "soft_limit": TERMS[11]},
}


def table_for(params) -> tuple[RewardTerm, ...]:
    """``TERMS`` with each term in ``READINGS`` replaced by the reading ``params`` (a config.RewardParams) names."""
    return tuple(READINGS[t.name][getattr(params, f"{t.name}_form")] if t.name in READINGS else t for t in TERMS)

REWARD_TERMS: tuple[str, ...] = tuple(t.name for t in TERMS)
PENALTY_CURRICULUM_TERMS: tuple[str, ...] = tuple(t.name for t in TERMS if t.penalty)


def term_weights(table: Sequence[RewardTerm], weights, penalty_scale: float = 1.0) -> np.ndarray:
    """The weights vector of ``table`` (float32, table order) from a ``config.RewardWeights``: each term's field,
    or the entry's ``weight`` for a term without one; the penalty group times ``penalty_scale``."""
    fields = {f.name for f in dataclasses.fields(weights)}
    out = []
    for t in table:
        if (t.name in fields) == (t.weight is not None):
            raise ValueError(f"reward term {t.name!r}: give its weight either as a RewardWeights field or as the "
                             "table entry's weight, exactly one of them")
        w = getattr(weights, t.name) if t.weight is None else t.weight
        out.append(w * (penalty_scale if t.penalty else 1.0))
    return np.asarray(out, dtype=np.float32)


@functools.cache
def _reward_kernel(funcs: tuple[wp.Function, ...]) -> wp.Kernel:
    def reward_kernel(
        s: StepState,
        c: RobotConsts,
        p: RewardCoeffs,
        valid: wp.array[int],
        # outputs
        terms: wp.array2d[float],
        reward: wp.array[float],
        episode_sums: wp.array2d[float],
    ):
        """Each term's weighted contribution ``p.weights[k] * value * p.scale`` into ``terms[w, k]`` and
        ``episode_sums``, their sum into ``reward``. A world with ``valid[w] == 0`` (non-finite physics) gets
        zeros."""
        w = wp.tid()
        if valid[w] == 0:
            for k in range(terms.shape[1]):
                terms[w, k] = 0.0
            reward[w] = 0.0
            return
        total = float(0.0)
        for k in range(wp.static(len(funcs))):
            x = p.weights[k] * wp.static(funcs[k])(s, c, p, w) * p.scale
            terms[w, k] = x
            episode_sums[w, k] = episode_sums[w, k] + x
            total += x
        if p.only_positive != 0:
            total = wp.max(total, 0.0)
        reward[w] = total

    # one module per table, named by its content hash: another table is another kernel (and cache entry)
    return wp.kernel(reward_kernel, module="unique")


def reward_kernel_for(table: Sequence[RewardTerm]) -> wp.Kernel:
    """The reward kernel whose body calls the terms of ``table`` in order (built once per table)."""
    return _reward_kernel(tuple(t.func for t in table))


reward_kernel = reward_kernel_for(TERMS)


def launch_rewards(
    table: Sequence[RewardTerm],
    s: StepState,
    c: RobotConsts,
    p: RewardCoeffs,
    valid: wp.array,
    terms: wp.array,
    reward: wp.array,
    episode_sums: wp.array,
    *,
    device=None,
) -> None:
    """Launch ``table``'s reward kernel over the worlds of ``valid``: ``terms`` and ``episode_sums`` are
    (worlds, len(table))."""
    if terms.shape[1] != len(table) or episode_sums.shape[1] != len(table):
        raise ValueError(f"terms and episode_sums need {len(table)} columns, got {terms.shape}, {episode_sums.shape}")
    wp.launch(reward_kernel_for(table), dim=valid.shape[0], inputs=[s, c, p, valid, terms, reward, episode_sums],
              device=device)


def reference_rewards(table: Sequence[RewardTerm], s, c, p) -> np.ndarray:
    """NumPy reference of the kernel's ``terms`` for valid worlds: (N, len(table)) weighted, scaled values.
    ``s``, ``c``, ``p`` are the structs' fields as arrays (state.struct_numpy)."""
    values = np.stack([t.reference(s, c, p) for t in table], axis=1)
    return values * p.weights[None, :] * p.scale
