"""Episode ends: success after a stretch of stable standing, time-out, or non-finite physics."""

import warp as wp

from .contacts import feet_in_contact


@wp.func
def ended_standing(g: wp.vec3, height: float, trunk_contact: float, max_gravity_z: float, min_height: float) -> bool:
    """The static part of the stable-standing test without the feet: level, tall enough, trunk free."""
    return g[2] <= max_gravity_z and height >= min_height and trunk_contact < 0.5


@wp.func
def is_stable_standing(
    g: wp.vec3,
    height: float,
    trunk_contact: float,
    feet: float,
    lin_vel: wp.vec3,
    ang_vel: wp.vec3,
    max_gravity_z: float,
    min_height: float,
    min_feet: int,
    max_lin_speed: float,
    max_ang_speed: float,
) -> bool:
    """Level (g_z <= max_gravity_z), on its feet (at least ``min_feet`` in contact, trunk free), tall
    enough above the terrain, and nearly still."""
    return (
        ended_standing(g, height, trunk_contact, max_gravity_z, min_height)
        and feet >= float(min_feet)
        and wp.length(lin_vel) < max_lin_speed
        and wp.length(ang_vel) < max_ang_speed
    )


@wp.kernel
def termination_kernel(
    gravity_b: wp.array[wp.vec3],
    base_height: wp.array[float],
    trunk_contact: wp.array[float],
    foot_contact: wp.array2d[float],
    base_lin_vel: wp.array[wp.vec3],
    base_ang_vel: wp.array[wp.vec3],
    nonfinite: wp.array[int],
    max_gravity_z: float,
    min_height: float,
    min_feet: int,
    max_lin_speed: float,
    max_ang_speed: float,
    hold_steps: int,
    episode_length: int,
    policy_dt: float,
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
    stable = is_stable_standing(
        gravity_b[w], base_height[w], trunk_contact[w], feet_in_contact(foot_contact, w), base_lin_vel[w], base_ang_vel[w],
        max_gravity_z, min_height, min_feet, max_lin_speed, max_ang_speed,
    )
    if nonfinite[w] != 0:
        stable = False
    if stable:
        if stand_count[w] == 0:
            stand_start[w] = t - 1
        stand_count[w] = stand_count[w] + 1
    else:
        stand_count[w] = 0
    ok = stand_count[w] >= hold_steps
    out = (not ok) and t >= episode_length
    success[w] = wp.where(ok, 1, 0)
    time_out[w] = wp.where(out, 1, 0)
    bad = nonfinite[w] != 0
    done[w] = wp.where(ok or out or bad, 1, 0)
    recovery_time[w] = wp.where(ok, float(stand_start[w] - episode_start[w]) * policy_dt, -1.0)


@wp.kernel
def promotion_kernel(
    success: wp.array[int],
    time_out: wp.array[int],
    gravity_b: wp.array[wp.vec3],
    base_height: wp.array[float],
    trunk_contact: wp.array[float],
    promote_standing: int,
    max_gravity_z: float,
    min_height: float,
    # output
    promote: wp.array[int],
):
    """Whether an episode that ended on this step moves its world one curriculum level up
    (TerrainCfg.curriculum_promotion): success, or with ``promote_standing`` a time-out that ended
    standing (``ended_standing``). Only read for worlds that are done."""
    w = wp.tid()
    up = success[w] != 0
    if promote_standing != 0 and time_out[w] != 0:
        up = up or ended_standing(gravity_b[w], base_height[w], trunk_contact[w], max_gravity_z, min_height)
    promote[w] = wp.where(up, 1, 0)
