"""Redraws the figures in docs/img/ from the result files in results/ (run from the repo root).

    python docs/make_figures.py

- img/throughput.png: env steps/s against num_envs (results/bench/h100_env_throughput/*.json,
  the Warp backend's results/bench/h100_warp_env/warp_*/ and
  results/bench/cpu_env_throughput/bench_cpu_2core.json)
- img/cpu_curve_normal_wrench.png: the 400k-step CPU run's return and held-out success
  (results/paper/cpu_400k/anchor/metrics.jsonl)
- img/fig5_pipe_wrench.png: the paper's Fig. 5 from the fixed-grasp grid
  (results/paper/curves/), every seed with and without anchor: training return and held-out
  success against env steps
- img/grid_success_curves.png: held-out success against env steps for all four tools, the
  same grid
- img/grid_moving_grasp_curves_soft.png: the same for the moving grasp
  (results/moving_grasp/curves/)
- img/time_to_success.png: held-out success against wall time and env steps, the project's
  SAC and brax's SAC at matched settings, two H100 runs
  (results/bench/h100_time_to_threshold/*/)
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from mjx_toolgym.tasks import TOOLS  # noqa: E402

RESULTS = Path("results")
BENCH = RESULTS / "bench"
IMG = Path("docs/img")


def _rows(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def learning_curve(metrics: Path, out: Path, title: str, x_wall: bool, eval_label: str) -> None:
    """Training return (against wall time or env steps) and held-out success (against steps)."""
    rows = _rows(metrics)
    fig, ax = plt.subplots(1, 2, figsize=(8, 3))
    ended = [r for r in rows if r["episodes"] > 0]
    x = [r["wall_s"] if x_wall else r["env_steps"] for r in ended]
    ax[0].plot(x, [r["episode_return"] for r in ended], lw=1)
    ax[0].set_xlabel("wall time, s (from compile start)" if x_wall else "env steps")
    ax[0].set_ylabel("training episode return")
    evals = [r for r in rows if "eval_success" in r]
    ax[1].plot(
        [r["env_steps"] / 1e6 for r in evals], [100 * r["eval_success"] for r in evals], "o-"
    )
    ax[1].axhline(90, color="gray", ls="--", lw=1)
    ax[1].set_xlabel("env steps (millions)")
    ax[1].set_ylabel(eval_label)
    for a in ax:
        a.grid(alpha=0.3)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)


GRID = RESULTS / "paper" / "curves"
GRID_MOVING_GRASP = RESULTS / "moving_grasp" / "curves"
ARMS = (("anchor", "with anchor", "C0"), ("noanchor", "w/o anchor", "C3"))


def _grid_seeds(tool: str, arm: str, grid: Path = GRID) -> list[list[dict]]:
    """Every seed's metrics rows of one unit: `grid`/{tool}_{arm}_seed{N}.jsonl."""
    return [_rows(path) for path in sorted(grid.glob(f"{tool}_{arm}_seed*.jsonl"))]


def _held_out(ax, rows: list[dict], color: str, label: str | None, marker_size: float) -> None:
    """One seed's held-out success (%) against env steps (millions) on `ax`."""
    evals = [r for r in rows if "eval_success" in r]
    ax.plot(
        [r["env_steps"] / 1e6 for r in evals],
        [100 * r["eval_success"] for r in evals],
        "o-",
        ms=marker_size,
        lw=1,
        color=color,
        label=label,
    )


