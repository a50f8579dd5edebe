"""The fused gradient step (`TrainConfig.learner = "fused"`): the plain step's maths, fewer kernels.

On a GPU an epoch's thousands of sequential gradient steps are bound by the latency of the
kernels each launches, not by their work. This step computes what `update.sac_gradient_step`
computes, arranged into fewer, larger ops:

- One actor forward over the observations `s` and the next observations `s'` stacked
  (`(2, B, ...)`): its samples at `s` feed the actor's and the temperature's losses, those
  at `s'` the critics' target (without gradient). The noise is drawn with the plain step's
  keys, so the samples are the plain step's. The actor's gradient is that forward's
  vector-Jacobian product, with zero cotangents at `s'`.
- The online and the target critic are one `(2, P)` buffer, evaluated in one vmapped call
  on `(s, a)` and `(s', a')`. With `update_order="simultaneous"` the actor's critic (the
  online one at the step's start) joins the same call as a third slot; in the sequential
  order the actor reads the critic this step has updated, so that call waits for it.
- Adam and the Polyak update act on flat parameter vectors: one elementwise pass each
  rather than one per layer.

The parameters stay flat (`FlatLearner`) through an env step's gradient steps
(`scan_gradient_steps`), and the train state keeps its layout: `flatten` and `unflatten`
run once per env step around the scan, so checkpoints, the select gate and the export see
the plain learner's pytrees. Stacking along a new leading axis rather than concatenating
the batches keeps each batch's sharding (`parallel.batch_constraint`) as it is.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import flax.struct
import jax
import jax.numpy as jnp
import optax
from jax.flatten_util import ravel_pytree

from mjx_toolgym.sac import losses, networks
from mjx_toolgym.sac.replay import Transition

if TYPE_CHECKING:  # the settings' dataclass sits above the algorithm (mjx_toolgym.config)
    from mjx_toolgym.config import TrainConfig


@flax.struct.dataclass
class FlatLearner:
    """The learner's fields of a train state, each network's parameters as one vector.

    Attributes:
      actor: the actor's parameters, `(P_actor,)`.
      critics: the online critic's parameters (row 0) and the target critic's (row 1),
        `(2, P_critic)`.
      log_alpha: log of the temperature.
      actor_opt: the actor's optimiser state, its parameter-shaped parts flat.
      critic_opt: the online critic's, likewise.
      alpha_opt: the temperature's.
      grad_steps: gradient steps taken.
      eval_actor: the averaged actor (`update.average_actor`), flat, or None.
    """

    actor: jax.Array
    critics: jax.Array
    log_alpha: jax.Array
    actor_opt: Any
    critic_opt: Any
    alpha_opt: Any
    grad_steps: jax.Array
    eval_actor: jax.Array | None = None


@flax.struct.dataclass
class Unravel:
    """Maps flat parameter vectors back to the networks' parameter trees (static)."""

    actor: Callable = flax.struct.field(pytree_node=False)
    critic: Callable = flax.struct.field(pytree_node=False)
    actor_def: Any = flax.struct.field(pytree_node=False)
    critic_def: Any = flax.struct.field(pytree_node=False)


def _is_params(treedef: Any) -> Callable[[Any], bool]:
    return lambda node: jax.tree_util.tree_structure(node) == treedef


def _ravel_like(opt_state: Any, treedef: Any) -> Any:
    """`opt_state` with each subtree shaped like the parameters (Adam's moments) flat."""
    is_params = _is_params(treedef)
    return jax.tree_util.tree_map(
        lambda node: ravel_pytree(node)[0] if is_params(node) else node,
        opt_state,
        is_leaf=is_params,
    )


def _unravel_like(flat_state: Any, template: Any, unravel: Callable, treedef: Any) -> Any:
    """The inverse of `_ravel_like`, given the original state's structure as `template`."""
    is_params = _is_params(treedef)
    return jax.tree_util.tree_map(
        lambda node, flat: unravel(flat) if is_params(node) else flat,
        template,
        flat_state,
        is_leaf=is_params,
    )


