"""One env step's learning: its transitions into the buffer, then the gradient steps.

What the jitted epoch (`sac.trainer`) and the host epoch (`sac.host`) share once the envs
have stepped: `choose_action` acts, `record_and_learn` puts the step's transitions into the
replay buffer, updates the statistics and runs the gradient steps, and `epoch_metrics` sums
the steps' metrics into an epoch's. `parts` is the trainer's `_Parts` (the config, the
networks and optimisers, the encoding); `state` its `TrainState`.
"""

from __future__ import annotations

from typing import Any

import flax.struct
import jax
import jax.numpy as jnp

from mjx_toolgym.sac import networks, nstep, replay
from mjx_toolgym.sac.update import LEARN_METRICS, LEARNER_FIELDS, scan_gradient_steps


def _gradient_steps(parts: Any, state: Any, key: jax.Array):
    """The env step's `grad_steps_per_env_step` gradient steps, scanned."""
    config = parts.config

    def prepare(rows: jax.Array) -> replay.Transition:
        buffer = state.replay
        sampled = parts.constrain(
            replay.unpack(
                rows, buffer.obs_size, buffer.action_size, buffer.discounted, buffer.extra_size
            )
        )
        return sampled.replace(
            obs=parts.inputs(state.normalizer, sampled.obs),
            next_obs=parts.inputs(state.normalizer, sampled.next_obs),
        )

    # Every batch of this env step is drawn in one gather before the scan (the buffer is
    # fixed during it), so the gradient steps do not wait on a gather each.
    sample_key, step_key = jax.random.split(key)
    rows = replay.sample_rows(
        state.replay, sample_key, config.grad_steps_per_env_step, config.batch_size
    )
    keys = jax.random.split(step_key, config.grad_steps_per_env_step)
    state, metrics = scan_gradient_steps(
        config, parts.nets, parts.optimizers, state, prepare, keys, rows
    )
    return state, jax.tree_util.tree_map(jnp.mean, metrics)


def _learn(parts: Any, state: Any, key: jax.Array):
    """The env step's learning, gated on the buffer holding enough transitions."""
    config = parts.config

    def run(state):
        return _gradient_steps(parts, state, key)

    def skip(state):
        zero = jnp.zeros(())
        return state, {name: zero for name in LEARN_METRICS}

    ready = state.replay.size >= max(config.learning_starts, config.batch_size)
    if config.grad_steps_per_env_step == 0:
        return skip(state)
    if config.learn_gate == "select":
        learned, metrics = run(state)
        # Only the learner's fields are selected: a select over the replay buffer would be
        # a pass over all of it at every env step.
        kept = {
            name: jax.tree_util.tree_map(
                lambda new, old: jnp.where(ready, new, old),
                getattr(learned, name),
                getattr(state, name),
            )
            for name in LEARNER_FIELDS
        }
        metrics = jax.tree_util.tree_map(lambda m: jnp.where(ready, m, 0.0), metrics)
        return state.replace(**kept), metrics
    return jax.lax.cond(ready, run, skip, state)


@flax.struct.dataclass
class StepOutcome:
    """What a step of every env gave, as the learner records it (leading axis: envs).

    Attributes:
      reward: the step's reward.
      final_obs: the observation the step ended in (an ended episode's last).
      terminated: 1 where the episode ended without a bootstrap.
      truncated: 1 where it was cut (bootstrap from `final_obs`).
      done: 1 where either.
      success: 1 where the task counted as solved after the step.
      nonfinite: 1 where the physics diverged; that transition never enters the buffer.
    """

    reward: jax.Array
    final_obs: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    done: jax.Array
    success: jax.Array
    nonfinite: jax.Array


