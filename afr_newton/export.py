"""Export a trained policy for deployment: TorchScript, ONNX, and a JSON deployment spec.

The exported network is the deterministic policy: observation normalisation (baked in) -> estimator
E_phi (afr, afr_raw) -> actor mean. Input ``obs_history`` (B, H * 42), output ``actions`` (B, 12) and, for
variants with an estimator, ``masses`` (B, 4) [kg]. ``policy.json`` says everything needed to run it in
another simulator: joints, poses, gains, limits, timing, and the observation layout.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import torch
from torch import nn

from .checkpoint import load_checkpoint, save_checkpoint
from .config import train_cfg_from_dict
from .kernels.observations import OBS_DIM
from .networks import ActorCritic
from .policies import EXPORT_CHECKPOINT, resolve_policy
from .robots import RobotSpec, get_robot
from .runner import mass_bounds


class DeployablePolicy(nn.Module):
    """obs_history (B, H*42) -> (actions (B, 12), masses (B, 4) [kg] or zeros for ``ppo``)."""

    def __init__(self, ac: ActorCritic):
        super().__init__()
        self.ac = ac

    def forward(self, obs_history: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        ac = self.ac
        history = ac.normalize_history(obs_history)
        obs_t = history[:, -ac.num_obs:]
        if ac.estimator is not None:
            m_hat, z_hat = ac.estimator(history)
            mean, _ = ac.actor(torch.cat((obs_t, m_hat, z_hat), dim=-1))
            masses = ac.denormalize_masses(m_hat)
        else:
            mean, _ = ac.actor(obs_t)
            masses = torch.zeros(obs_history.shape[0], ac.num_masses, dtype=obs_history.dtype,
                                 device=obs_history.device)
        return mean, masses


def load_policy(checkpoint, device="cpu") -> tuple[ActorCritic, object]:
    """(ActorCritic in eval mode, TrainCfg) from a POLICY (``policies.resolve_policy``: a checkpoint, a run
    folder, an export folder or a shipped policy's name), without building an env."""
    data = load_checkpoint(resolve_policy(checkpoint), map_location=device)
    cfg = train_cfg_from_dict(data["config"])
    spec = get_robot(cfg.env.robot)
    low, high = mass_bounds(cfg, spec.nominal_masses)
    ac = ActorCritic(cfg.network, num_obs=OBS_DIM, history=cfg.env.history_length, mass_low=low, mass_high=high,
                     normalize_mass_targets=cfg.ppo.normalize_mass_targets,
                     empirical_normalization=cfg.ppo.empirical_normalization)
    ac.load_state_dict(data["model"])
    return ac.to(device).eval(), cfg


def deployment_spec(cfg, spec: RobotSpec) -> dict:
    env = cfg.env
    s = env.obs_scales
    n = len(spec.joint_names)
    return {
        "format": "afr-newton-policy/1",
        "robot": spec.name,
        "variant": cfg.network.variant,
        "joint_names": list(spec.joint_names),
        "joint_order": "policy order: legs " + ", ".join(spec.leg_names) + " x (hip, thigh, calf)",
        "q_init": list(spec.q_init),
        "q_stand": list(spec.q_stand),
        # the policy's sense of each joint: joint angles and speeds are fed times it, actions applied times it
        "joint_sign": list(spec.joint_sign),
        "action": {
            "target": ("q_target = q + action_scale * joint_sign * action, q the joint angles measured at the policy "
                       "step" if env.action_reference == "current" else
                       f"q_target = {env.action_reference} + action_scale * joint_sign * action"),
            "reference": env.action_reference,
            "action_scale": env.action_scale,
            "pd": "tau = kp * (q_target - q) - kd * qd, clipped to +-effort_limit, at every sim step",
            "kp": list(spec.kp), "kd": list(spec.kd),
            "effort_limit": list(spec.effort_limit), "velocity_limit": list(spec.velocity_limit),
            "joint_lower": list(spec.joint_lower), "joint_upper": list(spec.joint_upper),
        },
        "timing": {"control_dt": env.policy_dt, "sim_dt": env.sim_dt, "decimation": env.decimation},
        "observation": {
            "size": OBS_DIM,
            "layout": [
                {"name": "base_angular_velocity", "size": 3, "frame": "base", "unit": "rad/s", "scale": s.ang_vel},
                {"name": "projected_gravity", "size": 3, "frame": "base", "unit": "unit vector of (0, 0, -1) world",
                 "scale": s.gravity},
                {"name": "joint_position_minus_q_init", "size": n, "unit": "rad, times joint_sign",
                 "scale": s.dof_pos},
                {"name": "joint_velocity", "size": n, "unit": "rad/s, times joint_sign", "scale": s.dof_vel},
                {"name": "last_action", "size": n, "unit": "raw policy output a_{t-1}", "scale": s.action},
            ],
            "normalisation": "baked into the exported network; feed the scaled observation above",
        },
        "history": {
            "length": env.history_length,
            "input": f"obs_history (B, {env.history_length} * {OBS_DIM}), frames concatenated",
            "frame_order": "oldest first; the last 42 entries are the current observation o_t",
            "at_reset": "all frames are the first observation of the episode (last_action = 0)",
        },
        "outputs": {"actions": "(B, 12) raw actions a_t",
                    "masses": "(B, 4) estimated trunk(+payload), hip, thigh, calf masses [kg] (zeros for ppo)"},
        "nominal_height": spec.nominal_height,
        "episode": {"length_steps": env.episode_length, "success_hold_steps": env.success.hold_steps},
    }


def export_policy(checkpoint, out_dir, *, onnx: bool = True) -> list[Path]:
    """Write ``policy.pt`` (TorchScript), ``policy.onnx`` (needs the onnx extra), ``policy.json`` and the
    weights-only ``checkpoint.pt`` that makes the folder a POLICY for every command (``policies.py``)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ac, cfg = load_policy(checkpoint)
    spec = get_robot(cfg.env.robot, kp=cfg.env.kp, kd=cfg.env.kd)
    policy = DeployablePolicy(ac).eval()
    example = torch.zeros(1, cfg.env.history_length * OBS_DIM)
    paths = []
    with torch.no_grad():
        scripted = torch.jit.trace(policy, example, check_trace=False)
    ts_path = out / "policy.pt"
    scripted.save(str(ts_path))
    paths.append(ts_path)
    if onnx:
        onnx_path = out / "policy.onnx"
        torch.onnx.export(
            policy, (example,), str(onnx_path), input_names=["obs_history"], output_names=["actions", "masses"],
            dynamic_axes={"obs_history": {0: "batch"}, "actions": {0: "batch"}, "masses": {0: "batch"}},
            opset_version=17, dynamo=False,
        )
        paths.append(onnx_path)
    ckpt_path = save_checkpoint(out / EXPORT_CHECKPOINT, {"config": dataclasses.asdict(cfg), "model": ac.state_dict()})
    paths.append(ckpt_path)
    spec_path = out / "policy.json"
    doc = deployment_spec(cfg, spec)
    doc["config"] = dataclasses.asdict(cfg)
    spec_path.write_text(json.dumps(doc, indent=2, default=str))
    paths.append(spec_path)
    return paths
