"""Checkpoints: atomic writes, a format version, the config inside, and weights-only loading.

A checkpoint is a dict of tensors and builtins only, so ``torch.load(weights_only=True)`` reads it
(no arbitrary pickle). Writing goes to a temporary file in the same folder, is flushed to disk and then
renamed over the target, so a crash never leaves a half-written checkpoint.
"""

from __future__ import annotations

import os
import stat
import tempfile
from pathlib import Path

import torch

FORMAT = "afr-newton-checkpoint"
VERSION = 1


class CheckpointError(RuntimeError):
    """A checkpoint that is missing, corrupt, or from an incompatible version/config."""


def atomic_write(path: str | os.PathLike, write, *, mode: str = "wb", newline: str | None = None) -> Path:
    """``write(f)`` into a temporary file in ``path``'s folder, flushed to disk and renamed over ``path``:
    a crash leaves the old file or the new one, never half of one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode, newline=newline) as f:
            os.fchmod(f.fileno(), _new_file_mode(path))  # mkstemp makes it 0600
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def _new_file_mode(path: Path) -> int:
    """The permissions ``open(path, "w")`` would leave: those of the file it replaces, else 0666 less the
    umask (0644 under the usual 022)."""
    try:
        return stat.S_IMODE(path.stat().st_mode)
    except FileNotFoundError:
        umask = os.umask(0o022)  # the only portable way to read it is to set it
        os.umask(umask)
        return 0o666 & ~umask


def save_checkpoint(path: str | os.PathLike, payload: dict) -> Path:
    data = {"format": FORMAT, "version": VERSION, **payload}
    return atomic_write(path, lambda f: torch.save(data, f))


def load_checkpoint(path: str | os.PathLike, map_location="cpu") -> dict:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist; pass the path of a model_*.pt written by "
                              "'afr-newton train'")
    try:
        data = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:
        raise CheckpointError(
            f"checkpoint {path} could not be read ({type(exc).__name__}: {exc}); it is corrupt or not an "
            "afr-newton checkpoint. Use an earlier model_*.pt from the same run folder."
        ) from exc
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not an afr-newton checkpoint (no '{FORMAT}' header)")
    if data.get("version") != VERSION:
        raise CheckpointError(
            f"{path} has checkpoint format version {data.get('version')}, this afr-newton reads version {VERSION}; "
            "retrain, or load it with the afr-newton release that wrote it"
        )
    return data


def latest_checkpoint(run_dir: str | os.PathLike) -> Path | None:
    """The model_<iteration>.pt with the highest iteration in ``run_dir``, or None."""
    run_dir = Path(run_dir)
    best, best_it = None, -1
    for p in run_dir.glob("model_*.pt"):
        try:
            it = int(p.stem.split("_", 1)[1])
        except ValueError:
            continue
        if it > best_it:
            best, best_it = p, it
    return best
