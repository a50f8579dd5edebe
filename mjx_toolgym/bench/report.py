"""The benchmark's record: the JSON and Markdown files, and an earlier run's files kept.

The files are `bench_<tool>_<impl>.json` and `.md` in the `--out` folder, rewritten whole
after every measured part (`"complete": false` and a "partial" heading until the last), so a
run stopped by a time limit keeps what it measured.
"""

from __future__ import annotations

import datetime
import json
import os
import shlex
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mjx_toolgym._cli import atomic_write, keep_earlier_files, package_versions, program_name
from mjx_toolgym.bench.comparison import pooled_rate

FIRST_EVAL_NOTE = (
    "first eval_s: brax only, seconds from the start of its run to its initial evaluation, "
    "before any training (env and networks built, evaluation compiled and run; JSON "
    "`first_eval_s`). The project's throughput epochs run no evaluation, hence its dash; "
    "its evaluations are in the time-to-threshold run (`--train-success-threshold`)."
)
"""The note under the training table, on its "first eval_s" column."""


def environment_info(argv: Sequence[str], cache_dir: str, prog: str) -> dict[str, Any]:
    """Date, command line, package versions, device and CPU count, for the JSON record.

    Args:
      argv: the arguments without the program name.
      cache_dir: JAX's persistent compilation cache folder.
      prog: the command's `python -m` form (recorded as the user typed it: `program_name`).
    """
    import jax

    device = jax.devices()[0]
    return {
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "command": f"{program_name(prog)} {shlex.join(argv)}".strip(),
        "versions": package_versions(
            ("jax", "jaxlib", "mujoco", "mujoco-mjx", "brax"), python=False
        ),
        "device": {"platform": device.platform, "device_kind": device.device_kind},
        "cpu_count": os.cpu_count(),
        "compilation_cache_dir": cache_dir,
    }


def _fmt(value: float) -> str:
    return f"{value:,.0f}"


def _fmt_s(value: float | None) -> str:
    return "" if value is None or value != value else f"{value:.1f}"


def mjx_over_bare_c(result: dict[str, Any]) -> dict[str, Any] | None:
    """The best MJX env row's env steps/s over the bare C MuJoCo row's (None without both).

    Returns:
      `num_envs` of the best MJX env row, its `mjx_env_steps_per_s`, the
      `bare_c_env_steps_per_s`, the bare C `threads` and the `ratio`.
    """
    if not result.get("mjx") or "bare_c" not in result:
        return None
    best = max(result["mjx"], key=lambda row: row["env"]["env_steps_per_s"])
    mjx_rate, bare_c = best["env"]["env_steps_per_s"], result["bare_c"]
    return {
        "num_envs": best["num_envs"],
        "mjx_env_steps_per_s": mjx_rate,
        "bare_c_env_steps_per_s": bare_c["env_steps_per_s"],
        "threads": bare_c["threads"],
        "ratio": mjx_rate / bare_c["env_steps_per_s"],
    }


def _bare_c_lines(result: dict[str, Any]) -> tuple[list[str], list[str]]:
    """The bare C MuJoCo row, and the ratio line under the table (both [] if not run)."""
    run = result.get("bare_c")
    if run is None:
        return [], []
    threads = f"{run['threads']} thread{'' if run['threads'] == 1 else 's'}"
    row = (
        f"| bare C MuJoCo (mujoco.rollout), {threads} | {run['threads']} | | "
        f"{_fmt(run['env_steps_per_s'])} | {_fmt(run['physics_steps_per_s'])} | |"
    )
    ratio = mjx_over_bare_c(result)
    if ratio is None:
        return [row], []
    note = (
        f"Best MJX env row over bare C MuJoCo: **{ratio['ratio']:.2f}x** "
        f"({ratio['num_envs']} envs, {_fmt(ratio['mjx_env_steps_per_s'])} against "
        f"{_fmt(ratio['bare_c_env_steps_per_s'])} env steps/s on {threads})"
    )
    return [row], ["", note]


