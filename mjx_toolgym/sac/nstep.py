"""n-step transitions (`TrainConfig.n_step`): each env's last steps, folded into one transition.

With `n_step = n` the replay buffer holds n-step transitions rather than one-step ones:
`(s_t, a_t, r_t + g r_{t+1} + ... + g^(m-1) r_{t+m-1}, s_{t+m})` with the bootstrap factor
`g^m` (`Transition.discount`), so the critic's target is `R + g^m (1 - terminated) V(s_{t+m})`.
`m` is `n` unless the episode ends inside the window: then the window stops at its last step
(`m` smaller), and the transition is terminated if that step terminated, so a termination is
never bootstrapped across, while a truncation is bootstrapped from its true final observation
as a one-step transition is. A step kept out of the buffer (a rolled-back, non-finite physics
step) ends the window before it: the steps before it bootstrap from the observation it
started from.

The trainer keeps each env's last `n - 1` one-step transitions (`Window`) in its state; after
every env step, the transition of the oldest one is complete and goes into the buffer, so
transitions enter it `n - 1` env steps after they happen, and the last `n - 1` of a run never
do.
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp

from mjx_toolgym.sac.replay import Transition


@flax.struct.dataclass
class Window:
    """Each env's last `n - 1` one-step transitions, oldest first.

    Attributes:
      steps: one-step transitions, leading axes `(n - 1, num_envs)`.
      kept: `(n - 1, num_envs)` booleans: the step happened and may enter the buffer (False
        for the slots before a run's first steps and for rolled-back physics steps).
    """

    steps: Transition
    kept: jax.Array


def init_window(
    n_step: int, num_envs: int, obs_size: int, action_size: int, extra_size: int = 0
) -> Window | None:
    """An empty window of `num_envs` envs' last `n_step - 1` steps (None for one-step);
    `extra_size` is the length of their `critic_extra` (0: none)."""
    if n_step == 1:
        return None
    shape = (n_step - 1, num_envs)
    zeros = jnp.zeros(shape, jnp.float32)
    steps = Transition(
        obs=jnp.zeros((*shape, obs_size), jnp.float32),
        action=jnp.zeros((*shape, action_size), jnp.float32),
        reward=zeros,
        next_obs=jnp.zeros((*shape, obs_size), jnp.float32),
        terminated=zeros,
        truncated=zeros,
        critic_extra=jnp.zeros((*shape, extra_size), jnp.float32) if extra_size else None,
    )
    return Window(steps=steps, kept=jnp.zeros(shape, bool))


def n_step_transition(
    steps: Transition, kept: jax.Array, discount: float
) -> tuple[Transition, jax.Array]:
    """The n-step transition of the first of `n` consecutive one-step transitions of each env.

    Args:
      steps: one-step transitions, leading axes `(n, num_envs)`, in time order (each env's
        auto-reset env: a step after an ended episode belongs to the next episode).
      kept: `(n, num_envs)` booleans, `Window.kept` and the newest step's.
      discount: the run's discount factor `g`.

    Returns:
      The transitions (leading axis `num_envs`; `discount` is `g^m`) and whether each may
      enter the buffer (the first step's `kept`).
    """
    first = jax.tree_util.tree_map(lambda x: x[0], steps)
    reward, scale = first.reward, jnp.full_like(first.reward, discount)
    next_obs, terminated, truncated = first.next_obs, first.terminated, first.truncated
    going = (first.terminated + first.truncated) == 0
    for k in range(1, kept.shape[0]):
        step = jax.tree_util.tree_map(lambda x, k=k: x[k], steps)
        joins = going & kept[k]
        reward = jnp.where(joins, reward + scale * step.reward, reward)
        next_obs = jnp.where(joins[:, None], step.next_obs, next_obs)
        terminated = jnp.where(joins, step.terminated, terminated)
        truncated = jnp.where(joins, step.truncated, truncated)
        scale = jnp.where(joins, scale * discount, scale)
        going = joins & ((step.terminated + step.truncated) == 0)
    transition = Transition(
        obs=first.obs,
        action=first.action,
        reward=reward,
        next_obs=next_obs,
        terminated=terminated,
        truncated=truncated,
        discount=scale,
        critic_extra=first.critic_extra,
    )
    return transition, kept[0]


def advance(
    window: Window, transition: Transition, keep: jax.Array, discount: float
) -> tuple[Window, Transition, jax.Array]:
    """Adds one env step's transitions to the window and takes out the oldest one's n-step.

    Args:
      window: the envs' last `n - 1` steps.
      transition: this env step's one-step transitions, leading axis `num_envs`.
      keep: `(num_envs,)` booleans: which of them may enter the buffer.
      discount: the run's discount factor.

    Returns:
      `(window, n_step, keep)`: the window of the last `n - 1` steps, this one included;
      the n-step transitions that are complete now; which of those may enter the buffer.
    """
    steps = jax.tree_util.tree_map(
        lambda old, new: jnp.concatenate([old, new[None]]), window.steps, transition
    )
    kept = jnp.concatenate([window.kept, keep[None]])
    complete, complete_keep = n_step_transition(steps, kept, discount)
    later = Window(steps=jax.tree_util.tree_map(lambda x: x[1:], steps), kept=kept[1:])
    return later, complete, complete_keep
