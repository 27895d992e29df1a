"""FallRecoveryEnv: N quadrupeds recovering from supine starts on Newton, every per-step quantity from
Warp kernels, handed to torch zero-copy.

Spec (the paper's Method and Experiments sections; issue 2's readings):

- Worlds: ``num_envs`` copies of the robot, one per Newton world, on one shared static terrain.
- Episode: starts fallen (base upside down, random yaw, tilted by up to ``ResetCfg.max_tilt_deg``: 30 deg,
  supine, in the paper and in evaluation; 180, any orientation, in training by default; joints
  around q_init), lowest point 0-5 cm above the terrain at a spawn point of the world's tile. Ends by
  **success** once stable standing (``SuccessCfg``: level to gravity or to the plane of its four loaded feet,
  trunk free, base >= 0.75 x the standing height above its feet, nearly still) has held ``hold_steps`` = 100
  consecutive steps, by
  **time-out** after ``episode_length`` = 350 steps (7 s at 50 Hz), or when the physics of the world
  diverges (a non-finite number, or a speed past ``SolverCfg``'s divergence bounds, a blow-up that is
  still finite): such a world is reset at once and counted; no NaN reaches the returned tensors, its
  reward is 0 and ``info["nonfinite"]`` flags the step (the runner bootstraps it from the last good state,
  leaves it out of the episode statistics, and the curriculum keeps its level). Done worlds reset inside
  ``step``.
- Action a_t (12, policy joint order of the RobotSpec): q* = q_ref + s sign a_t, s = ``action_scale``, q_ref
  the pose ``EnvCfg.action_reference`` names (q_init or q_stand), sign ``RobotSpec.joint_sign`` (+1 but for
  mirrored legs);
  tau = strength * (k_p (q* - q) - k_d qd) clipped at the effort limits, every physics substep.
- Observation o_t (42) = [omega_b * 0.25 (3), g_b (3), (q - q_init) (12), qd * 0.05 (12), a_{t-1} (12)]
  (scales in ``ObsScales``), omega and g in the base frame, joint angles and speeds times ``joint_sign``, a_{t-1}
  the raw policy output.
- History (N, H * 42): the last H = 5 observations, oldest first; at a reset all H frames are the new
  episode's first observation.
- Critic state (N, 265) = [o_t (42), eta (36), h (187)]:
  eta = [m (4): trunk + payload, hip, thigh, calf [kg] | K_PD (12): per leg FR, FL, RR, RL the kp
  factor, kd factor, motor strength | CoM offset of the trunk (3) [m] | mu (1) | foot contacts (4) |
  foot contact forces (12): per foot the world-frame force [N]];
  h: 17 x 11 points at 0.1 m around the base, yaw-aligned, x-major, terrain height minus base height
  [m] clipped to +-1 m and scaled by 5.
- Reward: the K = 14 terms of the table of ``kernels/rewards.py`` (Table I and our stand-still term), in the
  readings ``RewardParams.*_form`` chooses, weighted, times dt.

``step`` returns ``obs, critic_state, rewards, dones, info``; the tensors are views of the env's buffers
(overwritten by the next step: copy what you keep). ``info`` holds ``obs_history``, ``time_outs``
(1.0 where the episode ended by time-out or success: both bootstrap), ``successes``, ``recovery_time``
[s] (valid where successes), ``reward_terms`` (N, K), ``episode_sums`` (N, K; valid where done),
``terminal_critic_state`` (the critic state before the reset, for bootstrapping), ``terminal_gravity``
and ``terminal_base_height`` (how an episode that ended this step ended; ``gravity`` and ``base_height``
already show the reset world's new start), ``levels``,
``terrain_types``, ``torques`` (N, 12) and the device-side counters; ``check_health()`` reads them once per
rollout (``nonfinite_worlds``, ``diverged_worlds``, ``nonfinite_actions``, contact and solver overflows).
"""

from __future__ import annotations

import math
import warnings

import newton
import numpy as np
import torch
import warp as wp

from . import default_device
from .config import EnvCfg
from .kernels import (
    actuation,
    collision_zones,
    contacts,
    height_map,
    observations,
    randomization,
    resets,
    rewards,
    state,
    terminations,
)
from .kernels.observations import CRITIC_DIM, ETA_DIM, HEIGHT_DIM, OBS_DIM
from .robots import RobotSpec, get_robot, soft_limits
from .scene import PARKED_HALF, PARKED_Z, Scene, build_scene
from .terrain import TerrainGrid

RAY_HEIGHT = 1.0  # m above the base where height-map rays start


class ContactOverflowError(RuntimeError):
    pass


@wp.kernel
def _yaw_kernel(base_quat: wp.array[wp.quat], yaw: wp.array[float]):
    w = wp.tid()
    fwd = wp.quat_rotate(base_quat[w], wp.vec3(1.0, 0.0, 0.0))
    yaw[w] = wp.atan2(fwd[1], fwd[0])


@wp.kernel
def _masks_kernel(
    done: wp.array[int],
    nonfinite: wp.array[int],
    world_mask: wp.array[wp.bool],
    counters: wp.array[int],
    any_done: wp.array[int],
):
    w = wp.tid()
    world_mask[w] = done[w] != 0
    if done[w] != 0:
        any_done[0] = 1
    if nonfinite[w] == state.NONFINITE:
        wp.atomic_add(counters, contacts.COUNTER_NONFINITE, 1)
    elif nonfinite[w] == state.DIVERGED:
        wp.atomic_add(counters, contacts.COUNTER_DIVERGED, 1)


@wp.kernel
def _record_episode_kernel(
    done: wp.array[int],
    episode_sums: wp.array2d[float],
    final_sums: wp.array2d[float],
):
    w, k = wp.tid()
    if done[w] != 0:
        final_sums[w, k] = episode_sums[w, k]


