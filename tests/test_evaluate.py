"""Evaluation (Table III): one episode per world, outcomes read from the env's own tests."""

import dataclasses
from itertools import pairwise

import numpy as np
import pytest
from conftest import flat_cfg

from afr_newton.config import EnvCfg, ResetCfg, TrainCfg
from afr_newton.env import FallRecoveryEnv
from afr_newton.evaluate import evaluation_env_cfg, run_episodes


def test_a_standing_robot_succeeds_and_a_supine_one_does_not(stand_env):
    env = stand_env
    stand = env.actions_for_pose(env.spec.q_stand)
    seen = []  # on_step's (t, worlds still running, info's success flags)
    ep = run_episodes(env, lambda hist: stand, max_steps=env.cfg.success.hold_steps + 60,
                      on_step=lambda t, info, running: seen.append((t, running.cpu().numpy().copy(),
                                                                     info["successes"].cpu().numpy().copy())))
    assert ep.success.all() and np.isfinite(ep.recovery_time).all()
    assert (ep.final_gravity_z < -0.99).all() and ep.upright.all() and len(ep.torques) > env.cfg.success.hold_steps
    # the hook sees every step in order, until the step on which the last world finished (then the loop ends)
    assert [t for t, _, _ in seen] == list(range(len(seen))) and len(seen) < env.cfg.success.hold_steps + 60
    assert not seen[-1][1].any() and seen[-2][1].any()
    for (_, before, _), (_, after, succ) in pairwise(seen):
        assert not (after & ~before).any()  # a finished world never runs again
        assert ((before & ~after) == (before & succ)).all()  # here every world finishes by succeeding

    supine = FallRecoveryEnv(flat_cfg(4))
    fold = supine.actions_for_pose(supine.spec.q_init)
    calls = []
    ep = run_episodes(supine, lambda hist: fold, max_steps=10, torque_world=None,
                      on_step=lambda t, info, running: calls.append(bool(running.all())))
    assert calls == [True] * 10  # nobody finishes in 10 steps on its back
    assert not ep.success.any() and np.isnan(ep.recovery_time).all()
    assert (ep.final_gravity_z > np.cos(np.radians(ResetCfg().max_tilt_deg)) - 0.1).all()  # still on its back
    assert not ep.upright.any()
    assert len(ep.torques) == 0


def test_evaluation_starts_supine_whatever_the_training_starts():
    train = TrainCfg().env
    train.reset = dataclasses.replace(train.reset, max_tilt_deg=180.0, joint_noise=0.5)
    train.spawn_upright = True
    env_cfg = evaluation_env_cfg(train, terrains=("flat", "stairs"), episodes=3, seed=7)
    assert env_cfg.reset == ResetCfg() and not env_cfg.spawn_upright
    assert env_cfg.num_envs == 6 and env_cfg.seed == 7
    assert not env_cfg.terrain.curriculum and env_cfg.terrain.types == ("flat", "stairs")
    assert train.reset.max_tilt_deg == 180.0  # the training config is left alone
    with pytest.raises(ValueError, match="unknown terrain"):
        evaluation_env_cfg(train, terrains=("lava",))


def test_a_transfer_evaluation_uses_the_other_robots_own_gains():
    train = EnvCfg(kp=35.0, kd=0.5)
    same = evaluation_env_cfg(train, terrains=("flat",), episodes=2)
    other = evaluation_env_cfg(train, terrains=("flat",), episodes=2, robot="aliengo")
    assert (same.kp, same.kd) == (35.0, 0.5) and (other.robot, other.kp, other.kd) == ("aliengo", None, None)


def test_an_evaluation_can_change_its_env_and_says_so():
    from afr_newton.evaluate import EvalResult, TerrainResult
    from afr_newton.terrain import TerrainGrid

    train = TrainCfg().env
    env_cfg = evaluation_env_cfg(train, terrains=("dense_stones",), episodes=4,
                                 overrides=["env.terrain.feature_height=0.2"])
    assert env_cfg.terrain.feature_height == 0.2 and train.terrain.feature_height == 0.45
    assert env_cfg.num_envs == 4 and not env_cfg.terrain.curriculum  # the protocol is kept
    nested = evaluation_env_cfg(train, terrains=("flat",), overrides=["env.success.hold_steps=50"])
    assert nested.success.hold_steps == 50 and train.success.hold_steps == 100  # the policy's config is left alone
    stones = TerrainGrid.build(env_cfg.terrain).features
    assert {row[0]["stone_height"] for row in stones} == {0.2}
    for bad, match in [("env.num_envs=8", "--episodes"), ("env.terrain.types=flat", "--terrain"),
                       ("ppo.learning_rate=1e-3", "evaluation env only"), ("env.terrain.depth=1", "no field")]:
        with pytest.raises(ValueError, match=match):
            evaluation_env_cfg(train, terrains=("flat",), overrides=[bad])
    result = EvalResult("go1", "afr", [TerrainResult("flat", 2, 1)], env_overrides=["env.terrain.feature_height=0.2"])
    assert result.to_json()["env_overrides"] == ["env.terrain.feature_height=0.2"]
    assert "env changed: env.terrain.feature_height=0.2" in result.table()
    assert EvalResult("go1", "afr", [TerrainResult("flat", 2, 1)]).to_json()["env_overrides"] == []
