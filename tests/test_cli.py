"""The command line as a user runs it: terrain export, train + resume, evaluate, bad input."""

import csv
import json
import os
import stat
import subprocess
import sys
from pathlib import Path

from afr_newton.cli import main

ROOT = Path(__file__).resolve().parents[1]


def test_terrain_export(tmp_path):
    assert main(["terrain", "--out", str(tmp_path), "--terrain", "stairs,air_beams", "--levels", "2",
                 "--formats", "obj,ply,usda"]) == 0
    for name in ("terrain.obj", "terrain.ply", "terrain.usda", "overview.png"):
        assert (tmp_path / name).stat().st_size > 100
    import trimesh
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(tmp_path / "terrain.usda"))
    usd = UsdGeom.Mesh(stage.GetPrimAtPath("/Terrain"))
    obj = trimesh.load(tmp_path / "terrain.obj", process=False)
    assert len(usd.GetFaceVertexCountsAttr().Get()) == len(obj.faces)


def test_train_resume_evaluate(tmp_path, capsys):
    args = ["train", "--device", "cpu", "--terrain", "flat", "--num-envs", "4", "--steps-per-env", "4",
            "--save-interval", "1", "--log-dir", str(tmp_path), "--run-name", "r", "--no-progress"]
    assert main(args + ["--iterations", "2", "--set", "env.reward_params.upright_epsilon=0.3"]) == 0
    run = tmp_path / "r"
    assert (run / "model_2.pt").exists() and (run / "config.json").exists()
    assert json.loads((run / "config.json").read_text())["env"]["reward_params"]["upright_epsilon"] == 0.3
    assert main(["train", "--resume", str(run), "--iterations", "3", "--no-progress"]) == 0
    assert "resumed from" in capsys.readouterr().out and (run / "model_3.pt").exists()
    rows = list(csv.DictReader(open(run / "progress.csv")))
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3]
    # a new run under the same name would overwrite it: refused, with the command that continues it
    assert main(args + ["--iterations", "2"]) == 2
    assert "--resume" in capsys.readouterr().err and (run / "model_3.pt").exists()
    assert len(list(csv.DictReader(open(run / "progress.csv")))) == 3
    assert {"success_rate", "recovery_time", "mean_level", "estimator_rmse_kg",
            "reward/target_posture"} <= rows[0].keys()
    out = tmp_path / "eval"
    assert main(["evaluate", str(run / "model_3.pt"), "--terrain", "flat", "--episodes", "2", "--device", "cpu",
                 "--out", str(out)]) == 0
    result = json.loads((out / "evaluation.json").read_text())
    assert result["rows"][0]["terrain"] == "flat" and result["rows"][0]["episodes"] == 2
    assert 0.0 <= result["rows"][0]["upright_rate"] <= 1.0 and "ended upright" in (out / "evaluation.md").read_text()
    assert (out / "torques.csv").exists()
    # the viser viewer, bound to localhost, recording its playback
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    rec = tmp_path / "play.viser"
    assert main(["view", str(run / "model_3.pt"), "--terrain", "flat", "--num-envs", "2", "--steps", "3", "--fast",
                 "--device", "cpu", "--port", str(port), "--record", str(rec)]) == 0
    assert "showed 3 steps" in capsys.readouterr().out and rec.stat().st_size > 1000


def test_bad_input_is_a_clear_error(tmp_path, capsys):
    assert main(["train", "--device", "cpu", "--robot", "rover", "--num-envs", "2", "--iterations", "1",
                 "--log-dir", str(tmp_path), "--no-progress"]) == 2
    assert "rover" in capsys.readouterr().err
    assert main(["train", "--device", "cpu", "--num-envs", "2", "--iterations", "1", "--log-dir", str(tmp_path),
                 "--no-progress", "--set", "env.reward_params.epsilon=0.5"]) == 2
    assert "upright_epsilon" in capsys.readouterr().err  # the error lists the fields that exist
    assert main(["evaluate", str(tmp_path / "nope.pt"), "--device", "cpu"]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_warp_starts_without_the_no_cuda_driver_warning(capfd):
    from afr_newton import NO_CUDA_DRIVER, without_native_line

    def noisy_init():
        os.write(2, b"Warp CUDA warning: Could not find or load the NVIDIA CUDA driver. GPU execution will not "
                    b"be available.\n")
        os.write(2, b"Warp CUDA error: some other problem\n")
        return 7

    assert without_native_line(noisy_init, NO_CUDA_DRIVER) == 7
    err = capfd.readouterr().err
    assert "some other problem" in err and NO_CUDA_DRIVER not in err
    # and Warp itself, started in a fresh interpreter as the CLI starts it
    run = subprocess.run([sys.executable, "-c", "import afr_newton, warp; afr_newton.quiet_warp(); "
                          "print(warp.get_device())"], capture_output=True, text=True, cwd=ROOT, check=True,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert NO_CUDA_DRIVER not in run.stderr and run.stdout.strip() in ("cpu", "cuda:0")


def test_checkpoint_mode_follows_the_umask(tmp_path):
    import torch

    from afr_newton.checkpoint import save_checkpoint

    old = os.umask(0o022)
    try:
        save_checkpoint(tmp_path / "a.pt", {"x": torch.zeros(1)})
        assert stat.S_IMODE((tmp_path / "a.pt").stat().st_mode) == 0o644
        os.umask(0o077)
        save_checkpoint(tmp_path / "b.pt", {"x": torch.zeros(1)})
        assert stat.S_IMODE((tmp_path / "b.pt").stat().st_mode) == 0o600
        os.chmod(tmp_path / "a.pt", 0o640)  # a file replaced keeps its permissions, as open(path, "w") does
        save_checkpoint(tmp_path / "a.pt", {"x": torch.ones(1)})
        assert stat.S_IMODE((tmp_path / "a.pt").stat().st_mode) == 0o640
    finally:
        os.umask(old)
