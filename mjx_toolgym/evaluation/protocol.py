"""The paper's evaluation protocol: fixed instances, classic and MJX runs, per-method rows.

Protocol (the paper's section V-B): a learned policy, one exported file per training seed, is
tested on 5 evaluation envs x 20 task instances = 100 instances; a baseline runs 300
instances. Every instance has its own screw pose, start pose and tooltip noise. Instance `i`
of a tool is row `i % 20` of the uniforms drawn by evaluation env `i // 20`, whose generator is
`np.random.default_rng(np.random.SeedSequence([EVAL_ROOT, tool_index, env_index]))`: every
seed of a policy and every method meets the same instances (a baseline's first 100 are a
policy's 100), and a count sets how many of the list are run. Under a moving grasp the
grasp of instance `i` comes from a stream of its own, `SeedSequence([EVAL_ROOT, tool_index,
env_index, 1])`, so the fixed-grasp draws stay the same; under the physics randomisation
its draw comes from `SeedSequence([EVAL_ROOT, tool_index, env_index, 2])`, and the classic
runs seed each instance's observation noise with its index in the run. The instances are
disjoint from training: MJX training draws its episodes from JAX keys descending from
PRNGKey(seed) and its held-out evaluation from PRNGKey(2**30 + i), while these come from
numpy's PCG64 streams.

The same episode dicts run in classic MuJoCo (`run_classic`) and in MJX (`run_mjx`). A run of
instances is one training seed for a policy, a block of instances for a baseline (which is
deterministic; `baseline_runs` splits a count into blocks of alike size, 150 as 75 + 75): the
success spread of a row is the standard deviation over runs.

An instance counts as a success when the paper's pose criterion holds as it ends (the env's
`success`) and the tool is not deeper in the head than the tool's `max_penetration` at that
step (`counted_success`); a row reports how many pose successes the depth removed, beside
the engagement (`mjx_toolgym.engagement`) and the deepest penetration of its episodes.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from mjx_toolgym import feedback, randomize
from mjx_toolgym import obs as obs_lib
from mjx_toolgym.baselines import BASELINE_LABELS, make_baseline
from mjx_toolgym.tasks import TOOLS, make_task_config, moving_grasp, tool_spec

EVAL_ROOT = 0x7E57_2023
"""Root entropy of the evaluation instances' numpy generators (any fixed number would do)."""
NUM_EVAL_ENVS = 5
INSTANCES_PER_ENV = 20
POLICY_INSTANCES = NUM_EVAL_ENVS * INSTANCES_PER_ENV
"""Instances per policy (per training seed): the paper's 5 envs x 20."""
BASELINE_INSTANCES = 300
"""Instances per baseline, the paper's 300 runs."""
PHYSICS = ("mujoco", "mjx")
PHYSICS_LABELS = {"mujoco": "MuJoCo", "mjx": "MJX"}
OUTCOMES = (
    "success",
    "pose_success",
    "engaged",
    "penetration",
    "deepest_penetration",
    "pos_error",
    "yaw_error",
    "length",
)
"""Per-instance outcomes as the episode ends: success (`counted_success`), the pose criterion
alone, engagement, the penetration of that step and the deepest of the episode (m), the
final errors (m, rad), the control steps taken."""
ENV_OUTCOMES = ("engaged", "penetration", "deepest_penetration", "pos_error", "yaw_error")
"""The outcomes read from the env as the episode ends (`info` in classic, `metrics` in MJX)."""
SAMPLED_SUFFIX = " (sampled actions)"
RANDOMIZED_SUFFIX = " (randomized)"

Controller = Callable[[Any], Any]
Episode = dict[str, np.ndarray]


def counted_success(pose_success: Any, penetration: Any, max_penetration: float) -> Any:
    """The protocol's success: the pose criterion, unless the tool sits deeper than the bound.

    `penetration` is the deepest tool-into-head contact of the step the episode ends on; a
    tool deeper than `max_penetration` (`ToolSpec.max_penetration`) is inside the head, not
    on it. An unknown (NaN) penetration removes nothing.
    """
    return np.asarray(pose_success, bool) & ~(np.asarray(penetration) > max_penetration)


def _finish(out: dict[str, np.ndarray], tool: str) -> dict[str, np.ndarray]:
    """Fills in `success` from the pose criterion and the final penetration."""
    bound = tool_spec(tool).max_penetration
    out["success"] = counted_success(out["pose_success"], out["penetration"], bound).astype(float)
    return out


