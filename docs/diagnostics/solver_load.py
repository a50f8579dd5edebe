"""Does a policy that reaches the head make the physics costlier? Count solver iterations.

    python docs/diagnostics/solver_load.py [--tool T] [--episodes N] [--out FILE]

Runs the classic MuJoCo env (the same model, solver and substeps as the MJX env) with three
action sources and records, after every control step, the constraint solver's iterations in
that step's last physics substep (`MjData.solver_niter`) and whether any contact is active
(`MjData.ncon`):

- `random`: uniform random actions, as the bench's env throughput and a fresh policy act;
- `pc`: the PC baseline, which drives the observed tooltip onto the head;
- `expert`: the scripted expert with the anchor, which engages.

MJX runs the same Newton solver, and under `vmap` a batch iterates until its slowest env
converges, so more iterations per env mean a longer solver loop on the GPU, and more of the
host round trips it makes per iteration. `batch_N_max_iterations` estimates that loop's
length for a batch of N envs from the recorded counts, as if envs were independent (they are
not: a policy's envs are alike). This measures iterations in one substep of five, not time.
A diagnostic for docs/BENCHMARKS.md, not part of the product.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from mjx_toolgym.baselines import make_baseline
from mjx_toolgym.classic import make_classic_env
from mjx_toolgym.expert import make_expert
from mjx_toolgym.tasks import TOOLS


def _policies(env) -> dict[str, Any]:
    rng = np.random.default_rng(1)
    expert = make_expert(env.tool_spec, env.config, env.tooltip_offset, use_anchor=True)
    return {
        "random": lambda obs: rng.uniform(-1.0, 1.0, env.action_space.shape),
        "pc": make_baseline("pc", env.tool),
        "expert": expert,
    }


def batch_max(iterations: np.ndarray, batch: int, draws: int = 2000, seed: int = 0) -> float:
    """The mean, over `draws` batches of `batch` env-steps drawn from `iterations`, of each
    batch's largest count: what a `vmap`-ed solver loop would run if envs were independent."""
    rng = np.random.default_rng(seed)
    return float(rng.choice(iterations, (draws, batch)).max(axis=1).mean())


def solver_load(tool: str, episodes: int, batch: int) -> dict[str, Any]:
    """Per action source: solver iterations and contact over `episodes` episodes."""
    env = make_classic_env(tool)
    rows: dict[str, Any] = {}
    for name, policy in _policies(env).items():
        iterations, contact, success = [], [], []
        for seed in range(episodes):
            obs, info = env.reset(seed=seed)
            done = False
            while not done:
                obs, _, terminated, truncated, info = env.step(np.asarray(policy(obs)))
                iterations.append(int(env.data.solver_niter[0]))
                contact.append(env.data.ncon > 0)
                done = terminated or truncated
            success.append(bool(info["success"]))
        niter = np.asarray(iterations)
        in_contact = np.asarray(contact)
        rows[name] = {
            "control_steps": int(niter.size),
            "mean_iterations": float(niter.mean()),
            "mean_iterations_in_contact": float(niter[in_contact].mean())
            if in_contact.any()
            else None,
            "mean_iterations_free": float(niter[~in_contact].mean())
            if (~in_contact).any()
            else None,
            "max_iterations": int(niter.max()),
            f"batch_{batch}_max_iterations": batch_max(niter, batch),
            "contact_fraction": float(in_contact.mean()),
            "success_fraction": float(np.mean(success)),
        }
    return {
        "tool": tool,
        "episodes": episodes,
        "batch": batch,
        "solver": {
            "iterations": int(env.model.opt.iterations),
            "ls_iterations": int(env.model.opt.ls_iterations),
            "tolerance": float(env.model.opt.tolerance),
        },
        "sources": rows,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tool", default="normal_wrench", choices=TOOLS)
    parser.add_argument("--episodes", type=int, default=32)
    parser.add_argument("--batch", type=int, default=2048, help="envs of a vmap-ed batch")
    parser.add_argument("--out", type=Path, default=None, help="JSON file (default: print)")
    args = parser.parse_args(argv)
    result = solver_load(args.tool, args.episodes, args.batch)
    shown = sys.argv[1:] if argv is None else argv
    result["command"] = " ".join(["python docs/diagnostics/solver_load.py", *shown])
    text = json.dumps(result, indent=2) + "\n"
    if args.out is not None:
        args.out.write_text(text)
    print(text, end="")


if __name__ == "__main__":
    main()
