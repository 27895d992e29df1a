"""Left-right mirror maps of the actor's observation and of the action, for the symmetry loss.

A quadruped is symmetric about its sagittal (x-z) plane: mirror a state through that plane and the
mirrored robot faces the mirrored situation, so an ideal policy answers it with the mirrored action
(Mittal et al. 2024, "Symmetry Considerations for Learning Task Symmetric Robot Policies"; not in the
AFR paper). ``PPOCfg.symmetry_loss_coef`` adds to PPO's loss the mean squared gap between the policy's
mean action for the mirrored observation history and the mirror of its mean action for the original.

What the reflection y -> -y does to o_t (``kernels/observations.py``), in the policy order of
``afr_newton.robots`` (legs FR, FL, RR, RL analogues; each hip (x), thigh (y), calf (y)):

- base angular velocity, a pseudo-vector: (w_x, w_y, w_z) -> (-w_x, w_y, -w_z);
- projected gravity, a vector: (g_x, g_y, g_z) -> (g_x, -g_y, g_z);
- per joint (q - q_init, qd, a_{t-1}): right and left legs swap (FR <-> FL, RR <-> RL); the hip
  (abduction about x) angle changes sign, thigh and calf angles (about y) keep theirs.

Each map is a permutation plus a sign per entry, ``mirrored = x[..., perm] * sign``, and is its own
inverse. It is exact only where q_init is mirror-symmetric (checked when a map is built).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from afr_newton.robots import RobotSpec

#: Legs in policy order swap as (0 1)(2 3): front-right <-> front-left, rear-right <-> rear-left.
LEG_MIRROR: tuple[int, ...] = (1, 0, 3, 2)
#: Per leg joint (hip, thigh, calf): the hip's abduction angle about x changes sign under y -> -y.
JOINT_SIGN: tuple[float, ...] = (-1.0, 1.0, 1.0)
#: Base angular velocity (pseudo-vector) and projected gravity (vector) signs under y -> -y.
ANG_VEL_SIGN: tuple[float, ...] = (-1.0, 1.0, -1.0)
GRAVITY_SIGN: tuple[float, ...] = (1.0, -1.0, 1.0)


def joint_mirror(num_joints: int = 12) -> tuple[list[int], list[float]]:
    """(perm, sign) of the 12 per-joint entries in policy order."""
    per_leg = len(JOINT_SIGN)
    if num_joints != per_leg * len(LEG_MIRROR):
        raise ValueError(f"the mirror maps need 4 legs x 3 joints, got {num_joints} joints")
    perm = [LEG_MIRROR[j // per_leg] * per_leg + j % per_leg for j in range(num_joints)]
    sign = [JOINT_SIGN[j % per_leg] for j in range(num_joints)]
    return perm, sign


def observation_mirror(num_joints: int = 12) -> tuple[list[int], list[float]]:
    """(perm, sign) of o_t = [omega (3), g (3), q - q_init, qd, a_{t-1}] (42 for 12 joints)."""
    jp, js = joint_mirror(num_joints)
    perm, sign = [0, 1, 2, 3, 4, 5], list(ANG_VEL_SIGN) + list(GRAVITY_SIGN)
    for block in range(3):
        o = 6 + block * num_joints
        perm += [o + p for p in jp]
        sign += js
    return perm, sign


def check_symmetric_pose(spec: RobotSpec, pose: tuple[float, ...], what: str, *, tol: float = 1e-9) -> None:
    """Raise ValueError unless ``pose`` (policy order) is its own mirror image."""
    perm, sign = joint_mirror(len(pose))
    bad = [spec.joint_names[j] for j in range(len(pose)) if abs(pose[perm[j]] * sign[j] - pose[j]) > tol]
    if bad:
        raise ValueError(f"{spec.name}: {what} is not left-right symmetric at {', '.join(bad)}; the symmetry "
                         f"loss needs a symmetric pose (set ppo.symmetry_loss_coef=0)")


@dataclass
class Mirror:
    """The mirror maps of one robot as index and sign tensors on the learner's device."""

    obs_perm: torch.Tensor
    obs_sign: torch.Tensor
    action_perm: torch.Tensor
    action_sign: torch.Tensor
    num_obs: int

    @classmethod
    def for_robot(cls, spec: RobotSpec, device: torch.device | str = "cpu") -> Mirror:
        n = len(spec.joint_names)
        check_symmetric_pose(spec, spec.q_init, "q_init")  # o_t holds q - q_init: exact only then
        op, osg = observation_mirror(n)
        ap, asg = joint_mirror(n)

        def t(x, dtype):
            return torch.tensor(x, dtype=dtype, device=device)

        return cls(t(op, torch.long), t(osg, torch.float32), t(ap, torch.long), t(asg, torch.float32), len(op))

    def observations(self, obs: torch.Tensor) -> torch.Tensor:
        """Mirror (..., k * num_obs) stacked observations, frame by frame (a history or one o_t)."""
        if obs.shape[-1] % self.num_obs != 0:
            raise ValueError(f"observations of width {obs.shape[-1]} are not whole {self.num_obs}-frames")
        frames = obs.reshape(*obs.shape[:-1], -1, self.num_obs)
        return (frames.index_select(-1, self.obs_perm) * self.obs_sign).reshape(obs.shape)

    def actions(self, actions: torch.Tensor) -> torch.Tensor:
        """Mirror (..., num_actions) actions (joint-target offsets in policy order)."""
        return actions.index_select(-1, self.action_perm) * self.action_sign


__all__ = ["ANG_VEL_SIGN", "GRAVITY_SIGN", "JOINT_SIGN", "LEG_MIRROR", "Mirror", "check_symmetric_pose",
           "joint_mirror", "observation_mirror"]