class FallRecoveryEnv:
    """Vectorized fall-recovery task. See the module docstring for the full specification."""

    num_obs = OBS_DIM
    num_eta = ETA_DIM
    num_height = HEIGHT_DIM
    num_critic_obs = CRITIC_DIM
    num_actions = 12

    def __init__(self, cfg: EnvCfg, *, terrain: TerrainGrid | None = None, robot: RobotSpec | None = None):
        cfg.validate()
        self.cfg = cfg
        self.spec = robot or get_robot(cfg.robot, kp=cfg.kp, kd=cfg.kd)
        self.device = cfg.device or default_device()
        if self.device.startswith("cuda") and not wp.is_cuda_available():
            raise ValueError(f"device {self.device!r} requested but CUDA is not available; use device='cpu'")
        self.num_envs = cfg.num_envs
        self.history_length = cfg.history_length
        self.policy_dt = cfg.policy_dt
        self.max_episode_length = cfg.episode_length
        self.terrain = terrain or TerrainGrid.build(cfg.terrain)
        # the term and condition tables as they are now (kernels/rewards.py, kernels/terminations.py)
        self.reward_table = rewards.table_for(cfg.reward_params)
        self.reward_term_names = tuple(t.name for t in self.reward_table)  # columns of info["reward_terms"]
        self.success_conditions = terminations.CONDITIONS
        with wp.ScopedDevice(self.device):
            self.scene: Scene = build_scene(cfg, self.spec, self.terrain, self.device)
            self._allocate()
        self.torch_device = (torch.device("cuda", wp.get_device(self.device).ordinal)
                             if self.device.startswith("cuda") else torch.device("cpu"))
        self._views()
        self._graphs: dict[bool, object] = {}  # one CUDA graph per variant: with / without new rigid-body draws
        self.reset_gated: dict[bool, bool] = {}  # per variant: whether its reset path is a conditional node
        self._use_graph = bool(cfg.use_cuda_graph and self.device.startswith("cuda"))
        self._steps_taken = 0  # policy steps since construction (host counter; sets the rigid-body cadence)
        self._rigid_step = True
        # Run the reset path only on steps where a world is done (a conditional graph node on CUDA). If the
        # driver cannot capture that, the graph falls back to running it every step (masked, same result).
        self._gate_resets = True
        self.reset()

    # ----------------------------------------------------------------------------------------------
    # buffers
    # ----------------------------------------------------------------------------------------------
    def _allocate(self) -> None:
        cfg, spec, sc = self.cfg, self.spec, self.scene
        n, nj, dev = self.num_envs, self.num_actions, self.device
        z = lambda *shape, dtype=float: wp.zeros(shape if len(shape) > 1 else shape[0], dtype=dtype, device=dev)  # noqa: E731
        m = sc.model
        self.state_0 = m.state()
        self.state_1 = m.state()
        self.control = m.control()
        self.control.joint_f.zero_()

        self.policy_to_coord = wp.array(sc.policy_to_coord, dtype=int, device=dev)
        self.policy_to_dof = wp.array(sc.policy_to_dof, dtype=int, device=dev)
        arr = lambda v: wp.array(np.asarray(v, dtype=np.float32), dtype=float, device=dev)  # noqa: E731
        self.q_init = arr(spec.q_init)
        self.q_stand = arr(spec.q_stand)
        self.joint_sign = arr(spec.joint_sign)
        # q* = q_ref + s a: a fixed pose (q_stand, q_init), or the joint angles at each policy step ("current")
        self.action_offset = self.q_init if cfg.action_reference == "q_init" else self.q_stand
        self.kp = arr(spec.kp)
        self.kd = arr(spec.kd)
        self.effort_limit = arr(spec.effort_limit)
        self.qd_max = arr(spec.velocity_limit)
        self.q_lower = arr(spec.joint_lower)
        self.q_upper = arr(spec.joint_upper)
        soft_lower, soft_upper = soft_limits(spec, cfg.reward_params.soft_position_fraction)
        self.soft_lower = arr(soft_lower)
        self.soft_upper = arr(soft_upper)
        self.reward_weights = arr(rewards.term_weights(self.reward_table, cfg.rewards))
        self.penalty_scale = 1.0  # see set_penalty_scale

        # actions and torques
        self.actions_in = z(n, nj)
        self.actions = z(n, nj)
        self.q_ref = wp.array(np.tile(self.action_offset.numpy(), (n, 1)), dtype=float, device=dev)
        self.actions_prev = z(n, nj)
        self.actions_prev2 = z(n, nj)
        self.torques = z(n, nj)
        # compact robot state
        self.base_pos = z(n, dtype=wp.vec3)
        self.base_quat = wp.array(np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)).astype(np.float32), dtype=wp.quat, device=dev)
        self.base_lin_vel = z(n, dtype=wp.vec3)
        self.base_ang_vel = z(n, dtype=wp.vec3)
        self.base_yaw = z(n)
        self.q = z(n, nj)
        self.qd = z(n, nj)
        self.qd_prev = z(n, nj)
        self.gravity_b = z(n, dtype=wp.vec3)
        self.nonfinite = z(n, dtype=int)
        self.base_height = z(n)
        self.terrain_z = z(n)
        self.foot_bodies = wp.array(sc.foot_bodies, dtype=int, device=dev)
        self.foot_pos = z(n, 4, dtype=wp.vec3)
        self.stance_height = z(n)  # base height above the mean of the four feet [m]
        self.plane_cos = z(n)  # cos(trunk up axis, normal of the plane through the feet)
        # contacts
        self.foot_force = z(n, 4, dtype=wp.vec3)
        self.trunk_force = z(n)
        self.leg_force = z(n)
        self.foot_contact = z(n, 4)
        self.trunk_contact = z(n)
        self.leg_contact = z(n)  # 1.0 where a hip, thigh or calf touches the terrain
        self.shape_role = wp.array(sc.shape_role, dtype=wp.int32, device=dev)
        self.counters = z(contacts.NUM_COUNTERS, dtype=wp.int32)  # health counters, slots kernels/contacts.COUNTER_*
        self.nonfinite_actions = z(n, dtype=int)
        # observations
        self.obs = z(n, OBS_DIM)
        self.history = z(n, cfg.history_length, OBS_DIM)
        self.heights = z(n, HEIGHT_DIM)
        self.critic = z(n, CRITIC_DIM)
        self.terminal_critic = z(n, CRITIC_DIM)
        self.terminal_gravity = z(n, dtype=wp.vec3)  # g_b and base height at the end of the step, before resets
        self.terminal_base_height = z(n)
        self.terminal_stance_height = z(n)
        self.height_points = wp.array(height_map.height_map_points(), dtype=wp.vec2, device=dev)
        # rewards / terminations
        nt = len(self.reward_table)
        self.terms = z(n, nt)
        self.reward = z(n)
        self.episode_sums = z(n, nt)
        self.final_sums = z(n, nt)
        self.episode_step = z(n, dtype=int)
        self.episode_start = z(n, dtype=int)  # > 0 only in a first episode started part-way (init_at_random_ep_len)
        self.stand_count = z(n, dtype=int)
        self.stand_start = z(n, dtype=int)
        self.success = z(n, dtype=int)
        self.promote = z(n, dtype=int)  # the ended episode moves its world a curriculum level up
        self.time_out = z(n, dtype=int)
        self.done = z(n, dtype=int)
        self.valid = z(n, dtype=int)
        self.recovery_time = z(n)
        self.episode_index = z(n, dtype=int)
        self.world_mask = wp.zeros(n + 1, dtype=wp.bool, device=dev)
        self.any_done = wp.zeros(1, dtype=int, device=dev)
        self.clearance = wp.full(n, 1.0e6, dtype=float, device=dev)
        self.spawn_z = z(n)
        # randomization
        self.masses = z(n, 4)
        self.link_masses = z(n, 4)
        self.gain_factors = wp.ones((n, 12), dtype=float, device=dev)
        self.com_offset = z(n, dtype=wp.vec3)
        self.friction = z(n)
        bpw = sc.bodies_per_world
        self.body_group = wp.array(sc.body_group, dtype=int, device=dev)
        self.nominal_body_mass = wp.array(m.body_mass.numpy()[:bpw], dtype=float, device=dev)
        self.nominal_body_inertia = wp.array(m.body_inertia.numpy()[:bpw], dtype=wp.mat33, device=dev)
        self.nominal_body_com = wp.array(m.body_com.numpy()[:bpw], dtype=wp.vec3, device=dev)
        self.ranges = self._ranges()
        self.nominal_masses = wp.vec4(*map(float, spec.nominal_masses))
        # terrain assignment (columns) and curriculum level (rows)
        t = self.terrain
        rng = np.random.default_rng(cfg.seed)
        types = np.arange(n) % len(t.types)
        max_init = min(cfg.terrain.max_init_level, t.num_levels - 1)
        levels = (rng.integers(0, max_init + 1, size=n) if cfg.terrain.curriculum
                  else rng.integers(0, t.num_levels, size=n))
        self.types = wp.array(types.astype(np.int32), dtype=int, device=dev)
        self.levels = wp.array(levels.astype(np.int32), dtype=int, device=dev)
        self.spawn_points = wp.array(t.spawn_points.astype(np.float32), dtype=wp.vec3, device=dev)
        self.all_mask = wp.ones(n, dtype=int, device=dev)
        self.mesh_id = sc.terrain_mesh.id if sc.terrain_mesh is not None else wp.uint64(0)
        self.has_mesh = 1 if sc.terrain_mesh is not None else 0
        # per-world terrain collision zones (TerrainCfg.collision = "per_world")
        if sc.zones is not None:
            bx = t.boxes
            self.zone_cell = wp.full(n, -2, dtype=int, device=dev)  # -2: no cell yet, every slot is filled
            self.zone_new_cell = z(n, dtype=int)
            self.zone_boxes = wp.array(sc.zones.boxes, dtype=int, device=dev)
            self.zone_box_xform = wp.array(np.concatenate([bx.centers, bx.quats], axis=1).astype(np.float32),
                                           dtype=wp.transform, device=dev)
            self.zone_box_half = wp.array(bx.half_extents.astype(np.float32), dtype=wp.vec3, device=dev)
        self._structs()

    def _structs(self) -> None:
        """The structs the kernels read, built once: they point at the buffers above (a CUDA graph records
        them by value; what changes later, such as the penalty-scaled weights, is written into those buffers)."""
        cfg, spec, sc = self.cfg, self.spec, self.scene
        rp, sr, r = cfg.reward_params, cfg.success, cfg.reset
        self.step_state = state.make_struct(
            state.StepState, gravity_b=self.gravity_b, base_height=self.base_height, base_lin_vel=self.base_lin_vel,
            base_ang_vel=self.base_ang_vel, q=self.q, qd=self.qd, qd_prev=self.qd_prev, torques=self.torques,
            actions=self.actions, actions_prev=self.actions_prev, actions_prev2=self.actions_prev2,
            foot_contact=self.foot_contact, trunk_contact=self.trunk_contact, leg_contact=self.leg_contact,
            nonfinite=self.nonfinite,
            stance_height=self.stance_height, plane_cos=self.plane_cos)
        self.robot_consts = state.make_struct(
            state.RobotConsts, q_init=self.q_init, q_stand=self.q_stand,
            q_lower=self.q_lower, q_upper=self.q_upper,
            soft_lower=self.soft_lower, soft_upper=self.soft_upper, qd_max=self.qd_max, kp=self.kp, kd=self.kd,
            effort_limit=self.effort_limit, joint_sign=self.joint_sign, nominal_height=spec.nominal_height)
        self.joint_map = state.make_struct(
            state.JointMap, policy_to_coord=self.policy_to_coord, policy_to_dof=self.policy_to_dof,
            coord_stride=sc.coord_stride, dof_stride=sc.dof_stride)
        sv = cfg.solver
        self.divergence_bounds = state.make_struct(
            state.DivergenceBounds, joint_speed=sv.divergence_joint_speed, base_speed=sv.divergence_base_speed,
            base_angular_speed=sv.divergence_base_angular_speed)
        o = cfg.obs_scales
        self.obs_scales = state.make_struct(
            observations.ObservationScales, ang_vel=o.ang_vel, gravity=o.gravity, dof_pos=o.dof_pos,
            dof_vel=o.dof_vel, action=o.action)
        success_height = sr.min_height_fraction * spec.nominal_height  # [m], the success rule's minimum stance
        self.reward_coeffs = state.make_struct(
            rewards.RewardCoeffs, weights=self.reward_weights, upright_epsilon=rp.upright_epsilon,
            target_height_sigma=rp.target_height_sigma, target_posture_sigma=rp.target_posture_sigma,
            joint_velocity_soft_fraction=rp.joint_velocity_soft_fraction,
            joint_velocity_excess_clip=rp.joint_velocity_excess_clip, dt=cfg.policy_dt,
            scale=cfg.policy_dt if rp.scale_by_dt else 1.0, only_positive=int(rp.only_positive_rewards),
            still_lin_speed=sr.max_lin_speed, still_ang_speed=sr.max_ang_speed,
            still_min_height=success_height if rp.stand_still_at_height else 0.0)
        self.termination_params = state.make_struct(
            terminations.TerminationParams, max_gravity_z=sr.max_gravity_z,
            min_height=success_height, min_feet=sr.min_feet_in_contact,
            max_lin_speed=sr.max_lin_speed, max_ang_speed=sr.max_ang_speed, hold_steps=sr.hold_steps,
            episode_length=cfg.episode_length, policy_dt=cfg.policy_dt)
        self.pose_params = state.make_struct(
            resets.PoseParams, joint_noise=r.joint_noise, max_tilt=math.radians(r.max_tilt_deg),
            xy_jitter=r.spawn_xy_jitter, spawn_upright=int(cfg.spawn_upright),
            standing_fraction=r.standing_fraction)
        self.nominal_bodies = state.make_struct(
            randomization.NominalBodies, group=self.body_group, mass=self.nominal_body_mass,
            inertia=self.nominal_body_inertia, com=self.nominal_body_com)

    def _ranges(self) -> randomization.RandomizationRanges:
        dr = self.cfg.randomization
        r = randomization.RandomizationRanges()
        v = lambda rg: wp.vec2(rg.low, rg.high) if rg is not None else wp.vec2(0.0, 0.0)  # noqa: E731
        r.payload, r.kp_factor, r.kd_factor = v(dr.payload), v(dr.kp_factor), v(dr.kd_factor)
        r.motor_strength, r.com_shift, r.friction = v(dr.motor_strength), v(dr.com_shift), v(dr.friction)
        r.trunk_mass, r.hip_mass, r.thigh_mass, r.calf_mass = (
            v(dr.trunk_mass), v(dr.hip_mass), v(dr.thigh_mass), v(dr.calf_mass))
        r.use_trunk = int(dr.trunk_mass is not None)
        r.use_hip = int(dr.hip_mass is not None)
        r.use_thigh = int(dr.thigh_mass is not None)
        r.use_calf = int(dr.calf_mass is not None)
        return r

    def _views(self) -> None:
        t = wp.to_torch
        self.obs_t = t(self.obs)
        self.history_t = t(self.history).view(self.num_envs, -1)
        self.critic_t = t(self.critic)
        self.terminal_critic_t = t(self.terminal_critic)
        self.reward_t = t(self.reward)
        self.done_t = t(self.done)
        self.success_t = t(self.success)
        self.time_out_t = t(self.time_out)
        self.valid_t = t(self.valid)
        self.actions_in_t = t(self.actions_in)
        self.info = {
            "obs_history": self.history_t,
            "terminal_critic_state": self.terminal_critic_t,
            "reward_terms": t(self.terms),
            "episode_sums": t(self.final_sums),
            "recovery_time": t(self.recovery_time),
            "levels": t(self.levels),
            "terrain_types": t(self.types),
            "torques": t(self.torques),
            "masses": t(self.masses),
            "base_height": t(self.base_height),
            "gravity": t(self.gravity_b),
            "terminal_gravity": t(self.terminal_gravity),
            "terminal_base_height": t(self.terminal_base_height),
            "stance_height": t(self.stance_height),
            "terminal_stance_height": t(self.terminal_stance_height),
            "foot_pos": t(self.foot_pos),
            "counters": t(self.counters),
            "nonfinite_actions": t(self.nonfinite_actions),
            "episode_step": t(self.episode_step),
            "stand_count": t(self.stand_count),
        }

    # ----------------------------------------------------------------------------------------------
    # kernel orchestration
    # ----------------------------------------------------------------------------------------------
    def _launch(self, kernel, dim, inputs):
        wp.launch(kernel, dim=dim, inputs=inputs, device=self.device)

    def _gather(self) -> None:
        sc = self.scene
        self._launch(state.gather_robot_state_kernel, self.num_envs, [
            self.state_0.joint_q, self.state_0.joint_qd, self.joint_map, self.divergence_bounds,
            self.base_pos, self.base_quat, self.base_lin_vel, self.base_ang_vel, self.q, self.qd, self.nonfinite,
        ])
        self._launch(_yaw_kernel, self.num_envs, [self.base_quat, self.base_yaw])
        self._launch(state.stance_kernel, self.num_envs, [
            self.state_0.body_q, sc.bodies_per_world, self.foot_bodies, sc.foot_radius, self.base_pos,
            self.base_quat, self.nonfinite, self.foot_pos, self.stance_height, self.plane_cos,
        ])
        self._launch(height_map.terrain_height_kernel, self.num_envs, [
            self.mesh_id, self.has_mesh, self.base_pos, 0.0, self.base_height, self.terrain_z,
        ])

    def _observe(self, mask: wp.array, use_mask: int) -> None:
        s = self.cfg.obs_scales
        n = self.num_envs
        self._launch(observations.observation_kernel, n, [
            self.base_quat, self.base_ang_vel, self.q, self.qd, self.actions, self.q_init, self.joint_sign,
            self.obs_scales,
            mask, use_mask, self.obs, self.gravity_b,
        ])
        self._launch(height_map.height_map_kernel, (n, HEIGHT_DIM), [
            self.mesh_id, self.has_mesh, self.base_pos, self.base_yaw, self.height_points, RAY_HEIGHT,
            s.height_map_clip, s.height_map, mask, use_mask, self.heights,
        ])
        self._launch(observations.critic_state_kernel, n, [
            self.obs, self.masses, self.gain_factors, self.com_offset, self.friction, self.foot_contact,
            self.foot_force, self.heights, mask, use_mask, self.critic,
        ])

    def _physics(self) -> None:
        sc, cfg = self.scene, self.cfg
        n = self.num_envs
        for sub in range(cfg.decimation):
            self._launch(actuation.pd_control_kernel, (n, self.num_actions), [
                self.state_0.joint_q, self.state_0.joint_qd, self.joint_map, self.robot_consts, self.q_ref,
                self.actions, cfg.action_scale, self.gain_factors, self.control.joint_f, self.torques,
            ])
            if sub % cfg.contacts.collision_interval == 0:
                sc.pipeline.collide(self.state_0, sc.contacts)
            sc.solver.step(self.state_0, self.state_1, self.control, sc.contacts, cfg.sim_dt,
                           observables=sc.observables)
            self.state_0, self.state_1 = self.state_1, self.state_0
            self._launch(contacts.count_overflow_kernel, n, [
                sc.contacts.rigid_contact_count, sc.contacts.rigid_contact_max, sc.pipeline.broad_phase_pair_count,
                sc.pipeline.shape_pairs_max, sc.observables.overflow, self.counters,
            ])
        if cfg.decimation % 2 == 1:  # keep the graph's buffers fixed: the result always lands in state_0
            self.state_1.assign(self.state_0)
            self.state_0, self.state_1 = self.state_1, self.state_0
        self._launch(contacts.clear_contact_sensing_kernel, n, [self.foot_force, self.trunk_force, self.leg_force])
        self._launch(contacts.accumulate_contact_forces_kernel, sc.contacts.rigid_contact_max, [
            sc.contacts.rigid_contact_count, sc.contacts.rigid_contact_max, sc.contacts.rigid_contact_shape0,
            sc.contacts.rigid_contact_shape1, sc.observables.contact_f, sc.model.shape_world, self.shape_role,
            self.foot_force, self.trunk_force, self.leg_force,
        ])
        self._launch(contacts.contact_states_kernel, n, [
            self.foot_force, self.trunk_force, self.leg_force, cfg.reward_params.contact_force_threshold,
            self.foot_contact, self.trunk_contact, self.leg_contact,
        ])

    def _reset_worlds(self, mask: wp.array, *, curriculum: bool = True, rigid: bool = True) -> None:
        """Reset the worlds whose ``mask`` is set (int per world); ``self.world_mask`` must match.
        With ``curriculum`` the level moves by the episode's outcome (not at the very first reset).
        With ``rigid`` the worlds also get new rigid-body draws (masses, CoM, friction) written into the
        model, and MuJoCo's mass-dependent constants are re-derived; without, they keep their last ones
        (``DomainRandomization.rigid_body_interval``)."""
        sc, cfg = self.scene, self.cfg
        n, m = self.num_envs, sc.model
        seed = int(cfg.seed)
        self._launch(resets.curriculum_kernel, n, [
            mask, self.promote, self.valid, int(cfg.terrain.curriculum and curriculum), self.terrain.num_levels, seed,
            self.episode_index, self.episode_start, self.levels,
        ])
        self._launch(randomization.sample_randomization_kernel, n, [
            mask, seed, self.episode_index, self.ranges, self.nominal_masses, int(rigid),
            self.masses, self.link_masses, self.gain_factors, self.com_offset, self.friction,
        ])
        if rigid:
            self._launch(randomization.apply_randomization_kernel, (n, sc.bodies_per_world), [
                mask, sc.bodies_per_world, self.nominal_bodies, self.link_masses, self.com_offset,
                m.body_mass, m.body_inv_mass, m.body_inertia, m.body_inv_inertia, m.body_com,
            ])
            self._launch(randomization.apply_friction_kernel, (n, sc.robot_shapes), [
                mask, sc.shapes_per_world, sc.first_robot_shape, self.friction, m.shape_material_mu,
            ])
            sc.solver.notify_model_changed(
                newton.ModelFlags.BODY_INERTIAL_PROPERTIES | newton.ModelFlags.SHAPE_PROPERTIES)
        self._launch(resets.sample_pose_kernel, n, [
            mask, seed, self.episode_index, self.levels, self.types, self.spawn_points, self.robot_consts,
            self.joint_map, self.pose_params, self.state_0.joint_q, self.state_0.joint_qd, self.spawn_z,
        ])
        newton.eval_fk(m, self.state_0.joint_q, self.state_0.joint_qd, self.state_0, mask=self.world_mask)
        self._clearance(mask)
        self._launch(resets.drop_to_terrain_kernel, n, [
            mask, seed, self.episode_index, cfg.reset.max_drop, sc.coord_stride, self.clearance, self.state_0.joint_q,
        ])
        newton.eval_fk(m, self.state_0.joint_q, self.state_0.joint_qd, self.state_0, mask=self.world_mask)
        sc.solver.reset(self.state_0, world_mask=self.world_mask, flags=0)
        self._clear_episodes(mask)

    def _clear_episodes(self, mask: wp.array) -> None:
        """Zero the per-episode buffers of the masked worlds and their contact readings (stale for a world
        that starts a new episode)."""
        n = self.num_envs
        self._launch(resets.clear_episode_kernel, n, [
            mask, self.episode_step, self.stand_count, self.actions, self.actions_prev, self.actions_prev2,
            self.episode_sums, self.episode_index, self.episode_start,
        ])
        self._launch(_zero_masked_contacts_kernel, n, [mask, self.foot_force, self.foot_contact, self.trunk_contact,
                                                        self.leg_contact])

    def _observe_new_episodes(self, mask: wp.array) -> None:
        """After the masked worlds started new episodes: fresh state for every world, their first
        observation and critic state, the history (filled for them, rolled for the others), qd_prev."""
        self._gather()
        self._observe(mask, 1)
        self._launch(observations.history_kernel, (self.num_envs, OBS_DIM), [self.obs, mask, self.history])
        wp.copy(self.qd_prev, self.qd)
        self._refresh_collision_zones()

    def _refresh_collision_zones(self) -> None:
        """Per-world terrain: refill the box slots of every world whose base entered another cell."""
        sc = self.scene
        zn = sc.zones
        if zn is None:
            return
        n, m = self.num_envs, sc.model
        self._launch(collision_zones.zone_cell_kernel, n, [
            self.base_pos, zn.x0, zn.y0, zn.cell_size, zn.nx, zn.ny, self.zone_new_cell,
        ])
        self._launch(collision_zones.fill_zone_kernel, (n, sc.zone_slots), [
            self.zone_new_cell, self.zone_cell, self.zone_boxes, self.zone_box_xform, self.zone_box_half,
            sc.first_robot_shape + sc.robot_shapes, sc.shapes_per_world, PARKED_Z, PARKED_HALF,
            m.shape_transform, m.shape_scale, m.shape_collision_radius,
        ])
        self._launch(collision_zones.commit_zone_kernel, n, [self.zone_new_cell, self.zone_cell])

    def _reset_done_worlds(self) -> None:
        self._reset_worlds(self.done, rigid=self._rigid_step)

    def _rigid_draw_due(self) -> bool:
        """Whether this policy step renews the rigid-body draws of the worlds that reset on it (host
        side: no device read)."""
        return rigid_draw_due(self.cfg.seed, self._steps_taken, self.cfg.randomization.rigid_body_interval)

    def _clearance(self, mask: wp.array) -> None:
        """Lowest robot-terrain gap per masked world into ``self.clearance`` (which must start large)."""
        sc, m = self.scene, self.scene.model
        self._launch(resets.clearance_kernel, (self.num_envs, sc.robot_shapes), [
            mask, self.mesh_id, self.has_mesh, sc.first_robot_shape, sc.shapes_per_world, m.shape_body,
            m.shape_type, m.shape_scale, m.shape_transform, m.shape_collision_radius, self.state_0.body_q,
            self.clearance,
        ])

    def _step_device(self) -> None:
        """Everything of one policy step, on the device, with no host synchronisation (graph-capturable)."""
        cfg, n = self.cfg, self.num_envs
        self._launch(actuation.process_actions_kernel, (n, self.num_actions), [
            self.actions_in, self.actions, self.actions_prev, self.actions_prev2, self.nonfinite_actions,
        ])
        if cfg.action_reference == "current":
            self._launch(actuation.hold_reference_kernel, (n, self.num_actions), [
                self.state_0.joint_q, self.joint_map, self.robot_consts, self.q_ref,
            ])
        self._physics()
        self._gather()
        self._observe(self.all_mask, 0)
        s, tp, dev = self.step_state, self.termination_params, self.device
        terminations.launch_termination(
            self.success_conditions, s, tp, self.episode_start, self.episode_step, self.stand_count,
            self.stand_start, self.success, self.time_out, self.done, self.recovery_time, device=dev)
        terminations.launch_promotion(self.success_conditions, self.success, self.time_out, s, tp,
                                      cfg.terrain.curriculum_promotion, self.promote, device=dev)
        self._launch(_valid_kernel, n, [self.nonfinite, self.valid])
        rewards.launch_rewards(self.reward_table, s, self.robot_consts, self.reward_coeffs, self.valid, self.terms,
                               self.reward, self.episode_sums, device=dev)
        self._launch(_record_episode_kernel, self.final_sums.shape, [self.done, self.episode_sums, self.final_sums])
        wp.copy(self.terminal_critic, self.critic)
        wp.copy(self.terminal_gravity, self.gravity_b)
        wp.copy(self.terminal_base_height, self.base_height)
        wp.copy(self.terminal_stance_height, self.stance_height)
        self.any_done.zero_()
        self._launch(_masks_kernel, n, [self.done, self.nonfinite, self.world_mask, self.counters, self.any_done])
        # The reset path (curriculum, randomization, MuJoCo's mass-dependent constants, new poses) only runs
        # on steps where some world is done: a conditional node inside the CUDA graph.
        if self._gate_resets:
            wp.capture_if(self.any_done, on_true=self._reset_done_worlds)
        else:
            self._reset_done_worlds()
        self._observe_new_episodes(self.done)

    # ----------------------------------------------------------------------------------------------
    # public API
    # ----------------------------------------------------------------------------------------------
    def reset(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Reset every world; returns (obs, critic_state)."""
        with wp.ScopedDevice(self.device):
            self.success.zero_()
            self.valid.fill_(1)
            self.world_mask.fill_(True)
            self._reset_worlds(self.all_mask, curriculum=False)
            self.world_mask.zero_()
            self._observe_new_episodes(self.all_mask)
            self.done.zero_()
        return self.obs_t, self.critic_t

    def randomize_episode_steps(self, seed: int = 0) -> None:
        """legged_gym's ``init_at_random_ep_len``: spread the worlds' episode counters uniformly over
        [0, episode_length), so that from the first step on about num_envs / episode_length worlds end
        per step (the steady state) instead of all of them at once. These shortened first episodes
        count their recovery time from their start step, and a failed one leaves the curriculum level."""
        g = torch.Generator().manual_seed(int(seed))
        steps = torch.randint(0, self.max_episode_length, (self.num_envs,), generator=g, dtype=torch.int32)
        wp.to_torch(self.episode_step).copy_(steps.to(self.torch_device))
        wp.to_torch(self.episode_start).copy_(steps.to(self.torch_device))  # recovery time counts from here

    def get_observations(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(obs, obs_history, critic_state) of the current step (views)."""
        return self.obs_t, self.history_t, self.critic_t

    def _check_actions(self, actions: torch.Tensor) -> None:
        if not isinstance(actions, torch.Tensor):
            raise TypeError(f"actions must be a torch.Tensor, got {type(actions).__name__}")
        if actions.shape != (self.num_envs, self.num_actions):
            raise ValueError(f"actions must have shape ({self.num_envs}, {self.num_actions}), "
                             f"got {tuple(actions.shape)}")
        if actions.dtype != torch.float32:
            raise TypeError(f"actions must be float32, got {actions.dtype}; use actions.float()")
        if actions.device != self.torch_device:
            raise ValueError(f"actions are on {actions.device} but the env runs on {self.torch_device}; "
                             "move them with .to()")

    def step(self, actions: torch.Tensor):
        """Advance one policy step (``decimation`` physics substeps). Returns
        (obs (N, 42), critic_state (N, 265), rewards (N,), dones (N,) bool, info)."""
        self.advance(actions)
        return self.step_outputs()

    def advance(self, actions: torch.Tensor) -> None:
        """``step`` without building its outputs (read them with ``step_outputs``): the rollout calls this
        between its two recorded torch halves."""
        self._check_actions(actions)
        with wp.ScopedDevice(self.device):
            if self.torch_device.type == "cuda":
                torch_stream = wp.stream_from_torch(torch.cuda.current_stream(self.torch_device))
                wp.get_stream().wait_stream(torch_stream)
                self.actions_in_t.copy_(actions)  # same buffer every step (graph inputs are fixed)
                wp.get_stream().wait_stream(torch_stream)
            else:
                self.actions_in_t.copy_(actions)
            self._rigid_step = self._rigid_draw_due()
            if self._use_graph and self._rigid_step not in self._graphs:
                self._capture()  # its warm-up is this call's step
            elif self._use_graph:
                wp.capture_launch(self._graphs[self._rigid_step])
            else:
                self._step_device()
            self._steps_taken += 1
            if self.torch_device.type == "cuda":
                torch_stream.wait_stream(wp.get_stream())

    def step_outputs(self):
        """``step``'s return value for the last step, read from the env's fixed buffers: the tensors are views
        (the next step overwrites them) plus a few element-wise torch ops, so this can be recorded in a CUDA
        graph."""
        info = dict(self.info)
        info["time_outs"] = (self.done_t != 0) & ((self.time_out_t != 0) | (self.success_t != 0))
        info["successes"] = self.success_t != 0
        info["nonfinite"] = self.valid_t == 0
        return self.obs_t, self.critic_t, self.reward_t, self.done_t != 0, info

    def _capture(self) -> None:
        """Take one real step without a graph (compiles kernels, lets the solver allocate), then record
        this step's variant (``self._rigid_step``) as a CUDA graph for the next calls."""
        variant = self._rigid_step
        self._step_device()
        snapshot = self.state_dict()  # recording a graph launches nothing, but keep the env exactly as it is
        try:
            for gate in (True, False):
                self._gate_resets = gate
                try:
                    with wp.ScopedCapture(device=self.device) as capture:
                        self._step_device()
                    self._graphs[variant] = capture.graph
                    self.reset_gated[variant] = gate
                    return
                except Exception as exc:  # pragma: no cover - depends on the device and driver
                    self.load_state_dict(snapshot)
                    what = "with the reset path as a conditional node" if gate else "at all"
                    warnings.warn(f"CUDA graph capture failed {what} ({exc})", stacklevel=2)
            self._use_graph = False  # step without a graph
        finally:
            self._gate_resets = True  # the eager path (and the next capture) starts gated

    def check_health(self, *, raise_on_overflow: bool = True) -> dict:
        """Read the device counters once (one host sync) and raise on contact-buffer overflow."""
        c = self.counters.numpy()
        report = {
            "contact_overflow_substeps": int(c[contacts.COUNTER_CONTACT_OVERFLOW]),
            "solver_overflow_world_substeps": int(c[contacts.COUNTER_SOLVER_OVERFLOW]),
            "nonfinite_worlds": int(c[contacts.COUNTER_NONFINITE]),
            "diverged_worlds": int(c[contacts.COUNTER_DIVERGED]),
            "nonfinite_actions": int(self.nonfinite_actions.numpy().sum()),
            "solver_iteration_limit_world_substeps": int(c[contacts.COUNTER_ITERATION_LIMIT]),
        }
        if raise_on_overflow and (c[contacts.COUNTER_CONTACT_OVERFLOW] > 0 or c[contacts.COUNTER_SOLVER_OVERFLOW] > 0):
            raise ContactOverflowError(
                f"contact buffers overflowed ({report}); contacts were dropped. Raise "
                f"EnvCfg.contacts.per_world (now {self.cfg.contacts.per_world}) or pairs_per_world (now "
                f"{self.cfg.contacts.pairs_per_world})."
            )
        return report

    def set_pose(self, worlds, base_pos, base_quat, joint_pos) -> None:
        """Place worlds in a given pose at rest and start a new episode for them (tests, play, evaluation
        from chosen poses). ``base_pos`` (k, 3) [m], ``base_quat`` (k, 4) xyzw, ``joint_pos`` (k, 12) [rad] in
        policy order; the randomization of those worlds is kept."""
        worlds = np.atleast_1d(np.asarray(worlds, dtype=np.int64))
        sc = self.scene
        q = self.state_0.joint_q.numpy().reshape(self.num_envs, sc.coord_stride)
        qd = self.state_0.joint_qd.numpy().reshape(self.num_envs, sc.dof_stride)
        q[worlds, 0:3] = np.asarray(base_pos, dtype=np.float32).reshape(-1, 3)
        q[worlds, 3:7] = np.asarray(base_quat, dtype=np.float32).reshape(-1, 4)
        q[worlds[:, None], sc.policy_to_coord[None, :]] = np.asarray(joint_pos, dtype=np.float32).reshape(-1, 12)
        qd[worlds] = 0.0
        mask_np = np.zeros(self.num_envs, dtype=np.int32)
        mask_np[worlds] = 1
        with wp.ScopedDevice(self.device):
            self.state_0.joint_q.assign(q.ravel())
            self.state_0.joint_qd.assign(qd.ravel())
            mask = wp.array(mask_np, dtype=int, device=self.device)
            self.world_mask.assign(np.append(mask_np.astype(bool), False))
            newton.eval_fk(self.scene.model, self.state_0.joint_q, self.state_0.joint_qd, self.state_0,
                           mask=self.world_mask)
            sc.solver.reset(self.state_0, world_mask=self.world_mask, flags=0)
            self.success.zero_()
            self._clear_episodes(mask)
            self.world_mask.zero_()
            self._observe_new_episodes(mask)

    def set_penalty_scale(self, k: float) -> None:
        """From the next step on, weight the penalty-curriculum terms of the reward table by k x their
        configured weight (0 < k <= 1; 1 restores them). Written in place, so captured graphs see it."""
        if not 0.0 < k <= 1.0:
            raise ValueError(f"penalty scale must be in (0, 1], got {k!r}")
        self.reward_weights.assign(rewards.term_weights(self.reward_table, self.cfg.rewards, k))
        self.penalty_scale = float(k)

    def lowest_clearance(self) -> np.ndarray:
        """Per world, the smallest gap [m] between a robot collision shape and the terrain below it."""
        with wp.ScopedDevice(self.device):
            self.clearance.fill_(1.0e6)
            self._clearance(self.all_mask)
            out = self.clearance.numpy().copy()
            self.clearance.fill_(1.0e6)
        return out

    def actions_for_pose(self, joint_pos) -> torch.Tensor:
        """The raw action whose PD target is ``joint_pos`` ((12,) for every world or (num_envs, 12), policy order);
        with the "current" reference it holds for the next step only (call it again each step)."""
        ref = self.action_offset.numpy()
        if self.cfg.action_reference == "current":
            q = self.state_0.joint_q.numpy().reshape(self.num_envs, self.scene.coord_stride)
            ref = q[:, self.scene.policy_to_coord]
        a = np.asarray(self.spec.joint_sign, dtype=np.float32) * (np.asarray(joint_pos, dtype=np.float32) - ref)
        a = a / self.cfg.action_scale
        a = np.ascontiguousarray(np.broadcast_to(a, (self.num_envs, self.num_actions)), dtype=np.float32)
        return torch.as_tensor(a, device=self.torch_device)

    # checkpointing ---------------------------------------------------------------------------------
    _STATE_ARRAYS = (
        "actions", "actions_prev", "actions_prev2", "qd_prev", "history", "episode_step", "stand_count",
        "stand_start", "episode_start", "episode_index", "levels", "types", "masses", "link_masses", "gain_factors",
        "com_offset", "friction", "episode_sums", "final_sums", "obs", "critic", "heights", "success", "time_out",
        "done", "recovery_time", "counters", "nonfinite_actions", "foot_force", "foot_contact", "trunk_contact",
        "trunk_force", "torques",
    )
    _MODEL_ARRAYS = ("body_mass", "body_inv_mass", "body_inertia", "body_inv_inertia", "body_com", "shape_material_mu")

    def state_dict(self) -> dict:
        """Everything that evolves: physics state, solver warm start, randomized model, episode and
        curriculum buffers (as CPU tensors, weights-only safe). The tensors are copies: on the CPU a Warp
        array's ``numpy()`` is a view of the live buffer, which the next step would overwrite."""
        t = lambda a: torch.from_numpy(np.array(a.numpy(), copy=True))  # noqa: E731
        out = {f"env/{k}": t(getattr(self, k)) for k in self._STATE_ARRAYS}
        out.update({f"model/{k}": t(getattr(self.scene.model, k)) for k in self._MODEL_ARRAYS})
        for k in ("joint_q", "joint_qd", "body_q", "body_qd"):
            out[f"state/{k}"] = t(getattr(self.state_0, k))
        data = self.scene.solver.mjw_data
        out["solver/qacc_warmstart"] = t(data.qacc_warmstart)
        out["meta/num_envs"] = torch.tensor(self.num_envs)
        out["meta/steps_taken"] = torch.tensor(self._steps_taken)
        return out

    def load_state_dict(self, data: dict) -> None:
        if int(data["meta/num_envs"]) != self.num_envs:
            raise ValueError(f"saved env has {int(data['meta/num_envs'])} worlds, this env {self.num_envs}; "
                             "resume with the same --num-envs")
        def put(dst, src):
            src = src.cpu().numpy()
            if tuple(src.shape) != tuple(dst.numpy().shape):
                raise ValueError(f"saved env state has shape {src.shape}, expected {dst.numpy().shape}")
            dst.assign(wp.array(src, dtype=dst.dtype, device=self.device))
        with wp.ScopedDevice(self.device):
            for k in self._STATE_ARRAYS:
                if k == "episode_start" and f"env/{k}" not in data:  # saved before it existed
                    self.episode_start.zero_()
                    continue
                if k == "counters" and data["env/counters"].numel() < contacts.NUM_COUNTERS:  # before diverged_worlds
                    saved = data["env/counters"].cpu().numpy()
                    padded = np.zeros(contacts.NUM_COUNTERS, dtype=np.int32)
                    padded[: saved.size] = saved
                    self.counters.assign(padded)
                    continue
                if k in ("episode_sums", "final_sums") and data[f"env/{k}"].shape[1] < len(self.reward_table):
                    # saved before the stand_still term: its column starts at 0
                    saved = data[f"env/{k}"].cpu().numpy()
                    padded = np.zeros((self.num_envs, len(self.reward_table)), dtype=np.float32)
                    padded[:, : saved.shape[1]] = saved
                    getattr(self, k).assign(padded)
                    continue
                put(getattr(self, k), data[f"env/{k}"])
            for k in self._MODEL_ARRAYS:
                put(getattr(self.scene.model, k), data[f"model/{k}"])
            for k in ("joint_q", "joint_qd", "body_q", "body_qd"):
                put(getattr(self.state_0, k), data[f"state/{k}"])
            put(self.scene.solver.mjw_data.qacc_warmstart, data["solver/qacc_warmstart"])
            if "meta/steps_taken" in data:  # the rigid-body cadence goes on where it was
                self._steps_taken = int(data["meta/steps_taken"])
            self.scene.solver.notify_model_changed(
                newton.ModelFlags.BODY_INERTIAL_PROPERTIES | newton.ModelFlags.SHAPE_PROPERTIES)
            self._gather()
            if self.scene.zones is not None:
                self.zone_cell.fill_(-2)  # refill every world's terrain slots around its restored pose
                self._refresh_collision_zones()

    # convenience for tests, evaluation and the viewer ------------------------------------------------
    def joint_q(self) -> np.ndarray:
        return self.state_0.joint_q.numpy().reshape(self.num_envs, -1)

    def body_q(self) -> np.ndarray:
        return self.state_0.body_q.numpy().reshape(self.num_envs, self.scene.bodies_per_world, 7)


def rigid_draw_due(seed: int, step: int, interval: int) -> bool:
    """Pseudo-random choice of 1 policy step in ``interval`` (on average) for the rigid-body draws.
    Not ``step % interval``: episodes end every 350 steps when all time out, and a fixed stride shares
    factors with that period (350 and 24 are both even: worlds resetting on odd steps would never be
    redrawn). A hash of (seed, step) is independent of any episode period and deterministic on resume."""
    if interval <= 1:
        return True
    x = (int(seed) * 0x9E3779B97F4A7C15 + int(step) * 0xBF58476D1CE4E5B9 + 0x94D049BB133111EB) & 0xFFFFFFFFFFFFFFFF
    x ^= x >> 30
    x = (x * 0xBF58476D1CE4E5B9) & 0xFFFFFFFFFFFFFFFF
    x ^= x >> 27
    x = (x * 0x94D049BB133111EB) & 0xFFFFFFFFFFFFFFFF
    x ^= x >> 31
    return x % interval == 0


@wp.kernel
def _valid_kernel(nonfinite: wp.array[int], valid: wp.array[int]):
    w = wp.tid()
    valid[w] = wp.where(nonfinite[w] != 0, 0, 1)


@wp.kernel
def _zero_masked_contacts_kernel(
    mask: wp.array[int],
    foot_force: wp.array2d[wp.vec3],
    foot_contact: wp.array2d[float],
    trunk_contact: wp.array[float],
    leg_contact: wp.array[float],
):
    w = wp.tid()
    if mask[w] == 0:
        return
    for f in range(4):
        foot_force[w, f] = wp.vec3(0.0)
        foot_contact[w, f] = 0.0
    trunk_contact[w] = 0.0
    leg_contact[w] = 0.0
