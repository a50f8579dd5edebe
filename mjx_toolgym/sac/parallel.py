"""Data-parallel training over a mesh of devices, through GSPMD sharding annotations.

The training step is the same program on one device or many: the env batch and the replay
buffer are sharded along the mesh's `data` axis, everything else (params, optimiser states,
temperature, normaliser, counters, key) is replicated. Each gradient step's batch is
constrained to the `data` axis, so every device computes the loss on its slice and XLA
inserts the all-reduce that averages the gradients. Because GSPMD preserves the program's
meaning, a run on N devices draws the same global batches as one on a single device and
matches it up to the order of floating-point reductions.

Multi-host: `maybe_initialize_distributed` calls `jax.distributed.initialize()` when the
coordinator variables are set (docs/DESIGN.md), after which `jax.devices()` lists every
host's devices and the same mesh spans them.
"""

from __future__ import annotations

import os
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

DATA_AXIS = "data"
"""Name of the mesh axis the env batch, the replay buffer and each batch are split along."""

DISTRIBUTED_ENV = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")
"""Environment variables that, all set, start multi-host training."""


def maybe_initialize_distributed() -> bool:
    """Joins a multi-host run when `DISTRIBUTED_ENV` is set; returns whether it did."""
    if not all(os.environ.get(name) for name in DISTRIBUTED_ENV):
        return False
    jax.distributed.initialize(
        coordinator_address=os.environ["JAX_COORDINATOR_ADDRESS"],
        num_processes=int(os.environ["JAX_NUM_PROCESSES"]),
        process_id=int(os.environ["JAX_PROCESS_ID"]),
    )
    return True


def make_mesh(num_devices: int = 0) -> Mesh:
    """A one-axis mesh over the first `num_devices` devices (0: all of them).

    Raises:
      ValueError: more devices asked for than exist; the message gives the count.
    """
    devices = jax.devices()
    count = num_devices or len(devices)
    if not 1 <= count <= len(devices):
        raise ValueError(
            f"devices={num_devices}: this machine has {len(devices)} "
            f"{devices[0].platform} device(s); pass --devices between 1 and {len(devices)} "
            "(0: all)"
        )
    return Mesh(np.asarray(devices[:count]), (DATA_AXIS,))


def check_mesh_fits(config: Any, num_devices: int) -> None:
    """Refuses a config that cannot train on a mesh of `num_devices`.

    Raises:
      ValueError: num_envs, batch_size or buffer_capacity is not a multiple of the device
        count (the message names the field and the nearest valid value), or impl "warp" on
        more than one device (Warp's contact list is shared by the batch, not split).
    """
    if config.impl == "warp" and num_devices > 1:
        raise ValueError(
            f"devices={config.devices!r} gives {num_devices} devices: impl 'warp' trains on "
            "one device; set devices=1"
        )
    for name in ("num_envs", "batch_size", "buffer_capacity"):
        value = getattr(config, name)
        if value % num_devices:
            fixed = max(num_devices, value // num_devices * num_devices)
            raise ValueError(
                f"{name}={value} must be divisible by the {num_devices} devices of the mesh; "
                f"use {fixed} or change --devices"
            )


def replicated(mesh: Mesh) -> NamedSharding:
    """The sharding of arrays every device holds whole."""
    return NamedSharding(mesh, PartitionSpec())


def data_parallel(mesh: Mesh) -> NamedSharding:
    """The sharding of arrays split along their leading axis over the `data` axis."""
    return NamedSharding(mesh, PartitionSpec(DATA_AXIS))


def state_shardings(state: Any, mesh: Mesh) -> Any:
    """Shardings for a `TrainState` (or its abstract shape): per-env and replay rows split.

    Args:
      state: a `trainer.TrainState` of arrays or `ShapeDtypeStruct`s.
      mesh: the mesh from `make_mesh`.
    """
    rep, split = replicated(mesh), data_parallel(mesh)
    everything = jax.tree_util.tree_map(lambda _: rep, state)
    return everything.replace(
        env_state=jax.tree_util.tree_map(lambda _: split, state.env_state),
        episode_return=split,
        replay=everything.replay.replace(rows=split),
    )


def batch_constraint(mesh: Mesh | None):
    """A function that pins a batch pytree to the `data` axis (identity without a mesh)."""
    if mesh is None or mesh.size == 1:
        return lambda tree: tree
    split = data_parallel(mesh)
    return lambda tree: jax.tree_util.tree_map(
        lambda x: jax.lax.with_sharding_constraint(x, split), tree
    )