def markdown_table(result: dict[str, Any]) -> str:
    """The results as a Markdown table, with a heading line naming the setup."""
    dev = result["device"]
    lines = [
        f"**{result['tool']}**, impl {result['impl']}, {dev['platform']} ({dev['device_kind']}), "
        f"{result['cpu_count']} CPUs, {result['steps']} control steps x {result['substeps']} "
        f"substeps, {result['date']}"
        + ("" if result.get("complete", True) else " (partial: the run stopped before its end)"),
        "",
        "| part | num_envs | compile_s | env steps/s | physics steps/s | env / bare |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for row in result["mjx"]:
        env, bare = row["env"], row["bare"]
        lines.append(
            f"| MJX env (auto-reset) | {row['num_envs']} | {env['compile_s']:.1f} | "
            f"{_fmt(env['env_steps_per_s'])} | {_fmt(env['physics_steps_per_s'])} | "
            f"{row['env_over_bare']:.2f} |"
        )
        lines.append(
            f"| MJX bare vmap(mjx.step) | {row['num_envs']} | {bare['compile_s']:.1f} | "
            f"{_fmt(bare['env_steps_per_s'])} | {_fmt(bare['physics_steps_per_s'])} | |"
        )
    for run in result["classic"]:
        lines.append(
            f"| classic MuJoCo, {run['procs']} proc | {run['procs']} | | "
            f"{_fmt(run['env_steps_per_s'])} | {_fmt(run['physics_steps_per_s'])} | |"
        )
    bare_c_row, bare_c_note = _bare_c_lines(result)
    lines += bare_c_row + bare_c_note
    if "train" in result:
        lines += ["", *train_table(result["train"])]
    return "\n".join(lines) + "\n"


def _seed_words(settings: dict[str, Any]) -> str:
    seeds = settings.get("seeds", [settings.get("seed", 0)])
    if len(seeds) == 1:
        return f"seed {seeds[0]}"
    return f"seeds {', '.join(map(str, seeds))} (the rows below at {seeds[0]})"


def _trainer_rows(section: dict[str, Any]) -> list[tuple[str, str]]:
    """(result key, table label) of every trainer in a `--train` section, in order."""
    rows = [
        (key, "project SAC" if key == "project" else f"project SAC ({key.split('_', 1)[1]})")
        for key in section
        if key.startswith("project")
    ]
    return [*rows, ("brax", "brax SAC")]


def train_table(train: dict[str, Any]) -> list[str]:
    """The `--train` section as Markdown lines: throughput, then time-to-threshold if run."""
    cfg = train["settings"]
    lines = [
        f"Training: {cfg['num_envs']} envs, batch {cfg['batch_size']}, "
        f"{cfg['grad_steps_per_env_step']} gradient steps per env step, hidden {cfg['hidden']}, "
        f"lr {cfg['lr']:g}, discount {cfg['discount']:g}, epochs of {cfg['steps_per_epoch']} "
        f"env steps ({cfg['timed_epochs']} timed), {_seed_words(cfg)}, "
        f"project warm-up {cfg.get('warmup', 'uniform')}",
    ]
    lines += _throughput_table(train)
    lines += _over_seeds_table(train)
    lines += _threshold_table(train.get("time_to_threshold"))
    return lines


def _throughput_table(train: dict[str, Any]) -> list[str]:
    """Markdown lines of each trainer's throughput ([] for a time-to-threshold-only run)."""
    if not any(key.startswith("project") for key in train):
        return []
    lines = [
        "",
        "| trainer | epoch compile_s | steady epoch_s | env steps/s | gradient steps/s | "
        "first eval_s |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for name, label in _trainer_rows(train):
        if name not in train:
            continue
        row = train[name]
        # Only brax's rows have `first_eval_s`; the project's get a dash, FIRST_EVAL_NOTE says why.
        first_eval = "—" if "first_eval_s" not in row else _fmt_s(row["first_eval_s"])
        lines.append(
            f"| {label} | {_fmt_s(row['epoch_compile_s'])} | {row['epoch_s']:.3f} | "
            f"{_fmt(row['env_steps_per_s'])} | {_fmt(row['grad_steps_per_s'])} | {first_eval} |"
        )
    return [*lines, "", FIRST_EVAL_NOTE]


def _threshold_table(ttt: dict[str, Any] | None) -> list[str]:
    """Markdown lines of the time-to-threshold run ([] if none ran)."""
    if not ttt:
        return []
    lines = [
        "",
        f"Time to held-out success >= {ttt['threshold']:g} (limit {ttt['seconds']:g} s "
        "per trainer, wall time from its start, compile and evaluations included)",
        "",
        "| trainer | reached at s | env steps | stopped | last success |",
        "|---|---:|---:|---|---:|",
    ]
    for name, label in _trainer_rows(ttt):
        if name not in ttt:
            continue
        row = ttt[name]
        steps = row["env_steps_at_threshold"]
        lines.append(
            f"| {label} | {_fmt_s(row['threshold_s'])} | "
            f"{'' if steps is None else _fmt(steps)} | {row['stopped']} | "
            f"{row['final_eval_success']:.2f} |"
        )
    return lines


def _over_seeds_table(train: dict[str, Any]) -> list[str]:
    """Markdown lines of the comparison at every seed, pooled at the end (several seeds)."""
    by_seed = train.get("by_seed", [])
    if not by_seed:
        return []
    lines = [
        "",
        "Both trainers afresh at each seed (the default build; env steps/s over all the timed "
        "epochs, their env steps over their summed time)",
        "",
        "| seed | project env steps/s | brax env steps/s | project / brax |",
        "|---:|---:|---:|---:|",
    ]
    for entry in by_seed:
        project = pooled_rate([entry["project"]])
        brax = pooled_rate([entry["brax"]]) if "brax" in entry else None
        lines.append(
            f"| {entry['seed']} | {_fmt(project)} | {'' if brax is None else _fmt(brax)} | "
            f"{'' if brax is None else f'{project / brax:.3f}'} |"
        )
    over = train.get("over_seeds")
    if over:
        lines.append(
            f"| pooled over {len(over['seeds'])} seeds | {_fmt(over['project_env_steps_per_s'])} | "
            f"{_fmt(over['brax_env_steps_per_s'])} | **{over['project_over_brax']:.3f}** |"
        )
    return lines


def result_paths(out: Path, tool: str, impl: str) -> tuple[Path, Path]:
    """The JSON and Markdown files of a run of `tool` on `impl` in `out`."""
    stem = out / f"bench_{tool}_{impl}"
    return stem.with_suffix(".json"), stem.with_suffix(".md")


def keep_earlier_results(out: Path, tool: str, impl: str) -> list[Path]:
    """Renames an earlier run's files in `out` by their time, so this run does not replace them.

    A run rewrites its files after every measured part, so without this a rerun into the same
    folder that is then cut off would leave a partial result where a complete one was.

    Returns:
      The new names of the files moved (none if there were none).
    """
    return keep_earlier_files(result_paths(out, tool, impl))


def write_results(result: dict[str, Any], out: Path) -> tuple[Path, Path]:
    """Writes `bench_<tool>_<impl>.json` and `.md` to `out`; returns their paths.

    Each is written whole, then renamed (`atomic_write`): a run killed mid-write leaves the
    previous version.
    """
    out.mkdir(parents=True, exist_ok=True)
    json_path, md_path = result_paths(out, result["tool"], result["impl"])
    atomic_write(json_path, json.dumps(result, indent=2) + "\n")
    atomic_write(md_path, markdown_table(result))
    return json_path, md_path