def fig5(tool: str, out: Path, grid: Path, subtitle: str) -> None:
    """The paper's Fig. 5: training return and held-out success, all seeds, both arms."""
    fig, ax = plt.subplots(1, 2, figsize=(8, 3))
    for arm, label, color in ARMS:
        for i, rows in enumerate(_grid_seeds(tool, arm, grid)):
            ended = [r for r in rows if r["episodes"] > 0]
            name = label if i == 0 else None
            ax[0].plot(
                [r["env_steps"] / 1e6 for r in ended],
                [r["episode_return"] for r in ended],
                color=color,
                lw=1,
                label=name,
            )
            _held_out(ax[1], rows, color, name, marker_size=3)
    ax[0].set_ylabel("training episode return")
    ax[1].set_ylabel("held-out success % (MJX, 1024 ep.)")
    for a in ax:
        a.set_xlabel("env steps per seed (millions)")
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    fig.suptitle(
        f"{tool.replace('_', ' ')}, 3 seeds per arm, 2048 envs each, {subtitle}", fontsize=9
    )
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)


def grid_success(out: Path, grid: Path = GRID, title: str = "") -> None:
    """Held-out success against env steps, one panel per tool, every seed of both arms."""
    fig, ax = plt.subplots(1, len(TOOLS), figsize=(12, 3.1 if title else 2.8), sharey=True)
    for a, tool in zip(ax, TOOLS, strict=True):
        for arm, label, color in ARMS:
            for i, rows in enumerate(_grid_seeds(tool, arm, grid)):
                _held_out(a, rows, color, label if i == 0 else None, marker_size=2)
        a.set_title(tool.replace("_", " "), fontsize=9)
        a.set_xlabel("env steps per seed (M)")
        a.grid(alpha=0.3)
    ax[0].set_ylabel("held-out success % (MJX)")
    ax[0].legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)


RAW_ENCODING = RESULTS / "paper" / "screwdriver" / "raw_encoding" / "curves"
SCREWDRIVER_ENCODINGS = (
    (GRID, "screwdriver_anchor", "relative (the table), H100", "C0"),
    (RAW_ENCODING, "screwdriver_anchor_raw", "raw, H200", "C1"),
    (RAW_ENCODING, "screwdriver_anchor_raw_long", "raw, H100", "C7"),
)
"""The screwdriver's anchor units by input encoding: (folder, file stem, label, colour)."""


def screwdriver_encodings(out: Path) -> None:
    """Held-out success of the screwdriver's anchor unit with either input encoding."""
    fig, ax = plt.subplots(figsize=(6, 3))
    for folder, stem, label, color in SCREWDRIVER_ENCODINGS:
        for i, path in enumerate(sorted(folder.glob(f"{stem}_seed*.jsonl"))):
            _held_out(ax, _rows(path), color, label if i == 0 else None, marker_size=2)
    ax.set_xlabel("env steps per seed (M)")
    ax.set_ylabel("held-out success % (MJX)")
    ax.set_ylim(60, 101)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    fig.suptitle(
        "screwdriver with anchor, averaged actor, 3 seeds per unit, 2026-12-22", fontsize=9
    )
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)


def _bench_rows(files: Iterable[Path]) -> list[dict]:
    """The MJX rows of several bench JSON files, one list ordered by num_envs."""
    rows = (row for f in files for row in json.loads(f.read_text())["mjx"])
    return sorted(rows, key=lambda r: r["num_envs"])


def throughput(out: Path) -> None:
    """Env steps/s against num_envs, log-log, with the classic MuJoCo rates as lines."""
    gpu_files = sorted((BENCH / "h100_env_throughput").glob("*.json"))
    gpu = _bench_rows(gpu_files)
    cpu = _bench_rows([BENCH / "cpu_env_throughput" / "bench_cpu_2core.json"])
    # The Warp backend's H100 sweep: two runs, 2048/8192 and 4096/16384 envs.
    warp = _bench_rows((BENCH / "h100_warp_env").glob("warp_*/bench_*_warp.json"))
    fig, ax = plt.subplots(figsize=(6, 4))
    for rows, label, marker in (
        (gpu, "H100", "o"),
        (warp, "H100, Warp", "^"),
        (cpu, "2-core CPU", "s"),
    ):
        n = [r["num_envs"] for r in rows]
        ax.plot(
            n, [r["env"]["env_steps_per_s"] for r in rows], marker + "-", label=f"MJX env, {label}"
        )
        ax.plot(
            n,
            [r["bare"]["env_steps_per_s"] for r in rows],
            marker + "--",
            alpha=0.6,
            label=f"bare vmap(mjx.step), {label}",
        )
    host = json.loads(gpu_files[0].read_text())["classic"]
    for r in host:
        style = ":" if r["procs"] == 1 else "-."
        ax.axhline(
            r["env_steps_per_s"],
            color="C3",
            ls=style,
            lw=1,
            label=f"classic MuJoCo, {r['procs']} process(es) (H100 host)",
        )
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("num_envs")
    ax.set_ylabel("env steps / s (5 physics steps each)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=6.5)
    ax.set_title(
        "normal wrench, random actions, auto-reset on; 2026-12-13 (Warp: 2026-12-21)", fontsize=8
    )
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)


