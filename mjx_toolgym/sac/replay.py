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
      discount: the factor of the bootstrapped value, `()`, for transitions that span
        several env steps (`sac.nstep`: `discount ** steps`); None: one env step, whose
        factor is the run's discount.
      critic_extra: what the critics see beside the observations, `(extra_size,)`, at
        `obs` and at `next_obs` alike (an asymmetric critic: `trainer.CriticExtra`); None
        without one.
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    discount: jax.Array | None = None
    critic_extra: jax.Array | None = None


@struct.dataclass
class ReplayState:
    """The ring buffer, every field of a transition packed side by side in one array.

    One array rather than one per field: each env step draws the batches of all its gradient
    steps with a single gather (and inserts with a single scatter) instead of six. On an
    H100 this did not change training throughput measurably (docs/DESIGN.md); it keeps one
    leaf to shard and checkpoint.

    Attributes:
      rows: `(capacity, 2 * obs_size + action_size + 3)` float32; each row is
        `[obs, action, reward, next_obs, terminated, truncated]`, and `discount` after
        them when `discounted`, then `critic_extra` when `extra_size` is above 0.
      insert_pos: the row the next insert starts at (int32 scalar).
      size: how many rows hold data (int32 scalar, at most `capacity`).
      obs_size: dimension of the observation (static).
      action_size: dimension of the action (static).
      discounted: the rows carry `Transition.discount` (static; n-step transitions).
      extra_size: the length of the rows' `Transition.critic_extra` (static; 0: none).
    """

    rows: jax.Array
    insert_pos: jax.Array
    size: jax.Array
    obs_size: int = struct.field(pytree_node=False)
    action_size: int = struct.field(pytree_node=False)
    discounted: bool = struct.field(pytree_node=False, default=False)
    extra_size: int = struct.field(pytree_node=False, default=0)

    @property
    def data(self) -> Transition:
        """Every row as a `Transition` (leading axis `capacity`)."""
        return unpack(self.rows, self.obs_size, self.action_size, self.discounted, self.extra_size)


def row_width(
    obs_size: int, action_size: int, discounted: bool = False, extra_size: int = 0
) -> int:
    """Floats per packed row: two observations, an action, three scalars (and a discount,
    and the critics' extra inputs)."""
    return 2 * obs_size + action_size + 3 + int(discounted) + extra_size


def buffer_nbytes(
    capacity: int, obs_size: int, action_size: int, discounted: bool = False, extra_size: int = 0
) -> int:
    """Bytes of the buffer's data array."""
    return capacity * _FLOAT32_BYTES * row_width(obs_size, action_size, discounted, extra_size)


def pack(batch: Transition) -> jax.Array:
    """`batch` (leading axis n) as `(n, row_width)` float32 rows, in `ReplayState.rows` order."""
    columns = (
        batch.obs,
        batch.action,
        batch.reward[:, None],
        batch.next_obs,
        batch.terminated[:, None],
        batch.truncated[:, None],
    )
    if batch.discount is not None:
        columns += (batch.discount[:, None],)
    if batch.critic_extra is not None:
        columns += (batch.critic_extra,)
    return jnp.concatenate([c.astype(jnp.float32) for c in columns], axis=1)


def unpack(
    rows: jax.Array,
    obs_size: int,
    action_size: int,
    discounted: bool = False,
    extra_size: int = 0,
) -> Transition:
    """The inverse of `pack`: `(n, row_width)` rows as a `Transition`."""
    a = obs_size
    b = a + action_size
    extra = b + 3 + obs_size + int(discounted)
    return Transition(
        obs=rows[:, :a],
        action=rows[:, a:b],
        reward=rows[:, b],
        next_obs=rows[:, b + 1 : b + 1 + obs_size],
        terminated=rows[:, b + 1 + obs_size],
        truncated=rows[:, b + 2 + obs_size],
        discount=rows[:, b + 3 + obs_size] if discounted else None,
        critic_extra=rows[:, extra : extra + extra_size] if extra_size else None,
    )


def init_replay(
    capacity: int, obs_size: int, action_size: int, discounted: bool = False, extra_size: int = 0
) -> ReplayState:
    """An empty buffer of `capacity` rows.

    Args:
      capacity: number of transitions held.
      obs_size: dimension of the observation.
      action_size: dimension of the action.
      discounted: hold `Transition.discount` too (a run with `n_step` above 1).
      extra_size: hold `Transition.critic_extra` of this length too (0: none).

    Returns:
      A `ReplayState` of zeros with `size == insert_pos == 0`.

    Raises:
      ValueError: `capacity` is not positive.
    """
    if capacity <= 0:
        raise ValueError(f"replay capacity must be positive, got {capacity}")
    zero = jnp.zeros((), jnp.int32)
    return ReplayState(
        rows=jnp.zeros(
            (capacity, row_width(obs_size, action_size, discounted, extra_size)), jnp.float32
        ),
        insert_pos=zero,
        size=zero,
        obs_size=obs_size,
        action_size=action_size,
        discounted=discounted,
        extra_size=extra_size,
    )


def _capacity(state: ReplayState) -> int:
    return state.rows.shape[0]


def insert(state: ReplayState, batch: Transition, keep: jax.Array | None = None) -> ReplayState:
    """Writes `batch` at `insert_pos`, wrapping around and overwriting the oldest rows.

    Args:
      state: the buffer.
      batch: transitions with a leading axis `n <= capacity` (static).
      keep: optional `(n,)` booleans; rows where it is False are not written, and the kept
        ones are written next to each other in their order (all True: the same as None).

    Returns:
      The buffer with the (kept) rows written, `insert_pos` advanced by their number
      (mod capacity) and `size = min(size + number, capacity)`.

    Raises:
      ValueError: `n` exceeds the capacity (rows of one batch would overwrite each other).
    """
    capacity = _capacity(state)
    n = batch.reward.shape[0]
    if n > capacity:
        raise ValueError(f"cannot insert {n} transitions into a buffer of capacity {capacity}")
    if keep is None:
        offsets, count = jnp.arange(n, dtype=jnp.int32), n
    else:
        kept = keep.astype(jnp.int32)
        offsets, count = jnp.cumsum(kept) - 1, jnp.sum(kept)
    idx = (state.insert_pos + offsets) % capacity
    if keep is not None:
        idx = jnp.where(keep, idx, capacity)  # out of bounds: dropped by the scatter
    return state.replace(
        rows=state.rows.at[idx].set(pack(batch), mode="drop"),
        insert_pos=(state.insert_pos + count) % capacity,
        size=jnp.minimum(state.size + count, capacity),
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
    (rows,) = sample_rows(state, key, 1, batch_size)
    return unpack(rows, state.obs_size, state.action_size, state.discounted, state.extra_size)


def sample_rows(state: ReplayState, key: jax.Array, num_batches: int, batch_size: int) -> jax.Array:
    """Draws the packed rows of `num_batches` batches at once, uniformly, with replacement.

    One gather for every gradient step of an env step (the buffer does not change between
    them), instead of one per step: the same distribution as `num_batches` calls to `sample`
    (which draws one batch through it).

    Args:
      state: the buffer (not empty, or the rows drawn are the zeros it started with).
      key: PRNG key.
      num_batches: batches to draw (static).
      batch_size: rows per batch (static).

    Returns:
      Packed rows of shape `(num_batches, batch_size, row_width)`; `unpack` reads one batch.
    """
    idx = jax.random.randint(key, (num_batches, batch_size), 0, jnp.maximum(state.size, 1))
    return state.rows[idx]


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
