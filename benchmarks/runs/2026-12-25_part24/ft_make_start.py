"""A resumable model_1500.pt from a weights-only export checkpoint: its weights, a fresh optimizer, 64 CPU worlds on
dense stones and beams. Usage: python ft_make_start.py assets/policies/go1_afr/checkpoint.pt OUT.pt [OUT.pt ...]"""

import dataclasses
import sys

from afr_newton import quiet_warp

quiet_warp()

from afr_newton.checkpoint import load_checkpoint  # noqa: E402
from afr_newton.config import train_cfg_from_dict  # noqa: E402
from afr_newton.env import FallRecoveryEnv  # noqa: E402
from afr_newton.runner import OnPolicyRunner  # noqa: E402

src, outs = sys.argv[1], sys.argv[2:]
data = load_checkpoint(src)
cfg = train_cfg_from_dict(data["config"])
cfg.env.num_envs, cfg.env.device = 64, "cpu"
cfg.env.terrain = dataclasses.replace(cfg.env.terrain, types=("dense_stones", "beams"))
runner = OnPolicyRunner(FallRecoveryEnv(cfg.env), cfg, None)
runner.ac.load_state_dict(data["model"])
runner.iteration = 1500
for out in outs:
    runner.save(out)
