"""Robot registry: the four quadrupeds the project can simulate, as ``RobotSpec`` records.

``get_robot("go1")`` returns everything the environment needs that a URDF cannot carry (policy joint order,
PD gains, armature, the folded fall-recovery posture, the stand pose, nominal height and masses) plus the
joint limits read from the same description the URDF is generated from (``afr_newton.urdf``).

Policy joint order (``RobotSpec.joint_names``): legs front-right, front-left, rear-right, rear-left, each
leg hip (abduction, x) -> thigh (y) -> calf/knee (y):

- Go1, Aliengo: FR, FL, RR, RL x hip, thigh, calf: the Unitree SDK order. (Isaac Gym sorts DOFs by name,
  FL, FR, RL, RR; a checkpoint trained in that order needs its 12 columns permuted leg by leg.)
- ANYmal B: RF, LF, RH, LH x HAA, HFE, KFE.
- Spot: fr, fl, hr, hl x hx, hy, kn.

So a Go1 policy maps onto the other robots leg by leg and joint by joint. Newton's importer orders the
joints in URDF (depth-first) order, which is the vendors' leg order; map by name, never by position.

No Newton import here: this module is plain Python + numpy.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from afr_newton import urdf as _urdf

ROBOTS: tuple[str, ...] = ("go1", "aliengo", "anymal_b", "spot")
"""Names accepted by ``get_robot``."""


@dataclass(frozen=True)
class RobotSpec:
    """One robot. Per-joint tuples have 12 entries in POLICY ORDER (``joint_names``); per-leg tuples have 4
    entries in leg order (``leg_names``).

    Attributes:
        name: registry name.
        urdf: absolute path of the URDF in ``assets/robots``.
        joint_names: the 12 revolute joints, policy order (module docstring).
        leg_names: the 4 leg prefixes, policy order.
        base_body: name of the floating base link.
        foot_bodies: foot links (fixed to the calves; sphere colliders), leg order.
        link_groups: "base", "hip", "thigh", "calf" -> body names (leg order), the links whose masses the
            domain randomization and the mass estimator address.
        q_init: folded start posture [rad] (supine starts; with ``action_reference="q_init"`` the action's offset).
        q_stand: published stand pose [rad] (the target-posture reward).
        kp: PD stiffness [N m / rad]. kd: PD damping [N m s / rad].
        effort_limit [N m], velocity_limit [rad/s], joint_lower / joint_upper [rad]: the URDF's.
        armature: reflected rotor inertia added to each joint [kg m^2] (URDF cannot carry it).
        nominal_height: trunk-frame height [m] when standing in q_stand on flat ground, all four foot spheres
            touching z = 0 (``stance``: FK of the model, trunk pitched as needed, no roll).
        nominal_masses: (trunk, one hip, one thigh, one calf) link masses of the model [kg].
        total_mass: sum of all link masses of the model [kg].
        joint_sign: +1 or -1 per joint, the policy's sense of each joint against the robot's: o_t's joint
            angles and speeds and the action are multiplied by it, so that a leg whose knee bends the other
            way (ANYmal B's hind legs) reads and moves as a Go1 leg does (zero-shot transfer).
    """

    name: str
    urdf: Path
    joint_names: tuple[str, ...]
    leg_names: tuple[str, ...]
    base_body: str
    foot_bodies: tuple[str, ...]
    link_groups: dict[str, tuple[str, ...]] = field(hash=False)
    q_init: tuple[float, ...]
    q_stand: tuple[float, ...]
    kp: tuple[float, ...]
    kd: tuple[float, ...]
    effort_limit: tuple[float, ...]
    velocity_limit: tuple[float, ...]
    joint_lower: tuple[float, ...]
    joint_upper: tuple[float, ...]
    armature: tuple[float, ...]
    nominal_height: float
    nominal_masses: tuple[float, float, float, float]
    total_mass: float
    joint_sign: tuple[float, ...]


# ---------------------------------------------------------------------------------------------------
# Per-robot control figures (what the URDF does not carry)
# ---------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Control:
    policy_legs: tuple[str, ...]  # leg prefixes, FR, FL, RR, RL analogues
    q_init: dict[str, tuple[float, float, float]]  # per leg: hip, thigh, calf [rad]
    q_stand: dict[str, tuple[float, float, float]]
    kp: float
    kd: float
    armature: tuple[float, float, float]  # hip, thigh, calf [kg m^2]
    nominal_height: float  # [m], checked against stance() by the tests
    # per leg: hip, thigh, calf sign of the policy's frame (RobotSpec.joint_sign); None: all +1
    joint_sign: dict[str, tuple[float, float, float]] | None = None


def _per_leg(front: tuple[float, float, float], rear: tuple[float, float, float], *, legs: tuple[str, ...],
             hip_sign: dict[str, float] | None = None) -> dict[str, tuple[float, float, float]]:
    """Per-leg triples from a front and a rear triple; ``hip_sign`` flips the hip angle per leg (splay)."""
    out = {}
    for i, leg in enumerate(legs):
        h, t, c = front if i < 2 else rear
        out[leg] = ((hip_sign or {}).get(leg, 1.0) * h, t, c)
    return out


# Folded start posture. Go1 (the paper's robot): hip 0, thigh 1.2, calf -2.6 rad: the leg folded with the
# knee behind the hip and the foot back under the hip (knee angle 2.6 of the calf's 2.818 rad range), so a
# supine robot rolls on its trunk, not its legs. q_init sits inside the 0.95 soft limits of the config's
# Position Limits term, and +-0.3 rad reset noise is clipped to the hard limits. The other robots use the
# same posture in Unitree-equivalent angles: thigh line 1.2 rad behind the vertical, foot line
# 1.4 rad in front of it (i.e. knee -2.6), corrected for their link offsets:
#   Aliengo: same kinematics as Go1 -> (0, 1.2, -2.6).
#   ANYmal B: no thigh offset; the foot sits atan(0.1 / 0.298) = 0.324 rad ahead of the shank joint line
#     (front legs; behind for hind legs) -> front (0, 1.2, -2.276), hind mirrored (0, -1.2, 2.276).
#   Spot: the knee sits atan(0.025 / 0.3205) = 0.078 rad ahead of the hip-y vertical -> (0, 1.278, -2.678).
_FOLD = (0.0, 1.2, -2.6)

_CONTROL: dict[str, _Control] = {
    "go1": _Control(
        policy_legs=("FR", "FL", "RR", "RL"),
        q_init=_per_leg(_FOLD, _FOLD, legs=("FR", "FL", "RR", "RL")),
        # Published stand pose: hip L +0.1 / R -0.1 (splayed out), thigh 0.8 front / 1.0 rear, calf -1.5.
        q_stand=_per_leg((0.1, 0.8, -1.5), (0.1, 1.0, -1.5), legs=("FR", "FL", "RR", "RL"),
                         hip_sign={"FR": -1.0, "RR": -1.0}),
        # Kp 30 / Kd 0.8: the HKU legged_gym fork (the paper's authors are at HKU).
        kp=30.0, kd=0.8,
        # Reflected rotor inertia: ~0.0040 (gear 6) and ~0.0091 (gear 9) kg m^2 (robots.md).
        armature=(0.004, 0.004, 0.0091),
        nominal_height=0.3181,
    ),
    "aliengo": _Control(
        policy_legs=("FR", "FL", "RR", "RL"),
        q_init=_per_leg(_FOLD, _FOLD, legs=("FR", "FL", "RR", "RL")),
        # The stand pose the figures give (0 / 0.8 / -1.5 rad, FK ~0.39 m).
        q_stand=_per_leg((0.0, 0.8, -1.5), (0.0, 0.8, -1.5), legs=("FR", "FL", "RR", "RL")),
        # Of the two published sets (Kp 25 / Kd 2, Kp 25 / Kd 0.5) we take Kd 0.5: it gives the thigh a
        # damping ratio (~0.25) near Go1's with Kp 30 / Kd 0.8 (~0.4); Kd 2 would be about critical.
        kp=25.0, kd=0.5,
        # No published armature. Estimate: Go1's figures scaled by the rotor-mass ratio (0.146 / 0.089 for
        # hip and thigh, 0.132 / 0.089 for the calf), i.e. assuming Go1's rotor radius and gear ratios.
        armature=(0.0066, 0.0066, 0.0135),
        nominal_height=0.3919,
    ),
    "anymal_b": _Control(
        policy_legs=("RF", "LF", "RH", "LH"),
        q_init=_per_leg((0.0, 1.2, -2.276), (0.0, -1.2, 2.276), legs=("RF", "LF", "RH", "LH")),
        # Published stand pose: HAA 0; HFE +0.4 front / -0.4 hind; KFE -0.8 front / +0.8 hind.
        q_stand=_per_leg((0.0, 0.4, -0.8), (0.0, -0.4, 0.8), legs=("RF", "LF", "RH", "LH")),
        # Kp 80 / Kd 2: legged_gym's ANYmal set (same code base as the Go1 gains).
        kp=80.0, kd=2.0,
        armature=(0.0, 0.0, 0.0),  # no published figure
        nominal_height=0.4968,
        # Hind legs bend the other way (knee forward): HFE and KFE mirrored, so their q_init and q_stand
        # read as the front legs' in the policy's frame.
        joint_sign=_per_leg((1.0, 1.0, 1.0), (1.0, -1.0, -1.0), legs=("RF", "LF", "RH", "LH")),
    ),
    "spot": _Control(
        policy_legs=("fr", "fl", "hr", "hl"),
        q_init=_per_leg((0.0, 1.278, -2.678), (0.0, 1.278, -2.678), legs=("fr", "fl", "hr", "hl")),
        # Published stand pose: hx L +0.1 / R -0.1; hy 0.9 front / 1.1 hind; kn -1.5.
        q_stand=_per_leg((0.1, 0.9, -1.5), (0.1, 1.1, -1.5), legs=("fr", "fl", "hr", "hl"),
                         hip_sign={"fr": -1.0, "hr": -1.0}),
        # Kp 60 / Kd 1.5: Isaac Lab's Spot set (the only one published).
        kp=60.0, kd=1.5,
        armature=(0.0, 0.0, 0.0),  # no published figure
        nominal_height=0.5119,
    ),
}


# ---------------------------------------------------------------------------------------------------
# Registry
# ---------------------------------------------------------------------------------------------------


def _build(name: str) -> RobotSpec:
    desc = _urdf.description(name)
    ctl = _CONTROL[name]
    legs = [desc.leg(p) for p in ctl.policy_legs]
    joints = [j for leg in legs for j in leg.joints]

    def per_joint(values: dict[str, tuple[float, float, float]]) -> tuple[float, ...]:
        return tuple(float(v) for p in ctl.policy_legs for v in values[p])

    return RobotSpec(
        name=name,
        urdf=_urdf.urdf_path(name),
        joint_names=tuple(j.name for j in joints),
        leg_names=ctl.policy_legs,
        base_body=desc.trunk.name,
        foot_bodies=tuple(leg.foot.name for leg in legs),
        link_groups={
            "base": (desc.trunk.name,),
            "hip": tuple(leg.hip.name for leg in legs),
            "thigh": tuple(leg.thigh.name for leg in legs),
            "calf": tuple(leg.calf.name for leg in legs),
        },
        q_init=per_joint(ctl.q_init),
        q_stand=per_joint(ctl.q_stand),
        kp=(ctl.kp,) * 12,
        kd=(ctl.kd,) * 12,
        effort_limit=tuple(j.effort for j in joints),
        velocity_limit=tuple(j.velocity for j in joints),
        joint_lower=tuple(j.lower for j in joints),
        joint_upper=tuple(j.upper for j in joints),
        armature=ctl.armature * 4,
        nominal_height=ctl.nominal_height,
        nominal_masses=(desc.trunk.mass, legs[0].hip.mass, legs[0].thigh.mass, legs[0].calf.mass),
        total_mass=round(desc.total_mass, 6),
        joint_sign=per_joint(ctl.joint_sign) if ctl.joint_sign else (1.0,) * len(joints),
    )


_SPECS: dict[str, RobotSpec] = {name: _build(name) for name in ROBOTS}


def get_robot(name: str, *, kp: float | None = None, kd: float | None = None) -> RobotSpec:
    """The spec of robot ``name`` (case-insensitive; ``-`` and ``_`` are interchangeable), with every joint's PD
    stiffness ``kp`` [N m / rad] and damping ``kd`` [N m s / rad] in place of the robot's where given.

    Raises:
        ValueError: for an unknown name; the message lists ``ROBOTS``.
    """
    key = str(name).strip().lower().replace("-", "_")
    if key not in _SPECS:
        raise ValueError(f"unknown robot {name!r}; known robots: {', '.join(ROBOTS)}")
    spec = _SPECS[key]
    gains = {}
    for what, value in (("kp", kp), ("kd", kd)):
        if value is not None:
            if not value > 0.0:
                raise ValueError(f"{what} must be > 0, got {value}; leave it unset to keep {spec.name}'s own gains")
            gains[what] = (float(value),) * len(spec.joint_names)
    # A fresh dict each call, so a caller editing link_groups cannot change the registry.
    return dataclasses.replace(spec, link_groups={k: tuple(v) for k, v in spec.link_groups.items()}, **gains)


def stance(spec: RobotSpec, q: tuple[float, ...] | None = None) -> tuple[float, float]:
    """Trunk height [m] and pitch [rad] (about +y, positive = nose down) of ``spec`` standing in joint pose
    ``q`` (policy order; default ``q_stand``) on flat ground with all four foot spheres touching z = 0.

    Computed by forward kinematics of the model description (the figures), not by a simulator."""
    q = spec.q_stand if q is None else q
    if len(q) != len(spec.joint_names):
        raise ValueError(f"{spec.name}: expected {len(spec.joint_names)} joint angles, got {len(q)}")
    return _urdf.stance(_urdf.description(spec.name), dict(zip(spec.joint_names, q, strict=True)))


def compute_nominal_height(name: str) -> float:
    """``nominal_height`` [m] of robot ``name`` recomputed from the kinematic figures (see ``stance``)."""
    return stance(get_robot(name))[0]


def stand_pitch(name: str) -> float:
    """Trunk pitch [rad] of robot ``name`` standing in ``q_stand`` with all four feet down (nose up < 0)."""
    return stance(get_robot(name))[1]


def shared_joint_range(spec: RobotSpec, source: RobotSpec) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``spec``'s joint ranges cut to ``source``'s, joint by joint in the policy's frame (``joint_sign``), in
    ``spec``'s own frame [rad]: the joint limits under which a policy trained on ``source`` meets the stops it
    learned against."""
    lo, hi = [], []
    for k in range(len(spec.joint_names)):
        s, t = spec.joint_sign[k], source.joint_sign[k]
        src = sorted((s * t * source.joint_lower[k], s * t * source.joint_upper[k]))  # source's range, spec's frame
        a, b = max(spec.joint_lower[k], src[0]), min(spec.joint_upper[k], src[1])
        if a > b:
            raise ValueError(f"{spec.name} joint {spec.joint_names[k]}: its range and {source.name}'s do not overlap")
        lo.append(a)
        hi.append(b)
    return tuple(lo), tuple(hi)


def soft_limits(spec: RobotSpec, fraction: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Joint limits shrunk about their middle to ``fraction`` of the range [rad] (legged_gym's soft limits)."""
    if not (0.0 < fraction <= 1.0):
        raise ValueError(f"fraction must be in (0, 1], got {fraction}")
    lo, hi = [], []
    for a, b in zip(spec.joint_lower, spec.joint_upper, strict=True):
        mid, half = 0.5 * (a + b), 0.5 * (b - a) * fraction
        lo.append(mid - half)
        hi.append(mid + half)
    return tuple(lo), tuple(hi)


__all__ = ["ROBOTS", "RobotSpec", "compute_nominal_height", "get_robot", "soft_limits", "shared_joint_range",
           "stance", "stand_pitch"]
