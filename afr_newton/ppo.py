"""PPO learner (clipped surrogate, clipped value loss, entropy bonus, KL-adaptive learning rate) with the
estimator's regression loss loss_reg = MSE(m_hat, m) added for the variants that have an estimator
("Estimator Encoder" section: E_phi is trained jointly by the actor loss and loss_reg).

Everything stays on the device: the learning rate is a 0-d tensor that the adaptive schedule rewrites in
place, and ``update`` returns 0-d tensors (call ``.item()`` where you log). Multi-GPU hooks:
``reduce_gradients(params)`` runs after ``backward`` and before clipping (e.g. an all-reduce mean of the
gradients) and ``reduce_scalar(kl)`` averages the KL over processes so that every process adapts the
learning rate identically. This module does not import torch.distributed.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence

import torch
from torch import nn

from afr_newton.config import PPOCfg
from afr_newton.networks import ActorCritic
from afr_newton.storage import MiniBatch, RolloutStorage
from afr_newton.symmetry import Mirror

#: Cap and factor of the KL-adaptive schedule (rsl_rl convention); its floor is PPOCfg.min_learning_rate.
ADAPTIVE_LR_MAX: float = 1.0e-2
ADAPTIVE_LR_FACTOR: float = 1.5
#: Added to the mini-batch advantage std before dividing.
ADVANTAGE_EPS: float = 1.0e-8


def set_matmul_precision(precision: str, device: torch.device | str) -> None:
    """Apply ``PPOCfg.matmul_precision`` (process-wide in torch) when the learner runs on CUDA; on the
    CPU nothing changes."""
    if torch.device(device).type == "cuda":
        torch.set_float32_matmul_precision(precision)


GradientReducer = Callable[[Sequence[nn.Parameter]], None]
ScalarReducer = Callable[[torch.Tensor], torch.Tensor]


def ppo_losses(new_log_prob: torch.Tensor, old_log_prob: torch.Tensor, advantages: torch.Tensor,
               values: torch.Tensor, old_values: torch.Tensor, returns: torch.Tensor, entropy: torch.Tensor,
               clip_param: float, use_clipped_value_loss: bool) -> dict[str, torch.Tensor]:
    """The PPO loss terms for one mini-batch; every input is (B,) and ``advantages`` are used as given.

    Returns 0-d tensors:
    - ``surrogate``: mean of -min(rho A, clip(rho, 1 - eps, 1 + eps) A), rho = exp(new - old);
    - ``value``: mean of (V - R)^2, or with clipping mean of max((V - R)^2, (V_clip - R)^2),
      V_clip = V_old + clip(V - V_old, -eps, eps);
    - ``entropy``: mean entropy;
    - ``clip_fraction``: fraction of samples with |rho - 1| > eps (diagnostic, no gradient).
    """
    ratio = torch.exp(new_log_prob - old_log_prob)
    surrogate = -torch.min(ratio * advantages, ratio.clamp(1.0 - clip_param, 1.0 + clip_param) * advantages).mean()
    value_error = (values - returns).square()
    if use_clipped_value_loss:
        values_clipped = old_values + (values - old_values).clamp(-clip_param, clip_param)
        value_loss = torch.max(value_error, (values_clipped - returns).square()).mean()
    else:
        value_loss = value_error.mean()
    clip_fraction = ((ratio - 1.0).abs() > clip_param).float().mean().detach()
    return {"surrogate": surrogate, "value": value_loss, "entropy": entropy.mean(), "clip_fraction": clip_fraction}


def gaussian_kl(mu_old: torch.Tensor, sigma_old: torch.Tensor, mu_new: torch.Tensor,
                sigma_new: torch.Tensor) -> torch.Tensor:
    """KL(N_old || N_new) of diagonal Gaussians, summed over the last (action) dimension: (B,)."""
    return (torch.log(sigma_new / sigma_old)
            + (sigma_old.square() + (mu_old - mu_new).square()) / (2.0 * sigma_new.square()) - 0.5).sum(-1)


def adapt_learning_rate(lr: torch.Tensor, kl: torch.Tensor, desired_kl: float, *,
                        min_lr: float = PPOCfg.min_learning_rate, max_lr: float = ADAPTIVE_LR_MAX,
                        factor: float = ADAPTIVE_LR_FACTOR) -> torch.Tensor:
    """The adaptive schedule as a tensor expression (no host sync): kl > 2 desired -> lr / factor (floor
    min_lr); kl < desired / 2 -> lr * factor (cap max_lr); otherwise unchanged."""
    lower = (lr / factor).clamp(min=min_lr)
    higher = (lr * factor).clamp(max=max_lr)
    return torch.where(kl > 2.0 * desired_kl, lower, torch.where(kl < 0.5 * desired_kl, higher, lr))


def normalize_advantages(adv: torch.Tensor, reduce_mean: ScalarReducer) -> torch.Tensor:
    """(A - mean) / (std + eps) over the mini-batch; with ``reduce_mean`` averaging over processes, the
    mean and std are those of the union of all processes' (equal-sized) mini-batches."""
    mean = reduce_mean(adv.mean())
    var = reduce_mean((adv - mean).square().mean())
    n = adv.numel()
    std = (var * n / max(n - 1, 1)).sqrt()
    return (adv - mean) / (std + ADVANTAGE_EPS)