def eval_episodes(tool: str, count: int, **task_overrides: Any) -> list[Episode]:
    """The first `count` evaluation instances of `tool` (see the module docstring).

    Args:
      tool: one of `TOOLS`.
      count: how many instances.
      **task_overrides: `TaskConfig` fields that shape the episodes (e.g. `noise_scale`).

    Returns:
      Episode dicts (`screw_pos`, `screw_yaw`, `qpos`, `noise`, `grasp`, and under the
      physics randomisation its draw, `randomize.DRAW_FIELDS`; float64) for
      `ClassicToolEnv.reset(options={"episode": ...})` and `ToolEnv.reset_to`.
    """
    from mjx_toolgym.assets import load_model, tooltip_offset

    spec = tool_spec(tool)
    config = make_task_config(**task_overrides)
    offset = tooltip_offset(load_model(tool))
    use_grasp = moving_grasp(config)
    ranges = config.randomize
    episodes = []
    for env_index in range(math.ceil(count / INSTANCES_PER_ENV)):
        seed = np.random.SeedSequence([EVAL_ROOT, TOOLS.index(tool), env_index])
        uniforms = np.random.default_rng(seed).random(
            (INSTANCES_PER_ENV, obs_lib.NUM_EPISODE_UNIFORMS)
        )
        if use_grasp:
            # A stream of its own, so the fixed-grasp instances stay the same instances.
            grasp_seed = np.random.SeedSequence([EVAL_ROOT, TOOLS.index(tool), env_index, 1])
            grasp_u = np.random.default_rng(grasp_seed).random(
                (INSTANCES_PER_ENV, obs_lib.NUM_GRASP_UNIFORMS)
            )
        if ranges.enabled:
            rand_seed = np.random.SeedSequence([EVAL_ROOT, TOOLS.index(tool), env_index, 2])
            rand_u = np.random.default_rng(rand_seed).random(
                (INSTANCES_PER_ENV, randomize.NUM_UNIFORMS)
            )
        for row, u in enumerate(uniforms):
            episode = obs_lib.episode_from_uniforms(np, u, spec, config, offset)
            episode["grasp"] = (
                obs_lib.grasp_from_uniforms(np, grasp_u[row], config) if use_grasp else np.zeros(3)
            )
            if ranges.enabled:
                episode.update(randomize.draw_from_uniforms(np, rand_u[row], ranges))
            episodes.append({k: np.asarray(v, np.float64) for k, v in episode.items()})
    return episodes[:count]


def run_classic(
    tool: str,
    controller: Controller,
    episodes: Sequence[Episode],
    anchor: bool = True,
    **task_overrides: Any,
) -> dict[str, np.ndarray]:
    """Runs `controller` on each episode in classic MuJoCo; returns the per-instance `OUTCOMES`."""
    from mjx_toolgym.classic import make_classic_env

    env = make_classic_env(tool, anchor=anchor, **task_overrides)
    out = {k: np.zeros(len(episodes)) for k in OUTCOMES}
    for i, episode in enumerate(episodes):
        observation, info = env.reset(seed=i, options={"episode": episode})
        steps, done = 0, False
        while not done:
            action = np.asarray(controller(observation), np.float64)
            observation, _, terminated, truncated, info = env.step(action)
            steps += 1
            done = terminated or truncated
        out["pose_success"][i] = info["success"]
        for name in ENV_OUTCOMES:
            out[name][i] = info[name]
        out["length"][i] = steps
    return _finish(out, tool)


@functools.cache
def _mjx_functions(tool: str, anchor: bool, overrides: tuple[tuple[str, Any], ...]):
    """The bare MJX env and its jitted, vmapped `reset_to` and `step`, built once per task.

    The reset skips MuJoCo's forward pass: the observation is computed from `qpos`, and the
    first `mjx.step` runs the forward pass on the same state anyway (it leaves the solver's
    warm start alone), so the outcomes are bit for bit those of a reset with it, at a
    fraction of the compile time.
    """
    import jax

    from mjx_toolgym.env import make_env

    env = make_env(tool, auto_reset=False, anchor=anchor, **dict(overrides))

    def reset_to(episode, key):
        return env.reset_to(episode, key, forward=False)

    return env, jax.jit(jax.vmap(reset_to)), jax.jit(jax.vmap(env.step))


