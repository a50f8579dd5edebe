"""The SAC of a task: builds a run's envs from its `TrainConfig` and hands them to the SAC.

The SAC package (`mjx_toolgym.sac`) is given its envs and knows no task; this module is the
one place that turns a run's settings into the MJX envs it trains and is evaluated on, and
into the encoding its networks see the observations in (`obs.network_inputs` of
`features`, handed to the SAC as its `input_fn`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from mjx_toolgym import obs
from mjx_toolgym.config import TrainConfig
from mjx_toolgym.env import make_env
from mjx_toolgym.sac import parallel, trainer
from mjx_toolgym.tasks import task_overrides


def make_envs(config: TrainConfig) -> tuple[Any, Any]:
    """The auto-resetting training env and the bare env of the held-out episodes.

    MuJoCo Warp sizes one contact list for all the envs of a vmapped call, so on
    `impl="warp"` each gets an env built for its own batch; on JAX the held-out env is the
    training env's unwrapped one.
    """
    overrides = task_overrides(config)
    if config.impl == "warp":
        env = make_env(config.tool, impl="warp", warp_num_envs=config.num_envs, **overrides)
        eval_env = make_env(
            config.tool,
            auto_reset=False,
            impl="warp",
            warp_num_envs=config.eval_episodes,
            **overrides,
        )
        return env, eval_env
    env = make_env(config.tool, **overrides)
    return env, env.unwrapped


def make_input_fn(config: TrainConfig) -> Callable:
    """The networks' inputs of observations under `config.features` (`obs.network_inputs`)."""
    return functools.partial(obs.network_inputs, jnp, features=config.features)


def make_train_fns(config: TrainConfig, mesh: Any = None) -> trainer.TrainFns:
    """`sac.trainer.make_train_fns` on the envs of `config` (`make_envs`) and its encoding."""
    env, eval_env = make_envs(config)
    return trainer.make_train_fns(config, env, eval_env, mesh, input_fn=make_input_fn(config))


class JittedTrainFns(NamedTuple):
    """A run's jitted programs, built as `python -m mjx_toolgym.train` builds them.

    Attributes:
      fns: the un-jitted `TrainFns` (`make_train_fns`).
      state_shape: the train state's shapes and dtypes (`jax.eval_shape` of `init`).
      shardings: the train state's shardings on the mesh.
      init: `init(key) -> state`, its output placed on `shardings`.
      epoch: `epoch(state) -> (state, metrics)`, the state donated (`trainer.jit_epoch`).
      evaluate: `evaluate(state, keys) -> metrics`.
    """

    fns: trainer.TrainFns
    state_shape: Any
    shardings: Any
    init: Callable
    epoch: Callable
    evaluate: Callable


def jit_train_fns(config: TrainConfig, mesh: Any) -> JittedTrainFns:
    """The jitted programs of a run of `config` on `mesh` (`sac.parallel.make_mesh`).

    Every runner that wants the CLI's programs takes them from here, so that equal settings
    give equal XLA programs, which JAX's persistent cache then compiles once.
    """
    fns = make_train_fns(config, mesh)
    state_shape = jax.eval_shape(fns.init, jax.random.PRNGKey(0))
    shardings = parallel.state_shardings(state_shape, mesh)
    return JittedTrainFns(
        fns=fns,
        state_shape=state_shape,
        shardings=shardings,
        init=jax.jit(fns.init, out_shardings=shardings),
        epoch=trainer.jit_epoch(fns, config, shardings),
        evaluate=jax.jit(fns.evaluate),
    )


def train(key: jax.Array, config: TrainConfig) -> tuple[trainer.TrainState, dict[str, Any]]:
    """`sac.trainer.train` on the envs of `config`: pure, jittable, vmappable over keys."""
    env, eval_env = make_envs(config)
    return trainer.train(key, config, env, eval_env, input_fn=make_input_fn(config))
