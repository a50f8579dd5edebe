"""SAC on thousands of parallel envs: the train state and the jitted epoch.

One epoch is a single jitted function: a `lax.scan` over `steps_per_epoch` steps of the
vmapped env, each followed by `grad_steps_per_env_step` gradient steps on batches drawn from
the device-resident replay buffer. The algorithm is handed its envs (brax's `Env` API, the
training env auto-resetting) and, optionally, `input_fn`, what its networks see of an
observation: it knows no task. `train(key, config, env)` chains `init` and
epochs in one `lax.scan`, so it is pure and vmaps over seeds; `sac.loop.run_epochs` calls
the same `init` and `epoch` from a host loop that logs, evaluates and checkpoints.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import flax.struct
import jax
import jax.numpy as jnp

from mjx_toolgym.sac import networks, nstep, replay
from mjx_toolgym.sac.env_step import StepOutcome, choose_action, epoch_metrics, record_and_learn
from mjx_toolgym.sac.update import (
    Optimizers,
    eval_actor,
    init_eval_actor,
    make_networks,
    make_optimizers,
)

if TYPE_CHECKING:  # the settings' dataclass sits above the algorithm (mjx_toolgym.config)
    from mjx_toolgym.config import TrainConfig

LEARN_GATES = ("cond", "select")
"""Values of `TrainConfig.learn_gate`."""
CUDA_GRAPHS = {
    "xla": {},
    "off": {"xla_gpu_enable_command_buffer": ""},
    "kernels": {"xla_gpu_enable_command_buffer": "FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN"},
}
"""Values of `TrainConfig.cuda_graphs`: the XLA compile options each gives the epoch.

