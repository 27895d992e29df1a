"""Shared, small CPU environments (building one costs seconds; kernels compile once per machine)."""

import dataclasses

import pytest

from afr_newton import quiet_warp

quiet_warp()

from afr_newton.config import EnvCfg, Range, ResetCfg, TerrainCfg, randomization_preset  # noqa: E402


def flat_cfg(num_envs: int, **kw) -> EnvCfg:
    """Flat ground, the paper's supine starts (training's default starts at any tilt). The action holds a fixed
    pose (q_stand reference), so a scripted action from ``actions_for_pose`` can be reused step after step."""
    cfg = EnvCfg(num_envs=num_envs, device="cpu", use_cuda_graph=False, action_reference="q_stand")
    cfg.terrain = TerrainCfg(types=("flat",), num_levels=1)
    cfg.reset = ResetCfg()
    for k, v in kw.items():
        setattr(cfg, k, v)
    return cfg


@pytest.fixture(scope="session")
def stand_env():
    """5 nominal Go1 worlds spawned level in the stand pose on flat ground, no drop."""
    from afr_newton.env import FallRecoveryEnv

    cfg = flat_cfg(5, spawn_upright=True)
    cfg.randomization = randomization_preset("none")
    cfg.reset = dataclasses.replace(cfg.reset, max_drop=0.0)
    return FallRecoveryEnv(cfg)


@pytest.fixture(scope="session")
def dr_env():
    """64 worlds with Table II randomization, supine starts."""
    from afr_newton.env import FallRecoveryEnv

    return FallRecoveryEnv(flat_cfg(64, randomization=randomization_preset("table2")))


@pytest.fixture(scope="session")
def trunk_mass_env():
    """8 upright worlds whose only randomized parameter is the trunk mass."""
    from afr_newton.env import FallRecoveryEnv

    cfg = flat_cfg(8, spawn_upright=True)
    cfg.randomization = dataclasses.replace(randomization_preset("none"), trunk_mass=Range(4.0, 28.0))
    cfg.reset = dataclasses.replace(cfg.reset, max_drop=0.0)
    return FallRecoveryEnv(cfg)
