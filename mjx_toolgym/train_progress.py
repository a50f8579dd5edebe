"""What `python -m mjx_toolgym.train` logs and prints while it trains and when it stops.

`Progress` is the host loop's progress callback (a metrics row and a printed line per
epoch); `stop_record` is the part of the final summary that says why the run stopped and,
with `--stop-at-success`, when the threshold was reached.
"""

from __future__ import annotations

import time
from typing import Any

from mjx_toolgym.config import TrainConfig


def format_duration(seconds: float) -> str:
    """`1m05s`, or `2h03m` past an hour."""
    seconds = max(0, int(seconds))
    if seconds >= 3600:
        return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m"
    return f"{seconds // 60}m{seconds % 60:02d}s"


def compile_note(compile_s: dict[str, float]) -> str:
    """`epoch 31.2 s, evaluate 12.0 s`: each program's lowering and compile, side by side."""
    return ", ".join(f"{name} {seconds:.1f} s" for name, seconds in compile_s.items())


class Progress:
    """The loop's progress callback: one metrics row and one printed line per epoch.

    Two rates: `steps_per_s`, the mean since the first epoch with the held-out evaluations
    and checkpoints between epochs in it (what the ETA extrapolates), and
    `epoch_steps_per_s`, this epoch's training alone. Before the first epoch's line comes
    the time from the start to its end, with each ahead-of-time program's compile seconds
    (`compile_s`).
    """

    def __init__(
        self,
        config: TrainConfig,
        logger: Any,
        start_time: float,
        compile_s: dict[str, float] | None = None,
    ):
        self.config, self.logger, self.start_time = config, logger, start_time
        self.compile_s = compile_s or {}
        self.steps_per_epoch = config.num_envs * config.steps_per_epoch
        self.loop_start: float | None = None
        self.timed_steps = 0

    def __call__(self, report: Any) -> None:
        from mjx_toolgym.sac.loop import host_floats

        now = time.perf_counter()
        metrics = host_floats(report.metrics)
        if self.loop_start is None:
            note = f" ({compile_note(self.compile_s)}, side by side)" if self.compile_s else ""
            print(f"compiled in {now - self.start_time:.0f} s{note}; training", flush=True)
            self.loop_start = now
        else:
            self.timed_steps += self.steps_per_epoch
        epoch_rate = self.steps_per_epoch / report.epoch_s
        timed = self.timed_steps
        rate = timed / (now - self.loop_start) if timed else epoch_rate
        metrics.update(
            {
                "env_steps": int(report.state.env_steps),
                "grad_steps": int(report.state.grad_steps),
                "steps_per_s": rate,
                "epoch_steps_per_s": epoch_rate,
                "wall_s": now - self.start_time,
            }
        )
        self.logger.log(report.epoch, metrics)
        print(self._line(report, metrics, rate), flush=True)

    def _line(self, report: Any, metrics: dict[str, float], rate: float) -> str:
        if metrics["episodes"]:
            episode_part = (
                f"return {metrics['episode_return']:8.2f} | success "
                f"{metrics['episode_success']:5.1%}"
            )
        else:  # no episode ended in this epoch: nothing to average
            episode_part = "return       -- | success    --"
        timed = self.timed_steps
        epoch_rate = f"{metrics['epoch_steps_per_s']:>8,.0f}" if timed else "      --"
        line = (
            f"[{report.epoch:>4}/{report.num_epochs}] steps {metrics['env_steps']:>10,} | "
            f"{epoch_rate} steps/s | {episode_part}"
        )
        if "eval_success" in metrics:
            line += f" | held-out {metrics['eval_success']:5.1%}"
        # No rate to extrapolate from until a second epoch has ended.
        eta = (report.num_epochs - report.epoch) * self.steps_per_epoch / max(rate, 1e-9)
        return line + f" | ETA {format_duration(eta) if timed else '--'}"


def stop_record(config: TrainConfig, result: Any) -> dict[str, Any]:
    """The final summary's record of why the run stopped, and when it reached its threshold.

    Args:
      config: the run's settings (`stop_at_success`).
      result: the host loop's `LoopResult`.

    Returns:
      `stopped` ("done", "time" or "threshold"); with `stop_at_success` set, also that
      threshold, `threshold_s` (wall seconds since this process started, its build and
      compile included) and `env_steps_at_threshold`, both None if it was not reached.
    """
    record: dict[str, Any] = {"stopped": result.stopped}
    if config.stop_at_success:
        reached = result.reached
        record.update(
            {
                "stop_at_success": config.stop_at_success,
                "threshold_s": reached.wall_s if reached else None,
                "env_steps_at_threshold": int(reached.env_steps) if reached else None,
            }
        )
    return record
