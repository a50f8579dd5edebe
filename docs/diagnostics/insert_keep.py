"""What does leaving rows out of a replay insert cost? Time both inserts side by side.

    python docs/diagnostics/insert_keep.py [--num-envs N] [--capacity N] [--repeats N]

The trainer inserts each env step's transitions with `replay.insert(..., keep=valid)`, so
that a rolled-back non-finite step's row is left out (a cumulative sum for the positions
and a scatter that drops the rows not kept) instead of written as zeros. This times that
insert against the plain one (`keep=None`): each inside a jitted 100-step `lax.scan` with
the buffer donated, as an epoch runs it, alternating, and prints the median milliseconds
per insert of each. A diagnostic for docs/BENCHMARKS.md, not part of the product.
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import jax.numpy as jnp

from mjx_toolgym.obs import ACTION_SIZE, OBSERVATION_SIZE
from mjx_toolgym.sac import replay

STEPS = 100


def _batch(num_envs: int) -> replay.Transition:
    ones = jnp.ones
    return replay.Transition(
        obs=ones((num_envs, OBSERVATION_SIZE)),
        action=ones((num_envs, ACTION_SIZE)),
        reward=ones(num_envs),
        next_obs=ones((num_envs, OBSERVATION_SIZE)),
        terminated=jnp.zeros(num_envs),
        truncated=jnp.zeros(num_envs),
    )


def _scan(batch: replay.Transition, keep: jax.Array | None):
    def body(state, _):
        return replay.insert(state, batch, keep), None

    return jax.jit(lambda state: jax.lax.scan(body, state, None, STEPS)[0], donate_argnums=0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, default=2048)
    parser.add_argument("--capacity", type=int, default=200_000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    batch = _batch(args.num_envs)
    runs = {"plain": _scan(batch, None), "keep": _scan(batch, jnp.ones(args.num_envs, bool))}
    # Made inside jit: init_replay's eager zeros share one buffer, which donation refuses.
    state = jax.jit(lambda: replay.init_replay(args.capacity, OBSERVATION_SIZE, ACTION_SIZE))()
    for run in runs.values():  # compile both first
        state = jax.block_until_ready(run(state))
    seconds: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(args.repeats):
        for name, run in runs.items():
            start = time.perf_counter()
            state = jax.block_until_ready(run(state))
            seconds[name].append(time.perf_counter() - start)
    device = jax.devices()[0].device_kind
    print(f"{args.num_envs} rows per insert, {args.capacity:,}-row buffer, {device}:")
    for name, times in seconds.items():
        print(f"  {name}: {1000 * statistics.median(times) / STEPS:.4f} ms per insert")


if __name__ == "__main__":
    main()
