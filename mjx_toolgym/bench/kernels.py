"""Kernels per gradient step: the learner's compiled program, counted op by op.

    python -m mjx_toolgym.bench.kernels --batch-size 2048 --hidden 256 256

On a GPU the training epoch is bound by latency: each of its thousands of sequential
gradient steps launches a fixed set of kernels, whose count, not their work, sets the time
at these sizes. This module compiles one gradient step of each learner (`TrainConfig.learner`)
on tiny random data of the given batch and network sizes, and counts the ops of XLA's
optimised program (`jax.jit(f).lower(...).compile().as_text()`) that run as kernels of
their own:

- every instruction of the entry computation, and of the computations it calls through
  `call`, `while` (its condition and body, each counted once: one trip) and `conditional`
  (every branch), except the free ones (`FREE_OPS`: parameters, constants, tuples, their
  elements, bitcasts, which move no data);
- a `fusion` counts once, whatever it fuses (XLA emits one kernel per fusion);
- the rest by opcode: `custom-call` (on a GPU: cuBLAS matmuls, cuDNN), `dot`, `copy`,
  `concatenate` and any other op left unfused.

On a GPU the total is the number of kernels one gradient step launches; on a CPU, where XLA
fuses differently and emits loops rather than kernels, it is a proxy for it. The fused
learner carries its parameters as flat vectors through an env step's gradient steps
(`sac.fused`); its flattening into and out of that form runs once per env step and is
counted on its own (`conversion`), so an env step of `U` gradient steps costs
`U * step + conversion` kernels.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections import Counter
from collections.abc import Sequence
from typing import Any

FREE_OPS = frozenset(
    {
        "parameter",
        "constant",
        "tuple",
        "get-tuple-element",
        "bitcast",
        "after-all",
        "add-dependency",
        "opt-barrier",
        "partition-id",
        "replica-id",
    }
)
"""Opcodes that launch no kernel: they name buffers or alias them."""
_CONTROL = {"call": ("to_apply",), "while": ("condition", "body"), "conditional": ()}
_COMPUTATION = re.compile(r"^(?:ENTRY )?%(\S+) .*\{$")
_CALLED = re.compile(r"(to_apply|condition|body)=%([\w.\-]+)")
_BRANCHES = re.compile(
    r"(?:branch_computations=\{([^}]*)\}|(?:true|false)_computation=%([\w.\-]+))"
)


def _opcode(line: str) -> str | None:
    """The opcode of one HLO instruction line (`%x = TYPE opcode(...)`), or None."""
    _, sep, rest = line.partition(" = ")
    if not sep or not line.lstrip().startswith(("%", "ROOT %")):
        return None
    if rest.startswith("("):  # a tuple type: skip its balanced parentheses
        depth = 0
        for i, char in enumerate(rest):
            depth += (char == "(") - (char == ")")
            if depth == 0:
                rest = rest[i + 1 :]
                break
    else:
        rest = rest.partition(" ")[2]
    match = re.match(r"\s*([a-z][\w\-]*)\(", rest)
    return match.group(1) if match else None


def _computations(hlo_text: str) -> tuple[dict[str, list[str]], str]:
    """Every computation's instruction lines by name, and the entry's name."""
    bodies: dict[str, list[str]] = {}
    entry, current = "", None
    for line in hlo_text.splitlines():
        header = _COMPUTATION.match(line)
        if header:
            current = header.group(1)
            bodies[current] = []
            if line.startswith("ENTRY"):
                entry = current
        elif line.startswith("}"):
            current = None
        elif current is not None:
            bodies[current].append(line)
    if not entry:
        raise ValueError("no ENTRY computation in the HLO text")
    return bodies, entry


def count_kernels(hlo_text: str) -> Counter:
    """The kernels of an optimised HLO module, by kind (see the module's docstring).

    Args:
      hlo_text: `jax.jit(f).lower(...).compile().as_text()`.

    Returns:
      A `Counter` of opcode -> count ("fusion", "custom-call", "dot", ...); its total is
      the kernel count.
    """
    bodies, entry = _computations(hlo_text)
    counts: Counter = Counter()

    def visit(name: str) -> None:
        for line in bodies[name]:
            opcode = _opcode(line)
            if opcode is None or opcode in FREE_OPS:
                continue
            if opcode in _CONTROL:
                called = [m.group(2) for m in _CALLED.finditer(line)]
                for branches, single in _BRANCHES.findall(line):
                    called += [b.strip().lstrip("%") for b in branches.split(",") if b.strip()]
                    called += [single] if single else []
                if opcode != "call":
                    counts[opcode] += 1  # the loop's or the branch's own test
                for computation in called:
                    visit(computation)
                continue
            counts[opcode] += 1

    visit(entry)
    return counts


def learner_inputs(config: Any, obs_size: int = 15, action_size: int = 4, seed: int = 0):
    """The networks, optimisers, a learner-only train state and a random batch of `config`.

    The state holds no envs and no replay buffer (a gradient step reads neither); the batch
    has `config.batch_size` transitions of standard-normal observations, rewards and
    uniform actions, with a termination in every 8th row, as normalised inputs would be.

    Returns:
      `(nets, optimizers, state, batch)`.
    """
    import jax
    import jax.numpy as jnp

    from mjx_toolgym.sac import networks, update
    from mjx_toolgym.sac.replay import Transition
    from mjx_toolgym.sac.trainer import TrainState

    nets = update.make_networks(config, obs_size, action_size)
    optimizers = update.make_optimizers(config)
    init_key, obs_key, action_key, reward_key = jax.random.split(jax.random.PRNGKey(seed), 4)
    actor_params, critic_params = jax.jit(networks.init_params, static_argnums=(0, 2, 3))(
        nets, init_key, obs_size, action_size
    )
    # A target unlike the online critic, as after some training.
    target_params = jax.tree_util.tree_map(lambda x: 0.9 * x + 0.01, critic_params)
    log_alpha = jnp.log(jnp.float32(config.init_alpha))
    state = TrainState(
        actor_params=actor_params,
        critic_params=critic_params,
        target_critic_params=target_params,
        log_alpha=log_alpha,
        actor_opt=optimizers.actor.init(actor_params),
        critic_opt=optimizers.critic.init(critic_params),
        alpha_opt=optimizers.alpha.init(log_alpha),
        normalizer=networks.init_normalizer(obs_size),
        replay=None,
        env_state=None,
        episode_return=jnp.zeros(()),
        key=jax.random.PRNGKey(seed),
        env_steps=jnp.zeros((), jnp.int32),
        grad_steps=jnp.zeros((), jnp.int32),
        eval_actor_params=update.init_eval_actor(config, actor_params),
    )
    b = config.batch_size
    obs = jax.random.normal(obs_key, (2, b, obs_size))
    terminated = (jnp.arange(b) % 8 == 0).astype(jnp.float32)
    batch = Transition(
        obs=obs[0],
        action=jax.random.uniform(action_key, (b, action_size), minval=-1, maxval=1),
        reward=jax.random.normal(reward_key, (b,)),
        next_obs=obs[1],
        terminated=terminated,
        truncated=jnp.zeros(b),
        discount=None if config.n_step == 1 else jnp.full((b,), config.discount**2),
    )
    return nets, optimizers, state, batch


def learner_kernels(
    learner: str,
    batch_size: int = 256,
    hidden: Sequence[int] = (256, 256),
    **settings: Any,
) -> dict[str, Any]:
    """Compiles one gradient step of `learner` and counts its kernels.

    Args:
      learner: a `TrainConfig.learner` value.
      batch_size: transitions per gradient step.
      hidden: the networks' hidden layers.
      **settings: other `TrainConfig` fields (`update_order`, `matmul_dtype`, ...).

    Returns:
      `{"step": {...}, "conversion": {...}}`: kernel counts by kind with their "total";
      the gradient step in the form an env step's scan carries it, and the flattening
      around an env step's gradient steps (empty for "plain").
    """
    import jax

    from mjx_toolgym.config import make_train_config
    from mjx_toolgym.sac import fused, update

    config = make_train_config(
        learner=learner, batch_size=batch_size, hidden=tuple(hidden), **settings
    )
    nets, optimizers, state, batch = learner_inputs(config)
    key = jax.random.PRNGKey(1)

    def summary(fn, *args) -> dict[str, int]:
        counts = count_kernels(jax.jit(fn).lower(*args).compile().as_text())
        return {"total": sum(counts.values()), **dict(counts.most_common())}

    if learner == "plain":
        step = summary(
            lambda s, b, k: update.sac_gradient_step(config, nets, optimizers, s, b, k),
            state,
            batch,
            key,
        )
        return {"step": step, "conversion": {"total": 0}}
    flat, unravel = fused.flatten(state)
    target_entropy = update.target_entropy_at(config, state.env_steps)
    step = summary(
        lambda f, b, k: fused.gradient_step(
            config, nets, optimizers, unravel, f, b, k, target_entropy
        ),
        flat,
        batch,
        key,
    )
    conversion = summary(lambda s: fused.unflatten(fused.flatten(s)[0], unravel, s), state)
    return {"step": step, "conversion": conversion}


def main(argv: list[str] | None = None) -> int:
    """Prints each learner's kernel counts as a table and, with `--json`, as JSON."""
    from mjx_toolgym.sac.update import LEARNERS, UPDATE_ORDERS

    parser = argparse.ArgumentParser(prog="python -m mjx_toolgym.bench.kernels")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    parser.add_argument("--update-order", choices=UPDATE_ORDERS, default=UPDATE_ORDERS[0])
    parser.add_argument("--json", action="store_true", help="print the counts as JSON too")
    args = parser.parse_args(argv)
    results = {
        learner: learner_kernels(
            learner, args.batch_size, args.hidden, update_order=args.update_order
        )
        for learner in LEARNERS
    }
    import jax

    print(
        f"kernels per gradient step on {jax.devices()[0].device_kind} (batch {args.batch_size}, "
        f"hidden {args.hidden}, {args.update_order})"
    )
    print("| learner | step | of which fusions | conversion per env step |")
    print("|---|---:|---:|---:|")
    for learner, counts in results.items():
        step = counts["step"]
        print(
            f"| {learner} | {step['total']} | {step.get('fusion', 0)} | "
            f"{counts['conversion']['total']} |"
        )
    if args.json:
        print(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
