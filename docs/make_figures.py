"""Redraws the figures in docs/img/ from the result files in results/ (run from the repo root).

    python docs/make_figures.py

- img/throughput.png: env steps/s against num_envs (results/gpu/bench/*.json and
  results/cpu/bench_cpu_2core.json)
- img/gpu_curve_normal_wrench.png: the H100 run's return and held-out success
- img/cpu_curve_normal_wrench.png: the 400k-step CPU run's return and held-out success
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

RESULTS = Path("results")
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


def throughput(out: Path) -> None:
    """Env steps/s against num_envs, log-log, with the classic MuJoCo rates as lines."""
    gpu_files = sorted((RESULTS / "gpu" / "bench").glob("*.json"))
    gpu = sorted(
        (row for f in gpu_files for row in json.loads(f.read_text())["mjx"]),
        key=lambda r: r["num_envs"],
    )
    cpu_record = json.loads((RESULTS / "cpu" / "bench_cpu_2core.json").read_text())
    cpu = sorted(cpu_record["mjx"], key=lambda r: r["num_envs"])
    fig, ax = plt.subplots(figsize=(6, 4))
    for rows, label, marker in ((gpu, "H100", "o"), (cpu, "2-core CPU", "s")):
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
    ax.set_title("normal wrench, random actions, auto-reset on; 2026-12-13", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)


def main() -> None:
    throughput(IMG / "throughput.png")
    learning_curve(
        RESULTS / "gpu" / "normal_wrench_anchor_h100" / "metrics.jsonl",
        IMG / "gpu_curve_normal_wrench.png",
        "anchor-SAC, normal wrench, train/gpu.toml (2048 envs), one H100, 2026-12-13",
        x_wall=True,
        eval_label="held-out success % (MJX, 1024 ep.)",
    )
    learning_curve(
        RESULTS / "cpu" / "normal_wrench_paper_400k" / "metrics.jsonl",
        IMG / "cpu_curve_normal_wrench.png",
        "anchor-SAC, normal wrench, train/paper.toml, 2-core CPU, 2026-12-13",
        x_wall=False,
        eval_label="held-out success % (MJX, 100 ep.)",
    )


if __name__ == "__main__":
    main()
