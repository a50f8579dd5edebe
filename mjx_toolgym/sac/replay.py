"""A replay buffer that lives on the device: a ring of transitions held as one pytree.

Inserting and sampling are pure and jittable, so collection and updates can share one
compiled step without host round trips.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
from flax import struct

_FLOAT32_BYTES = 4


@struct.dataclass
class Transition:
    """One environment step (or a batch of them, with leading axes on every leaf).

    Attributes:
      obs: observation before the step, `(obs_size,)`.
      action: action taken, `(action_size,)`.
      reward: reward received, `()`.
      next_obs: the true observation after the step (the final one if the episode ended),
        `(obs_size,)`.
      terminated: 1.0 where the episode reached a terminal state, `()`.
      truncated: 1.0 where the episode was cut off (time limit), `()`.
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array
    truncated: jax.Array


@struct.dataclass
class ReplayState:
    """The ring buffer.

    Attributes:
      data: a `Transition` whose leaves have a leading axis of `capacity`.
      insert_pos: the row the next insert starts at (int32 scalar).
      size: how many rows hold data (int32 scalar, at most `capacity`).
    """

    data: Transition
    insert_pos: jax.Array
    size: jax.Array


def buffer_nbytes(capacity: int, obs_size: int, action_size: int) -> int:
    """Bytes of the buffer's data arrays: two observations, an action and three scalars a row."""
    return capacity * _FLOAT32_BYTES * (2 * obs_size + action_size + 3)


def init_replay(capacity: int, obs_size: int, action_size: int) -> ReplayState:
    """An empty buffer of `capacity` rows.

    Args:
      capacity: number of transitions held.
      obs_size: dimension of the observation.
      action_size: dimension of the action.

    Returns:
      A `ReplayState` of zeros with `size == insert_pos == 0`.

    Raises:
      ValueError: `capacity` is not positive.
    """
    if capacity <= 0:
        raise ValueError(f"replay capacity must be positive, got {capacity}")
    data = Transition(
        obs=jnp.zeros((capacity, obs_size), jnp.float32),
        action=jnp.zeros((capacity, action_size), jnp.float32),
        reward=jnp.zeros((capacity,), jnp.float32),
        next_obs=jnp.zeros((capacity, obs_size), jnp.float32),
        terminated=jnp.zeros((capacity,), jnp.float32),
        truncated=jnp.zeros((capacity,), jnp.float32),
    )
    zero = jnp.zeros((), jnp.int32)
    return ReplayState(data=data, insert_pos=zero, size=zero)


def _capacity(state: ReplayState) -> int:
    return state.data.reward.shape[0]


def insert(state: ReplayState, batch: Transition) -> ReplayState:
    """Writes `batch` at `insert_pos`, wrapping around and overwriting the oldest rows.

    Args:
      state: the buffer.
      batch: transitions with a leading axis `n <= capacity` (static).

    Returns:
      The buffer with `batch` written, `insert_pos` advanced by `n` (mod capacity) and
      `size = min(size + n, capacity)`.

    Raises:
      ValueError: `n` exceeds the capacity (rows of one batch would overwrite each other).
    """
    capacity = _capacity(state)
    n = batch.reward.shape[0]
    if n > capacity:
        raise ValueError(f"cannot insert {n} transitions into a buffer of capacity {capacity}")
    idx = (state.insert_pos + jnp.arange(n, dtype=jnp.int32)) % capacity
    data = jax.tree.map(
        lambda rows, new: rows.at[idx].set(new.astype(rows.dtype)), state.data, batch
    )
    return ReplayState(
        data=data,
        insert_pos=(state.insert_pos + n) % capacity,
        size=jnp.minimum(state.size + n, capacity),
    )


def sample(state: ReplayState, key: jax.Array, batch_size: int) -> Transition:
    """Draws `batch_size` filled rows uniformly, with replacement.

    Args:
      state: the buffer (not empty, or the rows drawn are the zeros it started with).
      key: PRNG key.
      batch_size: rows to draw (static).

    Returns:
      A `Transition` with leading axis `batch_size`.
    """
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(state.size, 1))
    return jax.tree.map(lambda rows: rows[idx], state.data)


def check_fits(
    nbytes: int, free_bytes: int, what: str, fix: str = "lower --buffer-capacity"
) -> None:
    """Fails early, with a hint, when an allocation would not fit in memory.

    Args:
      nbytes: bytes the allocation needs.
      free_bytes: bytes available (e.g. from `device_free_bytes`).
      what: the allocation's name, for the message.
      fix: what the user can change, for the message.

    Raises:
      ValueError: `nbytes > free_bytes`.
    """
    if nbytes > free_bytes:
        raise ValueError(
            f"{what} needs {nbytes / 2**30:.2f} GiB but only {free_bytes / 2**30:.2f} GiB free "
            f"on the device; {fix}"
        )


def device_free_bytes(device: jax.Device | None = None) -> int:
    """Free memory of `device` (default: the first), or of the host where it reports none.

    CPU devices have no memory statistics; their arrays live in host memory, so the host's
    available physical memory is the bound that matters there.
    """
    device = jax.devices()[0] if device is None else device
    stats = device.memory_stats()
    if stats and "bytes_limit" in stats:
        return int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0))
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES")
