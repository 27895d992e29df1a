"""The env behind the ``rsl_rl`` VecEnv interface (``pip install afr-newton[rsl]``, rsl-rl-lib >= 5).

Observation groups: ``policy`` = the (N, H * 42) observation history, ``critic`` = the (N, 265) critic
state. ``extras["time_outs"]`` marks episode ends that bootstrap (time-outs and successes), and
``extras["log"]`` carries the success rate and recovery time of the episodes that ended.
"""

from __future__ import annotations

import torch


def make_vec_env(env):
    """Wrap a ``FallRecoveryEnv`` as an ``rsl_rl.env.VecEnv`` (imports rsl_rl and tensordict lazily)."""
    from rsl_rl.env import VecEnv
    from tensordict import TensorDict

    class AfrVecEnv(VecEnv):
        def __init__(self, inner):
            self.env = inner
            self.num_envs = inner.num_envs
            self.num_actions = inner.num_actions
            self.max_episode_length = inner.max_episode_length
            self.device = inner.torch_device
            self.cfg = inner.cfg

        @property
        def episode_length_buf(self) -> torch.Tensor:
            return self.env.info["episode_step"]

        @episode_length_buf.setter
        def episode_length_buf(self, value: torch.Tensor) -> None:
            self.env.info["episode_step"].copy_(value)

        def _obs(self) -> TensorDict:
            _, hist, critic = self.env.get_observations()
            return TensorDict({"policy": hist.clone(), "critic": critic.clone()}, batch_size=[self.num_envs],
                              device=self.device)

        def get_observations(self) -> TensorDict:
            return self._obs()

        def step(self, actions: torch.Tensor):
            _, _, rewards, dones, info = self.env.step(actions.contiguous())
            ended = dones.float()
            n_end = ended.sum().clamp(min=1.0)
            succ = info["successes"].float()
            extras = {
                "time_outs": info["time_outs"],
                "log": {
                    "/afr/success_rate": (succ * ended).sum() / n_end,
                    "/afr/recovery_time": (info["recovery_time"] * succ).sum() / succ.sum().clamp(min=1.0),
                },
            }
            return self._obs(), rewards.clone(), dones.clone(), extras

    return AfrVecEnv(env)


def rsl_rl_train_cfg(*, num_steps_per_env: int = 24, hidden=(512, 256, 128), learning_rate: float = 1e-3,
                     save_interval: int = 1000) -> dict:
    """An rsl_rl OnPolicyRunner config with the same PPO defaults as ``PPOCfg``."""
    return {
        "num_steps_per_env": num_steps_per_env,
        "save_interval": save_interval,
        "obs_groups": {"actor": ["policy"], "critic": ["critic"]},
        "actor": {"class_name": "MLPModel", "hidden_dims": list(hidden), "activation": "elu",
                  "obs_normalization": True,
                  "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": 1.0}},
        "critic": {"class_name": "MLPModel", "hidden_dims": list(hidden), "activation": "elu",
                   "obs_normalization": True},
        "algorithm": {"class_name": "PPO", "num_learning_epochs": 5, "num_mini_batches": 4, "clip_param": 0.2,
                      "gamma": 0.99, "lam": 0.95, "value_loss_coef": 1.0, "entropy_coef": 0.01,
                      "learning_rate": learning_rate, "max_grad_norm": 1.0, "use_clipped_value_loss": True,
                      "schedule": "adaptive", "desired_kl": 0.01},
        "multi_gpu": None,
        "check_for_nan": True,
    }
