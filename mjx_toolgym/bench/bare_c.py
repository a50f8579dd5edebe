"""Bare C MuJoCo on the task's own model on every host core: the benchmark's CPU anchor.

`mujoco.rollout` steps a batch of open-loop rollouts in C, one thread per `MjData`, with no
Python between physics steps. The model is the classic env's own (`ClassicToolEnv.model`:
the MJCF with the task config's contact and solver options), each rollout starts from one
of the classic env's episode starts (the screw's mocap pose included) and holds each control
for the config's `substeps` physics steps, as the MJX env does. So the row is what C MuJoCo
does with the task on the host's cores, beside the Python-bound classic twin.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import statistics
import time
from typing import Any

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from mjx_toolgym.classic import ClassicToolEnv, make_classic_env
from mjx_toolgym.tasks import CTRL_HIGH, CTRL_LOW, make_task_config, moving_grasp

STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS
"""What a rollout's initial state and its output hold: time, qpos, qvel, act."""

CONTROL_SPEC = (
    mujoco.mjtState.mjSTATE_CTRL
    | mujoco.mjtState.mjSTATE_MOCAP_POS
    | mujoco.mjtState.mjSTATE_MOCAP_QUAT
)
"""What each step's control vector sets: the servo targets, then the screw's mocap pose
(not part of `STATE_SPEC`, so it is held through the controls)."""


@dataclasses.dataclass(frozen=True)
class RolloutBatch:
    """Open-loop rollouts of one task, ready for `mujoco.rollout.rollout`.

    Attributes:
      model: the task's `MjModel`, or one per rollout where the grasp moves per episode.
      initial_state: (rollouts, nstate) `STATE_SPEC` states of the classic env's resets.
      control: (rollouts, env_steps * substeps, ncontrol) `CONTROL_SPEC` vectors, each env
        step's repeated for its substeps.
      env_steps: control (env) steps per rollout.
      substeps: physics steps per env step.
    """

    model: Any
    initial_state: np.ndarray
    control: np.ndarray
    env_steps: int
    substeps: int

    @property
    def rollouts(self) -> int:
        """How many rollouts the batch holds."""
        return len(self.initial_state)


def resolve_threads(threads: int) -> int:
    """The thread count to use: `threads`, or every host core (`os.cpu_count()`) for 0."""
    return threads if threads > 0 else os.cpu_count() or 1


def _get_state(model, data, spec) -> np.ndarray:
    state = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, data, state, spec)
    return state


def episode_starts(env: ClassicToolEnv, count: int, seed: int) -> tuple[Any, ...]:
    """Resets `env` `count` times from `seed`; returns each start's model, state, ctrl, mocap.

    Returns:
      (model, states (count, nstate), ctrls (count, nu), mocaps (count, 7)): `env.model`, or
      a copy per start where a moving grasp moves the tool body at each reset; the
      `STATE_SPEC` state; the servo targets (the start pose); the screw's mocap pose.
    """
    mocap_spec = mujoco.mjtState.mjSTATE_MOCAP_POS | mujoco.mjtState.mjSTATE_MOCAP_QUAT
    models, states, ctrls, mocaps = [], [], [], []
    for i in range(count):
        env.reset(seed=seed + i)
        if moving_grasp(env.config):
            models.append(copy.deepcopy(env.model))
        states.append(_get_state(env.model, env.data, STATE_SPEC))
        ctrls.append(env.data.ctrl.copy())
        mocaps.append(_get_state(env.model, env.data, mocap_spec))
    return models or env.model, np.array(states), np.array(ctrls), np.array(mocaps)


def random_targets(start: np.ndarray, env: ClassicToolEnv, steps: int, rng) -> np.ndarray:
    """Servo targets (rollouts, steps, nu): random walks from `start` within the servo range.

    Each env step moves each target by a uniform random action times the config's action
    scale, the increment that the env's random actions command, clipped to
    `tasks.CTRL_LOW`..`CTRL_HIGH`. Open loop: a blocked tool's target runs ahead of it,
    where the env's rule (`obs.next_ctrl`) restarts each increment from the measured pose.
    """
    config = env.config
    scale = np.array([config.action_scale_pos] * 3 + [config.action_scale_yaw])
    moves = scale * rng.uniform(-1.0, 1.0, (len(start), steps, len(scale)))
    targets = np.empty_like(moves)
    current = start
    for t in range(steps):
        current = np.clip(current + moves[:, t], CTRL_LOW, CTRL_HIGH)
        targets[:, t] = current
    return targets


