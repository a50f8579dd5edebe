"""Training throughput of the project's SAC and brax's, and their time to a success threshold.

Both trainers get the same settings (`comparison.train_settings`: envs, batch, gradient steps
per env step, network sizes, learning rate, discount, seed). The seed matters beyond noise:
it sets each trainer's initial policy, and how often that policy presses the tool into the
head sets how long MJX's constraint solver runs (docs/BENCHMARKS.md), so a frozen comparison
(`--train-lr 1e-9`) is best read over several seeds. So does the warm-up: the project fills
its buffer up to `learning_starts` with uniform random actions, brax with its policy, and
the two leave the envs in different places when timing starts; warm-up "policy" makes the
project fill it with its policy too.

- project: `make_train_fns` epochs (`steps_per_epoch` vectorised env steps each, jitted with
  the buffer donated, as the CLI runs them), each timed until ready; the first call holds
  the compile, untimed ones follow until the timed window starts where brax's does in the
  episodes (`project_untimed_epochs`), and `timed_epochs` later calls are the steady state
  (their mean, as brax's is: its rate over the same window). Compile is estimated as
  `first epoch - steady epoch`, which reads low by up to the gradient share of an epoch:
  the first epoch skips its gradient steps until `learning_starts` (brax prefills apart).
- brax: `peers.brax.run_brax_sac`, its epochs made the same length (`steps_per_epoch` actor
  steps), `timed_epochs + 1` of them, each followed by a brax evaluation. Its rates come
  from brax's own `training/walltime` (prefill and epochs only, blocked until ready) between
  the first and the last epoch, so neither compile nor evaluation is in them; its compile is
  estimated the same way (first epoch, from brax's `training/sps`, minus a steady epoch).
- Time to threshold: each trainer runs afresh for up to a number of seconds, evaluating
  after every epoch, and the bench records the wall time (from the trainer's start, compile
  and evaluations included) and env steps at which the held-out success first reaches the
  threshold. Project: `evaluate` on the fixed held-out keys, through the one host loop
  (`sac.loop.run_epochs`). brax: its `eval/episode_success`, the summed per-step success
  over its own eval episodes, which is the engaged fraction because success ends an episode
  (`peers.brax` explains); its eval reward is recorded beside it.
"""

from __future__ import annotations

import dataclasses
import statistics
import time
from collections.abc import Callable
from typing import Any

import jax

from mjx_toolgym.config import TrainConfig, make_train_config
from mjx_toolgym.sac.loop import STOP_DONE, EpochReport, run_epochs
from mjx_toolgym.sac.trainer import eval_keys, jit_epoch
from mjx_toolgym.sac.update import eval_actor
from mjx_toolgym.training import make_train_fns

MAX_THRESHOLD_EPOCHS = 1_000_000
"""Epochs a time-to-threshold run may take: never reached, it stops on time or threshold."""


def project_config(
    tool: str, settings: dict[str, Any], overrides: dict[str, str] | None = None
) -> TrainConfig:
    """The project's `TrainConfig` for the matched `settings`, with a build's `overrides`."""
    return make_train_config(
        **(overrides or {}),
        tool=tool,
        num_envs=settings["num_envs"],
        batch_size=settings["batch_size"],
        grad_steps_per_env_step=settings["grad_steps_per_env_step"],
        steps_per_epoch=settings["steps_per_epoch"],
        hidden=tuple(settings["hidden"]),
        actor_lr=settings["lr"],
        critic_lr=settings["lr"],
        discount=settings["discount"],
        seed=settings["seed"],
        # "policy": no uniform steps, so the buffer fills with the policy's own actions, as
        # brax's prefill does (the warm-up decides where the envs are when timing starts).
        warmup_steps=settings["learning_starts"] if settings["warmup"] == "uniform" else 0,
        learning_starts=settings["learning_starts"],
        buffer_capacity=settings["buffer_capacity"],
        eval_episodes=settings["eval_envs"],
        episode_length=settings["episode_length"],
    )


def _timed(fn: Callable, *args: Any) -> tuple[Any, float]:
    start = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, time.perf_counter() - start


def _project_build(
    tool: str, settings: dict[str, Any], overrides: dict[str, str] | None
) -> tuple[TrainConfig, Any, Callable]:
    """One build of the project's SAC: its config, its functions, and its epoch jitted as the
    CLI runs it (state donated, the config's compile options)."""
    config = project_config(tool, settings, overrides)
    fns = make_train_fns(config)
    epoch_fn = jit_epoch(fns, config)
    return config, fns, epoch_fn


