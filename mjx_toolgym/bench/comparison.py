"""The `--train` section: the builds to time, each trainer at every seed, pooled over seeds.

`bench_train` times the project's default build and brax's at every seed (the project at
every seed, then brax at every seed, so that each trainer's later builds come mostly from the
persistent cache), then each other build of the project's SAC (`--train-variant`,
`--train-update-order both`) at the first seed, then the optional time-to-threshold run.
Several seeds are pooled by `compare_over_seeds`.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from typing import Any

from mjx_toolgym.bench import training
from mjx_toolgym.config import TrainConfig
from mjx_toolgym.sac.update import UPDATE_ORDERS

WARMUPS = ("uniform", "policy")
"""`--train-warmup`: what the project's SAC does before `learning_starts` (brax: its policy)."""

VARIANT_FIELDS = (
    "update_order",
    "learn_gate",
    "critic_layout",
    "cuda_graphs",
    "impl",
    "learner",
    "matmul_dtype",
)
"""`TrainConfig` fields that `--train-variant` may change: how the step is built, not what
it learns (`matmul_dtype` rounds the matmuls' operands, so it learns from the same maths
at bfloat16's precision)."""


def train_settings(args: argparse.Namespace) -> dict[str, Any]:
    """The matched settings both trainers get, from the `--train-*` options."""
    orders = list(
        UPDATE_ORDERS if args.train_update_order == "both" else (args.train_update_order,)
    )
    return {
        "num_envs": args.train_envs,
        "batch_size": args.train_batch,
        "grad_steps_per_env_step": args.train_utd,
        "steps_per_epoch": args.train_steps,
        "timed_epochs": args.train_epochs,
        "hidden": list(args.train_hidden),
        "lr": args.train_lr,
        "discount": args.train_discount,
        "seed": args.train_seed[0],
        "seeds": list(args.train_seed),
        "learning_starts": args.train_learning_starts,
        "warmup": args.train_warmup,
        "eval_envs": args.train_eval_envs,
        "episode_length": TrainConfig().episode_length,
        "buffer_capacity": max(TrainConfig().buffer_capacity, args.train_learning_starts),
        "update_orders": orders,
        "variants": _variants(orders, args.train_variant),
    }


def _variants(orders: list[str], extra: list[dict[str, str]]) -> list[dict[str, str]]:
    """Every build of the project's SAC to time: overrides of the default, no repeats.

    A field set to its default value is dropped, so a variant that restates the default is
    the default build (one key, timed once)."""
    variants: list[dict[str, str]] = []
    for overrides in [{"update_order": order} for order in orders] + list(extra):
        changed = _changed_fields(overrides)
        if changed not in variants:
            variants.append(changed)
    return variants


def _changed_fields(overrides: dict[str, str]) -> dict[str, str]:
    """`overrides` without the fields it sets to their `TrainConfig` default."""
    defaults = TrainConfig()
    return {f: v for f, v in overrides.items() if getattr(defaults, f) != v}


def project_key(overrides: dict[str, str]) -> str:
    """The result key of one build of the project's SAC: "project" for the defaults, else
    "project_" and the changed values."""
    return "_".join(["project", *_changed_fields(overrides).values()])


def bench_train(tool: str, args: argparse.Namespace) -> Iterator[dict[str, Any]]:
    """The `--train` section: both trainers' throughput, then optional time-to-threshold.

    Yields the section after each measured part (the last one is complete), so that the
    caller can save what a run cut off by a time limit had measured.
    """
    settings = train_settings(args)
    section: dict[str, Any] = {"settings": settings}
    if not args.train_skip_throughput:
        for measured in _throughput(tool, settings, section):
            section = measured
            yield section
    if args.train_success_threshold is not None:
        header = {
            "threshold": args.train_success_threshold,
            "seconds": args.train_seconds,
            "metric": "held-out success (project: evaluate on fixed keys; brax: "
            "eval/episode_success on its eval episodes)",
        }
        for ttt in _time_to_threshold(tool, settings, header):
            yield {**section, "time_to_threshold": ttt}


def _throughput(
    tool: str, settings: dict[str, Any], section: dict[str, Any]
) -> Iterator[dict[str, Any]]:
    """The first build, then brax (each at every seed), then the other builds (at the first
    seed): a run cut off by a time limit keeps the main comparison."""
    variants = settings["variants"]
    key = project_key(variants[0])
    for by_seed in _default_build_at_seeds(tool, settings, variants[0]):
        section = {**section, **_seed_rows(key, by_seed, settings["seeds"])}
        yield section
    for overrides in variants[1:]:
        row = training.bench_project_sac(tool, settings, overrides)
        section = {**section, project_key(overrides): row}
        yield section


