"""Deterministic against sampled actions: how much of a policy's success is its noise?

    python docs/diagnostics/sampled_actions.py [UNIT_DIR] [--episodes N] [--out FILE]

For each seed of UNIT_DIR (default results/gpu/grid_soft/screwdriver_anchor, the
soft-contact grid's screwdriver), runs the exported policy on the protocol's first N
classic-MuJoCo instances twice: with the mean action, as the protocol does, and with actions
sampled from the policy's tanh-Gaussian (the actor's own log-std head, which the export
keeps; numpy generator seeded per instance). For the failures of the deterministic run it
also records where the true tooltip ended, in the screw's frame (x along the slot or the
head's first flat, y across, z above the seat). A diagnostic for docs/RESULTS.md, not part
of the product: the protocol stays deterministic.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from mjx_toolgym import evaluate
from mjx_toolgym import obs as obs_lib
from mjx_toolgym.classic import make_classic_env
from mjx_toolgym.export import load_policy
from mjx_toolgym.sac.networks import LOG_STD_MAX, LOG_STD_MIN


def actor_outputs(policy, observation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mean, log_std) of the exported actor, in numpy, as `networks.Actor` computes them."""
    x = np.asarray(observation, np.float32)
    if policy._normalize:
        x = np.clip((x - policy._mean) / policy._std, -10.0, 10.0)
    for kernel, bias in policy._layers[:-1]:
        x = np.maximum(x @ kernel + bias, 0.0)
    kernel, bias = policy._layers[-1]
    out = x @ kernel + bias
    size = policy.action_size
    log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (np.tanh(out[size:]) + 1.0)
    return out[:size], log_std


def run(policy, env, episodes, sampled: bool) -> list[dict]:
    rows = []
    for index, episode in enumerate(episodes):
        rng = np.random.default_rng(index)
        observation, info = env.reset(options={"episode": episode})
        done = False
        while not done:
            if sampled:
                mean, log_std = actor_outputs(policy, observation)
                action = np.tanh(mean + np.exp(log_std) * rng.standard_normal(mean.shape))
            else:
                action = policy(observation)
            observation, _, terminated, truncated, info = env.step(np.asarray(action, np.float64))
            done = terminated or truncated
        tip, _ = obs_lib.tooltip_pose(np, env.data.qpos[:4], env.tooltip_offset)
        offset = tip - episode["screw_pos"]
        c, s = np.cos(episode["screw_yaw"]), np.sin(episode["screw_yaw"])
        rows.append(
            {
                "success": bool(info["success"]),
                "x_mm": round(1e3 * float(offset[0] * c + offset[1] * s), 2),
                "y_mm": round(1e3 * float(-offset[0] * s + offset[1] * c), 2),
                "z_mm": round(1e3 * float(offset[2]), 2),
                "yaw_deg": round(float(np.degrees(info["yaw_error"])), 2),
            }
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("unit", nargs="?", default="results/gpu/grid_soft/screwdriver_anchor")
    parser.add_argument("--episodes", type=int, default=evaluate.POLICY_INSTANCES)
    parser.add_argument("--out", default="results/diagnostics/sampled_actions_screwdriver.json")
    args = parser.parse_args()
    summary = {"unit": args.unit, "episodes": args.episodes, "seeds": {}}
    for path in sorted(Path(args.unit).glob("seed*/policy.npz")):
        start = time.time()
        policy = load_policy(path)
        overrides = evaluate._policy_task(policy, {})
        episodes = evaluate.eval_episodes(policy.tool, args.episodes, **overrides)
        env = make_classic_env(policy.tool, anchor=policy.anchor, **overrides)
        deterministic = run(policy, env, episodes, sampled=False)
        sampled = run(policy, env, episodes, sampled=True)
        failures = [r for r in deterministic if not r["success"]]
        seed = path.parent.name
        summary["seeds"][seed] = {
            "deterministic_success": float(np.mean([r["success"] for r in deterministic])),
            "sampled_success": float(np.mean([r["success"] for r in sampled])),
            "deterministic_failures": failures,
            "runtime_s": round(time.time() - start, 1),
        }
        print(
            f"{seed}: deterministic {summary['seeds'][seed]['deterministic_success']:.0%}, "
            f"sampled {summary['seeds'][seed]['sampled_success']:.0%} "
            f"({len(failures)} deterministic failures)",
            flush=True,
        )
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(summary, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
