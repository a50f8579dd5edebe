"""The SAC of a task: builds a run's envs from its `TrainConfig` and hands them to the SAC.

The SAC package (`mjx_toolgym.sac`) is given its envs and knows no task; this module is the
one place that turns a run's settings into the MJX envs it trains and is evaluated on, and
into the encoding its networks see the observations in (`obs.network_inputs` of
`features`, handed to the SAC as its `input_fn`).
"""

from __future__ import annotations

import concurrent.futures
import functools
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from mjx_toolgym import obs
from mjx_toolgym.config import TrainConfig
from mjx_toolgym.env import make_env
from mjx_toolgym.sac import parallel, trainer
from mjx_toolgym.tasks import make_task_config, task_overrides

GRASP_SIZE = 3
"""The moving grasp's (dx, dy, dyaw): what an asymmetric critic sees beside the inputs."""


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


def make_critic_extra(config: TrainConfig) -> trainer.CriticExtra | None:
    """The asymmetric critic's extra inputs (`asymmetric_critic`), None without one.

    The true grasp offset (`info["grasp"]`, fixed for an episode), divided by the moving
    grasp's ranges so that each lies in [-1, 1] as the normalised inputs do.
    """
    if not config.asymmetric_critic:
        return None
    task = make_task_config(**task_overrides(config))
    pos, yaw = task.grasp_pos_range, task.grasp_yaw_range
    scale = jnp.asarray([pos, pos, yaw], jnp.float32)
    return trainer.CriticExtra(fn=lambda state: state.info["grasp"] / scale, size=GRASP_SIZE)


def make_train_fns(config: TrainConfig, mesh: Any = None) -> trainer.TrainFns:
    """`sac.trainer.make_train_fns` on the envs of `config` (`make_envs`) and its encoding.

    On `impl="classic"` the training envs are C MuJoCo's (`classic_batch.BatchedClassicEnv`,
    seeded by the run's seed) and the epoch is a `sac.host.HostEpoch`; the held-out
    episodes still run in MJX, as every run's do.
    """
    if config.impl == "classic":
        from mjx_toolgym.classic_batch import BatchedClassicEnv
        from mjx_toolgym.sac import host

        task = make_task_config(**task_overrides(config))
        host_env = BatchedClassicEnv(config.tool, task, config.num_envs, seed=config.seed)
        eval_env = make_env(config.tool, auto_reset=False, **task_overrides(config))
        return host.make_host_train_fns(config, host_env, eval_env, make_input_fn(config))
    env, eval_env = make_envs(config)
    return trainer.make_train_fns(
        config,
        env,
        eval_env,
        mesh,
        input_fn=make_input_fn(config),
        critic_extra=make_critic_extra(config),
    )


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
    # A host epoch (impl "classic") steps its envs from Python and jits its own parts.
    host = config.impl == "classic"
    return JittedTrainFns(
        fns=fns,
        state_shape=state_shape,
        shardings=shardings,
        init=jax.jit(fns.init, out_shardings=shardings),
        epoch=fns.epoch if host else trainer.jit_epoch(fns, config, shardings),
        evaluate=jax.jit(fns.evaluate),
    )


def lowerings(
    programs: JittedTrainFns, key: jax.Array, held_out: jax.Array
) -> dict[str, Callable[[], jax.stages.Lowered]]:
    """Each of a run's programs lowered on the arguments the run will call it with.

    The epoch's state and the evaluation's parameters are abstract (`state_shape` on
    `shardings`, as `init` places them), so nothing need run first; `key` and `held_out` are
    the run's own, uncommitted as the run passes them. The programs are then the ones a call
    would have compiled: the same XLA programs (and so the same persistent-cache entries),
    donation and shardings. Lowered on the bare shapes instead, the epoch's XLA text
    differs from a call's (not in what it computes), and so does its cache entry.

    Args:
      programs: `jit_train_fns`'s.
      key: the key `init` is called with.
      held_out: the held-out evaluation keys (`trainer.eval_keys`).

    Returns:
      name ("init", "epoch", "evaluate") -> a function that lowers that program; no "epoch"
      for a host epoch (impl "classic").
    """
    state = jax.tree_util.tree_map(
        lambda leaf, sharding: jax.ShapeDtypeStruct(leaf.shape, leaf.dtype, sharding=sharding),
        programs.state_shape,
        programs.shardings,
    )
    lower_fns = {
        "init": lambda: programs.init.lower(key),
        "epoch": lambda: programs.epoch.lower(state),
        "evaluate": lambda: programs.evaluate.lower(state.actor_params, state.normalizer, held_out),
    }
    if not hasattr(programs.epoch, "lower"):
        del lower_fns["epoch"]  # a host epoch: its jitted parts compile at its first call
    return lower_fns


def _timed_compile(lowered: jax.stages.Lowered, lower_s: float) -> tuple[Any, float]:
    """The compiled program and its seconds, lowering included."""
    tick = time.perf_counter()
    return lowered.compile(), lower_s + time.perf_counter() - tick


def compile_ahead(
    lower_fns: dict[str, Callable[[], jax.stages.Lowered]],
) -> dict[str, concurrent.futures.Future]:
    """Starts compiling every program of `lower_fns` at once, each in a thread of its own.

    Each is traced and lowered here, one after the other (tracing is Python, under the
    GIL), and compiled in its thread (XLA releases the GIL), so the compiles overlap each
    other and whatever the caller does meanwhile. A compile that JAX's persistent cache
    holds is loaded from it instead.

    Args:
      lower_fns: name -> a function that returns the program's `jax.stages.Lowered`.

    Returns:
      name -> a future of (the compiled program, its seconds: lowering and compile).
    """
    pool = concurrent.futures.ThreadPoolExecutor(
        max_workers=len(lower_fns), thread_name_prefix="compile"
    )
    futures = {}
    for name, lower in lower_fns.items():
        tick = time.perf_counter()
        lowered = lower()
        futures[name] = pool.submit(_timed_compile, lowered, time.perf_counter() - tick)
    pool.shutdown(wait=False)  # its threads end with their compiles
    return futures


def compiled_programs(futures: dict[str, concurrent.futures.Future]) -> tuple[dict, dict]:
    """Waits for `compile_ahead`'s compiles: (name -> compiled program, name -> seconds)."""
    done = {name: future.result() for name, future in futures.items()}
    return (
        {name: compiled for name, (compiled, _) in done.items()},
        {name: seconds for name, (_, seconds) in done.items()},
    )


def train(key: jax.Array, config: TrainConfig) -> tuple[trainer.TrainState, dict[str, Any]]:
    """`sac.trainer.train` on the envs of `config`: pure, jittable, vmappable over keys."""
    env, eval_env = make_envs(config)
    return trainer.train(
        key,
        config,
        env,
        eval_env,
        input_fn=make_input_fn(config),
        critic_extra=make_critic_extra(config),
    )
