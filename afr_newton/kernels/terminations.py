"""Episode ends: success after a stretch of stable standing, time-out, or non-finite physics.

Stable standing is the conjunction of the conditions declared once in ``CONDITIONS``. A condition is a
``@wp.func`` ``(s: StepState, p: TerminationParams, w: int) -> bool`` plus one ``Condition`` entry: its name,
the function, its NumPy reference, and whether it is also asked of the last step of an episode that timed out
(the "upright" curriculum promotion). ``termination_kernel``, ``promotion_kernel`` and the per-condition
``conditions_kernel`` are generated from the table (``kernels_for``); a new condition is one function and
one entry (and, for a new input, one field of ``state.StepState`` or ``TerminationParams``).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence
from types import SimpleNamespace

import numpy as np
import warp as wp

from ..config import CURRICULUM_PROMOTION
from .contacts import feet_in_contact
from .state import StepState


@wp.struct
class TerminationParams:
    """What ends an episode: the stable-standing thresholds (config.SuccessCfg), hold, length and step."""

    max_gravity_z: float  # level: g_z at most this
    min_height: float  # tall enough: base height above the mean height of the feet at least this [m]
    min_feet: int  # feet in contact, at least
    max_lin_speed: float  # [m/s]
    max_ang_speed: float  # [rad/s]
    hold_steps: int  # success once stable standing held this many consecutive steps
    episode_length: int  # time-out after this many steps
    policy_dt: float  # [s]


@wp.func
def level(s: StepState, p: TerminationParams, w: int) -> bool:
    """The trunk within the tilt limit of level: to gravity (g_z <= max_gravity_z), or, where all four feet
    are loaded, to the plane through the feet (its normal within the same angle of the trunk's up axis)."""
    if s.gravity_b[w][2] <= p.max_gravity_z:
        return True
    return feet_in_contact(s.foot_contact, w) >= 4.0 and s.plane_cos[w] >= -p.max_gravity_z


@wp.func
def tall_enough(s: StepState, p: TerminationParams, w: int) -> bool:
    """The base stands at least min_height above the mean height of its four feet."""
    return s.stance_height[w] >= p.min_height


@wp.func
def trunk_free(s: StepState, p: TerminationParams, w: int) -> bool:
    """The trunk does not touch the terrain."""
    return s.trunk_contact[w] < 0.5


@wp.func
def feet_loaded(s: StepState, p: TerminationParams, w: int) -> bool:
    """At least min_feet feet are in contact."""
    return feet_in_contact(s.foot_contact, w) >= float(p.min_feet)


@wp.func
def still_linear(s: StepState, p: TerminationParams, w: int) -> bool:
    """The base moves slower than max_lin_speed."""
    return wp.length(s.base_lin_vel[w]) < p.max_lin_speed


@wp.func
def still_angular(s: StepState, p: TerminationParams, w: int) -> bool:
    """The base turns slower than max_ang_speed."""
    return wp.length(s.base_ang_vel[w]) < p.max_ang_speed


@dataclasses.dataclass(frozen=True)
class Condition:
    """One row of the stable-standing table."""

    name: str
    func: wp.Function  # (s: StepState, p: TerminationParams, w: int) -> bool
    reference: Callable[[SimpleNamespace, SimpleNamespace], np.ndarray]  # the same in NumPy, (N,) bool
    pose: bool = False  # also asked of the last step of a time-out for the "upright" promotion


#: Stable standing (config.SuccessCfg): all of these.
CONDITIONS: tuple[Condition, ...] = (
    Condition("level", level, lambda s, p: (s.gravity_b[:, 2] <= p.max_gravity_z)
              | ((s.foot_contact.sum(1) >= 4) & (s.plane_cos >= -p.max_gravity_z)), pose=True),
    Condition("tall_enough", tall_enough, lambda s, p: s.stance_height >= p.min_height, pose=True),
    Condition("trunk_free", trunk_free, lambda s, p: s.trunk_contact < 0.5, pose=True),
    Condition("feet_loaded", feet_loaded, lambda s, p: s.foot_contact.sum(1) >= p.min_feet),
    Condition("still_linear", still_linear, lambda s, p: np.linalg.norm(s.base_lin_vel, axis=1) < p.max_lin_speed),
    Condition("still_angular", still_angular,
              lambda s, p: np.linalg.norm(s.base_ang_vel, axis=1) < p.max_ang_speed),
)


def _all_of(funcs: tuple[wp.Function, ...]) -> wp.Function:
    def all_of(s: StepState, p: TerminationParams, w: int) -> bool:
        ok = bool(True)
        for k in range(wp.static(len(funcs))):
            ok = ok and wp.static(funcs[k])(s, p, w)
        return ok

    return wp.func(all_of)


@dataclasses.dataclass(frozen=True)
class TerminationKernels:
    """The kernels of one condition table."""

    termination: wp.Kernel
    promotion: wp.Kernel
    conditions: wp.Kernel


@functools.cache
def _kernels(funcs: tuple[wp.Function, ...], pose: tuple[bool, ...]) -> TerminationKernels:
    is_stable_standing = _all_of(funcs)
    ended_upright = _all_of(tuple(f for f, keep in zip(funcs, pose, strict=True) if keep))

    def termination_kernel(
        s: StepState,
        p: TerminationParams,
        episode_start: wp.array[int],
        # outputs
        episode_step: wp.array[int],
        stand_count: wp.array[int],
        stand_start: wp.array[int],
        success: wp.array[int],
        time_out: wp.array[int],
        done: wp.array[int],
        recovery_time: wp.array[float],
    ):
        """Advance the episode step counter t (steps taken this episode) and the stable-standing counter.
        The stable stretch that starts at step index t0 (0-based, the step whose result is the first stable
        state) succeeds once it has lasted ``hold_steps`` steps; the recovery time is t0 * dt [s]: 0 for a
        robot that is standing from its first step. Time-out after ``episode_length`` steps. A first episode
        that training started part-way (``init_at_random_ep_len``) counts its recovery time from its start
        step ``episode_start`` (0 otherwise)."""
        w = wp.tid()
        t = episode_step[w] + 1
        episode_step[w] = t
        stable = is_stable_standing(s, p, w)
        if s.nonfinite[w] != 0:
            stable = False
        if stable:
            if stand_count[w] == 0:
                stand_start[w] = t - 1
            stand_count[w] = stand_count[w] + 1
        else:
            stand_count[w] = 0
        ok = stand_count[w] >= p.hold_steps
        out = (not ok) and t >= p.episode_length
        success[w] = wp.where(ok, 1, 0)
        time_out[w] = wp.where(out, 1, 0)
        bad = s.nonfinite[w] != 0
        done[w] = wp.where(ok or out or bad, 1, 0)
        recovery_time[w] = wp.where(ok, float(stand_start[w] - episode_start[w]) * p.policy_dt, -1.0)

    def promotion_kernel(
        success: wp.array[int],
        time_out: wp.array[int],
        s: StepState,
        p: TerminationParams,
        promotion: int,
        # output
        promote: wp.array[int],
    ):
        """Whether an episode that ended on this step moves its world one curriculum level up
        (``CURRICULUM_PROMOTION[promotion]``, TerrainCfg.curriculum_promotion): success; with "upright" also a
        time-out whose last step passed the conditions marked ``pose``. Only read for worlds that are done."""
        w = wp.tid()
        up = success[w] != 0
        if time_out[w] != 0 and promotion == wp.static(CURRICULUM_PROMOTION.index("upright")):
            up = up or ended_upright(s, p, w)
        promote[w] = wp.where(up, 1, 0)

    def conditions_kernel(
        s: StepState,
        p: TerminationParams,
        # outputs
        met: wp.array2d[int],
    ):
        """met[w, k] = 1 where world ``w`` meets condition ``k`` of the table (diagnostics and tests)."""
        w = wp.tid()
        for k in range(wp.static(len(funcs))):
            met[w, k] = wp.where(wp.static(funcs[k])(s, p, w), 1, 0)

    # one module per table, named by its content hash: another table is other kernels (and cache entries)
    return TerminationKernels(*(wp.kernel(k, module="unique")
                                for k in (termination_kernel, promotion_kernel, conditions_kernel)))


def kernels_for(conditions: Sequence[Condition]) -> TerminationKernels:
    """The kernels whose stable-standing test is the conjunction of ``conditions`` (built once per table)."""
    return _kernels(tuple(c.func for c in conditions), tuple(c.pose for c in conditions))


_default = kernels_for(CONDITIONS)
termination_kernel = _default.termination
promotion_kernel = _default.promotion
conditions_kernel = _default.conditions


def launch_termination(
    conditions: Sequence[Condition],
    s: StepState,
    p: TerminationParams,
    episode_start: wp.array,
    episode_step: wp.array,
    stand_count: wp.array,
    stand_start: wp.array,
    success: wp.array,
    time_out: wp.array,
    done: wp.array,
    recovery_time: wp.array,
    *,
    device=None,
) -> None:
    """Launch the termination kernel of ``conditions`` over the worlds of ``episode_step``."""
    wp.launch(kernels_for(conditions).termination, dim=episode_step.shape[0], inputs=[
        s, p, episode_start, episode_step, stand_count, stand_start, success, time_out, done, recovery_time,
    ], device=device)


def launch_promotion(conditions: Sequence[Condition], success: wp.array, time_out: wp.array, s: StepState,
                     p: TerminationParams, promotion: str, promote: wp.array, *, device=None) -> None:
    """Launch the promotion kernel of ``conditions`` over the worlds of ``success``; ``promotion`` is one of
    ``config.CURRICULUM_PROMOTION``."""
    wp.launch(kernels_for(conditions).promotion, dim=success.shape[0],
              inputs=[success, time_out, s, p, CURRICULUM_PROMOTION.index(promotion), promote], device=device)


def launch_conditions(conditions: Sequence[Condition], s: StepState, p: TerminationParams, met: wp.array, *,
                      device=None) -> None:
    """Which conditions each world meets: ``met`` (worlds, len(conditions)), 0/1."""
    wp.launch(kernels_for(conditions).conditions, dim=met.shape[0], inputs=[s, p, met], device=device)


def reference_conditions(conditions: Sequence[Condition], s, p) -> np.ndarray:
    """NumPy reference of ``conditions_kernel``: (N, len(conditions)) bool. ``s``, ``p`` are the structs' fields
    as arrays (state.struct_numpy)."""
    return np.stack([c.reference(s, p) for c in conditions], axis=1)
