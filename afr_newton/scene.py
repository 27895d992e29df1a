"""The only place that calls Newton's builder: robot + terrain -> Model, solver, collision pipeline.

N copies of the robot are replicated as separate worlds (world i holds robot i) over a shared ground
plane at z = 0 (world -1). The terrain grid's boxes are collision primitives, in one of two forms
(``TerrainCfg.collision``):
- "global": one static shape per box in world -1, shared by every world;
- "per_world": every world owns ``zone_slots`` static box shapes that the env fills with copies of the
  boxes near its robot (``terrain.zones``); Newton's broad phase then sorts tens of shapes per world
  instead of every box of the grid.
Newton's ``CollisionPipeline`` makes the contacts and ``SolverMuJoCo`` (MuJoCo Warp) integrates them.

Index bookkeeping (all derived from the model, checked at build time):
- world w's bodies are ``w * bodies_per_world + b``, its shapes ``first_robot_shape + w * shapes_per_world + s``
  (robot shapes s < robot_shapes, then the zone slots s = robot_shapes + k);
- its generalized coordinates start at ``w * coord_stride`` (7 base + joints), velocities at ``w * dof_stride``;
- ``policy_to_coord[j]`` / ``policy_to_dof[j]`` map the policy's joint j (RobotSpec order) to the
  offsets inside one world.
"""

from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass

import newton
import numpy as np
import warp as wp

from .config import EnvCfg
from .kernels.contacts import ROLE_LEG, ROLE_TRUNK
from .robots import RobotSpec, get_robot, shared_joint_range
from .terrain import TerrainGrid
from .terrain.zones import CollisionZones, build_collision_zones

TERRAIN_FRICTION = 0.01  # below DomainRandomization.friction's range; see build_scene
PARKED_Z = -10.0  # m: where an unused zone slot waits, under the ground plane and out of every robot's reach
PARKED_HALF = 0.01  # m: its half extent
GROUP_OF = {"base": 0, "hip": 1, "thigh": 2, "calf": 3}


@dataclass
class Scene:
    model: newton.Model
    solver: newton.solvers.SolverMuJoCo
    pipeline: newton.CollisionPipeline
    contacts: newton.Contacts
    observables: object
    terrain: TerrainGrid
    terrain_mesh: wp.Mesh | None
    num_worlds: int
    bodies_per_world: int
    shapes_per_world: int  # stride of a world's shapes: robot_shapes + zone_slots
    robot_shapes: int
    zone_slots: int  # 0 with global terrain shapes
    zones: CollisionZones | None
    robot_reach: float
    first_robot_shape: int
    coord_stride: int
    dof_stride: int
    policy_to_coord: np.ndarray
    policy_to_dof: np.ndarray
    body_group: np.ndarray  # per local body: 0 trunk, 1 hip, 2 thigh, 3 calf, -1 other
    shape_role: np.ndarray  # per model shape: 0..3 foot, 4 trunk, 5 hip / thigh / calf, -1 other or terrain
    foot_bodies: np.ndarray  # (4,) local body index of each foot (sphere centre at its origin), leg order
    foot_radius: float  # [m] radius of the foot spheres
    rigid_contact_max: int


def _find_joint(builder: newton.ModelBuilder, name: str) -> int:
    for i, label in enumerate(builder.joint_label):
        if label == name or label.endswith("/" + name):
            return i
    raise ValueError(f"joint {name!r} not found in the robot model; its joints are {builder.joint_label}")


def _find_body(builder: newton.ModelBuilder, name: str) -> int:
    for i, label in enumerate(builder.body_label):
        if label == name or label.endswith("/" + name):
            return i
    raise ValueError(f"body {name!r} not found in the robot model; its bodies are {builder.body_label}")


