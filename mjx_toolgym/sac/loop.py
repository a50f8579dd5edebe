"""The one host loop: runs epochs of the jitted trainer and calls back between them.

Everything jitted happens inside `epoch_fn` (and `evaluate_fn`); this loop only decides,
between epochs, when to evaluate, when to checkpoint and when to stop, and hands each
epoch's host-side metrics to the caller's callbacks, as brax's `train(..., progress_fn,
policy_params_fn)` does. The train CLI, the paper grid (seeds under `vmap`: every metric
then has a leading axis of seeds) and the benchmark's time-to-threshold are its callers.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import Any

import jax
import numpy as np

STOP_DONE = "done"
STOP_TIME = "time"
STOP_CALLBACK = "callback"
STOP_THRESHOLD = "threshold"


class TrainingDiverged(RuntimeError):
    """An epoch's metrics or parameters went non-finite; the caller words the message.

    Attributes:
      epoch: the epoch (1-based) whose metrics were non-finite.
      names: the non-finite metrics (`trainer.nonfinite_metrics`).
      state: the train state after that epoch.
    """

    def __init__(self, epoch: int, names: list[str], state: Any):
        super().__init__(f"training diverged at epoch {epoch}: non-finite {', '.join(names)}")
        self.epoch, self.names, self.state = epoch, names, state


@dataclasses.dataclass(frozen=True)
class EpochReport:
    """What the loop knows after an epoch, as the callbacks see it.

    Attributes:
      epoch: the epoch just run, 1-based (over the whole run, resumes included).
      num_epochs: the run's last epoch.
      state: the train state after the epoch.
      metrics: the epoch's metrics on the host (numpy scalars, or arrays over seeds), with
        the held-out evaluation's (`eval_*`) merged in when `evaluated`.
      evaluated: whether the held-out evaluation ran after this epoch.
      epoch_s: the epoch's own wall time (the first one's holds the compile, unless the
        caller compiled `epoch_fn` ahead of time).
      wall_s: wall time since `start_time`.
      first: the first epoch this loop ran.
      last: the loop stops after this epoch (the run's end, its time limit, or a callback).
    """

    epoch: int
    num_epochs: int
    state: Any
    metrics: dict[str, Any]
    evaluated: bool
    epoch_s: float
    wall_s: float
    first: bool
    last: bool


@dataclasses.dataclass(frozen=True)
class ThresholdReached:
    """The held-out evaluation at which a run's success first reached its threshold.

    Attributes:
      epoch: the epoch after which that evaluation ran.
      wall_s: wall time since the loop's `start_time`, that evaluation included.
      env_steps: the train state's env steps then (an array over seeds under `vmap`).
      eval_success: that evaluation's success rate (an array over seeds under `vmap`).
    """

    epoch: int
    wall_s: float
    env_steps: Any
    eval_success: Any


@dataclasses.dataclass(frozen=True)
class LoopResult:
    """How the loop ended.

    Attributes:
      state: the final train state.
      epoch: the last epoch run (the start epoch if none ran).
      eval_metrics: the latest held-out evaluation's metrics ({} if none ran).
      stopped: `STOP_DONE` (all epochs ran), `STOP_TIME` (time limit), `STOP_CALLBACK`, or
        `STOP_THRESHOLD` (`run_config_epochs`: the config's `stop_at_success` was reached).
      reached: when the success threshold was reached (`run_config_epochs`); None if it
        was not, or there was none.
    """

    state: Any
    epoch: int
    eval_metrics: dict[str, Any]
    stopped: str
    reached: ThresholdReached | None = None


def _due(epoch: int, every: int) -> bool:
    return bool(every) and epoch % every == 0


def success_reached(report: EpochReport, threshold: float) -> bool:
    """Whether the epoch's held-out evaluation reached `threshold` (every seed's, under vmap)."""
    if not report.evaluated:
        return False
    return bool(np.all(np.asarray(report.metrics["eval_success"]) >= threshold))


def run_epochs(
    epoch_fn: Callable[[Any], tuple[Any, dict[str, Any]]],
    state: Any,
    *,
    num_epochs: int,
    start_epoch: int = 0,
    evaluate_fn: Callable[[Any], dict[str, Any]] | None = None,
    eval_every: int = 0,
    save_fn: Callable[[int, Any], None] | None = None,
    checkpoint_every: int = 0,
    progress_fn: Callable[[EpochReport], None] | None = None,
    stop_fn: Callable[[EpochReport], bool] | None = None,
    time_limit_s: float = 0.0,
    start_time: float | None = None,
    nonfinite_fn: Callable[[dict[str, Any]], list[str]] | None = None,
) -> LoopResult:
    """Runs epochs `start_epoch + 1 .. num_epochs`, calling back between them.

    After each epoch, in this order: the held-out evaluation if due (every `eval_every`
    epochs, and at the last one, including a stop for time); the divergence check;
    `progress_fn`; `stop_fn`; then `save_fn` if due (every `checkpoint_every` epochs, and
    at the last one, including a stop).

    Args:
      epoch_fn: `state -> (state, metrics)`, jitted (the state may be donated).
      state: the train state to start from.
      num_epochs: the run's last epoch.
      start_epoch: epochs already done (a resumed run's checkpoint).
      evaluate_fn: `state -> metrics` of the held-out evaluation; None: never evaluate.
      eval_every: evaluate every this many epochs (0: only at the last one).
      save_fn: `(epoch, state) -> None`, a checkpoint; None: never save.
      checkpoint_every: save every this many epochs (0: only at the last one).
      progress_fn: receives each epoch's `EpochReport` (logging, printing, best policy).
      stop_fn: returns True to make this epoch the last (early stopping); it sees the
        report before the stop is decided, so its `last` says only whether the run ends
        anyway.
      time_limit_s: stop after the first epoch that ends past this much wall time since
        `start_time` (0: no limit).
      start_time: `time.perf_counter()` at the run's start (default: now).
      nonfinite_fn: names the metrics that say the learner diverged
        (`trainer.nonfinite_metrics`); None skips the check.

    Returns:
      The final state, the last epoch, the latest evaluation and why the loop stopped.

    Raises:
      TrainingDiverged: `nonfinite_fn` named a metric; nothing was saved for that epoch.
    """
    start_time = time.perf_counter() if start_time is None else start_time
    eval_metrics: dict[str, Any] = {}
    epoch, stopped = start_epoch, STOP_DONE
    for epoch in range(start_epoch + 1, num_epochs + 1):
        tick = time.perf_counter()
        state, metrics = epoch_fn(state)
        metrics = jax.device_get(metrics)
        now = time.perf_counter()
        out_of_time = bool(time_limit_s) and now - start_time > time_limit_s
        last = epoch == num_epochs or out_of_time
        evaluated = evaluate_fn is not None and (last or _due(epoch, eval_every))
        if evaluated:
            eval_metrics = jax.device_get(evaluate_fn(state))
            metrics = {**metrics, **eval_metrics}
        bad = nonfinite_fn(metrics) if nonfinite_fn is not None else []
        if bad:
            raise TrainingDiverged(epoch, bad, state)
        report = EpochReport(
            epoch=epoch,
            num_epochs=num_epochs,
            state=state,
            metrics=metrics,
            evaluated=evaluated,
            epoch_s=now - tick,
            wall_s=time.perf_counter() - start_time,
            first=epoch == start_epoch + 1,
            last=last,
        )
        if progress_fn is not None:
            progress_fn(report)
        stop = stop_fn is not None and bool(stop_fn(report))
        if save_fn is not None and (last or stop or _due(epoch, checkpoint_every)):
            save_fn(epoch, state)
        if out_of_time or stop:
            stopped = STOP_TIME if out_of_time else STOP_CALLBACK
            break
    return LoopResult(state=state, epoch=epoch, eval_metrics=eval_metrics, stopped=stopped)


def run_config_epochs(
    epoch_fn: Callable[[Any], tuple[Any, dict[str, Any]]],
    state: Any,
    config: Any,
    *,
    evaluate: Callable[..., dict[str, Any]],
    held_out: jax.Array,
    manager: Any,
    start_epoch: int,
    progress_fn: Callable[[EpochReport], None],
    start_time: float,
    time_limit_s: float = 0.0,
) -> LoopResult:
    """`run_epochs` on a training config's schedule, as the train command and the grid run it.

    With `config.stop_at_success` set, the loop stops after the first held-out evaluation
    that reaches it (every seed's, for the grid), saving that epoch as its last; the result
    then says `STOP_THRESHOLD` and when (`reached`), whatever else would have ended the loop
    at that epoch.

    Args:
      epoch_fn: the jitted epoch.
      state: the train state to start from.
      config: the run's `TrainConfig` (its epochs, evaluation and checkpoint cadence, and
        whether checkpoints hold the replay buffer).
      evaluate: `(actor_params, normalizer, keys) -> metrics`, jitted (vmapped over seeds
        for the grid); it is given `update.eval_actor` of the state (the averaged actor
        when `eval_actor_tau` is on).
      held_out: the held-out evaluation keys.
      manager: the run's `CheckpointManager`.
      start_epoch, progress_fn, start_time, time_limit_s: as `run_epochs` takes them.
    """
    from mjx_toolgym.sac.trainer import nonfinite_metrics
    from mjx_toolgym.sac.update import eval_actor

    reached: list[ThresholdReached] = []

    def stop_at_success(report: EpochReport) -> bool:
        if not success_reached(report, config.stop_at_success):
            return False
        reached.append(
            ThresholdReached(
                epoch=report.epoch,
                wall_s=report.wall_s,
                env_steps=jax.device_get(report.state.env_steps),
                eval_success=report.metrics["eval_success"],
            )
        )
        return True

    result = run_epochs(
        epoch_fn,
        state,
        num_epochs=config.num_epochs,
        start_epoch=start_epoch,
        evaluate_fn=lambda s: evaluate(eval_actor(s), s.normalizer, held_out),
        eval_every=config.eval_every,
        save_fn=lambda epoch, s: manager.save(epoch, s, config.checkpoint_buffer),
        checkpoint_every=config.checkpoint_every,
        progress_fn=progress_fn,
        stop_fn=stop_at_success if config.stop_at_success else None,
        time_limit_s=time_limit_s,
        start_time=start_time,
        nonfinite_fn=nonfinite_metrics,
    )
    if not reached:
        return result
    return dataclasses.replace(result, stopped=STOP_THRESHOLD, reached=reached[0])


def host_floats(metrics: dict[str, Any]) -> dict[str, float]:
    """One run's metrics as plain floats (for logs and JSON)."""
    return {k: float(np.asarray(v)) for k, v in metrics.items()}
