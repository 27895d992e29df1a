"""benchmarks/ab.py: arms x seeds as CLI runs, resumed where they stopped, and the table of their evaluations."""

import argparse
import importlib.util
import json
import sys
from pathlib import Path

import pytest

from afr_newton.config import PAPER_TABLE_III

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("ab", ROOT / "benchmarks" / "ab.py")
ab = importlib.util.module_from_spec(_spec)
sys.modules["ab"] = ab  # dataclasses look their module up there
_spec.loader.exec_module(ab)


def test_parse_arm():
    assert ab.parse_arm("defaults") == ("defaults", [])
    assert ab.parse_arm("x:ppo.entropy_coef=0; env.num_envs=8") == ("x", ["ppo.entropy_coef=0", "env.num_envs=8"])
    for bad in ("", "a=b", "a/b:ppo.entropy_coef=0"):
        with pytest.raises(SystemExit, match="--arm"):
            ab.parse_arm(bad)


def test_train_command_resumes_a_run_with_checkpoints(tmp_path):
    args = argparse.Namespace(device="cpu", num_envs=8, terrain="flat", variant="afr", init=None)
    job = ab.Job("dec", ["ppo.noise_correlation_decay=100"], 1, tmp_path / "dec_s1", 20)
    new = ab.train_command(args, job)
    assert new[new.index("--seed") + 1] == "1" and new[new.index("--set") + 1] == "ppo.noise_correlation_decay=100"
    assert new[new.index("--run-name") + 1] == "dec_s1" and "--resume" not in new and "--init" not in new
    tuned = ab.train_command(argparse.Namespace(**{**vars(args), "init": "go1_afr"}), job)
    assert tuned[tuned.index("--init") + 1] == "go1_afr"  # a fine-tune A/B: every new run from one policy
    job.run_dir.mkdir()
    (job.run_dir / "model_10.pt").write_bytes(b"")
    again = ab.train_command(args, job)
    assert again[again.index("--resume") + 1] == str(job.run_dir) and again[again.index("--iterations") + 1] == "20"
    assert "--set" not in again  # the run's own config.json holds the arm's settings


def _evaluation(rows):
    return {"rows": [{"terrain": t, "episodes": n, "successes": k,
                      "recovery_time_s": {"mean": rt, "std": 0.0}, "stance_height_fraction": sh}
                     for t, n, k, rt, sh in rows]}


def test_summary_and_table():
    evaluations = {
        "a": {0: _evaluation([("slope", 10, 9, 1.0, 1.0), ("beams", 10, 0, None, None)]),
              1: _evaluation([("slope", 10, 10, 2.0, 0.9), ("beams", 10, 5, 1.0, 0.8)])},
        "b": {0: _evaluation([("slope", 10, 1, 3.0, 0.7), ("beams", 10, 2, 1.0, 0.9)])},
    }
    s = ab.summarize(evaluations)
    assert s["a"]["pooled"] == {"slope": [19, 20], "beams": [5, 20]}
    assert s["a"]["seeds"][1]["recovery_time_s"] == pytest.approx((10 * 2.0 + 5 * 1.0) / 15)
    lines = ab.table(s, PAPER_TABLE_III).splitlines()
    assert lines[0] == "| arm | seed | slope | beams | all | recovery time [s] | stance height |"
    assert "| a | 0 | 90 | 0 | 45 | 1.00 | 1.00 |" in lines
    assert "| **a** | pooled | 95 (76-99) | 25 (11-47) | 60 (45-74) | | |" in lines
    assert not any(line.startswith("| **b**") for line in lines)  # one seed: no pooled row
    assert "| paper PPO | | 96 | 44 | | | |" in lines


def test_ab_runs_trains_evaluates_and_keeps_what_is_done(tmp_path, capsys):
    """Two arms at once through the real CLI on the CPU and one that fails; the second call finds the two done."""
    argv = ["--arm", "a:env.episode_length=40", "--arm", "b:env.episode_length=40;ppo.entropy_coef=0",
            "--arm", "bad:ppo.no_such_field=1", "--seeds", "0", "--jobs", "2", "--num-envs", "2",
            "--iterations", "1", "--episodes", "1", "--terrain", "flat", "--out", str(tmp_path)]
    assert ab.main(argv) == 1
    for run in ("a_s0", "b_s0"):
        assert (tmp_path / run / "model_1.pt").exists()
        assert json.loads((tmp_path / run / "eval_1" / "evaluation.json").read_text())["rows"][0]["episodes"] == 1
    data = json.loads((tmp_path / "ab.json").read_text())
    assert [r["status"] for r in data["runs"]] == ["done", "done", "failed"]
    assert data["arms"]["b"] == ["env.episode_length=40", "ppo.entropy_coef=0"]
    md = (tmp_path / "ab.md").read_text()
    assert "| b | `env.episode_length=40`; `ppo.entropy_coef=0` |" in md
    assert "not finished: bad_s0 (training exited with 2; see logs/bad_s0.log)" in md
    assert "no_such_field" in (tmp_path / "logs" / "bad_s0.log").read_text()
    capsys.readouterr()
    assert ab.main(argv) == 1
    assert [len(r["commands"]) for r in json.loads((tmp_path / "ab.json").read_text())["runs"]] == [0, 0, 1]


def test_a_run_that_stops_early_or_is_stopped_is_not_evaluated(tmp_path, monkeypatch):
    """A train that exits 0 without its last checkpoint (stopped by a signal, checkpoint saved) is reported as
    stopped, not evaluated; a job that a stop request reaches before it starts runs nothing."""
    import threading

    monkeypatch.setattr(ab, "CLI", [sys.executable, "-c", "pass"])  # exits 0 and writes nothing
    args = argparse.Namespace(device="cpu", num_envs=2, terrain="flat", variant="afr", episodes=1, init=None)
    job = ab.Job("a", [], 0, tmp_path / "a_s0", 20)
    job.run_dir.mkdir()
    (job.run_dir / "progress.csv").write_text("iteration,episodes\n6,1\n7,2\n")
    (tmp_path / "logs").mkdir()
    ab.run_job(args, job, tmp_path / "logs", threading.Event())
    assert job.status == "failed" and job.error == "training stopped at iteration 7; run again to go on"
    assert [c[3] for c in job.commands] == ["train"]
    stopped = threading.Event()
    stopped.set()
    job2 = ab.Job("b", [], 0, tmp_path / "b_s0", 20)
    ab.run_job(args, job2, tmp_path / "logs", stopped)
    assert job2.status == "failed" and job2.error == "stopped before training" and job2.commands == []