def flatten(state: Any) -> tuple[FlatLearner, Unravel]:
    """The learner of a train state (`sac.trainer.TrainState`) as flat vectors, and their maps."""
    actor, unravel_actor = ravel_pytree(state.actor_params)
    online, unravel_critic = ravel_pytree(state.critic_params)
    target, _ = ravel_pytree(state.target_critic_params)
    unravel = Unravel(
        actor=unravel_actor,
        critic=unravel_critic,
        actor_def=jax.tree_util.tree_structure(state.actor_params),
        critic_def=jax.tree_util.tree_structure(state.critic_params),
    )
    averaged = state.eval_actor_params
    learner = FlatLearner(
        actor=actor,
        critics=jnp.stack([online, target]),
        log_alpha=state.log_alpha,
        actor_opt=_ravel_like(state.actor_opt, unravel.actor_def),
        critic_opt=_ravel_like(state.critic_opt, unravel.critic_def),
        alpha_opt=state.alpha_opt,
        grad_steps=state.grad_steps,
        eval_actor=None if averaged is None else ravel_pytree(averaged)[0],
    )
    return learner, unravel


def unflatten(learner: FlatLearner, unravel: Unravel, state: Any) -> Any:
    """`state` with the learner's fields taken from `learner` (the inverse of `flatten`)."""
    return state.replace(
        actor_params=unravel.actor(learner.actor),
        critic_params=unravel.critic(learner.critics[0]),
        target_critic_params=unravel.critic(learner.critics[1]),
        log_alpha=learner.log_alpha,
        actor_opt=_unravel_like(
            learner.actor_opt, state.actor_opt, unravel.actor, unravel.actor_def
        ),
        critic_opt=_unravel_like(
            learner.critic_opt, state.critic_opt, unravel.critic, unravel.critic_def
        ),
        alpha_opt=learner.alpha_opt,
        grad_steps=learner.grad_steps,
        eval_actor_params=None if learner.eval_actor is None else unravel.actor(learner.eval_actor),
    )


def _q_values(nets, unravel: Unravel, critics: jax.Array, obs: jax.Array, actions: jax.Array):
    """The critics of each row of `critics` on the inputs of the same slot: `(k, B, 2)`."""

    def one(flat, slot_obs, slot_actions):
        return nets.critic.apply(unravel.critic(flat), slot_obs, slot_actions)

    return jax.vmap(one)(critics, obs, actions)


def _critic_loss(q: jax.Array, target: jax.Array) -> jax.Array:
    """`losses.critic_loss`'s squared soft-TD error, summed over the twins, mean over the batch."""
    return jnp.mean(jnp.sum(jnp.square(q - target[:, None]), axis=-1))


def _critic_views(batch: Transition, both_obs: jax.Array) -> tuple[jax.Array, jax.Array]:
    """What the critics see at the batch's observations and at both stacked (`both_obs`):
    the same inputs, with an asymmetric critic's extra ones after them (`losses.critic_view`).

    Without one these are the very arrays given, so the default step's program is unchanged.
    """
    if batch.critic_extra is None:
        return batch.obs, both_obs
    critic_obs = losses.critic_view(batch.obs, batch.critic_extra)
    next_critic_obs = losses.critic_view(batch.next_obs, batch.critic_extra)
    return critic_obs, jnp.stack([critic_obs, next_critic_obs])


def _sample_actions(nets, unravel: Unravel, learner: FlatLearner, both_obs, shape, key):
    """The actor's squashed actions and log-probabilities on `both_obs` (the batch's
    observations and next observations, stacked), with their VJP in the flat actor;
    `shape` is the batch's action shape.

    The noise is drawn as the plain step draws it: the current actions from the second half
    of `key`, the next ones from the first.
    """
    critic_key, actor_key = jax.random.split(key)
    noise = jnp.stack([jax.random.normal(actor_key, shape), jax.random.normal(critic_key, shape)])

    def act(actor_flat):
        mean, log_std = nets.actor.apply(unravel.actor(actor_flat), both_obs)
        u = mean + jnp.exp(log_std) * noise
        return jnp.tanh(u), networks.tanh_gaussian_log_prob(mean, log_std, u)

    return jax.vjp(act, learner.actor)