@dataclasses.dataclass(frozen=True)
class WarmProjectSac:
    """The project's SAC past its compile and its buffer warm-up, ready for timed epochs.

    Attributes:
      config: the build's `TrainConfig`.
      epoch_fn: the jitted epoch, its state donated (call it as `state, metrics = ...`).
      state: the state after the warm-up; the next epoch does all its gradient steps.
      init_s: seconds of the jitted init (its compile included).
      first_epoch_s: seconds of the first epoch (its compile included).
      fill_epochs: untimed epochs run after the first (`project_untimed_epochs` - 1).
    """

    config: TrainConfig
    epoch_fn: Callable
    state: Any
    init_s: float
    first_epoch_s: float
    fill_epochs: int


def _ceil_div(a: int, b: int) -> int:
    return -(-a // b)


def brax_prefill_steps(settings: dict[str, Any]) -> int:
    """Vectorised env steps of brax's prefill: `learning_starts` transitions, whole steps."""
    return _ceil_div(settings["learning_starts"], settings["num_envs"])


def project_untimed_epochs(settings: dict[str, Any]) -> int:
    """How many epochs the project runs before its timed ones.

    Enough that the buffer holds `learning_starts` (every timed epoch then does all its
    gradient steps), and that the timed epochs start no earlier in the episodes than brax's,
    which follow its prefill and one untimed epoch. The envs all start together and, held at
    their initial policies, run their episodes in step (80 steps, almost never cut short by
    success), so the solver's load depends on the step within the episode: a timed window
    shifted by part of an episode measures other phases of it. The two windows coincide
    when brax's prefill is a whole number of epochs (`--train-learning-starts` a multiple
    of envs x steps per epoch); `timed_from_step` in the results says where each began.
    """
    steps = settings["steps_per_epoch"]
    to_learn = _ceil_div(settings["learning_starts"], settings["num_envs"] * steps)
    to_brax = _ceil_div(brax_prefill_steps(settings) + steps, steps)
    return max(to_learn, to_brax, 1)


def warm_project_sac(
    tool: str, settings: dict[str, Any], overrides: dict[str, str] | None = None
) -> WarmProjectSac:
    """Builds the project's SAC as the bench times it and runs it up to the first timed epoch.

    After the first epoch, untimed epochs run up to `project_untimed_epochs(settings)`: past
    `learning_starts`, and as far as brax's timed epochs start (`timed_from_step`).
    """
    config, fns, epoch_fn = _project_build(tool, settings, overrides)
    state, init_s = _timed(jax.jit(fns.init), jax.random.PRNGKey(config.seed))
    (state, _), first_epoch_s = _timed(epoch_fn, state)
    fill_epochs = project_untimed_epochs(settings) - 1
    for _ in range(fill_epochs):
        state, _ = jax.block_until_ready(epoch_fn(state))
    return WarmProjectSac(config, epoch_fn, state, init_s, first_epoch_s, fill_epochs)


def bench_project_sac(
    tool: str, settings: dict[str, Any], overrides: dict[str, str] | None = None
) -> dict[str, Any]:
    """Times the project's SAC epochs: compile (first minus steady call) and steady rates."""
    warm = warm_project_sac(tool, settings, overrides)
    config, epoch_fn, state = warm.config, warm.epoch_fn, warm.state
    times = []
    for _ in range(settings["timed_epochs"]):
        (state, _), seconds = _timed(epoch_fn, state)
        times.append(seconds)
    # The mean, as brax's steady rate is (its env steps over its wall time in the window).
    epoch_s = statistics.fmean(times)
    per_epoch = config.num_envs * config.steps_per_epoch
    grad_per_epoch = config.steps_per_epoch * config.grad_steps_per_env_step
    return {
        "init_s": warm.init_s,
        "first_epoch_s": warm.first_epoch_s,
        "epoch_s": epoch_s,
        "epoch_times_s": times,
        "epoch_compile_s": max(warm.first_epoch_s - epoch_s, 0.0),
        "fill_epochs": warm.fill_epochs,
        "timed_from_step": (warm.fill_epochs + 1) * config.steps_per_epoch,
        "env_steps_per_epoch": per_epoch,
        "grad_steps_per_epoch": grad_per_epoch,
        "env_steps_per_s": per_epoch / epoch_s,
        "grad_steps_per_s": grad_per_epoch / epoch_s,
    }


def brax_kwargs(tool: str, settings: dict[str, Any]) -> dict[str, Any]:
    """`peers.brax.run_brax_sac`'s arguments for the matched `settings`."""
    return {
        "tool": tool,
        "num_envs": settings["num_envs"],
        "batch_size": settings["batch_size"],
        "grad_updates_per_step": settings["grad_steps_per_env_step"],
        "hidden": tuple(settings["hidden"]),
        "lr": settings["lr"],
        "discount": settings["discount"],
        "seed": settings["seed"],
        "episode_length": settings["episode_length"],
        "num_eval_envs": settings["eval_envs"],
        "min_replay_size": settings["learning_starts"],
        "max_replay_size": settings["buffer_capacity"],
    }


def _brax_timesteps(settings: dict[str, Any], epochs: int) -> int:
    # brax's epoch is (num_timesteps - prefill) / epochs env steps; make it steps_per_epoch
    # actor steps, as the project's.
    num_envs = settings["num_envs"]
    prefill = brax_prefill_steps(settings) * num_envs
    return prefill + epochs * num_envs * settings["steps_per_epoch"]


def bench_brax_sac(tool: str, settings: dict[str, Any]) -> dict[str, Any]:
    """brax's SAC with the same settings: one compile epoch and `timed_epochs` more."""
    from mjx_toolgym.bench.peers import brax as brax_peer

    epochs = settings["timed_epochs"] + 1
    run = brax_peer.run_brax_sac(
        **brax_kwargs(tool, settings),
        num_timesteps=_brax_timesteps(settings, epochs),
        num_evals=epochs + 1,
    )
    # Its rates run from the end of its first epoch (`peers.brax`), after the prefill.
    return {**run, "timed_from_step": brax_prefill_steps(settings) + settings["steps_per_epoch"]}


def project_to_threshold(
    tool: str,
    settings: dict[str, Any],
    threshold: float,
    seconds: float,
    overrides: dict[str, str] | None = None,
) -> dict[str, Any]:
    """The project's SAC afresh until its held-out success reaches `threshold` or `seconds` pass.

    Runs through `sac.loop.run_epochs`, evaluating after every epoch on the fixed held-out
    keys; the clock starts before the build, so compile and evaluations are in the times.

    Returns:
      The row `_threshold_row` makes: `threshold_s` and `env_steps_at_threshold` (None if
      not reached), `total_s`, `stopped` ("threshold", "time" or "done"),
      `final_eval_success` and `evals` (`wall_s`, `env_steps`, `eval_success` per epoch).
    """
    start = time.perf_counter()
    config, fns, epoch_fn = _project_build(tool, settings, overrides)
    evaluate = jax.jit(fns.evaluate)
    keys = eval_keys(config.eval_episodes)
    state = jax.jit(fns.init)(jax.random.PRNGKey(config.seed))
    evals: list[dict[str, Any]] = []

    def record(report: EpochReport) -> None:
        evals.append(
            {
                "wall_s": report.wall_s,
                "env_steps": int(report.state.env_steps),
                "eval_success": float(report.metrics["eval_success"]),
            }
        )

    result = run_epochs(
        epoch_fn,
        state,
        num_epochs=MAX_THRESHOLD_EPOCHS,
        evaluate_fn=lambda s: evaluate(eval_actor(s), s.normalizer, keys),
        eval_every=1,
        progress_fn=record,
        stop_fn=lambda report: evals[-1]["eval_success"] >= threshold,
        time_limit_s=seconds,
        start_time=start,
    )
    reached = evals[-1]["eval_success"] >= threshold
    stopped = "threshold" if reached else ("done" if result.stopped == STOP_DONE else "time")
    threshold_s = evals[-1]["wall_s"] if reached else None
    return _threshold_row(evals, threshold_s, stopped, time.perf_counter() - start)


def _threshold_row(evals, threshold_s, stopped, total_s) -> dict[str, Any]:
    reached = [e for e in evals if threshold_s is not None and e["wall_s"] == threshold_s]
    return {
        "threshold_s": threshold_s,
        "env_steps_at_threshold": reached[0]["env_steps"] if reached else None,
        "total_s": total_s,
        "stopped": stopped,
        "final_eval_success": evals[-1]["eval_success"] if evals else None,
        "evals": evals,
    }


def brax_to_threshold(
    tool: str, settings: dict[str, Any], threshold: float, seconds: float
) -> dict[str, Any]:
    """brax's SAC afresh until its eval success reaches `threshold` or `seconds` pass."""
    from mjx_toolgym.bench.peers import brax as brax_peer

    run = brax_peer.run_brax_sac(
        **brax_kwargs(tool, settings),
        num_timesteps=_brax_timesteps(settings, MAX_THRESHOLD_EPOCHS),
        num_evals=MAX_THRESHOLD_EPOCHS + 1,
        stop_after_s=seconds,
        success_threshold=threshold,
    )
    row = _threshold_row(run["evals"], run["threshold_s"], run["stopped"], run["total_s"])
    row["final_eval_reward"] = run["final_eval_reward"]
    return row