def choose_action(
    parts: Any, state: Any, obs: jax.Array, action_key: jax.Array, random_key: jax.Array
):
    """The acting policy's actions for `obs` (uniform ones during the warm-up), and its inputs."""
    config = parts.config
    inputs = parts.input_fn(obs)
    policy_action, _ = networks.sample_action(
        state.actor_params, parts.nets.actor, parts.normalize(state.normalizer, inputs), action_key
    )
    random_action = jax.random.uniform(random_key, policy_action.shape, minval=-1, maxval=1)
    action = jnp.where(state.env_steps < config.warmup_steps, random_action, policy_action)
    return action, inputs


def record_and_learn(
    parts: Any,
    state: Any,
    step: tuple[jax.Array, jax.Array, jax.Array, StepOutcome, Any],
    next_env_state: Any,
    learn_key: jax.Array,
):
    """Puts a step's transitions into the buffer, updates the statistics, then learns.

    Args:
      parts: the run's static pieces.
      state: the train state the step was taken from.
      step: `(obs, inputs, action, outcome, critic_extra)`: the observations acted on, their
        network inputs, the actions, what the step gave, and the critics' extra inputs (or
        None).
      next_env_state: what the state's `env_state` becomes (the envs after the step).
      learn_key: the key of the gradient steps.
    """
    config = parts.config
    obs, inputs, action, outcome, critic_extra = step
    transition = replay.Transition(
        obs=obs,
        action=action,
        reward=outcome.reward,
        next_obs=outcome.final_obs,
        terminated=outcome.terminated,
        truncated=outcome.truncated,
        critic_extra=critic_extra,
    )
    # A non-finite physics step was rolled back and truncated; its transition says nothing
    # about the dynamics, so it never enters the buffer (its reward is finite regardless).
    valid = outcome.nonfinite == 0
    window = state.nstep_window
    if window is not None:
        window, transition, valid = nstep.advance(window, transition, valid, config.discount)
    new_replay = replay.insert(state.replay, transition, keep=valid)
    normalizer = (
        networks.update_normalizer(state.normalizer, inputs)
        if config.normalize_obs
        else state.normalizer
    )
    episode_return = state.episode_return + outcome.reward
    done = outcome.done
    state = state.replace(
        replay=new_replay,
        normalizer=normalizer,
        env_state=next_env_state,
        episode_return=jnp.where(done > 0, 0.0, episode_return),
        env_steps=state.env_steps + config.num_envs,
        nstep_window=window,
    )
    state, learn_metrics = _learn(parts, state, learn_key)
    step_metrics = {
        "episodes": jnp.sum(done),
        "return_sum": jnp.sum(episode_return * done),
        "success_sum": jnp.sum(outcome.success * done),
        "nonfinite": jnp.sum(outcome.nonfinite),
        "reward": jnp.mean(outcome.reward),
        **learn_metrics,
    }
    return state, step_metrics


def epoch_metrics(state: Any, per_step: dict[str, jax.Array]) -> dict[str, jax.Array]:
    """An epoch's metrics from its steps' (`per_step`: leading axis steps) and its last state."""
    episodes = jnp.sum(per_step["episodes"])
    learner = (state.actor_params, state.critic_params, state.target_critic_params)
    return {
        "episodes": episodes,
        "episode_return": jnp.sum(per_step["return_sum"]) / jnp.maximum(episodes, 1),
        "episode_success": jnp.sum(per_step["success_sum"]) / jnp.maximum(episodes, 1),
        "nonfinite": jnp.sum(per_step["nonfinite"]),
        "reward": jnp.mean(per_step["reward"]),
        "alpha": jnp.exp(state.log_alpha),
        "params_finite": _all_finite((*learner, state.log_alpha)).astype(jnp.float32),
        **{k: jnp.mean(per_step[k]) for k in LEARN_METRICS},
    }


def _all_finite(tree: Any) -> jax.Array:
    """True where every leaf of `tree` is finite."""
    leaves = [jnp.all(jnp.isfinite(leaf)) for leaf in jax.tree_util.tree_leaves(tree)]
    return jnp.all(jnp.stack(leaves))
