"""A pure-JAX env with the training env's interface, for trainer tests that need no physics.

Every step pays a reward of 1; an episode is truncated after `LENGTH` steps and terminated
when the first action component is above 0.9. Its observation is `[steps so far / LENGTH,
0, 0]`, and it resets itself as `env.AutoResetEnv` does (`info["final_obs"]`,
`info["terminated"]`, `info["truncated"]`). Its epoch compiles in seconds.
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp

LENGTH = 4
OBS_SIZE = 3
ACTION_SIZE = 2


@flax.struct.dataclass
class ToyState:
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    info: dict
    metrics: dict


class ToyEnv:
    """The env: `reset(key)`, `step(state, action)`, one env at a time (vmapped by the trainer)."""

    observation_size = OBS_SIZE
    action_size = ACTION_SIZE

    @property
    def unwrapped(self):
        return self

    def reset(self, key: jax.Array) -> ToyState:
        del key
        zero = jnp.zeros(())
        obs = jnp.zeros(OBS_SIZE)
        return ToyState(
            obs=obs,
            reward=zero,
            done=zero,
            info={"final_obs": obs, "terminated": zero, "truncated": zero, "t": zero},
            metrics={"success": zero, "nonfinite": jnp.zeros((), jnp.int32)},
        )

    def step(self, state: ToyState, action: jax.Array) -> ToyState:
        t = state.info["t"] + 1
        final_obs = jnp.zeros(OBS_SIZE).at[0].set(t / LENGTH)
        terminated = (action[0] > 0.9).astype(jnp.float32)
        truncated = ((t >= LENGTH) & (terminated == 0)).astype(jnp.float32)
        done = jnp.maximum(terminated, truncated)
        return ToyState(
            obs=jnp.where(done > 0, jnp.zeros(OBS_SIZE), final_obs),
            reward=jnp.ones(()),
            done=done,
            info={
                "final_obs": final_obs,
                "terminated": terminated,
                "truncated": truncated,
                "t": jnp.where(done > 0, 0.0, t),
            },
            metrics={"success": terminated, "nonfinite": jnp.zeros((), jnp.int32)},
        )
