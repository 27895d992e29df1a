"""Networks of the Adaptive Fall Recovery controller and of the compared methods.

Paper, "Adaptive Fall Recovery Controller" section: four sub-networks,

- ``EstimatorEncoder`` E_phi(o^H_t) -> (m_hat_t, z_hat_t): masses of base, hip, thigh, calf and a latent
  vector from the H last observation frames;
- ``HeightMapEncoder`` H_xi(h_t) -> h^c_t: the 187-point height map compressed for the critic;
- ``GaussianActor`` pi_theta(a_t | o^a_t) = N(mu_theta(o^a_t), sigma_theta(o^a_t)), o^a_t = (o_t, m_hat_t, z_hat_t);
- ``Critic`` V_psi(o^c_t), o^c_t = (o_t, eta_t, h^c_t).

``ActorCritic`` assembles them for the three variants of the "Compared Methods" section (``NetworkCfg.variant``):

- ``afr``: as above;
- ``afr_raw``: the critic reads the raw 187-point height map instead of H_xi(h);
- ``ppo``: actor and critic read the single current frame o_t only (no estimator, no eta, no height map).

Layouts (the environment contract):

- ``obs_history`` (N, H * num_obs), frames oldest -> newest, so ``obs_history[:, -num_obs:]`` is o_t;
- ``critic_state`` (N, num_obs + num_eta + num_height) = [o_t, eta, h], with eta[:num_masses] the true link
  masses in kg (base incl. payload, hip, thigh, calf).

Inputs are normalised inside the module by ``EmpiricalNormalizer``s (one shared by every 42-d frame of the
history, one for the critic state), so raw environment tensors go in and the normalisation travels with the
weights into checkpoints and exports.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

import torch
from torch import nn
from torch.distributions import Normal

from afr_newton.config import NetworkCfg

#: A callable that sums a tensor over all processes (e.g. a wrapped ``torch.distributed.all_reduce``) and
#: returns the summed tensor. Used to keep normaliser statistics identical across GPUs.
ReduceFn = Callable[[torch.Tensor], torch.Tensor]

_ACTIVATIONS: dict[str, type[nn.Module]] = {"elu": nn.ELU, "relu": nn.ReLU, "tanh": nn.Tanh, "silu": nn.SiLU}


def activation_module(name: str) -> nn.Module:
    """A fresh activation module by its ``NetworkCfg.activation`` name."""
    if name not in _ACTIVATIONS:
        raise ValueError(f"unknown activation {name!r}; choose one of {', '.join(_ACTIVATIONS)}")
    return _ACTIVATIONS[name]()


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int, activation: str, *,
        output_activation: bool = False) -> nn.Sequential:
    """Linear layers ``in_dim -> hidden[0] -> ... -> hidden[-1] -> out_dim`` with ``activation`` between them.

    The output layer is linear unless ``output_activation`` is set."""
    dims = [in_dim, *hidden, out_dim]
    layers: list[nn.Module] = []
    for i in range(len(dims) - 1):
        layers.append(nn.Linear(dims[i], dims[i + 1]))
        if i < len(dims) - 2 or output_activation:
            layers.append(activation_module(activation))
    return nn.Sequential(*layers)


def inverse_softplus(y: float) -> float:
    """x with softplus(x) = y, for y > 0 (to initialise a softplus-parameterised std)."""
    if y <= 0.0:
        raise ValueError(f"inverse_softplus needs y > 0, got {y}")
    return y + math.log(-math.expm1(-y))


# ---------------------------------------------------------------------------------------------------
# Input normalisation
# ---------------------------------------------------------------------------------------------------


class EmpiricalNormalizer(nn.Module):
    """Running per-dimension mean and variance of its inputs; ``forward`` standardises and clips.

    Statistics are merged batch by batch with the parallel-variance formula (Chan et al.), which is exact:
    after any sequence of ``update`` calls, ``mean``/``var`` are the mean and population variance of every
    sample seen. ``forward`` never updates: call ``update`` explicitly, during training only.

    Buffers ``mean`` (D,), ``var`` (D,) (float32) and ``count`` (0-d, float64) are in the state dict.

    Multi-GPU: pass ``reduce_fn`` (a sum over processes) to ``update``; the batch's sufficient statistics
    (count, sum, sum of squares) are summed over processes before the merge, so every process applies the
    same global batch and the running statistics stay identical everywhere without a separate sync.
    """

    def __init__(self, dim: int, *, eps: float = 1.0e-4, clip: float = 5.0) -> None:
        """``eps`` is added to the variance (a floor of sqrt(eps) = 0.01 on the std, in the units of the
        already-scaled inputs, so near-constant inputs such as a fixed link mass are not blown up);
        ``clip`` bounds the standardised output to [-clip, clip]."""
        super().__init__()
        if dim < 1 or eps <= 0.0 or clip <= 0.0:
            raise ValueError(f"EmpiricalNormalizer needs dim >= 1, eps > 0, clip > 0; got {dim}, {eps}, {clip}")
        self.dim = dim
        self.eps = eps
        self.clip = clip
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("var", torch.ones(dim))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(x - mean) / sqrt(var + eps), clipped to [-clip, clip]; x has shape (..., dim)."""
        return ((x - self.mean) * torch.rsqrt(self.var + self.eps)).clamp(-self.clip, self.clip)

    def batch_stats(self, x: torch.Tensor) -> torch.Tensor:
        """Packed sufficient statistics of a batch, float64: [n, sum_i x_i (dim), sum_i x_i^2 (dim)]."""
        flat = x.reshape(-1, self.dim).to(torch.float64)
        n = torch.full((1,), flat.shape[0], dtype=torch.float64, device=flat.device)
        return torch.cat((n, flat.sum(0), flat.square().sum(0)))

    @torch.no_grad()
    def update(self, x: torch.Tensor, reduce_fn: ReduceFn | None = None) -> None:
        """Merge a batch x (..., dim) into the running statistics. ``reduce_fn`` (optional) sums the packed
        batch statistics over processes first (see the class docstring). No host synchronisation."""
        stats = self.batch_stats(x)
        if reduce_fn is not None:
            stats = reduce_fn(stats)
        n = stats[0]
        batch_mean = stats[1:1 + self.dim] / n.clamp(min=1.0)
        batch_m2 = (stats[1 + self.dim:] - n * batch_mean.square()).clamp(min=0.0)  # n * batch variance
        total = self.count + n
        mean = self.mean.to(torch.float64)
        delta = batch_mean - mean
        new_mean = mean + delta * (n / total.clamp(min=1.0))
        m2 = (self.var.to(torch.float64) * self.count + batch_m2
              + delta.square() * (self.count * n / total.clamp(min=1.0)))
        new_var = m2 / total.clamp(min=1.0)
        # An empty batch (n == 0) must leave the statistics untouched (and the var at its initial 1).
        has_data = total > 0
        self.mean.copy_(torch.where(has_data, new_mean, mean))
        self.var.copy_(torch.where(has_data, new_var, self.var.to(torch.float64)))
        self.count.copy_(total)


