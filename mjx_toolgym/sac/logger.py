"""Metrics to JSONL and TensorBoard event files, one row per epoch."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


class MetricsLogger:
    """Appends `metrics.jsonl` and writes TensorBoard scalars under `run_dir/tb`.

    On resume, rows after `start_epoch` (written after the checkpoint that is resumed) are
    dropped, so the curve continues exactly where the restored state left it.
    """

    def __init__(self, run_dir: Path, resume: bool, start_epoch: int):
        from tensorboardX import SummaryWriter

        self.path = Path(run_dir) / "metrics.jsonl"
        if resume and self.path.exists():
            kept = [
                line
                for line in self.path.read_text().splitlines()
                if line.strip() and json.loads(line)["epoch"] <= start_epoch
            ]
            self.path.write_text("".join(line + "\n" for line in kept))
        self._file = self.path.open("a")
        self._writer = SummaryWriter(str(Path(run_dir) / "tb"), purge_step=start_epoch + 1)

    def log(self, epoch: int, metrics: dict[str, Any]) -> None:
        """Writes one epoch's metrics."""
        row = {"epoch": epoch, **metrics}
        self._file.write(json.dumps(row) + "\n")
        self._file.flush()
        step = int(metrics.get("env_steps", epoch))
        for name, value in metrics.items():
            self._writer.add_scalar(name, value, step)

    def close(self) -> None:
        self._file.close()
        self._writer.close()
