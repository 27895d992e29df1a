"""Exploration noise of the rollout: the standard-normal draws that ``ActorCritic.sample`` turns into
actions, a_t = mu_t + sigma_t * eps_t.

White noise (``PPOCfg.noise_correlation = 0``, rsl_rl's and legged_gym's habit) draws every eps_t afresh.
With actions that are joint targets around a folded pose, independent draws mostly jitter the legs:
in one 350-step episode from supine on flat ground with std-1 noise at action scale 1, white noise tipped
15 of 64 Go1s onto their side and AR(1) noise with beta 0.8 tipped 36, at about half the motion
penalty (``benchmarks/exploration.py``, ``benchmarks/RESULTS.md``). ``CorrelatedNoise`` keeps each draw
for a while: an AR(1) (discretised Ornstein-Uhlenbeck) process, the exploration noise of DDPG (Lillicrap
et al. 2016); colored noise for PPO's action sampling is studied by Hollenstein et al., "Colored Noise
in PPO" (AAAI 2024). The policy's log-probabilities stay those of the per-step Gaussian
N(mu_t, sigma_t), as in that work.
"""

from __future__ import annotations

import math

import torch


class CorrelatedNoise:
    """eps_t = beta * eps_{t-1} + sqrt(1 - beta^2) * xi_t per world and action, xi_t ~ N(0, 1).

    Every eps_t is N(0, 1) (the process starts stationary), consecutive draws have correlation beta
    (a correlation time of -1 / ln(beta) policy steps: beta = 0.8 is about 4.5 steps, 0.09 s at 50 Hz), and
    a world whose episode ended starts again from an independent draw. Draws use torch's global RNG
    on the noise's device, as ``Normal.rsample`` does for white noise, so a checkpoint's RNG state
    covers them."""

    def __init__(self, num_envs: int, num_actions: int, beta: float, device):
        self.eps = torch.randn(num_envs, num_actions, device=device)
        # beta and sqrt(1 - beta^2) live on the device, so a recorded rollout graph reads the current ones
        self._beta = torch.zeros((), device=device)
        self._innovation = torch.zeros((), device=device)
        self.set_beta(beta)

    @property
    def beta(self) -> float:
        return self._beta_value

    def set_beta(self, beta: float) -> None:
        """Change the correlation from the next ``step`` on (``PPOCfg.noise_correlation_decay``); eps_t
        stays N(0, 1) for any beta, and beta = 0 is white noise."""
        if not 0.0 <= beta < 1.0:
            raise ValueError(f"noise correlation beta must be in [0, 1), got {beta}; 0 is white noise")
        self._beta_value = float(beta)
        self._beta.fill_(self._beta_value)
        self._innovation.fill_(math.sqrt(1.0 - self._beta_value * self._beta_value))

    def step(self) -> torch.Tensor:
        """Advance every world's process by one policy step and return eps_t (N, A) (a view, updated in
        place by the next call)."""
        self.eps.mul_(self._beta).addcmul_(torch.randn_like(self.eps), self._innovation)
        return self.eps

    def restart(self, dones: torch.Tensor) -> None:
        """Worlds with ``dones`` (N,) set begin their next episode from a fresh N(0, 1) draw."""
        fresh = torch.randn_like(self.eps)
        self.eps.copy_(torch.where(dones.reshape(-1, 1).bool(), fresh, self.eps))

    def state_dict(self) -> dict:
        return {"eps": self.eps.detach().cpu().clone(), "beta": torch.tensor(self.beta)}

    def load_state_dict(self, data: dict) -> None:
        eps = data["eps"]
        if tuple(eps.shape) != tuple(self.eps.shape):
            raise ValueError(f"saved exploration noise has shape {tuple(eps.shape)}, this run {tuple(self.eps.shape)}; "
                             "resume with the same --num-envs")
        self.eps.copy_(eps.to(self.eps.device))


class WhiteNoise:
    """beta = 0: independent draws, no state. ``step()`` gives None, so ``ActorCritic.sample`` draws eps_t
    itself (``Normal.rsample``, on torch's RNG stream, as rsl_rl does); ``restart`` has nothing to restart
    and a checkpoint holds no entry for it (``state_dict()`` is None)."""

    beta = 0.0

    def step(self) -> None:
        return None

    def restart(self, dones: torch.Tensor) -> None:
        pass

    def state_dict(self) -> None:
        return None

    def load_state_dict(self, data: dict) -> None:
        pass


def noise_correlation_at(iteration: int, beta: float, decay_iterations: int) -> float:
    """beta of ``PPOCfg.noise_correlation`` at a training iteration: constant for ``decay_iterations`` = 0,
    else falling linearly to 0 (white noise) at iteration ``decay_iterations`` and 0 after it."""
    if decay_iterations <= 0:
        return beta
    return beta * max(0.0, 1.0 - iteration / decay_iterations)


def exploration_noise(num_envs: int, num_actions: int, beta: float, device) -> CorrelatedNoise | WhiteNoise:
    """The rollout's noise for ``PPOCfg.noise_correlation = beta``: ``CorrelatedNoise`` for beta > 0,
    ``WhiteNoise`` for 0. Callers pass ``noise.step()`` to ``ActorCritic.sample`` and ``noise.restart(dones)``
    after every env step, whichever it is."""
    return CorrelatedNoise(num_envs, num_actions, beta, device) if beta > 0.0 else WhiteNoise()
