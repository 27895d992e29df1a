"""Every number of the paper, and every choice we made where the paper is silent, in one place.

Each field that comes from the paper names its table or section. Fields the paper does not give say why
we chose the value. Variants are factory functions at the bottom (``go1_train``, ``afr_raw``, ``ppo``,
``play``) that copy and edit a default config; nothing is rewritten behind the user's back
(no ``__post_init__`` overrides), ``validate()`` only checks.

Paper: Lu, Dong, Ma, Zhang, Lu, "Learning an Adaptive Fall Recovery Controller for Quadrupeds on
Complex Terrains" (``../shared/paper/afr-paper.tex``).
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field

# ---------------------------------------------------------------------------------------------------
# Rewards (Table I)
# ---------------------------------------------------------------------------------------------------


@dataclass
class RewardWeights:
    """Weights w_i of the reward terms, Table I of the paper (names as the paper's). Each field is the weight of
    the term of the same name in ``kernels/rewards.py``'s table; the table's order is the column order of
    ``info["reward_terms"]`` (``kernels.rewards.REWARD_TERMS``). Every weight is Table I's except ``target_height``
    (Table I: 1) and ``stand_still``, our addition. The formula each term computes is chosen in ``RewardParams``
    (``*_form``: Table I as printed, or ours)."""

    base_orientation: float = -0.5  # g_xy^2, horizontal part of the projected gravity [1]
    upright_orientation: float = 6.0  # exp(-(g_z + 1)^2 / (2 eps^2)) [1]
    # exp(-((h_target - h) / sigma)^2) [1]; Table I's weight is 1, ours 8 lifts crouching seeds to the success height
    target_height: float = 8.0
    feet_on_ground: float = 0.3  # sum_i 1[foot i in contact] [feet]
    target_posture: float = 4.0  # exp(-||q - q_stand||^2 / sigma^2) if |g_z + 1| < eps [1]
    action: float = -1.0e-2  # ||a_t||^2 [1]
    joint_torques: float = -5.0e-4  # ||tau||^2 [N^2 m^2]
    joint_acceleration: float = -2.5e-6  # ||qdd||^2 [rad^2/s^4]
    joint_velocity: float = -1.0e-2  # ||qd||^2 [rad^2/s^2]
    base_ground_contact: float = -0.2  # 1[trunk touches terrain] [1]
    position_limits: float = -1.0  # joints outside the soft position limits [joints]
    angular_velocity_limit: float = -0.1  # max(||qd|| - 0.8, 0) [rad/s]
    action_smoothing: float = -0.05  # ||a_t - a_{t-1}||^2 + ||a_t - 2 a_{t-1} + a_{t-2}||^2 [1]
    # ours, an addition to Table I: the stillness the success rule asks for, paid upright on four feet [1]
    stand_still: float = 4.0
    # ours, an addition to Table I: 1[a hip, thigh or calf touches the terrain] while upright [1]
    leg_contact: float = 0.0


#: RewardParams field -> its readings, in the order of the reward kernel's ``forms`` vector (the index is
#: the kernel's constant); the first is always the paper's formula as printed.
REWARD_FORMS: dict[str, tuple[str, ...]] = {
    "base_orientation_form": ("literal", "tilt"),
    "target_height_form": ("literal", "ramp"),
    "target_posture_form": ("literal", "norm"),
    "angular_velocity_limit_form": ("literal", "soft_limit"),
}


@dataclass
class RewardParams:
    """Constants inside the Table I equations that the paper leaves open, and how the terms are combined.

    Penalty curriculum: in training iteration j the weights of the penalty group (the Motor Control and Motion
    Smoothness terms, ``kernels.rewards.PENALTY_CURRICULUM_TERMS``) are multiplied by
    k_c = start ** (rate ** j), which rises from ``start`` towards 1 (k_{j+1} = k_j ** rate); start = 1 keeps
    Table I's weights throughout. How the values were found: git history and benchmarks/RESULTS.md.

    Readings (``*_form``, ``kernels.rewards.READINGS``): "literal" is Table I's formula as printed; the defaults
    are ours, chosen so that each term pays all the way from lying to standing (tests/test_reward_path.py)."""

    # base orientation: "literal" g_xy^2 (0 lying on the back) | "tilt" 1 + g_z |g_z| (falls over the whole roll)
    base_orientation_form: str = "tilt"
    # target height: "literal" exp(-((h_target - h) / sigma)^2), h above the terrain | "ramp" clip(h / h_target,
    # 0, 1), h the base's height above the mean of its feet (0 or less on the back, legs up, or on the side)
    target_height_form: str = "ramp"
    # target posture: "literal" exp(-||q - q_stand||^2 / sigma^2) | "norm" exp(-||q - q_stand|| / sigma)
    target_posture_form: str = "norm"
    # angular velocity limit: "literal" max(||qd|| - 0.8, 0) | "soft_limit" sum_j clip(|qd_j| - 0.8 qd_max_j, 0, 1)
    angular_velocity_limit_form: str = "literal"
    upright_epsilon: float = 0.1  # eps on |g_z + 1| of the upright term and the posture gate [1] (~26 deg); ours
    target_height_sigma: float = 1.0  # sigma of the literal target-height term [m]; 1 is Table I's form
    target_posture_sigma: float = 2.0  # sigma of the target-posture term [rad]; 1 with the literal form is Table I's
    joint_velocity_soft_fraction: float = 0.8  # soft_limit Angular Velocity Limit's soft limit, x qd_max [1]
    joint_velocity_excess_clip: float = 1.0  # soft_limit Angular Velocity Limit's per-joint clip [rad/s]; ours
    soft_position_fraction: float = 0.95  # Position Limits' soft range, x the URDF range [1]; ours (legged_gym)
    scale_by_dt: bool = True  # multiply every weighted term by the policy dt; legged_gym's convention
    # stand_still pays only from the success rule's height (SuccessCfg.min_height_fraction) up, so that a still
    # crouch is not an end in itself (MuJoCo Playground's getup pays stillness only at height); ours
    stand_still_at_height: bool = True
    only_positive_rewards: bool = False  # clip each step's total at 0 (terms stay unclipped); legged_gym option
    contact_force_threshold: float = 1.0  # force above which a foot or the trunk is in contact [N]; ours
    penalty_curriculum_start: float = 0.1  # k_c at iteration 0 [1]; ours (Hwangbo et al. 2019's k_c)
    penalty_curriculum_rate: float = 0.995  # k_{j+1} = k_j ** rate [1]; ours


# ---------------------------------------------------------------------------------------------------
# Domain randomization (Table II)
# ---------------------------------------------------------------------------------------------------


@dataclass
class Range:
    low: float
    high: float

    def validate(self, name: str) -> None:
        if not (self.low <= self.high):
            raise ValueError(f"{name}: low ({self.low}) must be <= high ({self.high}); swap the bounds")


@dataclass
class DomainRandomization:
    """Per-world randomization drawn at every reset, Table II in its absolute units.

    ``None`` for a mass range means "keep the robot's nominal link mass" (the ``payload`` preset).
    Gains and motor strength are drawn per leg (3 factors x 4 legs = the 12 K_PD entries of eta)."""

    payload: Range = field(default_factory=lambda: Range(-2.5, 2.5))  # kg, Table II
    kp_factor: Range = field(default_factory=lambda: Range(0.9, 1.1))  # Table II
    kd_factor: Range = field(default_factory=lambda: Range(0.9, 1.1))  # Table II
    motor_strength: Range = field(default_factory=lambda: Range(0.9, 1.1))  # Table II
    com_shift: Range = field(default_factory=lambda: Range(-0.05, 0.05))  # m (Table II: +-50 mm)
    trunk_mass: Range | None = field(default_factory=lambda: Range(4.0, 28.0))  # kg, Table II
    hip_mass: Range | None = field(default_factory=lambda: Range(0.3, 0.7))  # kg, Table II
    thigh_mass: Range | None = field(default_factory=lambda: Range(0.4, 4.0))  # kg, Table II
    calf_mass: Range | None = field(default_factory=lambda: Range(0.1, 0.8))  # kg, Table II
    # Friction: the paper gives none; legged_gym's default friction_range.
    friction: Range = field(default_factory=lambda: Range(0.5, 1.25))
    # Our choice (benchmarks/RESULTS.md): the rigid-body draws (link masses, payload, CoM, friction) are
    # renewed only for worlds that reset on one policy step in rigid_body_interval (pseudo-randomly
    # chosen steps, env.rigid_draw_due); a world that resets on another step keeps its previous draw for
    # the new episode (gains and motor strength are drawn at every reset). Every episode still runs on
    # one consistent draw, never changed mid-episode. The reason is cost: Newton re-derives MuJoCo's
    # mass-dependent constants for all worlds on every such step, which at 4096 worlds was the whole gap
    # between the env and raw physics. 1 = a fresh rigid-body draw at every reset.
    rigid_body_interval: int = 24

    def validate(self) -> None:
        for f in dataclasses.fields(self):
            r = getattr(self, f.name)
            if isinstance(r, Range):
                r.validate(f"DomainRandomization.{f.name}")
        for name in ("trunk_mass", "hip_mass", "thigh_mass", "calf_mass"):
            r = getattr(self, name)
            if r is not None and r.low <= 0.0:
                raise ValueError(f"DomainRandomization.{name}: masses must be > 0 kg, got {r.low}")
        for name in ("kp_factor", "kd_factor", "motor_strength", "friction"):
            if getattr(self, name).low < 0.0:
                raise ValueError(f"DomainRandomization.{name}: must be >= 0")
        if isinstance(self.rigid_body_interval, bool) or not isinstance(self.rigid_body_interval, int) \
                or self.rigid_body_interval < 1:
            raise ValueError(f"DomainRandomization.rigid_body_interval must be an integer >= 1, "
                             f"got {self.rigid_body_interval!r}")


def randomization_preset(name: str) -> DomainRandomization:
    """Named randomization presets.

    - ``table2``: every row of Table II (the training default).
    - ``payload``: nominal link masses, payload in [-2.5, 2.5] kg, gains/strength/CoM randomized:
      the condition of Table III ("success rate ... with varying payloads").
    - ``none``: nominal robot, friction 1.0 (tests, deterministic checks).
    """
    if name == "table2":
        return DomainRandomization()
    if name == "payload":
        return DomainRandomization(trunk_mass=None, hip_mass=None, thigh_mass=None, calf_mass=None)
    if name == "none":
        z = lambda v: Range(v, v)  # noqa: E731
        return DomainRandomization(
            payload=z(0.0), kp_factor=z(1.0), kd_factor=z(1.0), motor_strength=z(1.0), com_shift=z(0.0),
            trunk_mass=None, hip_mass=None, thigh_mass=None, calf_mass=None, friction=z(1.0),
        )
    raise ValueError(f"unknown randomization preset {name!r}; choose one of 'table2', 'payload', 'none'")


# ---------------------------------------------------------------------------------------------------
# Terrain (Curriculum Learning section)
# ---------------------------------------------------------------------------------------------------

TERRAIN_TYPES: tuple[str, ...] = (
    "slope", "discrete_obstacles", "stairs", "single_gaps", "air_beams", "beams", "sparse_stones", "dense_stones",
)
EVAL_TERRAIN_TYPES: tuple[str, ...] = ("uneven", "cantilever_beams")  # sim-to-sim section, never trained on


@dataclass
class TerrainRanges:
    """d in [0, 1] maps linearly from the easy end (first) to the hard end (second). Curriculum section
    of the paper unless marked."""

    slope_deg: tuple[float, float] = (0.0, 45.0)
    obstacle_height: tuple[float, float] = (0.05, 0.30)  # m
    stair_height: tuple[float, float] = (0.05, 0.25)  # m
    stair_depth: tuple[float, float] = (0.50, 0.20)  # m (shallower is harder)
    gap_width: tuple[float, float] = (0.10, 0.50)  # m
    air_beam_width: tuple[float, float] = (0.30, 0.10)  # m
    air_beam_height: tuple[float, float] = (0.10, 0.50)  # m above the ground
    # Beams: the paper gives no numbers; our choice (issue 3).
    beam_width: tuple[float, float] = (0.40, 0.15)  # m
    beam_spacing: tuple[float, float] = (0.10, 0.40)  # m
    sparse_stone_size: tuple[float, float] = (0.25, 0.15)  # m across
    sparse_stone_gap: tuple[float, float] = (0.30, 0.50)  # m
    dense_stone_size: tuple[float, float] = (0.40, 0.15)  # m across
    dense_stone_gap: tuple[float, float] = (0.10, 0.30)  # m
    # Evaluation-only terrains (sim-to-sim section): +-0.25 m uneven ground; cantilever beams.
    uneven_amplitude: float = 0.25  # m
    cantilever_width: tuple[float, float] = (0.30, 0.15)  # m (our choice)


TERRAIN_COLLISION = ("global", "per_world")
CURRICULUM_PROMOTION = ("success", "upright")


@dataclass
class TerrainCfg:
    """The static terrain grid: rows are difficulty levels, columns terrain types (legged_gym layout)."""

    types: tuple[str, ...] = ("flat",)  # "flat", "all", or names from TERRAIN_TYPES / EVAL_TERRAIN_TYPES
    num_levels: int = 10
    tile_size: float = 4.0  # m, square tiles
    seed: int = 0
    ranges: TerrainRanges = field(default_factory=TerrainRanges)
    # Depth of gaps / height of stone and beam tops above the ground plane, m (our choice: deeper than
    # a Go1 leg is long, 0.43 m, so a leg that slips falls in rather than touching the floor).
    feature_height: float = 0.45
    # Curriculum: worlds start at levels in [0, max_init_level].
    max_init_level: int = 3
    curriculum: bool = True
    # What moves a world one level up when its episode ends (our choice; the paper does not say).
    # "success": the stable-standing test held for SuccessCfg.hold_steps; under the training noise it almost
    # never holds, so every world stays at level 0. "upright": success, or a time-out ending level, tall enough
    # and trunk-free (feet and speeds, which the noise shakes, not asked): the levels rise (RESULTS.md, part 19).
    curriculum_promotion: str = "upright"
    # How the physics sees the terrain's boxes (our choice, measured in benchmarks/RESULTS.md):
    # "global": every box is one static shape shared by all worlds (world -1);
    # "per_world": each world holds copies of the boxes near its robot in its own static box slots,
    # refreshed after every policy step in which the base entered another cell (afr_newton/terrain/zones.py).
    collision: str = "per_world"
    collision_cell_size: float = 0.5  # m, side of the cells the per-world box lists are made for
    # m, added to the robot's reach (from its model): how far the base may move in one policy step
    # (0.02 s at up to 7.5 m/s)
    collision_margin: float = 0.15


# ---------------------------------------------------------------------------------------------------
# Environment
# ---------------------------------------------------------------------------------------------------


@dataclass
class ObsScales:
    """Observation scaling (legged_gym's obs_scales; the paper gives none). Applied in the kernel and
    written into the export spec."""

    ang_vel: float = 0.25
    gravity: float = 1.0
    dof_pos: float = 1.0
    dof_vel: float = 0.05
    action: float = 1.0
    height_map: float = 5.0
    height_map_clip: float = 1.0  # m, before scaling: base-relative heights clipped to [-clip, clip]


@dataclass
class SuccessCfg:
    """Stable standing, the paper's "stable standing posture" (our reading; the paper gives no thresholds): the
    conditions of ``kernels/terminations.py``'s table. How the values were found: git history and
    benchmarks/RESULTS.md."""

    # level: g_z <= this (tilt under ~18 deg), or the same tilt to the plane through the feet where all four
    # are loaded [1]; ours
    max_gravity_z: float = -0.95
    min_height_fraction: float = 0.75  # tall enough: base above the mean height of its feet >= this x nominal [1]
    min_feet_in_contact: int = 4  # on its feet: feet in contact (RewardParams' force threshold), at least
    max_lin_speed: float = 0.3  # still: base speed below this [m/s]
    max_ang_speed: float = 0.5  # still: base angular speed below this [rad/s]
    hold_steps: int = 100  # success once stable standing held this many consecutive steps; Implementation Details
    upright_gravity_z: float = -0.9  # logging only: an episode ending with g_z <= this ends upright [1]; ours


@dataclass
class ResetCfg:
    """Supine start poses (Implementation Details: "Episodes begin with a random supine position")."""

    max_tilt_deg: float = 30.0  # tilt of the upside-down base away from exactly supine
    joint_noise: float = 0.3  # rad, uniform around q_init, clipped to the joint limits
    max_drop: float = 0.05  # m: lowest point of the robot within this height above the terrain
    spawn_xy_jitter: float = 0.1  # m around the chosen spawn point
    # Fraction of starts that stand level in q_stand instead (ours; MuJoCo Playground's Go1 getup starts 40 %
    # standing), so the learner sees the pose it is paid for. 0 is the paper's all-fallen starts.
    standing_fraction: float = 0.0


@dataclass
class ContactCfg:
    """Contact buffer sizing. Undersized buffers drop contacts silently in Newton; we size from the
    world count and count overflow on the device."""

    per_world: int = 128  # rigid contacts budgeted per world (a supine Go1 on a plane makes ~30)
    # broad-phase candidate shape pairs per world (robot shapes x nearby terrain boxes)
    pairs_per_world: int = 384
    soft_contact_margin: float = 0.01  # m
    # Substeps between CollisionPipeline passes. The solver re-evaluates every contact's distance from
    # the current body poses on each substep (Newton's fast path for an unchanged contact set), and
    # pairs are detected within the shapes' 0.1 m gap (Newton's default ModelBuilder.rigid_gap, which the
    # scene keeps), so a pass per policy step misses a contact only above 0.1 m / (collision_interval *
    # sim_dt) = 5 m/s closing speed at the default. 1 = every substep.
    # Newton's robot examples collide once per frame; measured in benchmarks/RESULTS.md.
    collision_interval: int = 4


@dataclass
class SolverCfg:
    """MuJoCo Warp solver settings (our choice: few iterations, the RL habit of mjlab/Playground)."""

    iterations: int = 10
    ls_iterations: int = 20
    solver: str = "newton"
    integrator: str = "implicitfast"
    cone: str = "pyramidal"
    # Divergence bounds (our choice). MuJoCo's solver can blow a world up to ~1e6 rad/s and ~1e5 m/s while
    # every number is still finite; its next rewards are then ~-1e15 and poison the value function. A world
    # whose joint speed, base speed or base angular speed passes these bounds is treated like a non-finite
    # one: reset at once, counted (``diverged_worlds``) and never fed to the learner. Under correlated
    # exploration noise of std 3 on the full grid (CPU, 128 worlds x 350 steps) the worlds move at up to
    # 119 rad/s, 4.2 m/s and 56 rad/s (p99.9), and 3 of 128 diverge (`python benchmarks/exploration.py
    # --num-envs 128 --terrain all --std 1 3`; benchmarks/RESULTS.md, "Worlds that blow up while finite").
    divergence_joint_speed: float = 500.0  # rad/s, any joint
    divergence_base_speed: float = 50.0  # m/s
    divergence_base_angular_speed: float = 500.0  # rad/s


@dataclass
class EnvCfg:
    robot: str = "go1"
    num_envs: int = 64
    device: str | None = None  # None: cuda if available else cpu
    seed: int = 0
    sim_dt: float = 0.005  # s; decimation 4 -> 50 Hz policy (legged_gym convention)
    decimation: int = 4
    episode_length: int = 350  # Implementation Details: 350 timesteps (7 s at 50 Hz)
    # q* = q_ref + s a; the paper writes s = 1 (ours: 0.5). Under the exploration noise of the first hundreds of
    # iterations (std 0.5) a stand held at s = 1 topples and pays less than lying on the belly; at 0.5 it pays
    # 2.4 x more (benchmarks/RESULTS.md, "Standing up").
    action_scale: float = 0.5
    # The pose the action is an offset from, q* = q_ref + s a (ours; the paper does not say): "current" (the joint
    # angles at each policy step, MuJoCo Playground's getup), "q_stand" (the zero action holds the stand) or
    # "q_init" (the folded start pose). "current" rolls over from supine on every seed (benchmarks/RESULTS.md).
    action_reference: str = "current"
    # Joint PD gains for every joint [N m / rad], [N m s / rad]; None keeps the robot's own (robots.py; the paper
    # gives none). Set for the training robot only: an evaluation on another robot uses that robot's gains.
    kp: float | None = None
    kd: float | None = None
    # Joint limits narrowed to this robot's ranges (through joint_sign), ours: the policy's training robot in a
    # zero-shot evaluation on another robot, so the legs stop where the policy learned they stop. None: the URDF's.
    joint_range_robot: str | None = None
    history_length: int = 5  # H = 5 (Estimator Encoder section)
    rewards: RewardWeights = field(default_factory=RewardWeights)
    reward_params: RewardParams = field(default_factory=RewardParams)
    # Training randomization (ours: the "payload" preset, Table III's condition). Under Table II's link masses (on
    # average 2.4 x the Go1's) a Go1 commanding q_stand from its belly stands in 10 of 64 worlds, 64 of 64 under
    # "payload" (benchmarks/stand_hold.py); Table II stays the "table2" preset.
    randomization: DomainRandomization = field(default_factory=lambda: randomization_preset("payload"))
    terrain: TerrainCfg = field(default_factory=TerrainCfg)
    obs_scales: ObsScales = field(default_factory=ObsScales)
    success: SuccessCfg = field(default_factory=SuccessCfg)
    # Training starts (ours): 40 % standing level in q_stand, the rest fallen at any tilt; ResetCfg() is the
    # paper's supine start, which evaluation always uses.
    reset: ResetCfg = field(default_factory=lambda: ResetCfg(max_tilt_deg=180.0, standing_fraction=0.4))
    contacts: ContactCfg = field(default_factory=ContactCfg)
    solver: SolverCfg = field(default_factory=SolverCfg)
    # Start level and in the stand pose instead of supine (tests of the success logic, play).
    spawn_upright: bool = False
    use_cuda_graph: bool = True

    @property
    def policy_dt(self) -> float:
        return self.sim_dt * self.decimation

    def validate(self) -> None:
        if not isinstance(self.num_envs, int) or self.num_envs <= 0:
            raise ValueError(f"EnvCfg.num_envs must be a positive integer, got {self.num_envs!r}")
        if self.sim_dt <= 0.0 or self.decimation < 1:
            raise ValueError("EnvCfg.sim_dt must be > 0 and EnvCfg.decimation >= 1")
        if self.episode_length < 1 or self.success.hold_steps < 1:
            raise ValueError("EnvCfg.episode_length and SuccessCfg.hold_steps must be >= 1")
        if not 0 <= self.success.min_feet_in_contact <= 4 or not 0.0 <= self.success.min_height_fraction < 2.0:
            raise ValueError("EnvCfg.success: min_feet_in_contact must be in 0..4 and min_height_fraction in [0, 2), "
                             f"got {self.success.min_feet_in_contact} and {self.success.min_height_fraction}")
        if not -1.0 <= self.success.upright_gravity_z < 0.0:
            raise ValueError(f"SuccessCfg.upright_gravity_z must be in [-1, 0) (g_z of an upright base is -1), "
                             f"got {self.success.upright_gravity_z}")
        if self.action_reference not in ("q_init", "q_stand", "current"):
            raise ValueError("EnvCfg.action_reference must be 'q_init', 'q_stand' or 'current', "
                             f"got {self.action_reference!r}")
        if self.history_length < 1:
            raise ValueError("EnvCfg.history_length must be >= 1")
        if self.action_scale <= 0.0:
            raise ValueError("EnvCfg.action_scale must be > 0")
        if not 0.0 <= self.reset.standing_fraction <= 1.0:
            raise ValueError(f"ResetCfg.standing_fraction must be in [0, 1], got {self.reset.standing_fraction}")
        rp = self.reward_params
        if rp.upright_epsilon <= 0.0 or rp.target_height_sigma <= 0.0 or rp.target_posture_sigma <= 0.0:
            raise ValueError("RewardParams.upright_epsilon, target_height_sigma and target_posture_sigma must be > 0")
        if not (0.0 < rp.penalty_curriculum_start <= 1.0 and 0.0 < rp.penalty_curriculum_rate <= 1.0):
            raise ValueError("RewardParams.penalty_curriculum_start and penalty_curriculum_rate must be in (0, 1]")
        for name, choices in REWARD_FORMS.items():
            if getattr(rp, name) not in choices:
                raise ValueError(f"RewardParams.{name} must be one of {', '.join(choices)}, got {getattr(rp, name)!r}")
        if not (0.0 < self.reward_params.soft_position_fraction <= 1.0):
            raise ValueError("RewardParams.soft_position_fraction must be in (0, 1]")
        if self.terrain.num_levels < 1 or self.terrain.tile_size <= 1.0:
            raise ValueError("TerrainCfg.num_levels must be >= 1 and tile_size > 1 m")
        if self.terrain.collision not in TERRAIN_COLLISION:
            raise ValueError(f"TerrainCfg.collision must be one of {', '.join(TERRAIN_COLLISION)}, "
                             f"got {self.terrain.collision!r}")
        if self.terrain.curriculum_promotion not in CURRICULUM_PROMOTION:
            raise ValueError(f"TerrainCfg.curriculum_promotion must be one of {', '.join(CURRICULUM_PROMOTION)}, "
                             f"got {self.terrain.curriculum_promotion!r}")
        if not (self.terrain.collision_cell_size > 0.0 and self.terrain.collision_margin >= 0.0):
            raise ValueError("TerrainCfg.collision_cell_size must be > 0 m and collision_margin >= 0 m")
        if self.contacts.per_world < 1 or self.contacts.pairs_per_world < 1:
            raise ValueError("ContactCfg.per_world and pairs_per_world must be >= 1")
        if not (isinstance(self.contacts.collision_interval, int) and self.contacts.collision_interval >= 1):
            raise ValueError(f"ContactCfg.collision_interval must be an integer >= 1 (substeps between "
                             f"collision passes), got {self.contacts.collision_interval!r}")
        sv = self.solver
        if not min(sv.divergence_joint_speed, sv.divergence_base_speed, sv.divergence_base_angular_speed) > 0:
            raise ValueError("SolverCfg.divergence_joint_speed, divergence_base_speed and "
                             "divergence_base_angular_speed must be > 0 (the speeds past which a world counts "
                             "as diverged)")
        self.randomization.validate()


# ---------------------------------------------------------------------------------------------------
# Networks and learner (Adaptive Fall Recovery Controller section; PPO defaults of rsl_rl/legged_gym)
# ---------------------------------------------------------------------------------------------------

VARIANTS: tuple[str, ...] = ("afr", "afr_raw", "ppo")


@dataclass
class NetworkCfg:
    variant: str = "afr"  # afr | afr_raw | ppo (Compared Methods section)
    estimator_hidden: tuple[int, ...] = (256, 128)
    latent_dim: int = 16  # z_hat
    height_encoder_hidden: tuple[int, ...] = (128, 64)
    height_feature_dim: int = 32  # h^c
    actor_hidden: tuple[int, ...] = (512, 256, 128)
    critic_hidden: tuple[int, ...] = (512, 256, 128)
    activation: str = "elu"
    # Actor std: "network" (sigma_theta(o^a_t), the paper) or "learned" (a learned constant vector).
    std_mode: str = "network"
    init_std: float = 1.0
    min_std: float = 0.05

    def validate(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"unknown variant {self.variant!r}; choose one of {', '.join(VARIANTS)}")
        if self.std_mode not in ("network", "learned"):
            raise ValueError(f"NetworkCfg.std_mode must be 'network' or 'learned', got {self.std_mode!r}")
        if self.activation not in ("elu", "relu", "tanh", "silu"):
            raise ValueError(f"NetworkCfg.activation {self.activation!r} not one of elu, relu, tanh, silu")


#: torch.set_float32_matmul_precision's settings, full float32 first.
MATMUL_PRECISIONS: tuple[str, ...] = ("highest", "high", "medium")


@dataclass
class PPOCfg:
    """rsl_rl / legged_gym defaults for 4096 robots (issue 4)."""

    num_steps_per_env: int = 24
    num_mini_batches: int = 4
    num_learning_epochs: int = 5
    clip_param: float = 0.2
    gamma: float = 0.99
    lam: float = 0.95
    learning_rate: float = 1.0e-3
    schedule: str = "adaptive"  # adaptive | fixed
    desired_kl: float = 0.01
    value_loss_coef: float = 1.0
    use_clipped_value_loss: bool = True
    entropy_coef: float = 0.01
    max_grad_norm: float = 1.0
    estimator_loss_coef: float = 1.0  # weight of loss_reg = MSE(m_hat, m) (Estimator Encoder section)
    # The estimator regresses masses normalised by their randomization range to [-1, 1].
    normalize_mass_targets: bool = True
    empirical_normalization: bool = True
    # On CUDA, record one mini-batch step (gather, forward, losses, backward, clip, Adam) as a CUDA graph
    # and replay it: the eager update is bound by kernel-launch overhead. H100, 2026-12-17
    # (benchmarks/ppo_update.py, benchmarks/RESULTS.md): 0.186 -> 0.073 s per update at 4096 worlds,
    # 0.173 -> 0.129 s at 8192, weights bit-identical to the eager loop's after four updates. Single
    # process only, and when the batch splits into equal mini-batches; else (and on the CPU) the eager
    # loop, which is also the fallback if the driver refuses the capture.
    cuda_graph: bool = True
    # On CUDA, record the rollout step's torch work before and after env.advance (policy and critic
    # forward passes, sampling, storage writes, bootstrap values, episode statistics, noise restarts;
    # about 150 kernel launches) as two CUDA graphs and replay them (afr_newton/runner.py). The CPU, and
    # a capture the driver refuses, run the same code eagerly. Off until it has run on a GPU:
    # `python benchmarks/rollout_graph.py` must find it bit-identical to the eager rollout (the CPU path
    # is, tests/test_training.py) and faster; no GPU could be started since it was written (2026-12-18).
    rollout_cuda_graph: bool = False
    # torch's float32 matmul precision on CUDA (torch.set_float32_matmul_precision, set when the learner
    # is built): "highest" keeps full float32 matmuls, "high" lets cuBLAS use TF32 tensor cores (10-bit
    # mantissa products, float32 sums), "medium" bfloat16. Not in the paper; legged_gym and rsl_rl leave
    # torch's default ("highest"). The CPU is not affected.
    matmul_precision: str = "highest"
    # Exploration noise of the rollout (afr_newton/exploration.py): 0 draws every step's Gaussian noise
    # afresh (rsl_rl's white noise); beta in (0, 1) correlates consecutive draws of a world,
    # eps_t = beta eps_{t-1} + sqrt(1 - beta^2) xi_t, marginally still N(0, 1) (0.8: a correlation time
    # of ~4.5 policy steps). Not in the paper. From supine, std-1 noise at action scale 1 tipped 36 of 64
    # robots onto their side with 0.8 against 15 with white noise, at half the motion penalty; the CPU
    # A/B learned to roll over with 0.8 and not with 0 (benchmarks/RESULTS.md, "Rolling over from supine").
    noise_correlation: float = 0.8
    # Iterations over which noise_correlation falls linearly to 0 (white noise); 0 keeps it constant. Not in
    # the paper. Kept correlated after the roll-over, the action std climbs (a 256-world CPU run: 0.7 to 2.3
    # by iteration 300, 2 % success; "Correlated noise after the roll-over"). At 4096 GPU worlds the robots
    # roll over by iteration ~55: 100 stops the target-height dip that 200 leaves and starts the curriculum
    # at iteration 234-286 against 407-703 (benchmarks/RESULTS.md, "Standing up, part 24").
    noise_correlation_decay: int = 100
    # Weight of the mirror (symmetry) loss, afr_newton/symmetry.py: the mean squared gap between the
    # policy's mean action for the left-right mirrored observation history and the mirror of its mean
    # action for the original (Mittal et al. 2024; rsl_rl's "mirror loss"). Not in the paper (ours); 0 (off)
    # keeps the paper's PPO. With 1.0 the weakest of three CPU seeds stood up from 83 % of supine starts
    # against 73 % without, in 1.2 against 1.8 s (benchmarks/RESULTS.md, "Standing up, part 14").
    symmetry_loss_coef: float = 1.0
    # Floor of the adaptive schedule (ours; rsl_rl's is 1e-5). The rate is adapted on every mini-batch and each
    # update starts near 0 KL, so it climbs x1.5 a step from the floor and overshoots: at 1e-5 a 64-world CPU
    # update peaks at 2.4-3.3 x desired_kl (benchmarks/kl_by_minibatch.py). With 1e-6 three CPU seeds stood up
    # from 95-98 % of supine starts against 83-97 % (benchmarks/RESULTS.md, "Standing up, part 15").
    min_learning_rate: float = 1.0e-6

    def validate(self) -> None:
        if self.matmul_precision not in MATMUL_PRECISIONS:
            raise ValueError(f"PPOCfg.matmul_precision must be one of {', '.join(MATMUL_PRECISIONS)}, "
                             f"got {self.matmul_precision!r}")
        if not 0.0 <= self.noise_correlation < 1.0:
            raise ValueError(f"PPOCfg.noise_correlation must be in [0, 1) (0: white noise), "
                             f"got {self.noise_correlation}")
        if not (isinstance(self.noise_correlation_decay, int) and self.noise_correlation_decay >= 0):
            raise ValueError(f"PPOCfg.noise_correlation_decay must be an integer >= 0 (iterations; 0: constant), "
                             f"got {self.noise_correlation_decay!r}")
        if self.num_steps_per_env < 1 or self.num_mini_batches < 1 or self.num_learning_epochs < 1:
            raise ValueError("PPOCfg: num_steps_per_env, num_mini_batches, num_learning_epochs must be >= 1")
        if self.schedule not in ("adaptive", "fixed"):
            raise ValueError(f"PPOCfg.schedule must be 'adaptive' or 'fixed', got {self.schedule!r}")
        if not (0.0 < self.gamma <= 1.0 and 0.0 <= self.lam <= 1.0):
            raise ValueError("PPOCfg.gamma must be in (0, 1] and lam in [0, 1]")
        if self.learning_rate < 0.0:
            raise ValueError("PPOCfg.learning_rate must be >= 0")
        if not self.min_learning_rate > 0.0:
            raise ValueError(f"PPOCfg.min_learning_rate must be > 0, got {self.min_learning_rate}")
        if not self.symmetry_loss_coef >= 0.0:
            raise ValueError(f"PPOCfg.symmetry_loss_coef must be >= 0 (0: off), got {self.symmetry_loss_coef}")


@dataclass
class TrainCfg:
    env: EnvCfg = field(default_factory=EnvCfg)
    network: NetworkCfg = field(default_factory=NetworkCfg)
    ppo: PPOCfg = field(default_factory=PPOCfg)
    iterations: int = 1500
    save_interval: int = 50
    # legged_gym's habit: a fresh run starts every world at a random step of its first episode, so that
    # resets (and their cost) are spread over the steps from the start
    init_at_random_ep_len: bool = True
    log_dir: str = "runs"
    run_name: str = ""

    def validate(self) -> None:
        self.env.validate()
        self.network.validate()
        self.ppo.validate()
        if self.iterations < 0 or self.save_interval < 1:
            raise ValueError("TrainCfg.iterations must be >= 0 and save_interval >= 1")


# ---------------------------------------------------------------------------------------------------
# The paper's results (Table III), drawn beside ours in the evaluation's plot
# ---------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TableIIIRow:
    """One terrain of Table III: success rate [1] and recovery time [s] of AFR and of PPO (50 episodes each)."""

    afr_success: float
    afr_time: float
    ppo_success: float
    ppo_time: float


#: Table III, "Performance of AFR and PPO across Different Terrains", keyed by TERRAIN_TYPES.
PAPER_TABLE_III: dict[str, TableIIIRow] = {
    "slope": TableIIIRow(0.98, 1.2, 0.96, 1.2),
    "discrete_obstacles": TableIIIRow(0.86, 1.1, 0.88, 1.7),
    "stairs": TableIIIRow(0.76, 2.6, 0.62, 2.9),
    "single_gaps": TableIIIRow(0.62, 1.4, 0.42, 2.5),
    "air_beams": TableIIIRow(0.60, 1.4, 0.20, 2.6),
    "beams": TableIIIRow(0.64, 1.9, 0.44, 2.3),
    "sparse_stones": TableIIIRow(0.92, 1.4, 0.86, 1.5),
    "dense_stones": TableIIIRow(0.66, 1.2, 0.52, 3.3),
}


# ---------------------------------------------------------------------------------------------------
# Variants: factory functions that edit a default config
# ---------------------------------------------------------------------------------------------------


def go1_train(*, num_envs: int = 4096, terrain: tuple[str, ...] = ("all",)) -> TrainCfg:
    """The paper's training setup: Go1, Table II randomization, all 8 terrains, AFR networks."""
    cfg = TrainCfg()
    cfg.env.randomization = randomization_preset("table2")
    cfg.env.num_envs = num_envs
    cfg.env.terrain.types = terrain
    return cfg


def afr_raw(cfg: TrainCfg | None = None) -> TrainCfg:
    cfg = dataclasses.replace(cfg or go1_train())
    cfg.network = dataclasses.replace(cfg.network, variant="afr_raw")
    return cfg


def ppo(cfg: TrainCfg | None = None) -> TrainCfg:
    cfg = dataclasses.replace(cfg or go1_train())
    cfg.network = dataclasses.replace(cfg.network, variant="ppo")
    return cfg


def play(cfg: EnvCfg | None = None, *, randomization: str = "payload") -> EnvCfg:
    """Evaluation: Table III condition (payload preset), no curriculum."""
    cfg = dataclasses.replace(cfg or EnvCfg())
    cfg.randomization = randomization_preset(randomization)
    cfg.terrain = dataclasses.replace(cfg.terrain, curriculum=False)
    return cfg


# ---------------------------------------------------------------------------------------------------
# (de)serialisation for checkpoints and export: plain dicts of builtins (weights-only safe)
# ---------------------------------------------------------------------------------------------------


def to_dict(cfg) -> dict:
    return dataclasses.asdict(cfg)


#: Fields added after checkpoints were first written, with the value that keeps such a checkpoint's run
#: behaving as it did (its saved config has no entry for them): new rigid-body draws at every reset,
#: white exploration noise, a noise correlation that stays constant, no mirror loss, rsl_rl's rate floor.
ADDED_LATER: dict[tuple[type, str], object] = {
    (RewardWeights, "stand_still"): 0.0,
    (EnvCfg, "action_reference"): "q_init",
    (RewardParams, "base_orientation_form"): "literal",
    (RewardParams, "target_height_form"): "literal",
    (RewardParams, "target_posture_form"): "literal",
    (RewardParams, "angular_velocity_limit_form"): "soft_limit",
    (DomainRandomization, "rigid_body_interval"): 1,
    (PPOCfg, "noise_correlation"): 0.0,
    (PPOCfg, "noise_correlation_decay"): 0,
    (TerrainCfg, "curriculum_promotion"): "success",
    (PPOCfg, "matmul_precision"): "highest",
    (PPOCfg, "symmetry_loss_coef"): 0.0,
    (PPOCfg, "min_learning_rate"): 1.0e-5,
}


#: Values a saved config may hold that this version no longer has, with the value read in their place:
#: "standing" promotion (the success rule met on a time-out's last step) promoted as rarely as "success".
REMOVED_VALUES: dict[tuple[type, str], dict[object, object]] = {
    (TerrainCfg, "curriculum_promotion"): {"standing": "success"},
}


def _from_dict(cls, data):
    if data is None:
        return None
    kwargs = {}
    hints = {f.name: f for f in dataclasses.fields(cls)}
    for key, value in data.items():
        if key not in hints:
            raise ValueError(f"config field {cls.__name__}.{key} is unknown to this version of afr_newton")
        default = getattr(cls(), key) if _has_default(cls) else None
        if dataclasses.is_dataclass(default) and isinstance(value, dict):
            value = _from_dict(type(default), value)
        elif key in ("payload", "kp_factor", "kd_factor", "motor_strength", "com_shift", "trunk_mass",
                     "hip_mass", "thigh_mass", "calf_mass", "friction") and isinstance(value, dict):
            value = Range(**value)
        elif isinstance(value, list):
            value = tuple(value)
        if (cls, key) in REMOVED_VALUES:
            value = REMOVED_VALUES[cls, key].get(value, value)
        kwargs[key] = value
    for (owner, key), value in ADDED_LATER.items():
        if cls is owner and key not in data:
            kwargs[key] = value
    return cls(**kwargs)


def _has_default(cls) -> bool:
    try:
        cls()
        return True
    except TypeError:
        return False


def train_cfg_from_dict(data: dict) -> TrainCfg:
    return _from_dict(TrainCfg, data)


# ---------------------------------------------------------------------------------------------------
# command-line overrides: --set env.reward_params.upright_epsilon=0.5
# ---------------------------------------------------------------------------------------------------


def _parse_like(text: str, current, path: str):
    """``text`` converted to the type of the field's current value."""
    if isinstance(current, bool):
        low = text.strip().lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"--set {path}: expected true or false, got {text!r}")
    if isinstance(current, Range):
        parts = [p for p in text.split(",") if p.strip()]
        if len(parts) != 2:
            raise ValueError(f"--set {path}: a range is written low,high, got {text!r}")
        return Range(float(parts[0]), float(parts[1]))
    if isinstance(current, tuple):
        items = [p.strip() for p in text.split(",") if p.strip()]
        kind = type(current[0]) if current else str
        return tuple(_parse_like(p, kind(), path) if kind is not str else p for p in items)
    try:
        if isinstance(current, int):
            return int(text)
        if isinstance(current, float):
            return float(text)
    except ValueError:
        raise ValueError(f"--set {path}: expected a {type(current).__name__}, got {text!r}") from None
    if isinstance(current, str):
        return text
    raise ValueError(f"--set {path}: fields of type {type(current).__name__} cannot be set from the command line")


def apply_override(cfg, assignment: str) -> None:
    """Set one config field from ``"dotted.path=value"`` (the value parsed as the field's type); the
    error for an unknown name lists the names that exist there."""
    if "=" not in assignment:
        raise ValueError(f"--set expects path=value (e.g. env.reward_params.upright_epsilon=0.5), got {assignment!r}")
    path, text = assignment.split("=", 1)
    names = path.strip().split(".")
    obj = cfg
    for depth, name in enumerate(names):
        if not dataclasses.is_dataclass(obj):
            raise ValueError(f"--set {path}: {'.'.join(names[:depth])} is not a config section")
        fields = [f.name for f in dataclasses.fields(obj)]
        if name not in fields:
            where = ".".join(names[:depth]) or "the top level"
            raise ValueError(f"--set {path}: no field {name!r} in {where}; its fields are {', '.join(fields)}")
        if depth == len(names) - 1:
            current = getattr(obj, name)
            if dataclasses.is_dataclass(current) and not isinstance(current, Range):
                raise ValueError(f"--set {path} names a section; set one of its fields "
                                 f"({', '.join(f.name for f in dataclasses.fields(current))})")
            hint = typing.get_type_hints(type(obj))[name]
            options = [a for a in typing.get_args(hint) if a is not type(None)]
            if text.strip().lower() == "none" and type(None) in typing.get_args(hint):
                setattr(obj, name, None)  # an optional field switched off (e.g. a mass range kept nominal)
            elif current is None:  # parse as the type the field holds when it is set
                kind = options[0] if options else str
                example = Range(0.0, 0.0) if kind is Range else kind()
                setattr(obj, name, _parse_like(text, example, path))
            else:
                setattr(obj, name, _parse_like(text, current, path))
        else:
            obj = getattr(obj, name)
