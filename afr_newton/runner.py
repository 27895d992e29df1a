"""On-policy runner: rollouts on the env, PPO updates, logging, checkpoints and resume.

The rollout loop has no host copies: episode statistics accumulate in device tensors and are read once
per iteration for the log. A checkpoint holds the networks (with their normalisers), the optimizer and
learning rate, the env's full state (physics, curriculum, randomization, episode counters), the
runner's statistics, the exploration noise's state and every RNG state, so ``--resume`` continues where
training stopped (bit for bit on the CPU).
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from pathlib import Path

import torch

from .checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from .config import TrainCfg, to_dict, train_cfg_from_dict
from .exploration import exploration_noise, noise_correlation_at
from .networks import ActorCritic
from .ppo import PPO
from .storage import RolloutStorage
from .symmetry import Mirror


def mass_bounds(cfg: TrainCfg, nominal_masses) -> tuple[list[float], list[float]]:
    """Range of eta's m = (trunk + payload, hip, thigh, calf) under the config's randomization."""
    dr = cfg.env.randomization
    low, high = [], []
    for k, r in enumerate((dr.trunk_mass, dr.hip_mass, dr.thigh_mass, dr.calf_mass)):
        lo, hi = (r.low, r.high) if r is not None else (nominal_masses[k], nominal_masses[k])
        if k == 0:
            lo, hi = lo + dr.payload.low, hi + dr.payload.high
        low.append(float(lo))
        high.append(float(hi))
    return low, high


def penalty_scale(iteration: int, start: float, rate: float) -> float:
    """The penalty curriculum factor k_c = start ** (rate ** iteration): k_0 = start, k_{j+1} = k_j ** rate
    (RewardParams.penalty_curriculum_start / _rate); a function of the iteration, so resuming continues it."""
    return float(start ** (rate ** iteration))


def build_actor_critic(cfg: TrainCfg, env, device) -> ActorCritic:
    low, high = mass_bounds(cfg, env.spec.nominal_masses)
    return ActorCritic(
        cfg.network, num_obs=env.num_obs, history=env.history_length, num_eta=env.num_eta,
        num_height=env.num_height, num_actions=env.num_actions, mass_low=low, mass_high=high,
        normalize_mass_targets=cfg.ppo.normalize_mass_targets,
        empirical_normalization=cfg.ppo.empirical_normalization,
    ).to(device)


class EpisodeStats:
    """Device-side accumulators of finished episodes over one iteration; ``term_names`` are the env's reward
    columns (``env.reward_term_names``)."""

    def __init__(self, num_types: int, device, term_names: tuple[str, ...]):
        self.num_types = num_types
        self.device = device
        self.term_names = tuple(term_names)
        nt = len(self.term_names)
        # [episodes, successes, recovery time sum, upright at end, steps, reward sum, term sums..., per type ...]
        self.buf = torch.zeros(6 + nt + 2 * num_types, device=device, dtype=torch.float64)

    def clear(self):
        self.buf.zero_()

    def add_step(self, rewards, dones, info, upright_gravity_z: float):
        nt = len(self.term_names)
        d = (dones & ~info["nonfinite"]).to(torch.float64)  # non-finite resets are not episodes
        succ = info["successes"].to(torch.float64) * d
        g = info["terminal_gravity"]  # the pose the episode ended in, not the new start
        upright = (g[:, 2] <= upright_gravity_z).to(torch.float64) * d
        b = self.buf
        b[0] += d.sum()
        b[1] += succ.sum()
        b[2] += (info["recovery_time"].to(torch.float64) * succ).sum()
        b[3] += upright.sum()
        b[4] += float(dones.numel())
        b[5] += rewards.to(torch.float64).sum()
        b[6:6 + nt] += (info["episode_sums"].to(torch.float64) * d[:, None]).sum(0)
        types = info["terrain_types"].long()
        o = 6 + nt
        b[o:o + self.num_types].index_add_(0, types, d)
        b[o + self.num_types:o + 2 * self.num_types].index_add_(0, types, succ)

    def summary(self, type_names) -> dict[str, float]:
        nt = len(self.term_names)
        v = self.buf.cpu().numpy()
        episodes = max(v[0], 1.0)
        out = {
            "episodes": float(v[0]),
            "success_rate": float(v[1] / episodes),
            "recovery_time": float(v[2] / max(v[1], 1.0)),
            "upright_fraction": float(v[3] / episodes),
            "mean_reward": float(v[5] / max(v[4], 1.0)),
        }
        for k, name in enumerate(self.term_names):
            out[f"reward/{name}"] = float(v[6 + k] / episodes)
        o = 6 + nt
        for k, name in enumerate(type_names):
            out[f"success/{name}"] = float(v[o + self.num_types + k] / max(v[o + k], 1.0))
        return out


class OnPolicyRunner:
    def __init__(self, env, cfg: TrainCfg, log_dir: str | Path | None = None, *, rank: int = 0,
                 world_size: int = 1, reduce_gradients=None, reduce_scalar=None, reduce_sum=None):
        cfg.validate()
        self.env = env
        self.cfg = cfg
        self.device = env.torch_device
        self.rank, self.world_size = rank, world_size
        self.reduce_sum = reduce_sum
        self.log_dir = Path(log_dir) if log_dir is not None else None
        torch.manual_seed(cfg.env.seed + rank)  # each rank explores with its own action noise
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(cfg.env.seed + 17)
        self.ac = build_actor_critic(cfg, env, self.device)
        self.alg = PPO(self.ac, cfg.ppo, self.device, reduce_gradients=reduce_gradients,
                       reduce_scalar=reduce_scalar, generator=self.generator,
                       mirror=Mirror.for_robot(env.spec, self.device) if cfg.ppo.symmetry_loss_coef > 0 else None)
        self.storage = RolloutStorage(env.num_envs, cfg.ppo.num_steps_per_env, env.num_obs * env.history_length,
                                      env.num_critic_obs, env.num_actions, self.device)
        self.stats = EpisodeStats(len(env.terrain.types), self.device, env.reward_term_names)
        self.noise = exploration_noise(env.num_envs, env.num_actions, cfg.ppo.noise_correlation, self.device)
        self._actions = torch.zeros(env.num_envs, env.num_actions, device=self.device)  # a_t, fixed buffer
        self._slot = torch.zeros(1, dtype=torch.long, device=self.device)  # the storage step being written
        self._step_graphs: list | None = None  # the recorded _act and _record (CUDA)
        self._rollout_graph_failed = False
        if world_size > 1:
            from .distributed import broadcast_module

            broadcast_module(self.ac)  # every rank starts from rank 0's weights
        self.iteration = 0
        self.total_steps = 0
        self._health_seen: dict[str, int] = {}  # the env's health counters at the last log row
        self.history_log: list[dict] = []

    # ----------------------------------------------------------------------------------------------
    def rollout(self) -> None:
        """``num_steps_per_env`` steps into the storage, then their returns. Each step is ``_act`` (sample
        the actions, store their inputs), ``env.advance`` and ``_record`` (store the outcome, bootstrap
        values, episode statistics, noise restarts): both halves read and write only fixed buffers, the
        storage slot included (a device index), so on CUDA (``PPOCfg.rollout_cuda_graph``) each is recorded
        once as a CUDA graph and replayed. On the CPU, and when the capture fails, they run eagerly."""
        env, st = self.env, self.storage
        self._slot.fill_(st.step)  # the device-side slot follows the storage's own step count
        with torch.no_grad():
            for _ in range(self.cfg.ppo.num_steps_per_env):
                st.advance()
                if self._step_graphs is None and self._rollout_graph_eligible():
                    self._step_and_record_graphs()
                elif self._step_graphs is not None:
                    self._step_graphs[0].replay()
                    env.advance(self._actions)
                    self._step_graphs[1].replay()
                else:
                    self._act()
                    env.advance(self._actions)
                    self._record()
            self.alg.compute_returns(st, env.get_observations()[2])

    def _act(self) -> None:
        """Sample a_t from the current observation history; store it with o_t, s_t, V(s_t) and the policy."""
        _, hist, critic = self.env.get_observations()
        sample = self.ac.sample(hist, self.noise.step())
        self._actions.copy_(sample.actions)
        self.storage.write(self._slot, obs=hist, critic=critic, actions=sample.actions,
                           values=self.ac.evaluate(critic), log_probs=sample.log_prob, mu=sample.mean,
                           sigma=sample.std)

    def _record(self) -> None:
        """Store the outcome of ``env.advance`` and move the storage slot on."""
        _, _, rewards, dones, info = self.env.step_outputs()
        # time-outs and successes bootstrap from the terminal state; a world reset for non-finite
        # physics bootstraps from its last good state instead of being taught a false terminal
        values = self.storage.values.index_select(0, self._slot).reshape(-1)
        bootstrap_values = torch.where(info["time_outs"], self.ac.evaluate(info["terminal_critic_state"]), values)
        self.storage.write(self._slot, rewards=rewards, dones=dones,
                           bootstrap=info["time_outs"] | info["nonfinite"], bootstrap_values=bootstrap_values)
        self.stats.add_step(rewards, dones, info, self.cfg.env.success.upright_gravity_z)
        self.noise.restart(dones)
        self._slot += 1

    def _rollout_graph_eligible(self) -> bool:
        return self.cfg.ppo.rollout_cuda_graph and self.device.type == "cuda" and not self._rollout_graph_failed

    def _step_and_record_graphs(self) -> None:
        """Take this step for real on a side stream (lazy initialisations, and the env's own graph capture,
        happen there, as torch's capture requires), then record ``_act`` and ``_record`` on that stream:
        recording launches nothing, so the rollout goes on from where this step left it. The graphs keep
        the tensors and settings of this moment (the networks, noise, statistics and storage objects, the
        configuration's constants): rebuild the runner rather than rebinding any of them."""
        current = torch.cuda.current_stream(self.device)
        side = torch.cuda.Stream(self.device)
        side.wait_stream(current)
        with torch.cuda.stream(side):
            self._act()
            self.env.advance(self._actions)
            self._record()
        current.wait_stream(side)
        try:
            pool = torch.cuda.graph_pool_handle()  # replayed in recording order, so one pool serves both
            graphs = []
            # the outer context puts the current stream back even when a refused capture's exit raises
            with torch.cuda.stream(side):
                for half in (self._act, self._record):
                    graph = torch.cuda.CUDAGraph()
                    with torch.cuda.graph(graph, pool=pool, stream=side):
                        half()
                    graphs.append(graph)
        except RuntimeError as exc:  # a capture the driver refuses: keep collecting, eagerly
            self._rollout_graph_failed = True
            warnings.warn(f"CUDA graph capture of the rollout step failed ({exc}); stepping eagerly", stacklevel=2)
            return
        current.wait_stream(side)
        self._step_graphs = graphs

    def learn(self, iterations: int, *, logger=None, checkpoint_every: int | None = None,
              on_iteration=None, stop=None) -> list[dict]:
        """Run ``iterations`` more iterations. Returns the per-iteration log rows.

        ``stop`` (a callable returning bool, e.g. set by a SIGINT/SIGTERM handler) is asked after every
        iteration; when it says so on any rank, every rank saves a checkpoint of that iteration and the
        loop ends, so an interrupted run resumes from where it stopped rather than from the last
        ``save_interval``."""
        every = checkpoint_every or self.cfg.save_interval
        end = self.iteration + iterations
        rp, ppo = self.cfg.env.reward_params, self.cfg.ppo
        while self.iteration < end:
            t0 = time.perf_counter()
            if rp.penalty_curriculum_start < 1.0:
                self.env.set_penalty_scale(penalty_scale(self.iteration, rp.penalty_curriculum_start,
                                                         rp.penalty_curriculum_rate))
            if ppo.noise_correlation > 0.0 and ppo.noise_correlation_decay > 0:
                self.noise.set_beta(noise_correlation_at(self.iteration, ppo.noise_correlation,
                                                         ppo.noise_correlation_decay))
            self.stats.clear()
            self.rollout()
            # read the device counters once per rollout, before learning from it: an overflow raises here
            health = self.env.check_health(raise_on_overflow=True)
            t1 = time.perf_counter()
            losses = self.alg.update(self.storage)
            losses["action_std"] = self.storage.sigma.mean()
            # The normalisers learn from the rollout after the update, so that the policy that sampled
            # the actions and the one PPO compares it with (KL, ratio) see the same normalisation.
            st = self.storage
            self.ac.update_normalization(st.obs.flatten(0, 1), st.critic.flatten(0, 1), reduce_fn=self.reduce_sum)
            self.storage.clear()
            self.iteration += 1
            steps = self.env.num_envs * self.cfg.ppo.num_steps_per_env
            self.total_steps += steps * self.world_size
            row = self._summarize(losses, health, steps, t0, t1)
            self.history_log.append(row)
            if logger is not None:
                logger.log(self.iteration, row)
            if on_iteration is not None:
                on_iteration(self.iteration, row)
            stopping = self._agreed_stop(stop)
            if self.log_dir is not None and (self.iteration % every == 0 or self.iteration == end or stopping):
                self.save(self.log_dir / f"model_{self.iteration}.pt")  # collective; rank 0 writes
            if stopping:
                break
        return self.history_log

    def _agreed_stop(self, stop) -> bool:
        """True when ``stop()`` is true on any rank (one scalar all-reduce per iteration with several
        ranks, so that all of them save and leave at the same iteration)."""
        flag = bool(stop()) if stop is not None else False
        if self.reduce_sum is None:
            return flag
        return bool(self.reduce_sum(torch.tensor([float(flag)], device=self.device)).item() > 0)

    def _summarize(self, losses, health, steps, t0, t1) -> dict[str, float]:
        nt = len(self.env.terrain.types)
        levels = self.env.info["levels"].to(torch.float64)
        types = self.env.info["terrain_types"].long()
        level_buf = torch.zeros(2 * nt, dtype=torch.float64, device=self.device)
        level_buf[:nt].index_add_(0, types, levels)
        level_buf[nt:].index_add_(0, types, torch.ones_like(levels))
        if self.reduce_sum is not None:  # curriculum and episode statistics of all ranks
            self.stats.buf.copy_(self.reduce_sum(self.stats.buf))
            level_buf = self.reduce_sum(level_buf)
        row = self.stats.summary(self.env.terrain.types)
        t2 = time.perf_counter()
        row.update({k: float(v) for k, v in losses.items()})
        lv = level_buf.cpu().numpy()
        row["mean_level"] = float(lv[:nt].sum() / max(lv[nt:].sum(), 1.0))
        for k, name in enumerate(self.env.terrain.types):
            row[f"level/{name}"] = float(lv[k] / max(lv[nt + k], 1.0))
        row["penalty_scale"] = self.env.penalty_scale
        row["noise_correlation"] = self.noise.beta
        row["steps_per_s"] = steps * self.world_size / max(t2 - t0, 1e-9)
        row["collection_s"] = t1 - t0
        row["learning_s"] = t2 - t1
        row["total_steps"] = float(self.total_steps)
        for key in ("nonfinite_worlds", "diverged_worlds"):  # worlds reset for broken physics this iteration
            row[key] = float(health[key] - self._health_seen.get(key, 0))
            self._health_seen[key] = health[key]
        return row

    # ----------------------------------------------------------------------------------------------
    def rng_state(self) -> dict[str, torch.Tensor]:
        """torch's CPU RNG, the learner's generator (mini-batch draws) and, on CUDA, the device's RNG."""
        rng = {"torch": torch.get_rng_state(), "generator": self.generator.get_state()}
        if self.device.type == "cuda":
            rng["cuda"] = torch.cuda.get_rng_state(self.device)
        return rng

    def load_rng_state(self, rng: dict[str, torch.Tensor]) -> None:
        torch.set_rng_state(rng["torch"].cpu())
        self.generator.set_state(rng["generator"].cpu())  # torch wants RNG states as CPU byte tensors
        if "cuda" in rng and self.device.type == "cuda":
            torch.cuda.set_rng_state(rng["cuda"].cpu(), self.device)

    def snapshot(self) -> dict:
        """What the next rollout starts from besides the weights, in memory: the env state, the exploration
        noise (None for white noise) and the RNG states. ``restore`` puts it back; checkpoints hold it too."""
        return {"env": self.env.state_dict(), "exploration_noise": self.noise.state_dict(),
                "rng": self.rng_state()}

    def restore(self, snapshot: dict) -> None:
        self.env.load_state_dict(snapshot["env"])
        if snapshot["exploration_noise"] is not None:
            self.noise.load_state_dict(snapshot["exploration_noise"])
        self.load_rng_state(snapshot["rng"])

    def state_dict(self) -> dict:
        state = {
            "config": to_dict(self.cfg),
            "iteration": self.iteration,
            "total_steps": self.total_steps,
            "model": self.ac.state_dict(),
            "ppo": self.alg.state_dict(),
            **self.snapshot(),
        }
        if state["exploration_noise"] is None:  # white noise: nothing to resume
            del state["exploration_noise"]
        return state

    def save(self, path: str | Path) -> Path | None:
        """Write a checkpoint (atomically). With several ranks this is collective: every rank's snapshot
        (its env, exploration noise and RNG states) is gathered to rank 0, which alone writes."""
        state = self.state_dict()
        if self.world_size > 1:
            from .distributed import gather_objects

            mine = {"env": state.pop("env"), "exploration_noise": state.pop("exploration_noise", None),
                    "rng": state["rng"]}
            shards = gather_objects(mine, self.world_size, self.rank)
            if self.rank != 0:
                return None
            state["rank_shards"] = shards
        return save_checkpoint(path, state)

    def load(self, path: str | Path, *, load_env: bool = True) -> None:
        """Resume from a checkpoint: weights, optimizer, counters and, with ``load_env``, this rank's env,
        exploration noise and RNG states. ``load_env=False`` keeps the env, noise and RNG of this run's seed
        (e.g. to go on training with another number of worlds)."""
        data = load_checkpoint(path, map_location=self.device)
        saved = train_cfg_from_dict(data["config"])
        _check_compatible(saved, self.cfg, path)
        try:
            self.ac.load_state_dict(data["model"])
        except RuntimeError as exc:
            raise CheckpointError(f"{path}: network weights do not fit this config ({exc})") from exc
        self.alg.load_state_dict(data["ppo"])
        self.iteration = int(data["iteration"])
        self.total_steps = int(data["total_steps"])
        if load_env:
            mine = self._saved_snapshot(data, path)
            if mine is not None:
                self.restore(mine)
                # the restored health counters are cumulative: log only what this run adds to them
                self._health_seen = dict(self.env.check_health(raise_on_overflow=False))

    def init_weights(self, state: dict, source) -> None:
        """Start from another policy's network weights (``state``: the ``model`` of a training or weights-only
        export checkpoint at ``source``, checked with ``check_init_compatible``): the optimizer, counters, env and
        noise stay this run's own. The weights include the policy's action std, observation normalisers and
        mass-target scaling, so ``network.init_std`` does not apply."""
        try:
            self.ac.load_state_dict(state)
        except RuntimeError as exc:
            raise CheckpointError(f"{source}: network weights do not fit this config ({exc})") from exc
        if self.world_size > 1:
            from .distributed import broadcast_module

            broadcast_module(self.ac)  # every rank from rank 0's copy, whatever file each rank found

    def _saved_snapshot(self, data: dict, path) -> dict | None:
        """This rank's env, noise and RNG state in a checkpoint; None where it holds none for this rank."""
        if "env_shards" in data:  # several ranks, written before their noise and RNG states were saved too
            data = dict(data, rank_shards=[{"env": e, "exploration_noise": None, "rng": data["rng"]}
                                           for e in data["env_shards"]])
        if "rank_shards" in data:
            shards = data["rank_shards"]
            if len(shards) != self.world_size:
                raise CheckpointError(f"{path} holds {len(shards)} ranks' env states; resume with "
                                      f"--nproc-per-node {len(shards)} (now {self.world_size})")
            return shards[self.rank]
        if self.rank > 0:
            # one process's checkpoint resumed on several ranks: rank 0 continues its worlds, the others keep
            # the fresh worlds, noise and RNG of their own seed (a copy would make every rank collect the same)
            return None
        return {"env": data["env"], "exploration_noise": data.get("exploration_noise"), "rng": data["rng"]}


# NetworkCfg fields that change no parameter: a resumed run may set them anew (e.g. a lower std floor)
NETWORK_FIELDS_FREE_ON_RESUME = ("init_std", "min_std")


def _check_compatible(saved: TrainCfg, current: TrainCfg, path,
                      fix: str = "Pass the same --variant/--robot (and network settings), or start a new run.") -> None:
    problems = [f"network.{f.name} {getattr(saved.network, f.name)!r} (checkpoint) vs "
                f"{getattr(current.network, f.name)!r}"
                for f in dataclasses.fields(saved.network)
                if f.name not in NETWORK_FIELDS_FREE_ON_RESUME
                and getattr(saved.network, f.name) != getattr(current.network, f.name)]
    if saved.env.robot != current.env.robot:
        problems.append(f"robot {saved.env.robot} vs {current.env.robot}")
    if saved.env.history_length != current.env.history_length:
        problems.append("history length")
    if problems:
        raise CheckpointError(f"{path} was trained with a different setup: {'; '.join(problems)}. {fix}")


def check_init_compatible(policy: TrainCfg, current: TrainCfg, path) -> None:
    """A run started from ``policy``'s weights (``train --init``) needs its network and its input scaling."""
    _check_compatible(policy, current, path, fix="Pass the policy's --variant/--robot (and network settings).")
    for name in ("empirical_normalization", "normalize_mass_targets"):
        if getattr(policy.ppo, name) != getattr(current.ppo, name):
            raise CheckpointError(f"{path} was trained with ppo.{name}={getattr(policy.ppo, name)}: pass --set "
                                  f"ppo.{name}={getattr(policy.ppo, name)} to start from its weights")


# TerrainCfg fields a resumed run may change and still restore its saved worlds (they act on later episodes)
TERRAIN_FIELDS_FREE_ON_RESUME = ("max_init_level", "curriculum", "curriculum_promotion")


def env_state_fits(saved: TrainCfg, current: TrainCfg) -> bool:
    """Whether a checkpoint's env state (its worlds' poses, levels, episode counters) belongs to ``current``'s env:
    the same number of worlds on the same terrain. Where not, resume loads the weights only (``load_env=False``)."""
    free = {f: getattr(current.env.terrain, f) for f in TERRAIN_FIELDS_FREE_ON_RESUME}
    return (saved.env.num_envs == current.env.num_envs
            and dataclasses.replace(saved.env.terrain, **free) == current.env.terrain)


def config_from_checkpoint(path) -> TrainCfg:
    return train_cfg_from_dict(load_checkpoint(path)["config"])


def noise_correlation_of_checkpoint(path) -> float:
    """The exploration noise's correlation beta that training drew with at a checkpoint's iteration
    (``PPOCfg.noise_correlation``, ``noise_correlation_decay``), for rollouts under the training noise."""
    data = load_checkpoint(path)
    ppo = train_cfg_from_dict(data["config"]).ppo
    return noise_correlation_at(int(data["iteration"]), ppo.noise_correlation, ppo.noise_correlation_decay)


def replace_env_cfg(cfg: TrainCfg, **changes) -> TrainCfg:
    return dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, **changes))
