"""SAC on envs that run outside JAX: the host steps them, a jitted step records and learns.

Where the envs are JAX code, an epoch is one jitted `lax.scan` (`sac.trainer`). Envs that
step on the host (C MuJoCo, `mjx_toolgym.classic_batch`) cannot sit inside it, so
`HostEpoch` runs the epoch's steps from Python: the host env steps on the actions, then one
jitted call records the transitions, learns and picks the next actions
(`env_step.record_and_learn` and `env_step.choose_action`, the code the jitted epoch runs).
A `HostEpoch` is called like a jitted epoch, `epoch(state) -> (state, metrics)`, so the host
loop (`sac.loop.run_epochs`), the checkpoints and the held-out evaluation (on a JAX env)
are the same.

A host env has `num_envs`, `observation_size`, `action_size`, `reset() -> obs` and
`step(actions) -> outcome`, the outcome holding numpy arrays `obs` (after the resets of the
envs whose episode ended), `final_obs`, `reward`, `terminated`, `truncated`, `done`,
`success` and `nonfinite` (as `env_step.StepOutcome` names them).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

from mjx_toolgym.sac import env_step, trainer

if TYPE_CHECKING:
    from mjx_toolgym.config import TrainConfig


def _first_action(parts: Any, state: trainer.TrainState, obs: jax.Array):
    """The state holding the envs' first observations, and the actions for them."""
    key, action_key, random_key = jax.random.split(state.key, 3)
    action, _ = env_step.choose_action(parts, state, obs, action_key, random_key)
    return state.replace(env_state=obs, key=key), action


def _step(parts: Any, state: trainer.TrainState, action: jax.Array, outcome, next_obs):
    """Records the step taken on `action` from `state.env_state`, learns, and acts again."""
    key, learn_key, action_key, random_key = jax.random.split(state.key, 4)
    obs = state.env_state
    step = (obs, parts.input_fn(obs), action, outcome, None)
    state, metrics = env_step.record_and_learn(
        parts, state.replace(key=key), step, next_obs, learn_key
    )
    next_action, _ = env_step.choose_action(parts, state, next_obs, action_key, random_key)
    return state, next_action, metrics


class HostEpoch:
    """`steps_per_epoch` steps of a host env with their learning: `epoch(state)`.

    The first call resets the host env (a resumed run starts new episodes); each later one
    continues its episodes.
    """

    def __init__(self, parts: Any, host_env: Any):
        self._env = host_env
        self._steps = parts.config.steps_per_epoch
        self._first = jax.jit(functools.partial(_first_action, parts), donate_argnums=0)
        # The state is donated: the replay buffer is updated in place, not copied each step.
        self._step = jax.jit(functools.partial(_step, parts), donate_argnums=0)
        self._action = None

    def __call__(self, state: trainer.TrainState):
        if self._action is None:
            # A buffer of its own for every leaf: a fresh state's target critics are its
            # critics, and one buffer cannot be donated twice.
            state = jax.tree_util.tree_map(lambda leaf: jnp.array(leaf, copy=True), state)
            state, self._action = self._first(state, jnp.asarray(self._env.reset()))
        per_step = []
        for _ in range(self._steps):
            result = self._env.step(np.asarray(self._action))
            outcome = env_step.StepOutcome(
                reward=result.reward,
                final_obs=result.final_obs,
                terminated=result.terminated,
                truncated=result.truncated,
                done=result.done,
                success=result.success,
                nonfinite=result.nonfinite,
            )
            state, self._action, metrics = self._step(state, self._action, outcome, result.obs)
            per_step.append(metrics)
        stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *per_step)
        return state, env_step.epoch_metrics(state, stacked)


def make_host_train_fns(
    config: TrainConfig, host_env: Any, eval_env: Any, input_fn: Callable | None = None
) -> trainer.TrainFns:
    """The `TrainFns` of SAC on `host_env`, its held-out episodes on the JAX env `eval_env`.

    `epoch` is a `HostEpoch` (not jittable: `sac.loop.run_epochs` calls it as it is); `init`,
    `evaluate` and `policy` are `trainer.make_train_fns`'s. One device, no asymmetric critic.

    Raises:
      ValueError: `host_env.num_envs` is not `config.num_envs`.
    """
    if host_env.num_envs != config.num_envs:
        raise ValueError(
            f"num_envs={config.num_envs}: the host env has {host_env.num_envs} envs; "
            "build it with the config's num_envs"
        )
    parts = trainer.make_parts(config, host_env, input_fn=input_fn, host=True)
    return trainer.train_fns(parts, eval_env, HostEpoch(parts, host_env))
