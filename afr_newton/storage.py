"""Rollout storage for PPO: preallocated on-device tensors, GAE with bootstrapping at every episode end.

In this task an episode ends either by time-out (350 steps) or by success (100 steps of stable standing):
neither is a failure, so the value of the final state is kept in both cases. The environment reports
``dones`` (episode ended at this step) and a float ``bootstrap`` mask (1 where the episode ended by time-out
or success); the runner gives ``bootstrap_values`` = V(s_T) of the terminal state. ``compute_returns`` then
uses the reward r_t + gamma * bootstrap_t * V(s_T) and cuts the GAE recursion with (1 - done_t).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import NamedTuple

import torch


class MiniBatch(NamedTuple):
    """One mini-batch of flattened (step, env) samples."""

    obs: torch.Tensor  # (B, H * num_obs) observation history
    critic: torch.Tensor  # (B, critic_dim)
    actions: torch.Tensor  # (B, A)
    values: torch.Tensor  # (B,) V at collection time
    advantages: torch.Tensor  # (B,) GAE, not normalised
    returns: torch.Tensor  # (B,) value targets
    log_probs: torch.Tensor  # (B,) log pi_old(a | o)
    mu: torch.Tensor  # (B, A) old policy mean
    sigma: torch.Tensor  # (B, A) old policy std


class RolloutStorage:
    """``num_steps`` steps of ``num_envs`` environments; every tensor is (num_steps, num_envs, ...).

    Fields: obs, critic, actions, rewards, dones, bootstrap, bootstrap_values, values, log_probs, mu, sigma,
    returns, advantages. Nothing is allocated per step; ``add`` copies into the preallocated slot."""

    FIELDS: tuple[str, ...] = ("obs", "critic", "actions", "rewards", "dones", "bootstrap", "bootstrap_values",
                               "values", "log_probs", "mu", "sigma", "returns", "advantages")

    def __init__(self, num_envs: int, num_steps: int, obs_dim: int, critic_dim: int, action_dim: int,
                 device: torch.device | str = "cpu") -> None:
        if min(num_envs, num_steps, obs_dim, critic_dim, action_dim) < 1:
            raise ValueError("RolloutStorage: every size must be >= 1")
        self.num_envs = num_envs
        self.num_steps = num_steps
        self.device = torch.device(device)
        T, N = num_steps, num_envs

        def zeros(*shape: int) -> torch.Tensor:
            return torch.zeros(T, N, *shape, device=self.device)

        self.obs = zeros(obs_dim)
        self.critic = zeros(critic_dim)
        self.actions = zeros(action_dim)
        self.rewards = zeros()
        self.dones = zeros()
        self.bootstrap = zeros()
        self.bootstrap_values = zeros()
        self.values = zeros()
        self.log_probs = zeros()
        self.mu = zeros(action_dim)
        self.sigma = zeros(action_dim)
        self.returns = zeros()
        self.advantages = zeros()
        self.step = 0

    @property
    def batch_size(self) -> int:
        return self.num_steps * self.num_envs

    @property
    def full(self) -> bool:
        return self.step == self.num_steps

    def clear(self) -> None:
        """Start a new rollout (the tensors are overwritten, not freed)."""
        self.step = 0

    @torch.no_grad()
    def add(self, *, obs: torch.Tensor, critic: torch.Tensor, actions: torch.Tensor, rewards: torch.Tensor,
            dones: torch.Tensor, values: torch.Tensor, log_probs: torch.Tensor, mu: torch.Tensor,
            sigma: torch.Tensor, bootstrap: torch.Tensor | None = None,
            bootstrap_values: torch.Tensor | None = None) -> None:
        """Store one step for every env. ``obs``/``critic`` are the inputs the action was taken from;
        ``rewards``/``dones``/``bootstrap`` the step's outcome. ``bootstrap`` (float or bool, (N,)) is 1 where
        the episode ended by time-out or success (None: no bootstrapping at this step).
        ``bootstrap_values`` (N,) is V of the terminal state; None uses the step's own ``values`` (the
        approximation when the env cannot give the terminal state)."""
        t = self.advance()
        self.write(t, obs=obs, critic=critic, actions=actions, rewards=rewards, dones=dones, values=values,
                   log_probs=log_probs, mu=mu, sigma=sigma,
                   bootstrap=torch.zeros_like(values) if bootstrap is None else bootstrap,
                   bootstrap_values=values if bootstrap_values is None else bootstrap_values)

    def advance(self) -> int:
        """Claim the next step's slot (its index) without writing it; ``write`` then fills its fields."""
        if self.step >= self.num_steps:
            raise RuntimeError("RolloutStorage is full; call compute_returns, then clear() before adding")
        self.step += 1
        return self.step - 1

    @torch.no_grad()
    def write(self, slot: int | torch.Tensor, **fields: torch.Tensor) -> None:
        """Copy every env's ``fields`` (names of the buffers above, each (N, ...) or (N,)) into step ``slot``.
        ``slot`` is an int or a one-element int64 tensor on the storage's device: read on the device, so a
        CUDA graph that writes step after step records it once."""
        for name, value in fields.items():
            if name not in self.FIELDS:
                raise KeyError(f"RolloutStorage has no field {name!r}; fields: {', '.join(self.FIELDS)}")
            buf = getattr(self, name)
            if isinstance(slot, torch.Tensor):
                buf.index_copy_(0, slot, value.reshape(1, *buf.shape[1:]).to(buf.dtype))
            else:
                buf[slot].copy_(value.reshape(buf.shape[1:]))

    @torch.no_grad()
    def compute_returns(self, last_values: torch.Tensor, gamma: float, lam: float) -> None:
        """GAE(gamma, lambda) into ``advantages`` and ``returns`` (= advantages + values).

        ``last_values`` (N,): V of the state after the last stored step (the next rollout's first state)."""
        if self.step != self.num_steps:
            raise RuntimeError(f"compute_returns on a partial rollout ({self.step}/{self.num_steps} steps)")
        # Episode ends by time-out or success keep the future: r + gamma * V(s_T) replaces r.
        rewards = self.rewards + gamma * self.bootstrap * self.bootstrap_values
        not_done = 1.0 - self.dones
        advantage = torch.zeros_like(last_values.reshape(self.num_envs))
        next_values = last_values.reshape(self.num_envs)
        for t in reversed(range(self.num_steps)):
            # TD error; at an episode end the next state belongs to a new episode, so it is cut off
            # (its future is already in the bootstrapped reward).
            delta = rewards[t] + not_done[t] * gamma * next_values - self.values[t]
            # A_t = delta_t + gamma * lam * A_{t+1}, restarted at episode ends.
            advantage = delta + not_done[t] * gamma * lam * advantage
            self.advantages[t].copy_(advantage)
            next_values = self.values[t]
        self.returns.copy_(self.advantages + self.values)

    def flat_views(self) -> tuple[torch.Tensor, ...]:
        """The buffers as (num_steps * num_envs, ...) views, in ``MiniBatch`` field order (no copies)."""
        B = self.batch_size
        return (
            self.obs.view(B, -1), self.critic.view(B, -1), self.actions.view(B, -1), self.values.view(B),
            self.advantages.view(B), self.returns.view(B), self.log_probs.view(B), self.mu.view(B, -1),
            self.sigma.view(B, -1),
        )

    def mini_batch_generator(self, num_mini_batches: int, num_epochs: int,
                             generator: torch.Generator | None = None) -> Iterator[MiniBatch]:
        """``num_epochs`` passes over all num_steps * num_envs samples, each a fresh random permutation (on
        the storage's device) split into ``num_mini_batches`` nearly equal parts: every sample is used exactly
        once per epoch. ``generator`` must live on the storage's device."""
        if num_mini_batches < 1 or num_mini_batches > self.batch_size:
            raise ValueError(f"num_mini_batches must be in [1, {self.batch_size}], got {num_mini_batches}")
        B = self.batch_size
        flat = self.flat_views()
        for _ in range(num_epochs):
            perm = torch.randperm(B, device=self.device, generator=generator)
            for idx in perm.tensor_split(num_mini_batches):
                yield MiniBatch(*(x[idx] for x in flat))
