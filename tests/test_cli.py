"""The command line as a user runs it: terrain export, train + resume, evaluate, bad input."""

import csv
import importlib.util
import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from afr_newton import cli
from afr_newton.cli import COMPILING, main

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


def test_train_resume_evaluate(tmp_path, capsys, monkeypatch):
    args = ["train", "--device", "cpu", "--terrain", "flat", "--num-envs", "4", "--steps-per-env", "4",
            "--save-interval", "1", "--log-dir", str(tmp_path), "--run-name", "r", "--no-progress"]
    with monkeypatch.context() as m:
        m.setattr(cli, "kernel_cache_cold", lambda device: True)  # as on a machine's first run
        assert main(args + ["--iterations", "2", "--set", "env.reward_params.upright_epsilon=0.3"]) == 0
    run = tmp_path / "r"
    out = capsys.readouterr().out
    assert out.startswith(COMPILING + "\n")
    # where the checkpoint is and what to run next, with the real paths
    assert f"checkpoint: {run / 'model_2.pt'}\n" in out
    for command in (f"afr-newton evaluate {run / 'model_2.pt'} --terrain flat",
                    f"afr-newton view {run / 'model_2.pt'} --terrain flat",
                    f"afr-newton export {run / 'model_2.pt'} --out {run / 'exported'}",
                    f"afr-newton train --resume {run} --iterations 4"):
        assert command in out
    assert (f"tensorboard --logdir {run}" in out) == any(run.glob("events.out.tfevents.*"))
    assert (run / "model_2.pt").exists() and (run / "config.json").exists()
    # a checkpoint gets the permissions of every other file the run writes (0644 under umask 022)
    assert stat.S_IMODE((run / "model_2.pt").stat().st_mode) == stat.S_IMODE((run / "config.json").stat().st_mode)
    assert json.loads((run / "config.json").read_text())["env"]["reward_params"]["upright_epsilon"] == 0.3
    assert cli.kernel_cache_cold("cpu") is False  # the kernels that run compiled are in Warp's cache now
    assert main(["train", "--resume", str(run), "--iterations", "3", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "resumed from" in out and (run / "model_3.pt").exists() and COMPILING not in out
    rows = list(csv.DictReader(open(run / "progress.csv")))
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3]
    # a finished run resumed as it is: nothing to do, and the command that trains it further
    assert main(["train", "--resume", str(run), "--no-progress"]) == 0
    assert (f"{run} is complete (3 iterations): nothing to train. To train it further, give --iterations the "
            f"new total: afr-newton train --resume {run} --iterations 6") in capsys.readouterr().out
    assert main(["train", "--resume", str(run), "--iterations", "2", "--no-progress"]) == 0
    assert "has trained 3 iterations, past --iterations 2" in capsys.readouterr().out
    assert len(list(csv.DictReader(open(run / "progress.csv")))) == 3 and not (run / "model_4.pt").exists()
    # resumed with other worlds (or terrain): the weights and optimizer go on, the worlds start afresh
    tuned = tmp_path / "tuned"
    tuned.mkdir()
    (tuned / "model_3.pt").write_bytes((run / "model_3.pt").read_bytes())
    assert main(["train", "--resume", str(tuned / "model_3.pt"), "--iterations", "4", "--no-progress",
                 "--set", "env.num_envs=2", "--save-interval", "7"]) == 0
    assert "at iteration 3 (weights and optimizer only" in capsys.readouterr().out
    assert json.loads((tuned / "config.json").read_text())["save_interval"] == 7  # flags a resumed run reads
    assert (tuned / "model_4.pt").exists()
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
    if importlib.util.find_spec("matplotlib") is not None:
        assert (out / "success.png").stat().st_size > 0
        assert main(["plot", str(run), "--out", str(tmp_path / "plots")]) == 0
        assert {p.name for p in (tmp_path / "plots").iterdir()} == {"reward.png", "target_posture.png",
                                                                   "terrain_level.png"}
    # the viser viewer, bound to localhost, recording its playback
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    rec = tmp_path / "play.viser"
    assert main(["view", str(run / "model_3.pt"), "--terrain", "flat", "--num-envs", "2", "--steps", "3", "--fast",
                 "--device", "cpu", "--port", str(port), "--record", str(rec)]) == 0
    out = capsys.readouterr().out
    assert f"viewer on http://127.0.0.1:{port}" in out and "showed 3 steps" in out and rec.stat().st_size > 1000


def test_init_starts_a_new_run_from_a_policys_weights(tmp_path, capsys):
    import torch

    from afr_newton.checkpoint import load_checkpoint
    from afr_newton.policies import resolve_policy

    args = ["train", "--device", "cpu", "--terrain", "flat", "--num-envs", "2", "--steps-per-env", "2",
            "--log-dir", str(tmp_path), "--no-progress", "--init", "go1_afr"]
    assert main(args + ["--iterations", "0", "--run-name", "ft"]) == 0
    assert "weights from" in capsys.readouterr().out
    start, policy = load_checkpoint(tmp_path / "ft" / "model_0.pt"), load_checkpoint(resolve_policy("go1_afr"))
    assert start["iteration"] == 0 and start["model"].keys() == policy["model"].keys()
    assert all(torch.equal(start["model"][k], policy["model"][k]) for k in policy["model"])
    # one PPO update later the actor has moved a little from the policy (not from a fresh random network)
    assert main(args + ["--iterations", "1", "--run-name", "ft1"]) == 0
    moved = load_checkpoint(tmp_path / "ft1" / "model_1.pt")["model"]
    actor = [k for k in policy["model"] if k.startswith("actor.")]
    delta = max(float((moved[k] - policy["model"][k]).abs().max()) for k in actor)
    assert 0.0 < delta < 0.05, delta
    capsys.readouterr()
    # another variant's network or input scaling, or --init with --resume: one-line errors that say what to do
    assert main(args + ["--iterations", "0", "--run-name", "p", "--variant", "ppo"]) == 2
    assert "network.variant 'afr' (checkpoint) vs 'ppo'" in capsys.readouterr().err
    assert main(args + ["--iterations", "0", "--run-name", "n", "--set", "ppo.empirical_normalization=false"]) == 2
    assert "--set ppo.empirical_normalization=True" in capsys.readouterr().err
    assert not (tmp_path / "p").exists() and not (tmp_path / "n").exists()
    assert main(["train", "--init", "go1_afr", "--resume", str(tmp_path / "ft")]) == 2
    assert "give one" in capsys.readouterr().err


def test_bad_input_is_a_clear_error(tmp_path, capsys):
    assert main(["train", "--device", "cpu", "--robot", "rover", "--num-envs", "2", "--iterations", "1",
                 "--log-dir", str(tmp_path), "--no-progress"]) == 2
    assert "rover" in capsys.readouterr().err
    assert main(["train", "--device", "cpu", "--num-envs", "2", "--iterations", "1", "--log-dir", str(tmp_path),
                 "--no-progress", "--set", "env.reward_params.epsilon=0.5"]) == 2
    assert "upright_epsilon" in capsys.readouterr().err  # the error lists the fields that exist
    # a new-run flag with --resume says how to change it there, before any checkpoint is read
    assert main(["train", "--resume", str(tmp_path / "nope"), "--terrain", "slope"]) == 2
    assert "--terrain sets up a new run and is not read with --resume: change it with --set env.terrain.types=" \
        in capsys.readouterr().err
    assert main(["evaluate", str(tmp_path / "nope.pt"), "--device", "cpu"]) == 2
    assert "not found" in capsys.readouterr().err


def test_arguments_are_checked_before_the_run_exists_check(tmp_path, capsys):
    """A bad argument is reported as itself even where the run name is taken (checked last, as it only
    matters when everything else would run)."""
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "model_5.pt").write_bytes(b"")
    args = ["train", "--device", "cpu", "--num-envs", "2", "--iterations", "1", "--log-dir", str(tmp_path),
            "--run-name", "r", "--no-progress"]
    for extra, expected in ((["--set", "ppo.no_such_field=1"], "no field 'no_such_field'"),
                            (["--num-envs", "0"], "num_envs must be a positive integer, got 0"),
                            (["--robot", "rover"], "unknown robot 'rover'"),
                            (["--terrain", "lava"], "unknown terrain type 'lava'")):
        assert main(args + extra) == 2
        err = capsys.readouterr().err
        assert expected in err and "already holds a run" not in err and len(err.strip().splitlines()) == 1
    assert main(args) == 2
    assert "already holds a run (model_5.pt)" in capsys.readouterr().err
    # view checks the checkpoint before it says where the viewer is
    assert main(["view", str(tmp_path / "nope.pt"), "--device", "cpu"]) == 2
    captured = capsys.readouterr()
    assert "not found" in captured.err and "viewer on" not in captured.out