def _update_actor_and_temperature(
    config: TrainConfig,
    optimizers: Any,
    learner: FlatLearner,
    actor_grads: jax.Array,
    log_prob: jax.Array,
    target_entropy: jax.Array,
) -> tuple[FlatLearner, jax.Array]:
    """The actor's optimiser step, its average (where kept) and the temperature's step."""
    updates, actor_opt = optimizers.actor.update(actor_grads, learner.actor_opt)
    actor = optax.apply_updates(learner.actor, updates)
    alpha_loss, alpha_grad = jax.value_and_grad(losses.alpha_loss)(
        learner.log_alpha, log_prob, target_entropy
    )
    updates, alpha_opt = optimizers.alpha.update(alpha_grad, learner.alpha_opt)
    averaged = learner.eval_actor
    if averaged is not None:
        averaged = losses.polyak_update(averaged, actor, config.eval_actor_tau)
    learner = learner.replace(
        actor=actor,
        log_alpha=optax.apply_updates(learner.log_alpha, updates),
        actor_opt=actor_opt,
        alpha_opt=alpha_opt,
        grad_steps=learner.grad_steps + 1,
        eval_actor=averaged,
    )
    return learner, alpha_loss


def gradient_step(
    config: TrainConfig,
    nets: networks.SACNetworks,
    optimizers: Any,
    unravel: Unravel,
    learner: FlatLearner,
    batch: Transition,
    key: jax.Array,
    target_entropy: jax.Array,
) -> tuple[FlatLearner, dict[str, jax.Array]]:
    """One SAC update on one batch, the plain step's maths (`update.sac_gradient_step`).

    Args:
      config: the run's settings (`discount`, `tau`, `update_order`, `eval_actor_tau`).
      nets: the modules.
      optimizers: their optax transformations (`update.Optimizers`).
      unravel: `flatten`'s maps of the state this learner came from.
      learner: the learner before the step.
      batch: transitions with normalised observations, leading axis `B`.
      key: PRNG key of the step's sampled actions (split as the plain step splits it).
      target_entropy: the temperature's target (`update.target_entropy_at`).

    Returns:
      The learner after the step and the step's losses, mean Q and entropy estimate.
    """
    both_obs = jnp.stack([batch.obs, batch.next_obs])
    critic_obs, both_critic_obs = _critic_views(batch, both_obs)
    (actions, log_probs), actor_vjp = _sample_actions(
        nets, unravel, learner, both_obs, batch.action.shape, key
    )
    action, next_action = actions[0], jax.lax.stop_gradient(actions[1])
    log_prob, next_log_prob = log_probs[0], log_probs[1]
    alpha = jnp.exp(learner.log_alpha)
    discount = config.discount if batch.discount is None else batch.discount
    soft_mask = discount * losses.bootstrap_mask(batch.terminated)
    simultaneous = config.update_order == "simultaneous"

    def objective(critics, action, log_prob):
        """The critics' loss, plus (simultaneous) the actor's on the third slot."""
        slots, obs, taken = critics, both_critic_obs, jnp.stack([batch.action, next_action])
        if simultaneous:
            # The actor's critic is the starting online one, and its loss trains no critic.
            slots = jnp.concatenate([critics, jax.lax.stop_gradient(critics[:1])])
            obs = jnp.concatenate([both_critic_obs, critic_obs[None]])
            taken = jnp.concatenate([taken, action[None]])
        q = _q_values(nets, unravel, slots, obs, taken)
        soft_value = _twin_min(q[1]) - alpha * next_log_prob
        target = jax.lax.stop_gradient(batch.reward + soft_mask * soft_value)
        critic_loss = _critic_loss(q[0], target)
        actor_loss = 0.0
        if simultaneous:
            actor_loss = _actor_loss(q[2], log_prob, alpha)
        return critic_loss + actor_loss, (critic_loss, actor_loss, jnp.mean(q[0]))

    grads, (critic_loss, actor_loss, q_mean) = jax.grad(
        objective, argnums=(0, 1, 2) if simultaneous else 0, has_aux=True
    )(learner.critics, action, log_prob)
    critic_grads, d_action, d_log_prob = grads if simultaneous else (grads, None, None)
    updates, critic_opt = optimizers.critic.update(critic_grads[0], learner.critic_opt)
    online = optax.apply_updates(learner.critics[0], updates)
    target = losses.polyak_update(learner.critics[1], online, config.tau)
    if not simultaneous:

        def actor_objective(action, log_prob):
            q = _q_values(nets, unravel, online[None], critic_obs[None], action[None])[0]
            return _actor_loss(q, log_prob, alpha)

        actor_loss, (d_action, d_log_prob) = jax.value_and_grad(actor_objective, argnums=(0, 1))(
            action, log_prob
        )
    # Only the current observations' actions carry the actor's loss; the next ones' none.
    (actor_grads,) = actor_vjp(
        (
            jnp.stack([d_action, jnp.zeros_like(d_action)]),
            jnp.stack([d_log_prob, jnp.zeros_like(d_log_prob)]),
        )
    )
    log_prob = jax.lax.stop_gradient(log_prob)
    learner, alpha_loss = _update_actor_and_temperature(
        config, optimizers, learner, actor_grads, log_prob, target_entropy
    )
    learner = learner.replace(critics=jnp.stack([online, target]), critic_opt=critic_opt)
    metrics = {
        "critic_loss": critic_loss,
        "actor_loss": actor_loss,
        "alpha_loss": alpha_loss,
        "q": q_mean,
        "entropy": -jnp.mean(log_prob),
    }
    return learner, metrics


