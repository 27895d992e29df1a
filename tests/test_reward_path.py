"""The reward readings along the scripted crouch-to-stand path: the PD target held at
q_init + f (q_stand - q_init) for f = 0, 0.2, ..., 1 on flat ground, the per-step reward measured once the
robot has settled (Table I's full weights, no penalty curriculum).

Table I's terms under the default readings must pay a gradient the whole way (each fifth of the path adds at
least 10 % of the gain from crouch to stand; the paper's literal readings do not, their posture and height terms
are flat away from the stand); the default total, with our Stand Still paid only from the success height up,
must rise on every fifth and keep the stand above the crouch under 0.1 rad of white PD-target noise."""

import numpy as np
import pytest
import torch

from afr_newton.config import TerrainCfg, TrainCfg, apply_override, randomization_preset
from afr_newton.env import FallRecoveryEnv

FRACTIONS = np.linspace(0.0, 1.0, 6)
LITERAL = ("env.reward_params.base_orientation_form=literal", "env.reward_params.target_height_form=literal",
           "env.reward_params.target_posture_form=literal", "env.reward_params.target_posture_sigma=1.0",
           "env.reward_params.angular_velocity_limit_form=soft_limit", "env.rewards.stand_still=0",
           "env.rewards.target_height=1.0")


def settled_rewards(overrides=(), noise: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Mean reward per step [1/s] at each fraction of the path, without and with ``noise`` rad of white
    noise on the PD target (worlds 0-5 and 6-11)."""
    cfg = TrainCfg()
    for s in overrides:
        apply_override(cfg, s)
    e = cfg.env
    e.num_envs, e.device, e.spawn_upright = 2 * len(FRACTIONS), "cpu", True
    e.action_reference = "q_stand"  # a fixed reference: the scripted PD targets below are set once per fraction
    e.terrain, e.randomization = TerrainCfg(types=("flat",)), randomization_preset("none")
    e.episode_length = e.success.hold_steps = 10_000  # no episode ends while we measure
    env = FallRecoveryEnv(e)
    q_init, q_stand = np.asarray(env.spec.q_init), np.asarray(env.spec.q_stand)
    f = np.concatenate([FRACTIONS, FRACTIONS])

    fold = env.actions_for_pose(q_init)

    def action(frac):  # the PD target q_init + frac (q_stand - q_init) in each world
        return fold + torch.as_tensor(frac[:, None] * (q_stand - q_init)[None] / e.action_scale, dtype=torch.float32)

    for _ in range(60):  # sink onto the folded legs
        env.step(action(np.zeros_like(f)))
    for t in range(25):  # walk the PD target out to each world's fraction
        env.step(action(f * (t + 1) / 25))
    g = torch.Generator().manual_seed(0)
    shake = torch.zeros(e.num_envs, 12)
    total = np.zeros(e.num_envs)
    for t in range(100):
        shake[len(FRACTIONS):] = noise * torch.randn(len(FRACTIONS), 12, generator=g) / e.action_scale
        _, _, r, _, _ = env.step(action(f) + shake)
        if t >= 40:
            total += r.numpy()
    per_step = total / 60 / e.policy_dt
    return per_step[: len(FRACTIONS)], per_step[len(FRACTIONS):]


def fifth_shares(r: np.ndarray) -> np.ndarray:
    return np.diff(r) / (r[-1] - r[0])


@pytest.fixture(scope="module")
def default_path():
    return settled_rewards()


def test_the_default_readings_of_table_one_pay_the_whole_way_up():
    """Table I's terms under the default readings (our Stand Still, paid only from the success height up, left
    out): each fifth of the path adds at least 10 % of the gain."""
    clean, _ = settled_rewards(("env.rewards.stand_still=0",))
    shares = fifth_shares(clean)
    assert clean[-1] > clean[0] and (shares >= 0.10).all(), f"shares of the gain per fifth: {np.round(shares, 3)}"


def test_the_default_reward_rises_every_fifth_and_the_stand_outranks_the_crouch_under_noise(default_path):
    clean, noisy = default_path
    shares = fifth_shares(clean)
    assert clean[-1] > clean[0] and (shares > 0.0).all(), f"shares of the gain per fifth: {np.round(shares, 3)}"
    crouch = int(np.argmin(np.abs(FRACTIONS - 0.6)))
    assert noisy[-1] > noisy[crouch], f"under PD noise the stand pays {noisy[-1]:.2f}, the crouch {noisy[crouch]:.2f}"


def test_the_literal_readings_are_flat_away_from_the_stand():
    clean, _ = settled_rewards(LITERAL)
    assert (fifth_shares(clean) < 0.10).any()


def test_lying_on_the_back_with_the_legs_up_pays_no_height():
    """Supine with the legs stretched up in q_stand (the pose the zero action holds with a q_stand reference):
    the target-height ramp pays nothing there, and all of its weight once standing."""
    cfg = TrainCfg()
    e = cfg.env
    e.num_envs, e.device, e.spawn_upright, e.action_reference = 2, "cpu", True, "q_stand"
    e.terrain, e.randomization = TerrainCfg(types=("flat",)), randomization_preset("none")
    env = FallRecoveryEnv(e)
    env.reset()
    env.set_pose([1], base_pos=[[0.0, 0.0, 0.12]], base_quat=[[1.0, 0.0, 0.0, 0.0]], joint_pos=[env.spec.q_stand])
    k = env.reward_term_names.index("target_height")
    for _ in range(30):
        _, _, _, _, info = env.step(torch.zeros(2, 12))
    height = info["reward_terms"][:, k].numpy() / (e.rewards.target_height * e.policy_dt)
    assert info["terminal_gravity"][1, 2] > 0.9 > -0.9 > info["terminal_gravity"][0, 2]  # on its back; standing
    assert height[1] == 0.0 and height[0] > 0.9