def build_robot(spec: RobotSpec, joint_range=None) -> tuple[newton.ModelBuilder, dict]:
    """One robot as a Newton builder, with our joint settings: effort control (no built-in drives; the
    PD loop is ours), the registry's armature, no self collisions; ``joint_range`` ((lower, upper) per policy
    joint [rad]) in place of the URDF's limits where given."""
    robot = newton.ModelBuilder()
    newton.solvers.SolverMuJoCo.register_custom_attributes(robot)
    robot.add_urdf(
        str(spec.urdf),
        floating=True,
        enable_self_collisions=False,
        collapse_fixed_joints=False,
        ignore_inertial_definitions=False,
    )
    info: dict = {}
    coords, dofs = [], []
    for j, name in enumerate(spec.joint_names):
        ji = _find_joint(robot, name)
        coords.append(robot.joint_q_start[ji])
        d = robot.joint_qd_start[ji]
        dofs.append(d)
        robot.joint_armature[d] = spec.armature[j]
        robot.joint_target_ke[d] = 0.0
        robot.joint_target_kd[d] = 0.0
        robot.joint_target_mode[d] = int(newton.JointTargetMode.NONE)
        robot.joint_effort_limit[d] = spec.effort_limit[j]
        if joint_range is not None:
            robot.joint_limit_lower[d], robot.joint_limit_upper[d] = joint_range[0][j], joint_range[1][j]
    info["policy_to_coord"] = np.asarray(coords, dtype=np.int32)
    info["policy_to_dof"] = np.asarray(dofs, dtype=np.int32)
    group = -np.ones(robot.body_count, dtype=np.int32)
    for gname, bodies in spec.link_groups.items():
        for b in bodies:
            group[_find_body(robot, b)] = GROUP_OF[gname]
    info["body_group"] = group
    role = -np.ones(robot.shape_count, dtype=np.int32)
    foot_ids = [_find_body(robot, f) for f in spec.foot_bodies]
    base_id = _find_body(robot, spec.base_body)
    for s in range(robot.shape_count):
        b = robot.shape_body[s]
        if b in foot_ids:
            role[s] = foot_ids.index(b)
        elif b == base_id:
            role[s] = int(ROLE_TRUNK)
        elif group[b] >= GROUP_OF["hip"]:  # a hip, thigh or calf of spec.link_groups
            role[s] = int(ROLE_LEG)
    info["shape_role"] = role
    info["foot_bodies"] = np.asarray(foot_ids, dtype=np.int32)
    radii = [float(robot.shape_scale[s][0]) for s in range(robot.shape_count) if 0 <= role[s] < 4]
    info["foot_radius"] = max(radii) if radii else 0.0
    return robot, info


def robot_reach(builder: newton.ModelBuilder) -> float:
    """An upper bound [m] on how far any collision shape of the robot in ``builder`` reaches from its
    root body's origin, in any joint configuration: the joint offsets along each body's chain, plus the
    shape's offset and bounding radius."""
    reach = np.zeros(builder.body_count)
    done = np.zeros(builder.body_count, dtype=bool)
    for j in range(len(builder.joint_parent)):  # Newton orders joints parent before child
        parent, child = builder.joint_parent[j], builder.joint_child[j]
        base = reach[parent] if parent >= 0 else 0.0
        # the root joint's parent frame is the base position itself (joint_q[0:3]); its child offset counts
        offset = float(np.linalg.norm(np.asarray(builder.joint_X_c[j])[:3]))
        if parent >= 0:
            offset += float(np.linalg.norm(np.asarray(builder.joint_X_p[j])[:3]))
        reach[child] = base + offset
        done[child] = True
    if not done.all():
        raise RuntimeError("robot_reach: some bodies have no joint; the robot model is not a tree")
    out = 0.0
    for s in range(builder.shape_count):
        b = builder.shape_body[s]
        if b < 0:
            continue
        local = float(np.linalg.norm(np.asarray(builder.shape_transform[s])[:3]))
        out = max(out, reach[b] + local + float(builder.shape_collision_radius[s]))
    return out


