"""Which way do the two trainers' freshly initialised policies push the tools, over many seeds?

    python docs/diagnostics/initial_push.py [--tool T] [--seeds N] [--out FILE]

`policy_load.py --solver-trips --seeds 0,1,2,3` found that the solver's load in the bench's
frozen comparison follows each seed's initial policy: the z part of its deterministic action
(down onto the heads or up off them) sets how often the tools press on the heads, and so
how many trips the solver's batched `while` loop makes. Four seeds cannot tell whether the
project's initialisation (flax's `lecun_normal` kernels, a separate log-std squashing)
pushes differently *on average* from brax's (`lecun_uniform`, softplus std). This draws
many seeds' initial policies of both, with no physics but the resets: for each seed, the
deterministic action averaged over 256 reset states of `make_env(tool)` after one
normaliser update (`policy_load.mean_mode`, with the resets' key fixed so only the
initialisation varies), and reports per policy the mean and spread over seeds of each
action component, the fraction of seeds that push down (z < 0), and the seeds nearest the
median z, the representative ones to run a frozen comparison at. A diagnostic for
docs/BENCHMARKS.md, not part of the product.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import numpy as np

from mjx_toolgym.env import make_env
from mjx_toolgym.tasks import TOOLS

sys.path.insert(0, str(Path(__file__).resolve().parent))
from env_wrappers import report  # noqa: E402
from policy_load import brax_policy, mean_mode, project_policy  # noqa: E402


def mode_actions(policy, env_kind: str, tool: str, seeds: int) -> np.ndarray:
    """`(seeds, action_size)`: each seed's deterministic action averaged over the resets
    (one fixed set, so only the initialisation varies; one compile for all seeds)."""
    make_params, act_update = policy
    fn = jax.jit(mean_mode(env_kind, act_update, tool, jax.random.PRNGKey(12345)))
    return np.stack([np.asarray(fn(*make_params(seed))) for seed in range(seeds)])


def summary(actions: np.ndarray) -> dict:
    """Mean and spread over seeds, the share pushing down, and the median-z seeds."""
    z = actions[:, 2]
    near_median = np.argsort(np.abs(z - np.median(z)))[:4]
    return {
        "mean": [round(float(x), 4) for x in actions.mean(axis=0)],
        "std_over_seeds": [round(float(x), 4) for x in actions.std(axis=0)],
        "mean_abs": [round(float(x), 4) for x in np.abs(actions).mean(axis=0)],
        "share_z_down": round(float((z < 0).mean()), 4),
        "median_z": round(float(np.median(z)), 4),
        "seeds_nearest_median_z": [int(s) for s in near_median],
        "z_by_seed": [round(float(x), 4) for x in z],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tool", choices=TOOLS, default="normal_wrench")
    parser.add_argument("--seeds", type=int, default=200, help="seeds 0..N-1 per policy")
    parser.add_argument("--num-envs", type=int, default=2048, help="the bench's config")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)
    if args.seeds < 2:
        parser.error(f"--seeds {args.seeds}: needs at least 2 seeds for a spread, e.g. 200")
    probe = make_env(args.tool)
    policies = {
        "project": (project_policy(args.tool, args.num_envs), "project"),
        "brax": (brax_policy(probe.observation_size, probe.action_size), "brax"),
    }
    rows = {}
    for name, (policy, env_kind) in policies.items():
        rows[name] = summary(mode_actions(policy, env_kind, args.tool, args.seeds))
        print(name, {k: v for k, v in rows[name].items() if k != "z_by_seed"}, flush=True)
    report({"tool": args.tool, "seeds": args.seeds, "initial_mode_action": rows}, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
