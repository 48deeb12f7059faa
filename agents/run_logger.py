"""The run's logger: every scalar to ``metrics.csv`` (long format: frames, metric, value) and to
TensorBoard. Implements the part of TorchRL's logger interface the Trainer calls."""

from __future__ import annotations

import csv
import shutil
from pathlib import Path


class RunLogger:
    def __init__(self, run_dir: str | Path, fresh: bool = True):
        """``fresh``: a new run, whose logs replace any left in ``run_dir`` by a run killed before
        its first checkpoint; otherwise (a resumed run) the logs are continued."""
        self.dir = Path(run_dir)
        self.csv_path = self.dir / "metrics.csv"
        if fresh:
            shutil.rmtree(self.dir / "tensorboard", ignore_errors=True)
        new = fresh or not self.csv_path.exists()
        self._file = self.csv_path.open("w" if new else "a", newline="")
        self._csv = csv.writer(self._file)
        if new:
            self._csv.writerow(["frames", "metric", "value"])
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:  # tensorboard is in the [train] extra; CSV alone still works
            self._tb = None
        else:
            self._tb = SummaryWriter(str(self.dir / "tensorboard"))

    def log_scalar(self, name: str, value, step: int | None = None) -> None:
        value = float(value)
        self._csv.writerow([int(step or 0), name, f"{value:.6g}"])
        self._file.flush()
        if self._tb is not None:
            self._tb.add_scalar(name, value, global_step=step)

    def log_hparams(self, cfg) -> None:  # the resolved config is saved as config.json instead
        pass

    def truncate_after(self, frames: int) -> None:
        """Drop rows logged after ``frames`` (a run killed after its last checkpoint)."""
        self._file.close()
        with self.csv_path.open(newline="") as f:
            rows = list(csv.reader(f))
        keep = [rows[0]] + [r for r in rows[1:] if int(r[0]) <= frames]
        tmp = self.csv_path.with_suffix(".csv.tmp")
        with tmp.open("w", newline="") as f:
            csv.writer(f).writerows(keep)
        tmp.replace(self.csv_path)
        self._file = self.csv_path.open("a", newline="")
        self._csv = csv.writer(self._file)

    def close(self) -> None:
        self._file.close()
        if self._tb is not None:
            self._tb.close()
