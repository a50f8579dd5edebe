"""SAC's update: one gradient step of the critics, the actor and the temperature.

`sac_gradient_step` is the algorithm's maths on one batch (the losses are `sac.losses`');
`sac.trainer` calls it `grad_steps_per_env_step` times after each step of the envs. With
`TrainConfig.eval_actor_tau` on, each step also moves an exponential moving average of the
actor (`TrainState.eval_actor_params`), the actor that the held-out evaluation, the
best-policy selection and the exported policy use (`eval_actor`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import flax.struct
import jax
import jax.numpy as jnp
import optax

from mjx_toolgym.sac import fused, losses, networks, replay, schedules

if TYPE_CHECKING:  # the settings' dataclass sits above the algorithm (mjx_toolgym.config)
    from mjx_toolgym.config import TrainConfig

UPDATE_ORDERS = ("sequential", "simultaneous")
"""Values of `TrainConfig.update_order`."""
LEARNERS = ("plain", "fused")
"""Values of `TrainConfig.learner`: `sac_gradient_step`, or `sac.fused`'s step (the same maths
in fewer kernels)."""
LEARNER_FIELDS = (
    "actor_params",
    "critic_params",
    "target_critic_params",
    "log_alpha",
    "actor_opt",
    "critic_opt",
    "alpha_opt",
    "grad_steps",
    "eval_actor_params",
)
"""The `TrainState` fields that a gradient step changes (`eval_actor_params` only when
`eval_actor_tau` is on; it is None otherwise)."""


def target_entropy_at(config: TrainConfig, env_steps: jax.Array) -> jax.Array:
    """The temperature's target entropy (all 4 action dimensions) after `env_steps` per seed.

    Constant `target_entropy_per_dim` x 4 until `target_entropy_anneal_from`, then linear to
    `target_entropy_final_per_dim` x 4 over `target_entropy_anneal_steps`, then constant.
    """
    start, final = config.target_entropy_per_dim, config.target_entropy_final_per_dim
    elapsed = jnp.asarray(env_steps, jnp.float32) - config.target_entropy_anneal_from
    if config.target_entropy_anneal_steps > 0:
        fraction = jnp.clip(elapsed / config.target_entropy_anneal_steps, 0.0, 1.0)
    else:
        fraction = (elapsed >= 0).astype(jnp.float32)
    return 4.0 * (start + (final - start) * fraction)


@flax.struct.dataclass
class Optimizers:
    """The optax transformations of the actor, the critics and the log-temperature."""

    actor: optax.GradientTransformation = flax.struct.field(pytree_node=False)
    critic: optax.GradientTransformation = flax.struct.field(pytree_node=False)
    alpha: optax.GradientTransformation = flax.struct.field(pytree_node=False)


def make_networks(config: TrainConfig, input_size: int, action_size: int) -> networks.SACNetworks:
    """The actor and critic modules of `config` (sizes, critic layout and LayerNorm, dtype)."""
    return networks.make_networks(
        input_size,
        action_size,
        config.hidden,
        config.critic_layout,
        config.critic_layernorm,
        config.matmul_dtype,
    )


def make_optimizers(config: TrainConfig) -> Optimizers:
    """The run's Adam optimisers, the actor's and the critics' on `config.lr_schedule`.

    Their rates follow `schedules.learning_rate`; the temperature's stays `alpha_lr`.
    """
    return Optimizers(
        actor=optax.adam(schedules.learning_rate(config, config.actor_lr)),
        critic=optax.adam(schedules.learning_rate(config, config.critic_lr)),
        alpha=optax.adam(config.alpha_lr),
    )


def init_eval_actor(config: TrainConfig, actor_params: Any) -> Any:
    """The averaged actor at the start: the initial actor, or None with `eval_actor_tau` 0.

    None adds no leaf to the train state, so a run without the average carries, compiles and
    checkpoints no more than a SAC without it.
    """
    return actor_params if config.eval_actor_tau > 0 else None


def average_actor(config: TrainConfig, averaged: Any, actor_params: Any) -> Any:
    """`averaged` after one gradient step: `(1 - tau) * averaged + tau * actor_params`.

    `tau` is `config.eval_actor_tau`; with it 0 there is no average (None stays None).
    """
    if config.eval_actor_tau == 0:
        return averaged
    return losses.polyak_update(averaged, actor_params, config.eval_actor_tau)


def eval_actor(state: Any) -> Any:
    """The actor that is evaluated, selected and exported: the average if the state has one.

    Args:
      state: a `sac.trainer.TrainState` (or one stacked over seeds); any object with
        `actor_params` (and, optionally, `eval_actor_params`) will do.
    """
    averaged = getattr(state, "eval_actor_params", None)
    return state.actor_params if averaged is None else averaged


def sac_gradient_step(
    config: TrainConfig,
    nets: networks.SACNetworks,
    optimizers: Optimizers,
    state: Any,
    batch: replay.Transition,
    key: jax.Array,
) -> tuple[Any, dict[str, jax.Array]]:
    """One SAC update of the critics, the actor and the temperature on one batch.

    Args:
      config: the run's settings (`discount`, `tau`, `update_order`, the entropy target,
        `eval_actor_tau`).
      nets: the modules.
      optimizers: their optax transformations.
      state: the train state (`sac.trainer.TrainState`) before the step; its env and
        replay fields are not read.
      batch: transitions with normalised observations, leading axis `B`.
      key: PRNG key of the step's sampled actions.

    Returns:
      The state after the step and the step's losses, mean Q and entropy estimate.
    """
    critic_key, actor_key = jax.random.split(key)
    (critic_loss, critic_aux), critic_grads = jax.value_and_grad(losses.critic_loss, has_aux=True)(
        state.critic_params,
        state.target_critic_params,
        state.actor_params,
        state.log_alpha,
        batch,
        critic_key,
        nets,
        config.discount if batch.discount is None else batch.discount,
    )
    updates, critic_opt = optimizers.critic.update(critic_grads, state.critic_opt)
    critic_params = optax.apply_updates(state.critic_params, updates)
    # Sequential: the actor climbs the critic it has just improved (the SAC paper's order).
    # Simultaneous: it climbs the step's starting critic, so its loss need not wait for the
    # critic's optimiser step.
    actor_critic = critic_params if config.update_order == "sequential" else state.critic_params
    (actor_loss, actor_aux), actor_grads = jax.value_and_grad(losses.actor_loss, has_aux=True)(
        state.actor_params,
        actor_critic,
        state.log_alpha,
        batch.obs,
        actor_key,
        nets,
        batch.critic_extra,
    )
    updates, actor_opt = optimizers.actor.update(actor_grads, state.actor_opt)
    actor_params = optax.apply_updates(state.actor_params, updates)
    alpha_loss, alpha_grad = jax.value_and_grad(losses.alpha_loss)(
        state.log_alpha, actor_aux["log_prob"], target_entropy_at(config, state.env_steps)
    )
    updates, alpha_opt = optimizers.alpha.update(alpha_grad, state.alpha_opt)
    log_alpha = optax.apply_updates(state.log_alpha, updates)
    state = state.replace(
        actor_params=actor_params,
        critic_params=critic_params,
        target_critic_params=losses.polyak_update(
            state.target_critic_params, critic_params, config.tau
        ),
        log_alpha=log_alpha,
        actor_opt=actor_opt,
        critic_opt=critic_opt,
        alpha_opt=alpha_opt,
        grad_steps=state.grad_steps + 1,
        eval_actor_params=average_actor(config, state.eval_actor_params, actor_params),
    )
    metrics = {
        "critic_loss": critic_loss,
        "actor_loss": actor_loss,
        "alpha_loss": alpha_loss,
        "q": critic_aux["q"],
        "entropy": actor_aux["entropy"],
    }
    return state, metrics


def scan_gradient_steps(
    config: TrainConfig,
    nets: networks.SACNetworks,
    optimizers: Optimizers,
    state: Any,
    prepare: Callable[[jax.Array], replay.Transition],
    keys: jax.Array,
    rows: jax.Array,
) -> tuple[Any, dict[str, jax.Array]]:
    """An env step's gradient steps, scanned over `(keys, rows)`, by `config.learner`.

    Args:
      config: the run's settings.
      nets: the modules.
      optimizers: their optax transformations.
      state: the train state before the steps.
      prepare: maps one batch's packed replay rows to its `Transition` of network inputs.
      keys: one PRNG key per gradient step, leading axis `U`.
      rows: the batches' packed rows, leading axis `U`.

    Returns:
      The state after the `U` steps and each step's metrics (leading axis `U`).
    """
    if config.learner == "fused":
        target_entropy = target_entropy_at(config, state.env_steps)
        return fused.scan_gradient_steps(
            config, nets, optimizers, state, prepare, keys, rows, target_entropy
        )

    def gradient_step(state: Any, key_and_rows: tuple[jax.Array, jax.Array]):
        key, batch_rows = key_and_rows
        return sac_gradient_step(config, nets, optimizers, state, prepare(batch_rows), key)

    return jax.lax.scan(gradient_step, state, (keys, rows))


LEARN_METRICS = ("critic_loss", "actor_loss", "alpha_loss", "q", "entropy")
"""The metrics a gradient step reports (means over an env step's gradient steps)."""
