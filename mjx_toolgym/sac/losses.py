"""SAC's losses and target update, as pure functions for the caller to jit and differentiate.

Each loss takes the parameters it is differentiated by first, so `jax.grad(loss)(params, ...)`
gives the update's gradient directly.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from mjx_toolgym.sac.networks import Params, SACNetworks, sample_action
from mjx_toolgym.sac.replay import Transition


def critic_view(obs: jax.Array, extra: jax.Array | None) -> jax.Array:
    """What the critics see at observations `obs` (the networks' inputs): `obs`, followed by
    `extra` (an asymmetric critic's `Transition.critic_extra`) where given."""
    return obs if extra is None else jnp.concatenate([obs, extra.astype(obs.dtype)], axis=-1)


def bootstrap_mask(terminated: jax.Array) -> jax.Array:
    """1 where the value of the next state counts, 0 at terminal states.

    Truncation is deliberately not an argument: a time limit ends the episode but not the
    task, so the stored true final observation is still bootstrapped from.
    """
    return 1.0 - terminated


def critic_target(
    target_critic_params: Params,
    actor_params: Params,
    log_alpha: jax.Array,
    batch: Transition,
    key: jax.Array,
    networks: SACNetworks,
    discount: float,
) -> jax.Array:
    """The soft Bellman target of `critic_loss`.

    `r + discount * bootstrap_mask * (min_i Q'_i(s', a') - alpha * log pi(a'|s'))`, `a' ~ pi(s')`.
    For n-step transitions `r` is their discounted return and `discount` each one's
    `Transition.discount`.

    Args:
      target_critic_params: the target critic's variables.
      actor_params: the actor's variables; `a'` is drawn from it at `next_obs`.
      log_alpha: log of the entropy temperature.
      batch: transitions, leading axis `B`.
      key: PRNG key for `a'`.
      networks: the modules.
      discount: the discount factor, or each transition's bootstrap factor, `(B,)`.

    Returns:
      The target, `(B,)`, without gradient.
    """
    next_action, next_log_prob = sample_action(actor_params, networks.actor, batch.next_obs, key)
    next_view = critic_view(batch.next_obs, batch.critic_extra)
    next_q = jnp.min(networks.critic.apply(target_critic_params, next_view, next_action), -1)
    soft_value = next_q - jnp.exp(log_alpha) * next_log_prob
    target = batch.reward + discount * bootstrap_mask(batch.terminated) * soft_value
    return jax.lax.stop_gradient(target)


def critic_loss(
    critic_params: Params,
    target_critic_params: Params,
    actor_params: Params,
    log_alpha: jax.Array,
    batch: Transition,
    key: jax.Array,
    networks: SACNetworks,
    discount: float,
) -> tuple[jax.Array, dict[str, Any]]:
    """Squared soft-TD error of each Q network, summed over the networks, mean over the batch.

    Args:
      critic_params: the online critic's variables (differentiated).
      target_critic_params: the target critic's variables.
      actor_params: the actor's variables.
      log_alpha: log of the entropy temperature.
      batch: transitions, leading axis `B`.
      key: PRNG key for the next action.
      networks: the modules.
      discount: the discount factor, or each transition's bootstrap factor, `(B,)`.

    Returns:
      `(loss, aux)` with `aux["q"]` the mean online Q and `aux["target"]` the mean target.
    """
    target = critic_target(
        target_critic_params, actor_params, log_alpha, batch, key, networks, discount
    )
    view = critic_view(batch.obs, batch.critic_extra)
    q = networks.critic.apply(critic_params, view, batch.action)
    loss = jnp.mean(jnp.sum(jnp.square(q - target[:, None]), axis=-1))
    return loss, {"q": jnp.mean(q), "target": jnp.mean(target)}


def actor_loss(
    actor_params: Params,
    critic_params: Params,
    log_alpha: jax.Array,
    batch_obs: jax.Array,
    key: jax.Array,
    networks: SACNetworks,
    critic_extra: jax.Array | None = None,
) -> tuple[jax.Array, dict[str, Any]]:
    """`mean(alpha * log pi(a|s) - min_i Q_i(s, a))` with `a ~ pi(s)` reparameterised.

    Args:
      actor_params: the actor's variables (differentiated).
      critic_params: the online critic's variables.
      log_alpha: log of the entropy temperature (not differentiated here).
      batch_obs: observations, `(B, obs_size)`.
      key: PRNG key for the actions.
      networks: the modules.
      critic_extra: what the critics see beside `batch_obs` (`critic_view`); None: nothing.

    Returns:
      `(loss, aux)` with `aux["entropy"]` the estimate `-mean(log_prob)` and
      `aux["log_prob"]` the `(B,)` log-probabilities, for `alpha_loss`.
    """
    action, log_prob = sample_action(actor_params, networks.actor, batch_obs, key)
    view = critic_view(batch_obs, critic_extra)
    q = jnp.min(networks.critic.apply(critic_params, view, action), axis=-1)
    alpha = jax.lax.stop_gradient(jnp.exp(log_alpha))
    loss = jnp.mean(alpha * log_prob - q)
    log_prob = jax.lax.stop_gradient(log_prob)
    return loss, {"entropy": -jnp.mean(log_prob), "log_prob": log_prob}


def alpha_loss(log_alpha: jax.Array, log_prob: jax.Array, target_entropy: float) -> jax.Array:
    """Temperature loss: its gradient raises `log_alpha` while the entropy is below target.

    Args:
      log_alpha: log of the entropy temperature (differentiated).
      log_prob: log-probabilities of the policy's actions, `(B,)`.
      target_entropy: the entropy to hold (commonly `-action_size`).

    Returns:
      The scalar loss.
    """
    return jnp.mean(-log_alpha * jax.lax.stop_gradient(log_prob + target_entropy))


def polyak_update(target: Params, online: Params, tau: float) -> Params:
    """Moves `target` a fraction `tau` of the way towards `online`, leaf by leaf."""
    return jax.tree.map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)