def build_scene(cfg: EnvCfg, spec: RobotSpec, terrain: TerrainGrid, device: str) -> Scene:
    if cfg.randomization.friction.low <= TERRAIN_FRICTION:
        raise ValueError(f"DomainRandomization.friction must stay above the terrain's {TERRAIN_FRICTION} "
                         "(MuJoCo takes the larger friction of two geoms)")
    shared = (None if cfg.joint_range_robot is None else
              shared_joint_range(spec, get_robot(cfg.joint_range_robot)))
    robot, info = build_robot(spec, shared)
    robot_shapes = robot.shape_count
    reach = robot_reach(robot)
    tc = cfg.terrain
    # MuJoCo combines the friction of two geoms by their maximum: a terrain friction below every
    # randomized robot friction lets the robot's decide alone (not 0: MuJoCo warns that friction under
    # 1e-5 may cause NaN).
    ground_cfg = newton.ModelBuilder.ShapeConfig(mu=TERRAIN_FRICTION)
    boxes = terrain.boxes
    zones = None
    if tc.collision == "per_world" and len(boxes.centers) > 0:
        zones = build_collision_zones(boxes, terrain.extent, cell_size=tc.collision_cell_size,
                                      radius=reach + tc.collision_margin)
        # the zone slots: static boxes of this world, parked out of reach until the env fills them
        slot_cfg = newton.ModelBuilder.ShapeConfig(mu=TERRAIN_FRICTION, is_visible=False)
        for _ in range(zones.slots):
            robot.add_shape_box(body=-1, xform=wp.transform(wp.vec3(0.0, 0.0, PARKED_Z), wp.quat_identity()),
                                hx=PARKED_HALF, hy=PARKED_HALF, hz=PARKED_HALF, cfg=slot_cfg)
    n = cfg.num_envs
    builder = newton.ModelBuilder()
    newton.solvers.SolverMuJoCo.register_custom_attributes(builder)
    builder.replicate(robot, n, spacing=(0.0, 0.0, 0.0))
    builder.add_ground_plane(cfg=ground_cfg)
    if zones is None:  # the boxes as static shapes shared by every world
        for k in range(len(boxes.centers)):
            c = boxes.centers[k]
            q = boxes.quats[k]
            h = boxes.half_extents[k]
            builder.add_shape_box(
                body=-1,
                xform=wp.transform(wp.vec3(*map(float, c)), wp.quat(*map(float, q))),
                hx=float(h[0]), hy=float(h[1]), hz=float(h[2]),
                cfg=ground_cfg,
            )
    model = builder.finalize(device=device)

    bodies_per_world = robot.body_count
    shapes_per_world = robot.shape_count  # robot shapes + zone slots
    coord_stride = robot.joint_coord_count
    dof_stride = robot.joint_dof_count
    # replicate() lays worlds out contiguously: check it, every index in the kernels relies on it.
    body_world = model.body_world.numpy()
    shape_world = model.shape_world.numpy()
    if not (np.all(body_world[: n * bodies_per_world].reshape(n, -1) == np.arange(n)[:, None])
            and np.all(shape_world[: n * shapes_per_world].reshape(n, -1) == np.arange(n)[:, None])
            and np.all(shape_world[n * shapes_per_world:] == -1)
            and model.joint_coord_count == n * coord_stride and model.joint_dof_count == n * dof_stride):
        raise RuntimeError("unexpected Newton world layout; afr_newton's index bookkeeping needs updating")

    shape_role = -np.ones(model.shape_count, dtype=np.int32)
    role = np.concatenate([info["shape_role"], -np.ones(shapes_per_world - robot_shapes, dtype=np.int32)])
    shape_role[: n * shapes_per_world] = np.tile(role, n)

    rigid_contact_max = cfg.contacts.per_world * n
    pipeline = newton.CollisionPipeline(
        model,
        rigid_contact_max=rigid_contact_max,
        broad_phase="sap",
        soft_contact_max=0,
        # the worst-case default (all pairs of a world, the global terrain boxes included) is billions
        shape_pairs_max=cfg.contacts.pairs_per_world * n,
    )
    contacts = pipeline.contacts()
    s = cfg.solver
    with contextlib.redirect_stdout(io.StringIO()):
        solver = newton.solvers.SolverMuJoCo(
            model,
            use_mujoco_contacts=False,
            solver=s.solver,
            integrator=s.integrator,
            cone=s.cone,
            iterations=s.iterations,
            ls_iterations=s.ls_iterations,
            nconmax=cfg.contacts.per_world,
            njmax=4 * cfg.contacts.per_world + 4 * dof_stride,
        )
    # RL runs few solver iterations on purpose: do not print a warning whenever they are used up (the
    # env counts those steps instead).
    import mujoco_warp

    solver.mjw_model.opt.warn_overflow = int(solver.mjw_model.opt.warn_overflow) & ~int(
        mujoco_warp.OverflowType.ITERATIONS | mujoco_warp.OverflowType.LS_ITERATIONS)
    kinds = {solver.ObservableKind.CONTACT_F, solver.ObservableKind.OVERFLOW}
    observables = solver.observables(kinds, contacts=contacts)

    terrain_mesh = None
    if len(boxes.centers) > 0:
        tm = terrain.mesh()
        terrain_mesh = wp.Mesh(
            points=wp.array(np.asarray(tm.vertices, dtype=np.float32), dtype=wp.vec3, device=device),
            indices=wp.array(np.asarray(tm.faces, dtype=np.int32).ravel(), dtype=wp.int32, device=device),
        )
    return Scene(
        model=model, solver=solver, pipeline=pipeline, contacts=contacts, observables=observables,
        terrain=terrain, terrain_mesh=terrain_mesh, num_worlds=n,
        bodies_per_world=bodies_per_world, shapes_per_world=shapes_per_world, robot_shapes=robot_shapes,
        zone_slots=zones.slots if zones is not None else 0, zones=zones, robot_reach=reach, first_robot_shape=0,
        coord_stride=coord_stride, dof_stride=dof_stride,
        policy_to_coord=info["policy_to_coord"], policy_to_dof=info["policy_to_dof"],
        body_group=info["body_group"], shape_role=shape_role, rigid_contact_max=rigid_contact_max,
        foot_bodies=info["foot_bodies"], foot_radius=info["foot_radius"],
    )
