"""The paper's Table III beside our evaluation (Markdown and PNG) and training curves from progress.csv."""

import csv
import json

import numpy as np
import pytest

from afr_newton.cli import main
from afr_newton.config import PAPER_TABLE_III, TERRAIN_TYPES
from afr_newton.evaluate import EvalResult, TerrainResult, level_table
from afr_newton.plots import (
    evaluation_charts,
    is_evaluation,
    level_chart,
    read_progress,
    success_chart,
    training_curves,
)


def _result():
    rows = [TerrainResult("slope", 10, 9, [1.0] * 9, 10, [0.9] * 9, [5, 5], [4, 5]),
            TerrainResult("flat", 10, 10, [0.8] * 10, 10, [0.95] * 10, [10], [10])]
    return EvalResult("go1", "afr", rows)


def test_table_iii_covers_every_training_terrain():
    assert tuple(PAPER_TABLE_III) == TERRAIN_TYPES
    assert PAPER_TABLE_III["dense_stones"].ppo_success == 0.52 and PAPER_TABLE_III["stairs"].afr_time == 2.6


def test_markdown_puts_the_paper_beside_ours():
    lines = _result().table().splitlines()
    slope = next(x for x in lines if x.startswith("| slope"))
    flat = next(x for x in lines if x.startswith("| flat"))
    assert slope.endswith("| 98% 1.2 s / 96% 1.2 s |") and flat.endswith("| - |")
    assert all(x.count("|") == lines[2].count("|") for x in lines[2:])


def test_level_table():
    lines = level_table(_result().to_json()).splitlines()
    assert lines[1] == "| terrain | 0 | 1 |"
    assert "| slope | 4/5 | 5/5 |" in lines and "| flat | 10/10 | - |" in lines
    one_level = EvalResult("go1", "afr", [TerrainResult("flat", 10, 10, [0.8] * 10, 10, [0.95] * 10, [10], [10])])
    assert level_table(one_level.to_json()) == ""


def _progress(path, n, reward):
    fields = ["iteration", "mean_reward", "reward/target_posture", "mean_level", "collection_s", "learning_s"]
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(fields)
        for i in range(n):
            w.writerow([i + 1, reward * i, "" if i == 0 else 0.1 * i, 0.0, 0.5, 0.25])


def test_read_progress(tmp_path):
    run = tmp_path / "go1_afr_all_s0"
    run.mkdir()
    _progress(run / "progress.csv", 4, 0.1)
    (run / "config.json").write_text('{"network": {"variant": "afr"}}')
    label, cols = read_progress(run)
    assert label == "go1_afr_all_s0 (afr)"
    np.testing.assert_allclose(cols["wall_min"], np.array([0.75, 1.5, 2.25, 3.0]) / 60.0)
    assert np.isnan(cols["reward/target_posture"][0]) and cols["mean_reward"][3] == pytest.approx(0.3)
    with pytest.raises(ValueError, match="no progress.csv there"):
        read_progress(tmp_path / "missing")
    (tmp_path / "empty.csv").write_text("iteration,mean_reward\n")
    with pytest.raises(ValueError, match="no iterations logged yet"):
        read_progress(tmp_path / "empty.csv")
    (tmp_path / "notes.md").write_text("# a heading\nsome text\n")
    with pytest.raises(ValueError, match="not a progress.csv"):
        read_progress(tmp_path / "notes.md")


def test_evaluations_are_told_from_runs(tmp_path):
    ev = tmp_path / "eval"
    ev.mkdir()
    (ev / "evaluation.json").write_text(json.dumps(_result().to_json()))
    run = tmp_path / "run"
    run.mkdir()
    _progress(run / "progress.csv", 2, 0.1)
    assert is_evaluation(ev) and is_evaluation(ev / "evaluation.json") and not is_evaluation(run)
    (tmp_path / "config.json").write_text('{"network": {}}')
    with pytest.raises(ValueError, match="no 'rows' in it"):
        evaluation_charts([tmp_path / "config.json"], tmp_path / "out")


def test_pngs(tmp_path):
    pytest.importorskip("matplotlib")
    assert success_chart(_result().to_json(), tmp_path / "success.png") == [tmp_path / "success.png"]
    _progress(tmp_path / "a.csv", 5, 0.1)
    _progress(tmp_path / "b.csv", 3, -0.1)
    paths = training_curves([tmp_path / "a.csv", tmp_path / "b.csv"], tmp_path / "plots")
    assert sorted(p.name for p in paths) == ["reward.png", "target_posture.png", "terrain_level.png"]
    assert level_chart(_result().to_json(), tmp_path / "levels.png") == [tmp_path / "levels.png"]
    one_level = EvalResult("go1", "afr", _result().rows[1:]).to_json()
    assert level_chart(one_level, tmp_path / "none.png") == [] and not (tmp_path / "none.png").exists()
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in paths + [tmp_path / "success.png",
                                                                           tmp_path / "levels.png"])


def test_plot_command(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    ev = tmp_path / "eval"
    ev.mkdir()
    (ev / "evaluation.json").write_text(json.dumps(_result().to_json()))
    _progress(tmp_path / "a.csv", 3, 0.1)
    assert main(["plot", str(tmp_path / "a.csv"), str(ev), "--out", str(tmp_path / "plots")]) == 0
    assert {p.name for p in (tmp_path / "plots").iterdir()} == {"reward.png", "target_posture.png",
                                                               "terrain_level.png", "success_eval.png",
                                                               "success_by_level_eval.png"}
    assert main(["plot", str(tmp_path / "missing"), "--out", str(tmp_path / "plots")]) == 2
    assert "no progress.csv there" in capsys.readouterr().err