def run_mjx(
    tool: str,
    controller: Controller,
    episodes: Sequence[Episode],
    anchor: bool = True,
    **task_overrides: Any,
) -> dict[str, np.ndarray]:
    """Runs `controller` on the episodes as one MJX batch; returns the per-instance `OUTCOMES`.

    The controller sees the batch of observations as a host numpy array at every step, so an
    exported numpy policy runs unchanged. An instance's outcome is taken at its first `done`;
    the bare env keeps stepping ended instances, which is cheaper than masking them.
    """
    import jax
    import jax.numpy as jnp

    env, reset, step = _mjx_functions(tool, anchor, tuple(sorted(task_overrides.items())))
    count = len(episodes)
    batch = {k: jnp.asarray(np.stack([ep[k] for ep in episodes]), jnp.float32) for k in episodes[0]}
    # The keys would only seed auto-resets, which the bare env does not do.
    state = reset(batch, jax.random.split(jax.random.PRNGKey(0), count))
    out = {k: np.zeros(count) for k in OUTCOMES}
    ended = np.zeros(count, bool)
    for t in range(env.config.episode_length):
        action = np.asarray(controller(np.asarray(state.obs)), np.float32)
        state = step(state, jnp.asarray(action))
        done = np.asarray(state.done) > 0
        new = done & ~ended
        out["pose_success"][new] = np.asarray(state.metrics["success"])[new]
        for name in ENV_OUTCOMES:
            out[name][new] = np.asarray(state.metrics[name])[new]
        out["length"][new] = t + 1
        ended |= done
        if ended.all():
            break
    return _finish(out, tool)


RUNNERS = {"mujoco": run_classic, "mjx": run_mjx}


def summarize(method: str, tool: str, physics: str, runs: Sequence[Mapping[str, np.ndarray]]):
    """One result row from the per-instance outcomes of each run.

    Success is pooled over all instances; its spread is the standard deviation (ddof 1) of
    the runs' success rates, 0 for a single run. Errors are the final true-tooltip errors.
    `penetration_removed` counts the pose successes that `counted_success` took away;
    `deepest_penetration_mm` is the deepest penetration of any step of any instance.
    """
    rates = [float(np.mean(run["success"])) for run in runs]
    pooled = {k: np.concatenate([run[k] for run in runs]) for k in OUTCOMES}
    return {
        "tool": tool,
        "method": method,
        "physics": physics,
        "runs": len(runs),
        "instances": int(pooled["success"].size),
        "success": float(np.mean(pooled["success"])),
        "success_std": float(np.std(rates, ddof=1)) if len(rates) > 1 else 0.0,
        "run_success": rates,
        "pos_error_mm": float(np.mean(pooled["pos_error"]) * 1000.0),
        "yaw_error_deg": float(np.degrees(np.mean(pooled["yaw_error"]))),
        "length": float(np.mean(pooled["length"])),
        "engaged": float(np.mean(pooled["engaged"])),
        "pose_success": float(np.mean(pooled["pose_success"])),
        "penetration_removed": int(np.sum(pooled["pose_success"] > pooled["success"])),
        "deepest_penetration_mm": float(np.max(pooled["deepest_penetration"]) * 1000.0),
        "instance_success": [int(s) for s in pooled["success"]],
        "instance_engaged": [int(e) for e in pooled["engaged"]],
    }


def evaluate_method(
    method: str,
    tool: str,
    runs: Sequence[tuple[Controller, Sequence[Episode]]],
    *,
    anchor: bool = True,
    physics: Sequence[str] = ("mujoco",),
    task_overrides: Mapping[str, Any] | None = None,
    log: Callable[[str], None] | None = print,
) -> dict[str, dict[str, Any]]:
    """Evaluates one method on one tool: every run's controller on that run's episodes.

    Args:
      method: the method's label in the results ("PC", "SAC", ...).
      tool: one of `TOOLS`.
      runs: (controller, episodes) per run: one per training seed for a policy, one per
        block of instances for a baseline.
      anchor: build the envs with the anchor (a policy's own flag; baselines ignore it).
      physics: any of `PHYSICS`; every engine runs the same episodes.
      task_overrides: further `TaskConfig` fields for the envs.
      log: receives a progress line after each run (None: silent).

    Returns:
      `{physics: row}`, each row from `summarize` with `task`: the task overrides it ran on.
    """
    overrides = dict(task_overrides or {})
    total = sum(len(episodes) for _, episodes in runs)
    results = {}
    for engine in physics:
        outcomes, done, start = [], 0, time.time()
        for index, (controller, episodes) in enumerate(runs):
            if hasattr(controller, "restart"):  # e.g. `SampledActions`: the same draws per engine
                controller.restart()
            outcomes.append(RUNNERS[engine](tool, controller, episodes, anchor, **overrides))
            done += len(episodes)
            if log is not None:
                rate = np.mean(np.concatenate([o["success"] for o in outcomes]))
                log(
                    f"{tool} | {method} | {PHYSICS_LABELS[engine]}: run {index + 1}/{len(runs)},"
                    f" {done}/{total} instances, success {rate:.1%} ({time.time() - start:.0f} s)"
                )
        results[engine] = {**summarize(method, tool, engine, outcomes), "task": overrides}
    return results


