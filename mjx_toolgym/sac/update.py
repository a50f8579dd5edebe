"""SAC's update: one gradient step of the critics, the actor and the temperature.

`sac_gradient_step` is the algorithm's maths on one batch (the losses are `sac.losses`');
`sac.trainer` calls it `grad_steps_per_env_step` times after each step of the envs.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import flax.struct
import jax
import jax.numpy as jnp
import optax

from mjx_toolgym.sac import losses, networks, replay, schedules

if TYPE_CHECKING:  # the settings' dataclass sits above the algorithm (mjx_toolgym.config)
    from mjx_toolgym.config import TrainConfig

UPDATE_ORDERS = ("sequential", "simultaneous")
"""Values of `TrainConfig.update_order`."""
LEARNER_FIELDS = (
    "actor_params",
    "critic_params",
    "target_critic_params",
    "log_alpha",
    "actor_opt",
    "critic_opt",
    "alpha_opt",
    "grad_steps",
)
"""The `TrainState` fields that a gradient step changes."""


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


def make_optimizers(config: TrainConfig) -> Optimizers:
    """The run's Adam optimisers, the actor's and the critics' on `config.lr_schedule`.

    Their rates follow `schedules.learning_rate`; the temperature's stays `alpha_lr`.
    """
    return Optimizers(
        actor=optax.adam(schedules.learning_rate(config, config.actor_lr)),
        critic=optax.adam(schedules.learning_rate(config, config.critic_lr)),
        alpha=optax.adam(config.alpha_lr),
    )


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
      config: the run's settings (`discount`, `tau`, `update_order`, the entropy target).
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
        config.discount,
    )
    updates, critic_opt = optimizers.critic.update(critic_grads, state.critic_opt)
    critic_params = optax.apply_updates(state.critic_params, updates)
    # Sequential: the actor climbs the critic it has just improved (the SAC paper's order).
    # Simultaneous: it climbs the step's starting critic, so its loss need not wait for the
    # critic's optimiser step.
    actor_critic = critic_params if config.update_order == "sequential" else state.critic_params
    (actor_loss, actor_aux), actor_grads = jax.value_and_grad(losses.actor_loss, has_aux=True)(
        state.actor_params, actor_critic, state.log_alpha, batch.obs, actor_key, nets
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
    )
    metrics = {
        "critic_loss": critic_loss,
        "actor_loss": actor_loss,
        "alpha_loss": alpha_loss,
        "q": critic_aux["q"],
        "entropy": actor_aux["entropy"],
    }
    return state, metrics


LEARN_METRICS = ("critic_loss", "actor_loss", "alpha_loss", "q", "entropy")
"""The metrics a gradient step reports (means over an env step's gradient steps)."""