TIME_TO_THRESHOLD = BENCH / "h100_time_to_threshold"
TIME_TO_THRESHOLD_RUNS = (
    ("after_other_runs", "after other runs"),
    ("fresh_machine", "fresh machine"),
)


def time_to_success(out: Path, folder: Path, title: str) -> None:
    """Held-out success of both trainers against wall time (left) and env steps (right)."""
    fig, ax = plt.subplots(1, 2, figsize=(8, 3))
    for (name, label_call), style in zip(TIME_TO_THRESHOLD_RUNS, ("o-", "s--"), strict=True):
        (run,) = (folder / name).glob("bench_*.json")
        ttt = json.loads(run.read_text())["train"]["time_to_threshold"]
        for key, label, color in (("project", "project SAC", "C0"), ("brax", "brax SAC", "C1")):
            evals = ttt[key]["evals"]
            success = [100 * e["eval_success"] for e in evals]
            for a, x in (
                (ax[0], [e["wall_s"] for e in evals]),
                (ax[1], [e["env_steps"] / 1e6 for e in evals]),
            ):
                a.plot(x, success, style, color=color, ms=3, lw=1, label=f"{label}, {label_call}")
    for a, xlabel in zip(
        ax, ("wall time from the trainer's start, s", "env steps (millions)"), strict=True
    ):
        a.axhline(100 * ttt["threshold"], color="gray", ls="--", lw=1)
        a.set_xlabel(xlabel)
        a.set_ylabel("held-out success %")
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=6.5)
    fig.suptitle(
        f"normal wrench, 2048 envs, batch 2048, 32 grad steps per env step; {title}", fontsize=8
    )
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)


def main() -> None:
    throughput(IMG / "throughput.png")
    time_to_success(IMG / "time_to_success.png", TIME_TO_THRESHOLD, "one H100, 2026-12-21")
    fig5(
        "pipe_wrench",
        IMG / "fig5_pipe_wrench.png",
        GRID,
        "soft contact; H100 2026-12-22 (with), H200 2026-12-21 (w/o)",
    )
    grid_success(
        IMG / "grid_success_curves.png",
        GRID,
        title="soft contact, 3 seeds per arm, 2048 envs each; with anchor (averaged actor; "
        "the screwdriver's relative encoding): one H100, 2026-12-22; w/o anchor: one H200, "
        "2026-12-21",
    )
    screwdriver_encodings(IMG / "screwdriver_encoding_curves.png")
    grid_success(
        IMG / "grid_moving_grasp_curves_soft.png",
        GRID_MOVING_GRASP,
        "moving grasp, soft contact, 3 seeds per arm, 2048 envs each; anchor arm one H100 "
        "(2026-12-14), no-anchor arm one H200 (2026-12-15)",
    )
    learning_curve(
        RESULTS / "paper" / "cpu_400k" / "anchor" / "metrics.jsonl",
        IMG / "cpu_curve_normal_wrench.png",
        "anchor-SAC, normal wrench, train/paper.toml, 2-core CPU, 2026-12-13",
        x_wall=False,
        eval_label="held-out success % (MJX, 100 ep.)",
    )


if __name__ == "__main__":
    main()