def _time_to_threshold(
    tool: str, settings: dict[str, Any], ttt: dict[str, Any]
) -> Iterator[dict[str, Any]]:
    """Each build of the project's SAC, then brax, afresh to the threshold; yields the rows
    so far after each."""
    threshold, seconds = ttt["threshold"], ttt["seconds"]
    for overrides in settings["variants"]:
        row = training.project_to_threshold(tool, settings, threshold, seconds, overrides)
        ttt = {**ttt, project_key(overrides): row}
        yield ttt
    yield {**ttt, "brax": training.brax_to_threshold(tool, settings, threshold, seconds)}


def _default_build_at_seeds(
    tool: str, settings: dict[str, Any], overrides: dict[str, str]
) -> Iterator[list[dict[str, Any]]]:
    """The project's first build at every `settings["seeds"]`, then brax's at every one.

    Yields the rows so far (`{"seed", "project"[, "brax"]}` per seed) after each trainer.
    Each trainer's builds run back to back: the later seeds' compiled executables then
    come from the persistent cache, whose keys (the lowered module's text, with its private
    functions numbered in the order JAX first traced them) change when the other trainer
    has traced in between.
    """
    rows: list[dict[str, Any]] = []
    for seed in settings["seeds"]:
        project = training.bench_project_sac(tool, {**settings, "seed": seed}, overrides)
        rows = [*rows, {"seed": seed, "project": project}]
        yield rows
    for i, seed in enumerate(settings["seeds"]):
        brax = training.bench_brax_sac(tool, {**settings, "seed": seed})
        rows = [*rows[:i], {**rows[i], "brax": brax}, *rows[i + 1 :]]
        yield rows


def _seed_rows(key: str, by_seed: list[dict[str, Any]], seeds: list[int]) -> dict[str, Any]:
    """The section's entries for the rows so far: the first seed's trainers under `key` and
    "brax"; with several `seeds`, also `by_seed` and, once a seed has both trainers,
    `over_seeds` over those that have."""
    first = by_seed[0]
    entries = {key: first["project"], **({"brax": first["brax"]} if "brax" in first else {})}
    if len(seeds) > 1:
        entries["by_seed"] = by_seed
        paired = [row for row in by_seed if "brax" in row]
        if paired:
            entries["over_seeds"] = compare_over_seeds(paired)
    return entries


def pooled_rate(rows: list[dict[str, Any]]) -> float:
    """Env steps per second over every timed epoch of `rows` (total steps / total time)."""
    steps = sum(row["env_steps_per_epoch"] * len(row["epoch_times_s"]) for row in rows)
    seconds = sum(sum(row["epoch_times_s"]) for row in rows)
    return steps / seconds if seconds > 0 else float("nan")


def compare_over_seeds(by_seed: list[dict[str, Any]]) -> dict[str, Any]:
    """Both trainers' throughput pooled over seeds, and the project's share of brax's.

    A seed sets each trainer's initial policy and so the physics' load in the timed epochs
    (docs/BENCHMARKS.md), so the comparison that stands pools several: each trainer's timed
    env steps over its timed seconds, at every seed.

    Args:
      by_seed: one entry per seed, each `{"seed", "project", "brax"}` with the trainers'
        rows (`env_steps_per_epoch`, `epoch_times_s`, `env_steps_per_s`).

    Returns:
      `seeds`, `project_env_steps_per_s` and `brax_env_steps_per_s` (pooled),
      `project_over_brax` (their ratio), and `per_seed_project_over_brax` (the same ratio
      at each seed alone; the pooled one lies between their extremes).
    """
    project = pooled_rate([entry["project"] for entry in by_seed])
    brax = pooled_rate([entry["brax"] for entry in by_seed])
    return {
        "seeds": [entry["seed"] for entry in by_seed],
        "project_env_steps_per_s": project,
        "brax_env_steps_per_s": brax,
        "project_over_brax": project / brax,
        "per_seed_project_over_brax": [
            pooled_rate([entry["project"]]) / pooled_rate([entry["brax"]]) for entry in by_seed
        ],
    }
