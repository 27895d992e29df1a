"""Training logs: a live progress bar, a CSV file, and TensorBoard when it is installed (lazy import)."""

from __future__ import annotations

import csv
import os
from pathlib import Path


class TrainLogger:
    """Writes one row per iteration to ``progress.csv`` (and TensorBoard scalars), and shows a tqdm bar
    with the headline figures. Only rank 0 of a multi-process run should own one."""

    HEADLINE = ("steps_per_s", "mean_reward", "success_rate", "recovery_time", "mean_level", "estimator_rmse_kg")

    def __init__(self, log_dir: str | os.PathLike, total: int, *, start: int = 0, tensorboard: bool = True,
                 progress: bool = True):
        self.dir = Path(log_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.csv_path = self.dir / "progress.csv"
        self._fields: list[str] | None = None
        if self.csv_path.exists():
            self._fields = self._truncate_csv(start)
        self.tb = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter  # needs the tensorboard package

                # a run resumed from an older checkpoint than its last logged iteration hides those
                # iterations' events (they are logged again by the resumed run)
                self.tb = SummaryWriter(log_dir=str(self.dir), purge_step=start + 1 if start > 0 else None)
            except Exception:  # tensorboard not installed: CSV only
                self.tb = None
        self.bar = None
        if progress:
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=start, desc="train", unit="it", dynamic_ncols=True)

    def _truncate_csv(self, start: int) -> list[str] | None:
        """Keep the header and the rows of iterations <= ``start`` (the iteration training resumes after):
        a run that stopped without saving, e.g. killed, logged iterations its last checkpoint lacks, and
        the resumed run logs them again. Returns the header (None for an empty file)."""
        with open(self.csv_path, newline="") as f:
            rows = list(csv.reader(f))
        if not rows:
            return None
        header, body = rows[0], rows[1:]
        col = header.index("iteration") if "iteration" in header else None
        keep = [r for r in body if col is None or not r or float(r[col]) <= start]
        if len(keep) != len(body):
            self._rewrite_csv([header, *keep])
        return header

    def _rewrite_csv(self, rows: list[list[str]]) -> None:
        """Replace progress.csv by ``rows`` (header first), atomically."""
        from .checkpoint import atomic_write

        atomic_write(self.csv_path, lambda f: csv.writer(f).writerows(rows), mode="w", newline="")

    def _widen_csv(self, new_fields: list[str]) -> None:
        """Append columns that a resumed run logs and its first run did not (e.g. a loss switched on by
        ``--set``); earlier rows get empty cells. Rewritten atomically."""
        with open(self.csv_path, newline="") as f:
            rows = list(csv.reader(f))
        self._fields = [*self._fields, *new_fields]
        self._rewrite_csv([self._fields, *(r + [""] * len(new_fields) for r in rows[1:])])

    def log(self, iteration: int, scalars: dict[str, float]) -> None:
        row = {"iteration": iteration, **scalars}
        if self._fields is None:
            self._fields = list(row.keys())
            with open(self.csv_path, "w", newline="") as f:
                csv.writer(f).writerow(self._fields)
        elif any(k not in self._fields for k in row):
            self._widen_csv([k for k in row if k not in self._fields])
        with open(self.csv_path, "a", newline="") as f:
            csv.writer(f).writerow([row.get(k, "") for k in self._fields])
        if self.tb is not None:
            for k, v in scalars.items():
                self.tb.add_scalar(k, v, iteration)
        if self.bar is not None:
            post = {k: f"{scalars[k]:.3g}" for k in self.HEADLINE if k in scalars}
            self.bar.set_postfix(post, refresh=False)
            self.bar.update(1)

    def close(self) -> None:
        if self.tb is not None:
            self.tb.flush()
            self.tb.close()
        if self.bar is not None:
            self.bar.close()