def make_batch(
    tool: str, env_steps: int, rollouts: int, seed: int = 0, **overrides: Any
) -> RolloutBatch:
    """`rollouts` rollouts of `env_steps` env steps of `tool` from the classic env's starts.

    Args:
      tool: one of `tasks.TOOLS`.
      env_steps: control steps per rollout.
      rollouts: how many rollouts (episode starts).
      seed: the first episode's reset seed (the others follow) and the controls' seed.
      **overrides: `TaskConfig` overrides, as for `make_classic_env`.
    """
    env = make_classic_env(tool, **overrides)
    substeps = env.config.substeps
    model, states, ctrls, mocaps = episode_starts(env, rollouts, seed)
    targets = random_targets(ctrls, env, env_steps, np.random.default_rng(seed))
    screw = np.broadcast_to(mocaps[:, None], (rollouts, env_steps, mocaps.shape[1]))
    control = np.repeat(np.concatenate([targets, screw], axis=2), substeps, axis=1)
    return RolloutBatch(model, states, control, env_steps, substeps)


def make_datas(batch: RolloutBatch, threads: int) -> list:
    """One `MjData` per thread for `batch` (the models of a batch share their sizes)."""
    model = batch.model[0] if isinstance(batch.model, list) else batch.model
    return [mujoco.MjData(model) for _ in range(threads)]


def run_batch(batch: RolloutBatch, datas: list, state: np.ndarray | None = None) -> np.ndarray:
    """Steps every rollout of `batch`, spread over one thread per `MjData` in `datas`.

    Returns:
      (rollouts, env_steps * substeps, nstate): the `STATE_SPEC` state after each physics
      step (written into `state` where given).
    """
    out, _ = mj_rollout.rollout(
        batch.model,
        datas,
        batch.initial_state,
        batch.control,
        control_spec=int(CONTROL_SPEC),
        initial_warmstart=np.zeros((batch.rollouts, datas[0].qacc_warmstart.size)),
        state=state,
    )
    return out


def bench_bare_c(
    tool: str, steps: int, threads: int, repeats: int, seed: int = 0, **overrides: Any
) -> dict[str, Any]:
    """Env steps/s of bare C MuJoCo on `tool`'s model, `steps` env steps per thread.

    The steps are cut into rollouts of at most an episode (the config's `episode_length`)
    from fresh starts, as the envs reset; each thread gets as many rollouts. One untimed
    call warms up, then `repeats` timed calls; the median is reported.

    Returns:
      `threads`, `rollouts`, `rollout_env_steps`, `steps` (env steps per call), `warmup_s`,
      `times_s`, `seconds` (the median), `env_steps_per_s` and `physics_steps_per_s`.
    """
    threads = resolve_threads(threads)
    env_steps = min(steps, make_task_config(**overrides).episode_length)
    rollouts = threads * math.ceil(steps / env_steps)
    batch = make_batch(tool, env_steps, rollouts, seed, **overrides)
    datas = make_datas(batch, threads)
    nstate = batch.initial_state.shape[1]
    state = np.empty((rollouts, env_steps * batch.substeps, nstate))
    times = []
    for _ in range(repeats + 1):
        start = time.perf_counter()
        run_batch(batch, datas, state)
        times.append(time.perf_counter() - start)
    seconds = statistics.median(times[1:])
    total = rollouts * env_steps
    return {
        "threads": threads,
        "rollouts": rollouts,
        "rollout_env_steps": env_steps,
        "steps": total,
        "warmup_s": times[0],
        "times_s": times[1:],
        "seconds": seconds,
        "env_steps_per_s": total / seconds,
        "physics_steps_per_s": total * batch.substeps / seconds,
    }
