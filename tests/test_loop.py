"""The host loop: when it evaluates, checkpoints and stops, and what its callbacks see.

The epoch here is a jitted counter (state: the env steps so far), so the loop's contract is
checked in milliseconds; the trainers that use it are tested with real epochs elsewhere.
"""

from __future__ import annotations

import types
from typing import NamedTuple

import jax
import jax.numpy as jnp
import pytest

from mjx_toolgym.sac import loop
from mjx_toolgym.sac.trainer import nonfinite_metrics


@jax.jit
def _epoch(steps):
    steps = steps + 10
    return steps, {"reward": steps / 100.0}


def _evaluate(steps):
    return {"eval_success": steps / 100.0}


def _run(num_epochs=6, **kwargs):
    calls = {"reports": [], "saved": [], "evaluated": []}

    def evaluate(steps):
        calls["evaluated"].append(int(steps))
        return _evaluate(steps)

    result = loop.run_epochs(
        _epoch,
        jnp.int32(kwargs.pop("start_steps", 0)),
        num_epochs=num_epochs,
        evaluate_fn=evaluate,
        save_fn=lambda epoch, state: calls["saved"].append(epoch),
        progress_fn=calls["reports"].append,
        **kwargs,
    )
    return result, calls


def test_evaluates_and_saves_on_their_cadence_and_at_the_end():
    result, calls = _run(num_epochs=7, eval_every=3, checkpoint_every=2)
    assert [r.epoch for r in calls["reports"]] == [1, 2, 3, 4, 5, 6, 7]
    assert [r.epoch for r in calls["reports"] if r.evaluated] == [3, 6, 7]
    assert calls["evaluated"] == [30, 60, 70]  # on the state after the epoch
    assert calls["saved"] == [2, 4, 6, 7]
    assert result.stopped == loop.STOP_DONE and result.epoch == 7
    assert int(result.state) == 70 and result.eval_metrics == {"eval_success": 0.7}
    first, *_, last = calls["reports"]
    assert first.first and not first.last and last.last and not last.first
    assert "eval_success" in last.metrics and "eval_success" not in first.metrics


def test_zero_cadence_means_only_at_the_end():
    _, calls = _run(num_epochs=4, eval_every=0, checkpoint_every=0)
    assert calls["saved"] == [4] and calls["evaluated"] == [40]


def test_a_resumed_run_counts_its_epochs_on():
    result, calls = _run(num_epochs=5, start_epoch=3, start_steps=30, checkpoint_every=2)
    assert [r.epoch for r in calls["reports"]] == [4, 5]
    assert calls["reports"][0].first and calls["saved"] == [4, 5]
    assert int(result.state) == 50


def test_nothing_left_to_run_returns_the_state_as_it_was():
    result, calls = _run(num_epochs=3, start_epoch=3, start_steps=30)
    assert calls["reports"] == [] and calls["saved"] == [] and result.epoch == 3
    assert result.stopped == loop.STOP_DONE and result.eval_metrics == {}


def test_the_time_limit_stops_after_the_epoch_that_passes_it_and_finishes_it_as_the_last():
    # A start far in the past: the first epoch already ends past the limit.
    result, calls = _run(num_epochs=10, eval_every=5, time_limit_s=1.0, start_time=-1e9)
    assert result.stopped == loop.STOP_TIME and result.epoch == 1
    assert calls["evaluated"] == [10] and calls["saved"] == [1]
    assert calls["reports"][0].last


def test_stop_fn_stops_early_and_the_stopping_epoch_is_saved():
    def reached(report):
        return report.evaluated and report.metrics["eval_success"] >= 0.3

    result, calls = _run(num_epochs=10, eval_every=1, checkpoint_every=0, stop_fn=reached)
    assert result.stopped == loop.STOP_CALLBACK and result.epoch == 3
    assert calls["saved"] == [3] and result.eval_metrics == {"eval_success": 0.3}


class _Steps(NamedTuple):
    """The counter's state as `run_config_epochs` reads a train state."""

    env_steps: jax.Array

    @property
    def actor_params(self):
        return self.env_steps

    @property
    def normalizer(self):
        return None


@jax.jit
def _steps_epoch(state):
    return _Steps(state.env_steps + 10), {"reward": state.env_steps / 100.0}


