"""The POLICY argument: a checkpoint file, a run folder, an export folder or a shipped policy's name."""

import pytest

from afr_newton import policies


def test_each_kind_of_policy_resolves_to_its_checkpoint(tmp_path, monkeypatch):
    run = tmp_path / "run"
    run.mkdir()
    for it in (2, 10, 9):
        (run / f"model_{it}.pt").write_bytes(b"")
    assert policies.resolve_policy(run) == run / "model_10.pt"  # the latest, by iteration
    assert policies.resolve_policy(run / "model_2.pt") == run / "model_2.pt"
    export = tmp_path / "exported"
    export.mkdir()
    (export / "policy.json").write_text("{}")
    (export / policies.EXPORT_CHECKPOINT).write_bytes(b"")
    assert policies.resolve_policy(str(export)) == export / policies.EXPORT_CHECKPOINT
    shipped = tmp_path / "assets_policies"
    (shipped / "go1_test").mkdir(parents=True)
    (shipped / "go1_test" / policies.EXPORT_CHECKPOINT).write_bytes(b"")
    monkeypatch.setattr(policies, "POLICY_DIR", shipped)
    monkeypatch.chdir(tmp_path)
    assert policies.shipped_policies() == ["go1_test"]
    assert policies.resolve_policy("go1_test") == shipped / "go1_test" / policies.EXPORT_CHECKPOINT


def test_a_policy_that_is_none_of_them_says_what_is_accepted(tmp_path, monkeypatch):
    monkeypatch.setattr(policies, "POLICY_DIR", tmp_path / "none")
    with pytest.raises(ValueError, match="model_\\*.pt, a run folder, an export folder or a shipped policy name"):
        policies.resolve_policy(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="without model_\\*.pt"):
        policies.resolve_policy(tmp_path / "empty")


def test_the_shipped_go1_flat_stands_a_go1_up_from_supine():
    """assets/policies/go1_flat (98 % of 64 supine starts in benchmarks/RESULTS.md): at least 12 of 16 evaluation
    episodes on flat ground succeed under the success rule (fewer has probability ~1e-5 at 98 %)."""
    from afr_newton.evaluate import evaluate_checkpoint

    assert "go1_flat" in policies.shipped_policies()
    row = evaluate_checkpoint("go1_flat", terrains=("flat",), episodes=16, device="cpu").rows[0]
    assert row.successes >= 12 and all(0.0 < t < 7.0 for t in row.recovery_times)


def test_the_shipped_go1_afr_stands_a_go1_up_on_a_slope():
    """assets/policies/go1_afr (the full-grid GPU policy: 94 % of 200 supine starts on slope, benchmarks/RESULTS.md
    part 24): at least 11 of 16 CPU evaluation episodes on slope succeed (fewer has probability ~3e-3 at 90 %)."""
    from afr_newton.evaluate import evaluate_checkpoint

    assert "go1_afr" in policies.shipped_policies()
    row = evaluate_checkpoint("go1_afr", terrains=("slope",), episodes=16, device="cpu").rows[0]
    assert row.successes >= 11 and all(0.0 < t < 7.0 for t in row.recovery_times)


def test_the_shipped_go1_flat_table2_stands_an_aliengo_up():
    """assets/policies/go1_flat_table2 (a Go1 policy trained under Table II's masses; 73 % of 64 supine Aliengo starts
    on flat ground, benchmarks/RESULTS.md part 34) transfers zero-shot: at least 5 of 16 evaluation episodes succeed
    on an Aliengo (fewer has probability ~1e-2 at 52 %)."""
    from afr_newton.evaluate import evaluate_checkpoint

    row = evaluate_checkpoint("go1_flat_table2", terrains=("flat",), episodes=16, robot="aliengo", device="cpu").rows[0]
    assert row.successes >= 5 and all(0.0 < t < 7.0 for t in row.recovery_times)