# ---------------------------------------------------------------------------------------------------
# Sub-networks
# ---------------------------------------------------------------------------------------------------


class EstimatorEncoder(nn.Module):
    """E_phi: (N, H * num_obs) observation history -> (m_hat (N, num_masses), z_hat (N, latent_dim)).

    m_hat is in the estimator's target space (masses normalised to [-1, 1] by their randomisation range
    when ``PPOCfg.normalize_mass_targets``, else kg); see ``ActorCritic.mass_targets``."""

    def __init__(self, in_dim: int, hidden: Sequence[int], num_masses: int, latent_dim: int, activation: str) -> None:
        super().__init__()
        self.num_masses = num_masses
        self.latent_dim = latent_dim
        self.net = mlp(in_dim, hidden, num_masses + latent_dim, activation)

    def forward(self, obs_history: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.net(obs_history)
        return out[..., : self.num_masses], out[..., self.num_masses:]


class HeightMapEncoder(nn.Module):
    """H_xi: (N, num_height) height map -> h^c (N, height_feature_dim)."""

    def __init__(self, in_dim: int, hidden: Sequence[int], out_dim: int, activation: str) -> None:
        super().__init__()
        self.net = mlp(in_dim, hidden, out_dim, activation)

    def forward(self, height_map: torch.Tensor) -> torch.Tensor:
        return self.net(height_map)


class GaussianActor(nn.Module):
    """pi_theta(a | o^a) = N(mu_theta(o^a), sigma_theta(o^a)).

    ``std_mode == "network"`` (the paper): a shared trunk feeds a mean head and a std head,
    sigma = softplus(std_head(features)) + min_std; the std head starts with zero weights and a bias giving
    sigma = init_std exactly, so the initial exploration is the configured one and the head still learns.
    ``std_mode == "learned"``: sigma = softplus(p) + min_std with p a learned (num_actions,) vector
    (state independent), initialised to give init_std."""

    def __init__(self, in_dim: int, hidden: Sequence[int], num_actions: int, activation: str, *,
                 std_mode: str, init_std: float, min_std: float) -> None:
        super().__init__()
        if len(hidden) < 1:
            raise ValueError("GaussianActor needs at least one hidden layer (NetworkCfg.actor_hidden)")
        if std_mode not in ("network", "learned"):
            raise ValueError(f"std_mode must be 'network' or 'learned', got {std_mode!r}")
        if not (0.0 <= min_std < init_std):
            raise ValueError(f"need 0 <= min_std < init_std, got min_std={min_std}, init_std={init_std}")
        self.std_mode = std_mode
        self.min_std = min_std
        self.trunk = mlp(in_dim, hidden[:-1], hidden[-1], activation, output_activation=True)
        self.mean_head = nn.Linear(hidden[-1], num_actions)
        raw_init = inverse_softplus(init_std - min_std)
        if std_mode == "network":
            self.std_head = nn.Linear(hidden[-1], num_actions)
            nn.init.zeros_(self.std_head.weight)
            nn.init.constant_(self.std_head.bias, raw_init)
            self.std_param = None
        else:
            self.std_head = None
            self.std_param = nn.Parameter(torch.full((num_actions,), raw_init))

    def forward(self, actor_input: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(mean (N, A), std (N, A))."""
        features = self.trunk(actor_input)
        mean = self.mean_head(features)
        if self.std_head is not None:
            raw = self.std_head(features)
        else:
            raw = self.std_param.expand_as(mean)
        return mean, nn.functional.softplus(raw) + self.min_std


class Critic(nn.Module):
    """V_psi: (N, in_dim) -> value (N,)."""

    def __init__(self, in_dim: int, hidden: Sequence[int], activation: str) -> None:
        super().__init__()
        self.net = mlp(in_dim, hidden, 1, activation)

    def forward(self, critic_input: torch.Tensor) -> torch.Tensor:
        return self.net(critic_input).squeeze(-1)


# ---------------------------------------------------------------------------------------------------
# Actor-critic
# ---------------------------------------------------------------------------------------------------


class PolicySample(NamedTuple):
    """One draw from the policy, with what the rollout storage keeps for the KL of the adaptive schedule."""

    actions: torch.Tensor  # (N, A)
    log_prob: torch.Tensor  # (N,)
    mean: torch.Tensor  # (N, A)
    std: torch.Tensor  # (N, A)


class ActorCritic(nn.Module):
    """The AFR controller (or a compared method), selected by ``cfg.variant``; see the module docstring."""

    def __init__(self, cfg: NetworkCfg, num_obs: int = 42, history: int = 5, num_eta: int = 36,
                 num_height: int = 187, num_actions: int = 12,
                 mass_low: Sequence[float] | torch.Tensor | None = None,
                 mass_high: Sequence[float] | torch.Tensor | None = None, *,
                 num_masses: int = 4, normalize_mass_targets: bool = True,
                 empirical_normalization: bool = True) -> None:
        """``mass_low``/``mass_high`` ((num_masses,), kg): the range each true mass is drawn from (base
        including payload, hip, thigh, calf). With ``normalize_mass_targets`` the estimator regresses
        2 (m - low) / (high - low) - 1 in [-1, 1]; a degenerate range (low == high) uses a 1 kg scale.
        Left out, masses are regressed in kg. ``normalize_mass_targets`` and ``empirical_normalization`` are
        the ``PPOCfg`` fields of those names."""
        super().__init__()
        cfg.validate()
        if num_masses > num_eta:
            raise ValueError(f"num_masses ({num_masses}) cannot exceed num_eta ({num_eta})")
        self.variant = cfg.variant
        self.num_obs = num_obs
        self.history = history
        self.num_eta = num_eta
        self.num_height = num_height
        self.num_actions = num_actions
        self.num_masses = num_masses
        self.critic_dim = num_obs + num_eta + num_height
        self.normalize_mass_targets = normalize_mass_targets
        self.empirical_normalization = empirical_normalization

        center, scale = self._mass_scaling(mass_low, mass_high, num_masses, normalize_mass_targets)
        self.register_buffer("mass_center", center)
        self.register_buffer("mass_scale", scale)

        self.obs_normalizer = EmpiricalNormalizer(num_obs)
        self.critic_normalizer = EmpiricalNormalizer(self.critic_dim)

        self.estimator: EstimatorEncoder | None = None
        self.height_encoder: HeightMapEncoder | None = None
        if self.variant in ("afr", "afr_raw"):
            self.estimator = EstimatorEncoder(history * num_obs, cfg.estimator_hidden, num_masses,
                                              cfg.latent_dim, cfg.activation)
            actor_in = num_obs + num_masses + cfg.latent_dim
            if self.variant == "afr":
                self.height_encoder = HeightMapEncoder(num_height, cfg.height_encoder_hidden,
                                                       cfg.height_feature_dim, cfg.activation)
                critic_in = num_obs + num_eta + cfg.height_feature_dim
            else:
                critic_in = self.critic_dim
        else:  # ppo: single frame for both
            actor_in = num_obs
            critic_in = num_obs
        self.actor = GaussianActor(actor_in, cfg.actor_hidden, num_actions, cfg.activation,
                                   std_mode=cfg.std_mode, init_std=cfg.init_std, min_std=cfg.min_std)
        self.critic = Critic(critic_in, cfg.critic_hidden, cfg.activation)

    @staticmethod
    def _mass_scaling(low, high, num_masses: int, normalize: bool) -> tuple[torch.Tensor, torch.Tensor]:
        """(center, scale) with target = (m - center) / scale."""
        if not normalize or low is None or high is None:
            if normalize and (low is None) != (high is None):
                raise ValueError("give both mass_low and mass_high, or neither")
            return torch.zeros(num_masses), torch.ones(num_masses)
        low_t = torch.as_tensor(low, dtype=torch.float32).reshape(-1).cpu()
        high_t = torch.as_tensor(high, dtype=torch.float32).reshape(-1).cpu()
        if low_t.numel() != num_masses or high_t.numel() != num_masses:
            raise ValueError(f"mass_low and mass_high must have {num_masses} entries")
        if bool((high_t < low_t).any()):
            raise ValueError(f"mass_high {high_t.tolist()} below mass_low {low_t.tolist()}")
        half = 0.5 * (high_t - low_t)
        return 0.5 * (high_t + low_t), torch.where(half > 0, half, torch.ones_like(half))

    # -- properties ---------------------------------------------------------------------------------

    @property
    def has_estimator(self) -> bool:
        """True for variants with E_phi (afr, afr_raw)."""
        return self.estimator is not None

    @property
    def obs_history_dim(self) -> int:
        return self.history * self.num_obs

    def estimator_parameters(self) -> list[nn.Parameter]:
        """Parameters phi of E_phi (empty for ``ppo``)."""
        return [] if self.estimator is None else list(self.estimator.parameters())

    # -- normalisation ------------------------------------------------------------------------------

    def normalize_history(self, obs_history: torch.Tensor) -> torch.Tensor:
        """Every num_obs-frame of the (N, H * num_obs) history through the one observation normaliser."""
        if not self.empirical_normalization:
            return obs_history
        n = obs_history.shape[0]
        frames = obs_history.reshape(n, self.history, self.num_obs)
        return self.obs_normalizer(frames).reshape(n, self.history * self.num_obs)

    def normalize_critic_state(self, critic_state: torch.Tensor) -> torch.Tensor:
        return self.critic_normalizer(critic_state) if self.empirical_normalization else critic_state

    @torch.no_grad()
    def update_normalization(self, obs_history: torch.Tensor, critic_state: torch.Tensor | None = None,
                             reduce_fn: ReduceFn | None = None) -> None:
        """Merge one rollout step into the normalisers (training only; call once per env step).

        Only the newest frame o_t of the history is counted (older frames were counted at their own
        step). ``reduce_fn`` sums statistics over processes (multi-GPU); see ``EmpiricalNormalizer``."""
        if not self.empirical_normalization:
            return
        self.obs_normalizer.update(obs_history[:, -self.num_obs:], reduce_fn)
        if critic_state is not None:
            self.critic_normalizer.update(critic_state, reduce_fn)

    # -- actor --------------------------------------------------------------------------------------

    def policy_and_estimate(self, obs_history: torch.Tensor) -> tuple[Normal, torch.Tensor | None]:
        """The action distribution and, for variants with an estimator, m_hat in target space from the
        same forward pass (its gradient flows from both the actor loss and loss_reg into E_phi)."""
        history = self.normalize_history(obs_history)
        obs_t = history[:, -self.num_obs:]
        if self.estimator is not None:
            m_hat, z_hat = self.estimator(history)
            actor_input = torch.cat((obs_t, m_hat, z_hat), dim=-1)
        else:
            m_hat = None
            actor_input = obs_t
        mean, std = self.actor(actor_input)
        return Normal(mean, std, validate_args=False), m_hat  # no validation: it would sync with the host

    def distribution(self, obs_history: torch.Tensor) -> Normal:
        """pi(. | o^a_t), a Normal with batch shape (N, A)."""
        return self.policy_and_estimate(obs_history)[0]

    def sample(self, obs_history: torch.Tensor, noise: torch.Tensor | None = None) -> PolicySample:
        """Draw actions, with their log-probability (summed over action dims), mean and std. ``noise``
        (N, A) standard-normal draws (e.g. ``exploration.CorrelatedNoise``) give a = mean + std * noise;
        None draws white noise. The log-probability is the per-step Gaussian's either way."""
        dist = self.distribution(obs_history)
        with torch.no_grad():
            if noise is None:
                # rsample (loc + scale * eps): Normal.sample's torch.normal checks std >= 0 on the host.
                actions = dist.rsample()
            else:
                if noise.shape != dist.mean.shape:
                    raise ValueError(f"noise has shape {tuple(noise.shape)}, the actions {tuple(dist.mean.shape)}")
                actions = dist.mean + dist.stddev * noise
        return PolicySample(actions, dist.log_prob(actions).sum(-1), dist.mean, dist.stddev)

    def act(self, obs_history: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(actions (N, A), log_prob (N,))."""
        s = self.sample(obs_history)
        return s.actions, s.log_prob

    def act_inference(self, obs_history: torch.Tensor) -> torch.Tensor:
        """Deterministic action: the mean (N, A)."""
        return self.distribution(obs_history).mean

    # -- critic -------------------------------------------------------------------------------------

    def evaluate(self, critic_state: torch.Tensor) -> torch.Tensor:
        """V(s) (N,) from the (N, critic_dim) critic state [o_t, eta, h]."""
        state = self.normalize_critic_state(critic_state)
        obs_t = state[:, : self.num_obs]
        if self.variant == "ppo":
            critic_input = obs_t
        elif self.variant == "afr_raw":
            critic_input = state
        else:
            eta = state[:, self.num_obs: self.num_obs + self.num_eta]
            height = state[:, self.num_obs + self.num_eta:]
            critic_input = torch.cat((obs_t, eta, self.height_encoder(height)), dim=-1)
        return self.critic(critic_input)

    # -- mass estimation ----------------------------------------------------------------------------

    def true_masses(self, critic_state: torch.Tensor) -> torch.Tensor:
        """The true link masses (N, num_masses) in kg, read from the raw (un-normalised) critic state."""
        return critic_state[:, self.num_obs: self.num_obs + self.num_masses]

    def mass_targets(self, critic_state: torch.Tensor) -> torch.Tensor:
        """Regression targets of the estimator (N, num_masses): normalised true masses (or kg)."""
        return (self.true_masses(critic_state) - self.mass_center) / self.mass_scale

    def denormalize_masses(self, m: torch.Tensor) -> torch.Tensor:
        """Target space -> kg."""
        return m * self.mass_scale + self.mass_center

    def estimate_masses(self, obs_history: torch.Tensor) -> torch.Tensor | None:
        """m_hat in kg (N, num_masses), or None for variants without an estimator."""
        if self.estimator is None:
            return None
        m_hat, _ = self.estimator(self.normalize_history(obs_history))
        return self.denormalize_masses(m_hat)
