"""The POLICY argument of every command that runs a policy (evaluate, view, export, ...): one resolver.

A POLICY is a checkpoint file (``model_<it>.pt``), a run folder (its latest checkpoint), an export folder
(``afr-newton export``'s output: ``policy.json`` beside the weights-only ``checkpoint.pt``), or the name of
a policy shipped under ``assets/policies/`` (e.g. ``go1_flat``).
"""

from __future__ import annotations

from pathlib import Path

from .checkpoint import latest_checkpoint

POLICY_DIR: Path = Path(__file__).resolve().parents[1] / "assets" / "policies"
"""Where the shipped policies live (``<repo>/assets/policies/<name>/``, each an export folder)."""

EXPORT_CHECKPOINT = "checkpoint.pt"  # the weights-only checkpoint inside an export folder


def shipped_policies() -> list[str]:
    """Names of the policies under ``assets/policies``."""
    if not POLICY_DIR.is_dir():
        return []
    return sorted(p.name for p in POLICY_DIR.iterdir() if (p / EXPORT_CHECKPOINT).is_file())


def resolve_policy(policy: str | Path) -> Path:
    """The checkpoint file a POLICY argument names; a ValueError that says what it accepts otherwise."""
    p = Path(policy)
    if p.is_file():
        return p
    if p.is_dir():
        if (p / EXPORT_CHECKPOINT).is_file():
            return p / EXPORT_CHECKPOINT
        latest = latest_checkpoint(p)
        if latest is not None:
            return latest
        raise ValueError(f"POLICY {str(policy)!r} is a folder without model_*.pt or {EXPORT_CHECKPOINT}; "
                         "give a run folder, an export folder or a checkpoint file")
    if p.name == str(policy) and (POLICY_DIR / p.name / EXPORT_CHECKPOINT).is_file():
        return POLICY_DIR / p.name / EXPORT_CHECKPOINT
    names = ", ".join(shipped_policies()) or "none installed"
    raise ValueError(f"POLICY {str(policy)!r} not found: give a model_*.pt, a run folder, an export folder or a "
                     f"shipped policy name ({names})")