class PPO:
    """PPO on an ``ActorCritic``; one Adam over all its parameters (estimator, height encoder, actor, critic)."""

    def __init__(self, actor_critic: ActorCritic, cfg: PPOCfg, device: torch.device | str = "cpu", *,
                 reduce_gradients: GradientReducer | None = None, reduce_scalar: ScalarReducer | None = None,
                 generator: torch.Generator | None = None, mirror: Mirror | None = None) -> None:
        """``generator`` (on ``device``) drives the mini-batch permutations; None uses torch's default.
        ``mirror`` (the robot's ``symmetry.Mirror``) is needed when ``cfg.symmetry_loss_coef`` > 0."""
        cfg.validate()
        if cfg.symmetry_loss_coef > 0.0 and mirror is None:
            raise ValueError("PPOCfg.symmetry_loss_coef > 0 needs the robot's mirror maps (symmetry.Mirror)")
        self.mirror = mirror if cfg.symmetry_loss_coef > 0.0 else None
        set_matmul_precision(cfg.matmul_precision, device)
        self.actor_critic = actor_critic
        self.cfg = cfg
        self.device = torch.device(device)
        self.reduce_gradients = reduce_gradients
        self.reduce_scalar: ScalarReducer = reduce_scalar if reduce_scalar is not None else (lambda x: x)
        self._reduces_scalars = reduce_scalar is not None
        self.generator = generator
        self.params: list[nn.Parameter] = [p for p in actor_critic.parameters() if p.requires_grad]
        lr = torch.tensor(cfg.learning_rate, dtype=torch.float32, device=self.device)
        self.optimizer = torch.optim.Adam(self.params, lr=lr, **self._adam_kwargs())
        self._static: dict | None = None  # the fixed buffers (and graph) of _update_static
        self._graph: torch.cuda.CUDAGraph | None = None
        self._graph_failed = False

    def _adam_kwargs(self) -> dict:
        # A tensor lr keeps the schedule on the device: on CUDA the fused kernel reads it there; on the
        # CPU the single-tensor path accepts it (foreach would refuse a tensor lr without capturable).
        if self.device.type == "cuda":  # capturable (step counts on the device) only for the recorded update
            return {"fused": True, "capturable": bool(self.cfg.cuda_graph), "foreach": None}
        return {"fused": None, "capturable": False, "foreach": False}

    # -- learning rate -----------------------------------------------------------------------------

    @property
    def learning_rate(self) -> torch.Tensor:
        """The current learning rate, a 0-d tensor on the device."""
        return self.optimizer.param_groups[0]["lr"]

    def _set_learning_rate(self, lr: torch.Tensor) -> None:
        for group in self.optimizer.param_groups:
            group["lr"].copy_(lr)

    # -- returns -----------------------------------------------------------------------------------

    @torch.no_grad()
    def compute_returns(self, storage: RolloutStorage, last_critic_state: torch.Tensor) -> None:
        """Evaluate V at the state after the rollout and run GAE in ``storage``."""
        last_values = self.actor_critic.evaluate(last_critic_state)
        storage.compute_returns(last_values, self.cfg.gamma, self.cfg.lam)

    # -- update ------------------------------------------------------------------------------------

    def estimator_loss(self, m_hat: torch.Tensor, critic_state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(loss_reg = MSE(m_hat, targets) in target space, mean squared error in kg^2 (detached))."""
        ac = self.actor_critic
        error = m_hat - ac.mass_targets(critic_state)
        return error.square().mean(), (error.detach() * ac.mass_scale).square().mean()

    def symmetry_loss(self, obs_history: torch.Tensor, mean: torch.Tensor) -> torch.Tensor:
        """Mean squared gap between pi's mean action for the mirrored history and the mirror of ``mean``,
        its mean action for ``obs_history`` (the target, detached: the gradient moves the mirrored branch)."""
        m = self.mirror
        mirrored_mean = self.actor_critic.distribution(m.observations(obs_history)).mean
        return (mirrored_mean - m.actions(mean.detach())).square().mean()

    def update(self, storage: RolloutStorage) -> dict[str, torch.Tensor]:
        """``num_learning_epochs`` x ``num_mini_batches`` gradient steps on a full rollout whose returns are
        computed. Returns means over mini-batches as 0-d tensors: surrogate, value, entropy, clip_fraction,
        kl, loss, lr (after the update) and, with an estimator, estimator_mse (target space, = loss_reg),
        estimator_mse_kg2 and estimator_rmse_kg (sqrt of the mean kg^2 error); with the mirror loss on,
        symmetry (``symmetry_loss``, before its weight).

        On CUDA (``PPOCfg.cuda_graph``) each mini-batch step is a replay of one recorded CUDA graph; the
        mini-batches, and so the result, are the same as the eager loop's."""
        if self._graph_eligible(storage):
            try:
                return self._update_static(storage, use_graph=True)
            except RuntimeError as exc:  # a capture the driver refuses: keep training, eagerly
                if self._graph is not None:
                    raise
                self._graph_failed = True
                warnings.warn(f"CUDA graph capture of the PPO update failed ({exc}); using the eager loop",
                              stacklevel=2)
        sums = self._zero_sums()
        num_updates = 0
        for batch in storage.mini_batch_generator(self.cfg.num_mini_batches, self.cfg.num_learning_epochs,
                                                  self.generator):
            self.optimizer.zero_grad(set_to_none=True)
            self._mini_batch_step(batch, sums)
            num_updates += 1
        return self._means(sums, num_updates)

    def _loss_keys(self) -> list[str]:
        keys = ["surrogate", "value", "entropy", "clip_fraction", "kl", "loss"]
        if self.actor_critic.has_estimator:
            keys += ["estimator_mse", "estimator_mse_kg2"]
        if self.mirror is not None:
            keys.append("symmetry")
        return keys

    def _zero_sums(self) -> dict[str, torch.Tensor]:
        return {k: torch.zeros((), device=self.device) for k in self._loss_keys()}

    def _means(self, sums: dict[str, torch.Tensor], num_updates: int) -> dict[str, torch.Tensor]:
        out = {k: v / num_updates for k, v in sums.items()}
        if self.actor_critic.has_estimator:
            out["estimator_rmse_kg"] = out["estimator_mse_kg2"].sqrt()
        out["lr"] = self.learning_rate.detach().clone()
        return out

    def _mini_batch_step(self, batch: MiniBatch, sums: dict[str, torch.Tensor]) -> None:
        """One gradient step on ``batch``, its loss terms added to ``sums`` (gradients must be cleared)."""
        cfg, ac = self.cfg, self.actor_critic
        dist, m_hat = ac.policy_and_estimate(batch.obs)
        new_log_prob = dist.log_prob(batch.actions).sum(-1)
        entropy = dist.entropy().sum(-1)
        values = ac.evaluate(batch.critic)

        with torch.no_grad():
            kl = self.reduce_scalar(gaussian_kl(batch.mu, batch.sigma, dist.mean, dist.stddev).mean())
            if cfg.schedule == "adaptive":
                self._set_learning_rate(adapt_learning_rate(self.learning_rate, kl, cfg.desired_kl,
                                                             min_lr=cfg.min_learning_rate))

        adv = normalize_advantages(batch.advantages, self.reduce_scalar)
        terms = ppo_losses(new_log_prob, batch.log_probs, adv, values, batch.values, batch.returns, entropy,
                           cfg.clip_param, cfg.use_clipped_value_loss)
        loss = terms["surrogate"] + cfg.value_loss_coef * terms["value"] - cfg.entropy_coef * terms["entropy"]
        if m_hat is not None:
            est_mse, est_mse_kg2 = self.estimator_loss(m_hat, batch.critic)
            loss = loss + cfg.estimator_loss_coef * est_mse
            terms["estimator_mse"] = est_mse
            terms["estimator_mse_kg2"] = est_mse_kg2
        if self.mirror is not None:
            terms["symmetry"] = self.symmetry_loss(batch.obs, dist.mean)
            loss = loss + cfg.symmetry_loss_coef * terms["symmetry"]

        loss.backward()
        if self.reduce_gradients is not None:
            self.reduce_gradients(self.params)
        nn.utils.clip_grad_norm_(self.params, cfg.max_grad_norm)
        self.optimizer.step()

        terms["kl"] = kl
        terms["loss"] = loss
        with torch.no_grad():
            for k in sums:
                sums[k] += terms[k].detach()

    # -- the update as a replayed CUDA graph -------------------------------------------------------

    def _graph_eligible(self, storage: RolloutStorage) -> bool:
        return (self.cfg.cuda_graph and self.device.type == "cuda" and not self._graph_failed
                and self.reduce_gradients is None and not self._reduces_scalars
                and storage.batch_size % self.cfg.num_mini_batches == 0)

    def _update_static(self, storage: RolloutStorage, *, use_graph: bool) -> dict[str, torch.Tensor]:
        """The update through fixed buffers: for each mini-batch its indices are copied into one index
        tensor and the recorded step (gather, forward, losses, backward, clip, Adam, sums) runs again.
        ``use_graph=False`` runs that step eagerly (how the CPU tests check this path)."""
        cfg = self.cfg
        size = storage.batch_size // cfg.num_mini_batches
        if self._static is None or self._static["key"] != (id(storage), size, use_graph):
            self._record(storage, size, use_graph)
        st = self._static
        for v in st["sums"].values():
            v.zero_()
        for _ in range(cfg.num_learning_epochs):
            # the same draws as mini_batch_generator: one permutation per epoch, split in equal parts
            perm = torch.randperm(storage.batch_size, device=self.device, generator=self.generator)
            for idx in perm.view(cfg.num_mini_batches, size):
                st["idx"].copy_(idx)
                st["replay"]()
        return self._means(st["sums"], cfg.num_learning_epochs * cfg.num_mini_batches)

    def _record(self, storage: RolloutStorage, size: int, use_graph: bool) -> None:
        flat = storage.flat_views()
        idx = torch.arange(size, device=self.device)
        sums = self._zero_sums()

        def step() -> None:
            self._mini_batch_step(MiniBatch(*(x[idx] for x in flat)), sums)

        def eager_step() -> None:
            self.optimizer.zero_grad(set_to_none=True)
            step()

        self._static = {"key": (id(storage), size, use_graph), "idx": idx, "sums": sums, "replay": eager_step}
        if not use_graph:
            return
        # Warm-up steps (autograd and Adam allocate their state) on a side stream, as torch's graph
        # capture requires; they change the weights, so everything they touch is put back afterwards.
        saved = self._snapshot()
        side = torch.cuda.Stream(self.device)
        side.wait_stream(torch.cuda.current_stream(self.device))
        with torch.cuda.stream(side):
            for _ in range(2):
                eager_step()
        torch.cuda.current_stream(self.device).wait_stream(side)
        self._restore(saved)
        graph = torch.cuda.CUDAGraph()
        self.optimizer.zero_grad(set_to_none=True)  # the graph's backward then writes fresh gradients
        # the outer context puts the current stream back even when a refused capture's exit raises
        with torch.cuda.stream(torch.cuda.current_stream(self.device)), torch.cuda.graph(graph):
            step()
        self._graph = graph
        self._static["replay"] = graph.replay

    def _snapshot(self) -> dict:
        return {
            "params": [p.detach().clone() for p in self.params],
            "state": {id(p): {k: v.clone() for k, v in self.optimizer.state[p].items() if torch.is_tensor(v)}
                      for p in self.params if p in self.optimizer.state},
            "lr": self.learning_rate.detach().clone(),
        }

    @torch.no_grad()
    def _restore(self, saved: dict) -> None:
        """Put back weights, Adam moments and step counts, and the learning rate, in place (the graph keeps
        the addresses); a state Adam created during the warm-up goes back to its initial zeros."""
        for p, v in zip(self.params, saved["params"], strict=True):
            p.copy_(v)
        for p in self.params:
            before = saved["state"].get(id(p), {})
            for k, v in self.optimizer.state.get(p, {}).items():
                if torch.is_tensor(v) and k in before:
                    v.copy_(before[k])
                elif torch.is_tensor(v):
                    v.zero_()
        self._set_learning_rate(saved["lr"])

    # -- checkpoints -------------------------------------------------------------------------------

    def state_dict(self) -> dict:
        return {"optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        """Load optimizer state; the learning rate is re-wrapped as a device tensor whatever was saved."""
        self.optimizer.load_state_dict(state["optimizer"])
        for group in self.optimizer.param_groups:
            group["lr"] = torch.as_tensor(group["lr"], dtype=torch.float32, device=self.device).clone()
            group.update(self._adam_kwargs())  # a checkpoint from another device keeps this device's kernels
        if self.device.type == "cuda":
            for st in self.optimizer.state.values():
                if torch.is_tensor(st.get("step")):
                    st["step"] = st["step"].to(device=self.device, dtype=torch.float32)
        self._static, self._graph = None, None  # new state tensors: record the update again
