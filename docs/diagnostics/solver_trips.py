"""How many times does the constraint solver's batched `while` loop run? Count it.

MJX's Newton solver (`mujoco.mjx._src.solver.solve`) is a `jax.lax.while_loop` whose trip
count XLA cannot know. Under `vmap` it runs until the batch's slowest env has converged, and
on a GPU every trip reads the loop's predicate on the host (tenth and eleventh sessions'
profiles: most of the host time of an epoch's physics). So the number of trips, not the mean
load, is what an env step's physics costs there. MJX counts each env's iterations in the
solver's context but does not keep them (`Data._impl.solver_niter` stays 0).

`counting_solver_trips()` patches, while it is open, two things:
- `jax.lax.while_loop`, so that the solver's loop (told by its `cond`'s name) also hands its
  final context's per-env iteration count to the caller in the same trace;
- `ToolEnv._physics`, whose substep loop then packs each substep's count into
  `Data._impl.solver_niter` (4 bits a substep: the models cap the solver at 8 iterations).

Functions must be traced (jitted) inside the context. `solver_trips(data)` then reads, from
a batch of envs after a control step, the batched loop's trips in that step: the sum over
substeps of the batch's largest count. Envs that were reset in that step carry a fresh
state's zero, so the count misses a worst env only where it ended its episode in that very
step. A diagnostic for docs/BENCHMARKS.md, not part of the product.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import jax
import jax.numpy as jnp
from mujoco import mjx

from mjx_toolgym.env import ToolEnv

_SOLVER_COND = "solve.<locals>.cond"
"""`__qualname__` of the `cond` that mujoco-mjx 3.17's solver passes to `while_loop`."""

BITS_PER_SUBSTEP = 4
_MASK = (1 << BITS_PER_SUBSTEP) - 1


@contextlib.contextmanager
def counting_solver_trips() -> Iterator[None]:
    """While open, traced `ToolEnv` steps record each substep's solver iterations per env."""
    original_while = jax.lax.while_loop
    original_physics = ToolEnv._physics
    recorded: list[jax.Array] = []

    def while_loop(cond_fun, body_fun, init_val):
        out = original_while(cond_fun, body_fun, init_val)
        if getattr(cond_fun, "__qualname__", "") == _SOLVER_COND:
            recorded.append(out.solver_niter)
        return out

    def physics(self: ToolEnv, data: mjx.Data, ctrl: jax.Array, grasp: jax.Array):
        substeps = self.config.substeps
        if substeps * BITS_PER_SUBSTEP > 31:
            raise ValueError(
                f"substeps={substeps}: at most {31 // BITS_PER_SUBSTEP} fit the packed count"
            )
        if self.mjx_model.opt.iterations > _MASK or self.mjx_model.opt.iterations < 2:
            raise ValueError(
                f"opt.iterations={self.mjx_model.opt.iterations}: the count needs 2..{_MASK}"
                " (one iteration runs no loop)"
            )
        model = self._model_for(grasp)

        def substep(index, carry):
            step_data, packed = carry
            # Only this substep's loop counts: resets' forward passes (`reset_to`) run the
            # solver too, outside any substep.
            start = len(recorded)
            step_data = mjx.step(model, step_data)
            counts = recorded[start:]
            del recorded[start:]
            if len(counts) != 1:
                raise RuntimeError(f"expected one solver loop per substep, saw {len(counts)}")
            count = counts[0].astype(jnp.int32)
            return step_data, packed | (count << (BITS_PER_SUBSTEP * index))

        data, packed = jax.lax.fori_loop(
            0, substeps, substep, (data.replace(ctrl=ctrl), jnp.zeros((), jnp.int32))
        )
        niter = data._impl.solver_niter
        packed = packed.reshape(niter.shape).astype(niter.dtype)
        return data.tree_replace({"_impl.solver_niter": packed})

    jax.lax.while_loop = while_loop
    ToolEnv._physics = physics
    try:
        yield
    finally:
        recorded.clear()
        jax.lax.while_loop = original_while
        ToolEnv._physics = original_physics


def solver_trips(data: mjx.Data, substeps: int) -> jax.Array:
    """The batched solver loop's trips in one control step of a batch `data` (envs first)."""
    packed = data._impl.solver_niter.reshape(data.qpos.shape[0])
    shifts = BITS_PER_SUBSTEP * jnp.arange(substeps)
    per_substep = (packed[:, None] >> shifts) & _MASK  # (envs, substeps)
    return jnp.sum(jnp.max(per_substep, axis=0))