@pytest.mark.skipif(__import__("warp").is_cuda_available(), reason="needs a machine without CUDA")
def test_cuda_requested_without_a_gpu_is_a_clear_error(tmp_path, capsys):
    assert main(["train", "--device", "cuda", "--num-envs", "2", "--iterations", "1", "--log-dir", str(tmp_path),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "--device cuda: this machine has no CUDA GPU" in err and "use --device cpu" in err


def test_next_steps_name_tensorboard_only_with_event_files(tmp_path):
    from afr_newton.config import TrainCfg

    cfg = TrainCfg()
    cfg.iterations = 20
    ckpt = tmp_path / "model_20.pt"
    lines = cli.next_steps(tmp_path, ckpt, cfg, 20)
    assert lines[:3] == [f"run folder: {tmp_path}", f"checkpoint: {ckpt}", "next:"]
    assert not any("tensorboard" in line for line in lines)
    assert any(f"--resume {tmp_path} --iterations 40" in line for line in lines)
    (tmp_path / "events.out.tfevents.1.host.1.0").write_bytes(b"")
    assert any(f"tensorboard --logdir {tmp_path}" in line for line in cli.next_steps(tmp_path, ckpt, cfg, 20))
    # stopped early (Ctrl-C): resuming without --iterations goes on to the configured total
    assert any(line.strip().startswith(f"afr-newton train --resume {tmp_path}  ")
               for line in cli.next_steps(tmp_path, ckpt, cfg, 7))


def test_kernel_cache_cold_in_an_empty_cache(tmp_path, monkeypatch):
    import warp as wp

    monkeypatch.setattr(wp.config, "kernel_cache_dir", str(tmp_path))
    assert cli.kernel_cache_cold("cpu") is True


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