def _run_config(stop_at_success, num_epochs=10):
    saved = []
    manager = types.SimpleNamespace(save=lambda epoch, state, buffer: saved.append(epoch))
    config = types.SimpleNamespace(
        num_epochs=num_epochs,
        eval_every=2,
        checkpoint_every=0,
        checkpoint_buffer=False,
        stop_at_success=stop_at_success,
    )
    result = loop.run_config_epochs(
        _steps_epoch,
        _Steps(jnp.int32(0)),
        config,
        evaluate=lambda actor_params, normalizer, keys: _evaluate(actor_params),
        held_out=jnp.zeros((4, 2), jnp.uint32),
        manager=manager,
        start_epoch=0,
        progress_fn=lambda report: None,
        start_time=0.0,
    )
    return result, saved


def test_stop_at_success_stops_at_the_first_evaluation_reaching_it_and_saves_it():
    # Evaluations after epochs 2, 4, ...: success 0.2, then 0.4 >= 0.3.
    result, saved = _run_config(stop_at_success=0.3)
    assert result.stopped == loop.STOP_THRESHOLD and result.epoch == 4 and saved == [4]
    assert result.reached.epoch == 4 and int(result.reached.env_steps) == 40
    assert float(result.reached.eval_success) == pytest.approx(0.4)
    assert result.reached.wall_s > 0 and result.eval_metrics == {"eval_success": 0.4}


def test_stop_at_success_off_or_never_reached_trains_to_the_end():
    for threshold in (0.0, 1.0):
        result, saved = _run_config(stop_at_success=threshold, num_epochs=6)
        assert result.stopped == loop.STOP_DONE and result.reached is None
        assert result.epoch == 6 and saved == [6]


def test_success_reached_needs_an_evaluation_and_every_seed():
    def report(evaluated, success):
        return loop.EpochReport(1, 2, None, {"eval_success": success}, evaluated, 0, 0, True, False)

    assert loop.success_reached(report(True, 0.5), 0.5)
    assert not loop.success_reached(report(False, 0.9), 0.5)
    assert not loop.success_reached(report(True, jnp.array([0.9, 0.4])), 0.5)
    assert loop.success_reached(report(True, jnp.array([0.9, 0.5])), 0.5)


def test_divergence_raises_before_anything_of_that_epoch_is_saved_or_reported():
    @jax.jit
    def diverging(steps):
        steps = steps + 10
        return steps, {"critic_loss": jnp.where(steps >= 30, jnp.nan, 0.0)}

    saved, reports = [], []
    with pytest.raises(loop.TrainingDiverged, match="epoch 3: non-finite critic_loss") as err:
        loop.run_epochs(
            diverging,
            jnp.int32(0),
            num_epochs=5,
            checkpoint_every=1,
            save_fn=lambda epoch, state: saved.append(epoch),
            progress_fn=reports.append,
            nonfinite_fn=nonfinite_metrics,
        )
    assert err.value.epoch == 3 and err.value.names == ["critic_loss"]
    assert int(err.value.state) == 30
    assert saved == [1, 2] and [r.epoch for r in reports] == [1, 2]


def test_metrics_reach_the_callbacks_as_host_values():
    _, calls = _run(num_epochs=1)
    (report,) = calls["reports"]
    assert not isinstance(report.metrics["reward"], jax.Array)
    floats = loop.host_floats(report.metrics)
    assert all(type(v) is float for v in floats.values())
    assert floats == pytest.approx({"reward": 0.1, "eval_success": 0.1})
    assert report.epoch_s >= 0.0 and report.wall_s >= report.epoch_s


def test_the_config_loop_evaluates_the_averaged_actor_when_the_state_has_one():
    import types

    seen = []

    def evaluate(actor, normalizer, keys):
        seen.append(actor)
        return {"eval_success": 0.5}

    config = types.SimpleNamespace(
        num_epochs=2, eval_every=1, checkpoint_every=0, checkpoint_buffer=False, stop_at_success=0.0
    )
    manager = types.SimpleNamespace(save=lambda epoch, state, with_buffer: None)
    for averaged, expected in ((None, "trained"), ("averaged", "averaged")):
        state = types.SimpleNamespace(
            actor_params="trained", eval_actor_params=averaged, normalizer=None
        )
        seen.clear()
        loop.run_config_epochs(
            lambda s: (s, {"reward": 0.0}),
            state,
            config,
            evaluate=evaluate,
            held_out=None,
            manager=manager,
            start_epoch=0,
            progress_fn=lambda report: None,
            start_time=0.0,
        )
        assert seen == [expected, expected]