def baseline_runs(
    name: str, tool: str, episodes: int = BASELINE_INSTANCES, **task_overrides: Any
) -> list[tuple[Controller, list[Episode]]]:
    """A baseline's runs: its controller on consecutive blocks of the instances.

    `ceil(episodes / POLICY_INSTANCES)` blocks of sizes that differ by at most one
    (`POLICY_INSTANCES` each for a multiple of it, as the protocol's 300): every run then
    weighs alike in the spread, where a short last block (150 as 100 + 50) would count a
    noisier rate as fully as the others.
    """
    controller = make_baseline(name, tool, **task_overrides)
    instances = eval_episodes(tool, episodes, **task_overrides)
    count = -(-episodes // POLICY_INSTANCES)
    bounds = [i * episodes // count for i in range(count + 1)]
    return [
        (controller, instances[start:end])
        for start, end in zip(bounds[:-1], bounds[1:], strict=True)
    ]


def evaluate_baseline(
    name: str,
    tool: str,
    episodes: int = BASELINE_INSTANCES,
    physics: Sequence[str] = ("mujoco",),
    log: Callable[[str], None] | None = print,
    **task_overrides: Any,
) -> dict[str, dict[str, Any]]:
    """Evaluates baseline `name` on `tool`; returns `{physics: row}` (see `evaluate_method`)."""
    runs = baseline_runs(name, tool, episodes, **task_overrides)
    return evaluate_method(
        BASELINE_LABELS[name], tool, runs, physics=physics, task_overrides=task_overrides, log=log
    )


class SampledActions:
    """A loaded policy that acts with actions sampled from its tanh-Gaussian, not the mean.

    Not the paper's protocol (which, like tianshou's SAC, runs the mean action); it shows how
    much of a policy's success its exploration noise carries. The generator is seeded with
    `seed` and restarted before every run, so a run is repeatable, but the two engines do not
    share draws: classic MuJoCo asks for one instance's action at a time and MJX for the
    whole batch's at once, so the same draw lands on another (instance, step) from the first
    step on. Under sampled actions `--physics both` compares the engines and the noise
    together; with the mean action (the default) it compares the engines alone.
    """

    def __init__(self, policy: Any, seed: int):
        self.policy, self.seed = policy, seed
        self.tool, self.anchor, self.metadata = policy.tool, policy.anchor, policy.metadata
        self.restart()

    def restart(self) -> None:
        """Starts the draws again from `seed`."""
        self.rng = np.random.default_rng(self.seed)

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        return self.policy.sample(observation, self.rng)


def trained_randomized(policy: Any) -> bool:
    """Whether a loaded policy was trained on the physics randomisation (its file says)."""
    recorded = policy.metadata.get("task_overrides", {}).get("randomize", "none")
    return randomize.resolve(recorded).enabled


def policy_label(policy: Any) -> str:
    """The result label of a loaded policy: "SAC", or "SAC w/o anchor" for anchor=False;
    the contact feedback it observes in brackets (`feedback.describe`) and
    `RANDOMIZED_SUFFIX` for one trained on the physics randomisation, so that each is a row
    of its own beside the same method trained without them."""
    label = "SAC" if policy.anchor else "SAC w/o anchor"
    observed = feedback.describe(policy.metadata.get("task_overrides", {}))
    if observed:
        label += f" ({observed})"
    if trained_randomized(policy):
        label += RANDOMIZED_SUFFIX
    return label + SAMPLED_SUFFIX if isinstance(policy, SampledActions) else label