def _twin_min(q: jax.Array) -> jax.Array:
    """The smaller of the twin critics' values, `(..., 2)` -> `(...)`.

    `jnp.min`'s value, and its gradient wherever that is defined (ties split the gradient
    in half in both). `jnp.min`'s gradient divides by the count of entries equal to the
    minimum; where XLA recomputes `q` inside another fusion with other rounding, that count
    can be 0 and the gradient NaN (seen on a CPU at XLA's backend optimisation level 0).
    `jnp.minimum`'s gradient compares the same way but never divides.
    """
    return jnp.minimum(q[..., 0], q[..., 1])


def _actor_loss(q: jax.Array, log_prob: jax.Array, alpha: jax.Array) -> jax.Array:
    """`losses.actor_loss` on the critics' values `q` (`(B, 2)`) of the sampled actions."""
    return jnp.mean(jax.lax.stop_gradient(alpha) * log_prob - _twin_min(q))


def scan_gradient_steps(
    config: TrainConfig,
    nets: networks.SACNetworks,
    optimizers: Any,
    state: Any,
    prepare: Callable[[jax.Array], Transition],
    keys: jax.Array,
    rows: jax.Array,
    target_entropy: jax.Array,
) -> tuple[Any, dict[str, jax.Array]]:
    """An env step's gradient steps on the flat learner, scanned over `(keys, rows)`.

    Args:
      config, nets, optimizers, target_entropy: as `gradient_step` takes them.
      state: the train state (`sac.trainer.TrainState`) before the steps.
      prepare: maps one batch's packed replay rows to its `Transition` of network inputs.
      keys: one PRNG key per gradient step, leading axis `U`.
      rows: the batches' packed rows, leading axis `U`.

    Returns:
      The state after the `U` steps (its layout unchanged) and each step's metrics.
    """
    learner, unravel = flatten(state)

    def step(learner, key_and_rows):
        key, batch_rows = key_and_rows
        batch = prepare(batch_rows)
        return gradient_step(config, nets, optimizers, unravel, learner, batch, key, target_entropy)

    learner, metrics = jax.lax.scan(step, learner, (keys, rows))
    return unflatten(learner, unravel, state), metrics