XLA on a GPU records runs of kernels as CUDA graphs ("command buffers"). "xla" keeps its
default set, which includes the bodies of `while` loops and conditionals; "kernels" keeps
the graphs of plain kernels and library calls but none for control flow; "off" records none.
Other devices ignore these options."""
EVAL_SEED_BASE = 2**30
"""Held-out evaluation episodes use keys PRNGKey(EVAL_SEED_BASE + i): a root disjoint from
every training seed (training keys descend from PRNGKey(seed) with seed < EVAL_SEED_BASE)."""


def epoch_compiler_options(config: TrainConfig) -> dict[str, str]:
    """The XLA compile options of the jitted epoch (`jax.jit(..., compiler_options=...)`)."""
    return dict(CUDA_GRAPHS[config.cuda_graphs])


def jit_epoch(fns: TrainFns, config: TrainConfig, shardings: Any = None) -> Callable:
    """The epoch as every runner jits it: the state donated, the config's compile options.

    Args:
      fns: `make_train_fns(config)`.
      config: the run's settings (`cuda_graphs`).
      shardings: the train state's shardings (`parallel.state_shardings`) to pin the state
        to on the way in and out; None leaves placement to JAX (one device).

    Returns:
      `epoch_fn(state) -> (state, metrics)`; the state passed in is consumed.
    """
    placement = (
        {}
        if shardings is None
        else {
            "in_shardings": (shardings,),
            "out_shardings": (shardings, None),
        }
    )
    return jax.jit(
        fns.epoch, donate_argnums=0, compiler_options=epoch_compiler_options(config), **placement
    )


@flax.struct.dataclass
class TrainState:
    """Everything that changes during training; a plain pytree (jit, vmap and orbax see it).

    `eval_actor_params` is the moving average of the actor that is evaluated and exported
    when `TrainConfig.eval_actor_tau` is on (`update.average_actor`), and None, no leaf at
    all, when it is off. `nstep_window` holds each env's last steps while `TrainConfig.n_step`
    is above 1 (`sac.nstep`), and is None otherwise.
    """

    actor_params: Any
    critic_params: Any
    target_critic_params: Any
    log_alpha: jax.Array
    actor_opt: Any
    critic_opt: Any
    alpha_opt: Any
    normalizer: networks.NormalizerState
    replay: replay.ReplayState
    env_state: Any
    episode_return: jax.Array
    key: jax.Array
    env_steps: jax.Array
    grad_steps: jax.Array
    eval_actor_params: Any = None
    nstep_window: Any = None


@flax.struct.dataclass
class TrainFns:
    """The jittable functions of one configuration (static: build once per run)."""

    init: Callable = flax.struct.field(pytree_node=False)
    epoch: Callable = flax.struct.field(pytree_node=False)
    evaluate: Callable = flax.struct.field(pytree_node=False)
    policy: Callable = flax.struct.field(pytree_node=False)
    env: Any = flax.struct.field(pytree_node=False)


def nonfinite_metrics(metrics: dict[str, Any]) -> list[str]:
    """Names of the epoch metrics that say the learner diverged (empty: all is well).

    A metric counts if any of its values is non-finite; the `params_finite` flag counts as
    "parameters" when it is 0 anywhere (a blow-up that has not reached the losses yet).
    Works on host arrays or floats, one run or a leading axis of seeds.
    """
    import numpy as np

    bad = [k for k, v in metrics.items() if not np.all(np.isfinite(np.asarray(v)))]
    if "params_finite" in metrics and not np.all(np.asarray(metrics["params_finite"])):
        bad.append("parameters")
    return bad


def eval_keys(count: int) -> jax.Array:
    """The fixed held-out evaluation keys (disjoint from every training seed's stream)."""
    return jax.vmap(jax.random.PRNGKey)(EVAL_SEED_BASE + jnp.arange(count))


@dataclasses.dataclass(frozen=True)
class CriticExtra:
    """What the critics see beside the networks' inputs: an asymmetric critic.

    The actor, its evaluation and its export never see these; the replay keeps them beside
    each transition (`replay.Transition.critic_extra`) and the critics read them at its
    observation and at its next one alike.

    Attributes:
      fn: maps the vmapped env state before a step to `(num_envs, size)` float32 inputs
        (constant over an episode, so that they hold at the transition's next observation
        too: an auto-reset replaces the state's after the step).
      size: how many inputs.
    """

    fn: Callable
    size: int


@flax.struct.dataclass
class _Parts:
    """The static pieces the jitted functions close over (built once per run)."""

    config: Any = flax.struct.field(pytree_node=False)
    nets: networks.SACNetworks = flax.struct.field(pytree_node=False)
    optimizers: Optimizers = flax.struct.field(pytree_node=False)
    env: Any = flax.struct.field(pytree_node=False)
    constrain: Callable = flax.struct.field(pytree_node=False)
    input_fn: Callable = flax.struct.field(pytree_node=False)
    input_size: int = flax.struct.field(pytree_node=False)
    critic_extra: CriticExtra | None = flax.struct.field(pytree_node=False, default=None)
    host: bool = flax.struct.field(pytree_node=False, default=False)

    @property
    def extra_size(self) -> int:
        return 0 if self.critic_extra is None else self.critic_extra.size

    def normalize(self, normalizer: Any, inputs: jax.Array) -> jax.Array:
        return networks.normalize(normalizer, inputs) if self.config.normalize_obs else inputs

    def inputs(self, normalizer: Any, obs: jax.Array) -> jax.Array:
        """The networks' normalised inputs for observations `obs` (`input_fn`)."""
        return self.normalize(normalizer, self.input_fn(obs))


def _init(parts: _Parts, key: jax.Array) -> TrainState:
    """A fresh train state: networks, optimisers, an empty buffer and reset envs."""
    config, env = parts.config, parts.env
    obs_size, action_size = env.observation_size, env.action_size
    key, actor_key, env_key = jax.random.split(key, 3)
    actor_params, critic_params = networks.init_params(
        parts.nets, actor_key, parts.input_size, action_size, parts.extra_size
    )
    log_alpha = jnp.asarray(math.log(config.init_alpha), jnp.float32)
    if parts.host:
        # Host envs hold their own physics: the state keeps their observations, which the
        # host epoch fills in (`sac.host`).
        env_state = jnp.zeros((config.num_envs, obs_size), jnp.float32)
    else:
        env_state = jax.vmap(env.reset)(jax.random.split(env_key, config.num_envs))
    return TrainState(
        actor_params=actor_params,
        critic_params=critic_params,
        target_critic_params=critic_params,
        log_alpha=log_alpha,
        actor_opt=parts.optimizers.actor.init(actor_params),
        critic_opt=parts.optimizers.critic.init(critic_params),
        alpha_opt=parts.optimizers.alpha.init(log_alpha),
        normalizer=networks.init_normalizer(parts.input_size),
        replay=replay.init_replay(
            config.buffer_capacity,
            obs_size,
            action_size,
            discounted=config.n_step > 1,
            extra_size=parts.extra_size,
        ),
        env_state=env_state,
        episode_return=jnp.zeros((config.num_envs,)),
        key=key,
        env_steps=jnp.zeros((), jnp.int32),
        grad_steps=jnp.zeros((), jnp.int32),
        eval_actor_params=init_eval_actor(config, actor_params),
        nstep_window=nstep.init_window(
            config.n_step, config.num_envs, obs_size, action_size, parts.extra_size
        ),
    )


def _env_step(parts: _Parts, state: TrainState, _):
    """One step of every env, its transitions into the buffer, then the learning."""
    key, action_key, random_key, learn_key = jax.random.split(state.key, 4)
    obs = state.env_state.obs
    action, inputs = choose_action(parts, state, obs, action_key, random_key)
    next_env_state = jax.vmap(parts.env.step)(state.env_state, action)
    info = next_env_state.info
    outcome = StepOutcome(
        reward=next_env_state.reward,
        final_obs=info["final_obs"],
        terminated=info["terminated"],
        truncated=info["truncated"],
        done=next_env_state.done,
        success=next_env_state.metrics["success"],
        nonfinite=next_env_state.metrics["nonfinite"],
    )
    extra = None if parts.critic_extra is None else parts.critic_extra.fn(state.env_state)
    step = (obs, inputs, action, outcome, extra)
    return record_and_learn(parts, state.replace(key=key), step, next_env_state, learn_key)


def _epoch(parts: _Parts, state: TrainState):
    """`steps_per_epoch` env steps scanned, and the epoch's metrics."""
    step = functools.partial(_env_step, parts)
    state, per_step = jax.lax.scan(step, state, None, length=parts.config.steps_per_epoch)
    return state, epoch_metrics(state, per_step)


def _policy(parts: _Parts, actor_params: Any, normalizer: Any, obs: jax.Array) -> jax.Array:
    """Deterministic action (tanh of the mean) for observations as the env gives them."""
    return networks.deterministic_action(
        actor_params, parts.nets.actor, parts.inputs(normalizer, obs)
    )


def _evaluate(parts: _Parts, policy: Callable, bare_env: Any, actor_params, normalizer, keys):
    """Deterministic policy on held-out episodes: success rate, final errors, length."""
    config = parts.config
    if config.impl == "warp" and keys.shape[0] > config.eval_episodes:
        raise ValueError(
            f"keys={keys.shape[0]}: impl 'warp' evaluates at most "
            f"eval_episodes={config.eval_episodes} episodes per call (its contact list is "
            "sized for them); raise eval_episodes"
        )
    start = jax.vmap(bare_env.reset)(keys)

    def step_unless_ended(state, action, ended):
        """One env's step; an ended episode keeps its last state (one env, under vmap)."""
        stepped = bare_env.step(state, action)
        kept = jax.tree_util.tree_map(
            lambda new, old: jnp.where(ended, old, new),
            stepped.replace(pipeline_state=None),
            state.replace(pipeline_state=None),
        )
        # The physics state through `Data.where`: Warp's contact list is shared by the
        # batch, so a per-leaf where would give it a per-env axis.
        return kept.replace(
            pipeline_state=stepped.pipeline_state.where(ended, state.pipeline_state)
        ), stepped.done

    def body(carry, _):
        state, ended, length = carry
        action = policy(actor_params, normalizer, state.obs)
        state, stepped_done = jax.vmap(step_unless_ended)(state, action, ended)
        length = length + (1 - ended)
        return (state, ended | (stepped_done > 0), length), None

    init_carry = (start, jnp.zeros(keys.shape[0], bool), jnp.zeros(keys.shape[0]))
    (final, _, length), _ = jax.lax.scan(body, init_carry, None, config.episode_length)
    return {
        "eval_success": jnp.mean(final.metrics["success"]),
        "eval_pos_error": jnp.mean(final.metrics["pos_error"]),
        "eval_yaw_error": jnp.mean(final.metrics["yaw_error"]),
        "eval_length": jnp.mean(length),
    }


def make_train_fns(
    config: TrainConfig,
    env: Any,
    eval_env: Any = None,
    mesh: Any = None,
    input_fn: Callable | None = None,
    critic_extra: CriticExtra | None = None,
) -> TrainFns:
    """Builds the networks and optimisers of `config` and the functions that train on `env`.

    Args:
      config: the run's settings (a `mjx_toolgym.config.TrainConfig`).
      env: the training env (brax's `Env` API; it must reset itself and put `final_obs`,
        `terminated` and `truncated` in `info`, as `env.AutoResetEnv` does).
      eval_env: the env of the held-out episodes, stepped without resets; None takes
        `env.unwrapped`.
      mesh: a `jax.sharding.Mesh` from `parallel.make_mesh` to train data-parallel on (each
        gradient step's batch is split along its `data` axis); None for one device.
      input_fn: maps observations (..., obs_size) to the networks' inputs (..., input size),
        the encoding of `config.features` (the task's layer passes `obs.network_inputs`, as
        `mjx_toolgym.training` does); None: the observations themselves. The replay buffer
        keeps observations; the normaliser's statistics and every network call see inputs.
      critic_extra: the critics' further inputs (`CriticExtra`, an asymmetric critic);
        None: the critics see what the actor sees.
    """
    from mjx_toolgym.sac import parallel

    if mesh is not None:
        parallel.check_mesh_fits(config, mesh.size)
    parts = make_parts(config, env, parallel.batch_constraint(mesh), input_fn, critic_extra)
    bare_env = env.unwrapped if eval_env is None else eval_env
    return train_fns(parts, bare_env, functools.partial(_epoch, parts))


def make_parts(
    config: TrainConfig,
    env: Any,
    constrain: Callable = lambda batch: batch,
    input_fn: Callable | None = None,
    critic_extra: CriticExtra | None = None,
    host: bool = False,
) -> _Parts:
    """The networks, optimisers and encoding of `config` for envs like `env`.

    Args:
      config, input_fn, critic_extra: as `make_train_fns` takes them.
      env: the training env (brax's `Env` API), or with `host` an object with
        `observation_size` and `action_size` whose envs run outside JAX (`sac.host`).
      constrain: the sharding constraint of a batch (`parallel.batch_constraint`).
      host: the train state keeps the envs' observations, not their states.
    """
    if input_fn is None and config.features != "raw":
        raise ValueError(f"features={config.features!r} needs the input_fn of its encoding")
    input_fn = input_fn or (lambda obs: obs)
    probe = jax.ShapeDtypeStruct((1, env.observation_size), jnp.float32)
    input_size = jax.eval_shape(input_fn, probe).shape[-1]
    return _Parts(
        config=config,
        nets=make_networks(config, input_size, env.action_size),
        optimizers=make_optimizers(config),
        env=env,
        constrain=constrain,
        input_fn=input_fn,
        input_size=input_size,
        critic_extra=critic_extra,
        host=host,
    )


def train_fns(parts: _Parts, bare_env: Any, epoch: Callable) -> TrainFns:
    """The `TrainFns` of `parts`: held-out episodes on `bare_env`, `epoch` as the epoch."""
    policy = functools.partial(_policy, parts)
    return TrainFns(
        init=functools.partial(_init, parts),
        epoch=epoch,
        evaluate=functools.partial(_evaluate, parts, policy, bare_env),
        policy=policy,
        env=parts.env,
    )


def train(
    key: jax.Array,
    config: TrainConfig,
    env: Any,
    eval_env: Any = None,
    input_fn: Callable | None = None,
    critic_extra: CriticExtra | None = None,
) -> tuple[TrainState, dict[str, jax.Array]]:
    """Trains from `key` for `config.num_epochs` epochs: pure, jittable, vmappable over keys.

    `env`, `eval_env`, `input_fn` and `critic_extra` are `make_train_fns`'s.

    Returns:
      The final state and the per-epoch metrics (leading axis: epochs), with the held-out
      evaluation of the final policy (`update.eval_actor`) under `final_eval`.
    """
    fns = make_train_fns(config, env, eval_env, input_fn=input_fn, critic_extra=critic_extra)
    state = fns.init(key)
    state, history = jax.lax.scan(lambda s, _: fns.epoch(s), state, None, config.num_epochs)
    history["final_eval"] = fns.evaluate(
        eval_actor(state), state.normalizer, eval_keys(config.eval_episodes)
    )
    return state, history
