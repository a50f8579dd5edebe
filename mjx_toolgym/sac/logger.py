"""Metrics to JSONL and TensorBoard event files, one row per epoch."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any


class MetricsLogger:
    """Appends `metrics.jsonl` and writes TensorBoard scalars under `run_dir/tb`.

    On resume, rows after `start_epoch` (written after the checkpoint that is resumed) are
    dropped, so the curve continues exactly where the restored state left it; TensorBoard
    hides its events past the last row kept (its scalars are indexed by env steps).
    """

    def __init__(self, run_dir: Path, resume: bool, start_epoch: int):
        from tensorboardX import SummaryWriter

        self.path = Path(run_dir) / "metrics.jsonl"
        purge_step = None
        if resume:
            lines = self.path.read_text().splitlines() if self.path.exists() else []
            kept = [
                line for line in lines if line.strip() and json.loads(line)["epoch"] <= start_epoch
            ]
            self.path.write_text("".join(line + "\n" for line in kept))
            # TensorBoard drops the events at steps >= purge_step: the ones after the kept rows.
            last = json.loads(kept[-1]) if kept else None
            purge_step = _step(last, last["epoch"]) + 1 if last else 0
        self._file = self.path.open("a")
        # tensorboardX names its file by the second and the host only: a unique suffix keeps
        # a resume started within the same second from overwriting the run's earlier events.
        self._writer = SummaryWriter(
            str(Path(run_dir) / "tb"), purge_step=purge_step, filename_suffix=f".{time.time_ns()}"
        )

    def log(self, epoch: int, metrics: dict[str, Any]) -> None:
        """Writes one epoch's metrics."""
        row = {"epoch": epoch, **metrics}
        self._file.write(json.dumps(row) + "\n")
        self._file.flush()
        step = _step(metrics, epoch)
        for name, value in metrics.items():
            self._writer.add_scalar(name, value, step)

    def close(self) -> None:
        self._file.close()
        self._writer.close()


def _step(metrics: dict[str, Any], epoch: int) -> int:
    """The x-axis of a row's TensorBoard scalars: its env steps (its epoch if it has none)."""
    return int(metrics.get("env_steps", epoch))
