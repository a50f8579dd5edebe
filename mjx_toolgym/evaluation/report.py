"""The evaluation's outputs: Markdown and CSV tables, the JSON record, the Fig. 4 bar chart.

`write_results` writes the four `RESULT_FILES` into a folder, each atomically;
`keep_earlier_results` first renames an earlier evaluation's four there by their time
(`results.20250101T120000.md`, ...), leaving other files alone.
"""

from __future__ import annotations

import csv
import datetime
import io
import json
import os
import platform
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mjx_toolgym import obs as obs_lib
from mjx_toolgym._cli import atomic_write, keep_earlier_files, package_versions
from mjx_toolgym.evaluation.protocol import (
    BASELINE_INSTANCES,
    EVAL_ROOT,
    INSTANCES_PER_ENV,
    PHYSICS_LABELS,
    POLICY_INSTANCES,
)

RESULT_FILES = ("results.md", "results.csv", "results.json", "success_bars.png")
CSV_FIELDS = (
    "tool",
    "method",
    "physics",
    "runs",
    "instances",
    "success",
    "success_std",
    "run_success",
    "pos_error_mm",
    "yaw_error_deg",
    "length",
    "engaged",
    "pose_success",
    "penetration_removed",
    "deepest_penetration_mm",
)
VERSIONED_PACKAGES = ("mjx_toolgym", "mujoco", "mujoco-mjx", "jax", "numpy")


def _percent(value: float) -> str:
    return f"{100.0 * value:.1f}"


def tool_means(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Per (method, physics): the unweighted mean over tools of success, errors and length."""
    groups: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for row in rows:
        groups.setdefault((row["method"], row["physics"]), []).append(row)
    return [
        {
            "method": method,
            "physics": physics,
            "tools": len(group),
            **{
                k: float(np.mean([r[k] for r in group]))
                for k in ("success", "engaged", "pos_error_mm", "yaw_error_deg", "length")
            },
        }
        for (method, physics), group in groups.items()
    ]


def sim_gaps(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Per (tool, method) run in both engines: the two success rates and outcome agreement."""
    by_key = {(r["tool"], r["method"], r["physics"]): r for r in rows}
    gaps = []
    for (tool, method, physics), classic in by_key.items():
        mjx_row = by_key.get((tool, method, "mjx"))
        if physics != "mujoco" or mjx_row is None:
            continue
        same = np.equal(classic["instance_success"], mjx_row["instance_success"])
        gaps.append(
            {
                "tool": tool,
                "method": method,
                "mujoco_success": classic["success"],
                "mjx_success": mjx_row["success"],
                "gap": mjx_row["success"] - classic["success"],
                "same_outcome": float(np.mean(same)),
            }
        )
    return gaps


def _row_lines(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The main table: a line per (tool, method, physics), then the means over tools."""
    lines = [
        "| tool | method | physics | success % | ± std (runs) | engaged % | pos err mm "
        "| yaw err deg | length | deepest mm | removed by depth |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['tool']} | {r['method']} | {PHYSICS_LABELS[r['physics']]} | "
            f"{_percent(r['success'])} | ± {_percent(r['success_std'])} ({r['runs']}) | "
            f"{_percent(r['engaged'])} | {r['pos_error_mm']:.1f} | {r['yaw_error_deg']:.1f} | "
            f"{r['length']:.1f} | {r['deepest_penetration_mm']:.2f} | "
            f"{r['penetration_removed']} |"
        )
    for m in (m for m in tool_means(rows) if m["tools"] > 1):
        lines.append(
            f"| **mean of {m['tools']} tools** | {m['method']} | {PHYSICS_LABELS[m['physics']]} | "
            f"{_percent(m['success'])} | | {_percent(m['engaged'])} | {m['pos_error_mm']:.1f} | "
            f"{m['yaw_error_deg']:.1f} | {m['length']:.1f} | | |"
        )
    return lines


def _gap_lines(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The sim-to-sim table (after a blank line), or nothing when no row ran in both engines."""
    gaps = sim_gaps(rows)
    if not gaps:
        return []
    lines = [
        "",
        "| tool | method | MuJoCo success % | MJX success % | MJX - MuJoCo (points) "
        "| same outcome % |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for g in gaps:
        lines.append(
            f"| {g['tool']} | {g['method']} | {_percent(g['mujoco_success'])} | "
            f"{_percent(g['mjx_success'])} | {100 * g['gap']:+.1f} | "
            f"{_percent(g['same_outcome'])} |"
        )
    return lines


def markdown_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """The results as Markdown: per tool and method, then means over tools and the MJX gap."""
    return "\n".join([*_row_lines(rows), *_gap_lines(rows), "", task_note(rows)])


def task_note(rows: Sequence[Mapping[str, Any]]) -> str:
    """The task settings the rows were judged on, past the defaults, as one line.

    A policy is judged on the task its file records (contact, moving grasp, noise, episode
    length), which the table itself does not show.
    """

    def text(task: Mapping[str, Any]) -> str:
        return ", ".join(f"{k}={v}" for k, v in sorted(task.items())) or "the defaults"

    tasks = {text(row.get("task", {})) for row in rows}
    if len(tasks) <= 1:
        return f"Task of every row: {tasks.pop() if tasks else 'the defaults'}."
    per_row = (
        f"{r['tool']} {r['method']} ({PHYSICS_LABELS[r['physics']]}): {text(r.get('task', {}))}"
        for r in rows
    )
    return "Tasks: " + "; ".join(per_row) + "."


def csv_text(rows: Sequence[Mapping[str, Any]]) -> str:
    """One CSV line per (tool, method, physics); run success rates joined by ';'."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, CSV_FIELDS, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        record = {k: row[k] for k in CSV_FIELDS}
        record["run_success"] = ";".join(f"{v:.4f}" for v in row["run_success"])
        writer.writerow(record)
    return buffer.getvalue()


def plot_success(rows: Sequence[Mapping[str, Any]]) -> bytes:
    """A grouped bar chart like the paper's Fig. 4 (tools, a bar per method and engine), as PNG."""
    from matplotlib.figure import Figure  # lazy: only the plot needs matplotlib

    tools = list(dict.fromkeys(r["tool"] for r in rows))
    engines = {r["physics"] for r in rows}
    series = list(dict.fromkeys((r["method"], r["physics"]) for r in rows))
    by_key = {(r["tool"], r["method"], r["physics"]): r for r in rows}
    width = 0.8 / len(series)
    fig = Figure(figsize=(max(5.0, 1.2 + 0.5 * len(tools) * len(series)), 3.6))
    ax = fig.add_subplot()
    for j, (method, physics) in enumerate(series):
        found = [by_key.get((t, method, physics)) for t in tools]
        ax.bar(
            np.arange(len(tools)) + (j - (len(series) - 1) / 2) * width,
            [100 * r["success"] if r else np.nan for r in found],
            width,
            yerr=[100 * r["success_std"] if r else 0.0 for r in found],
            capsize=3,
            label=method if len(engines) == 1 else f"{method} ({PHYSICS_LABELS[physics]})",
        )
    ax.set_xticks(np.arange(len(tools)), [t.replace("_", " ") for t in tools])
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 100)
    ax.legend(fontsize="small")
    ax.set_title("Average testing success rate (error bars: std over runs)", fontsize="medium")
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=120)
    return buffer.getvalue()


def _protocol_record() -> dict[str, Any]:
    """The protocol's constants and how instances are drawn, for the JSON record."""
    return {
        "eval_root": EVAL_ROOT,
        "instances_per_env": INSTANCES_PER_ENV,
        "policy_instances": POLICY_INSTANCES,
        "baseline_instances": BASELINE_INSTANCES,
        "seeds": "instance i of tool t: row i % 20 of default_rng(SeedSequence([eval_root, "
        "t, i // 20])).random((20, 11)); under a moving grasp its grasp is row i % 20 of "
        f"default_rng(SeedSequence([eval_root, t, i // 20, 1])).random((20, "
        f"{obs_lib.NUM_GRASP_UNIFORMS}))",
        "success": "the env's pose criterion (obs.is_success) on the step the episode ends "
        "on, not counted where that step's deepest tool-into-head penetration exceeds the "
        "tool's max_penetration (protocol.counted_success; the row's penetration_removed)",
        "engaged": "engagement.is_engaged on the step the episode ends on (docs/TASKS.md)",
    }


def keep_earlier_results(out: Path) -> list[Path]:
    """Renames an earlier evaluation's `RESULT_FILES` in `out` by their time; their new paths."""
    return keep_earlier_files(out / name for name in RESULT_FILES)


def write_tables(
    stem: Path,
    title: str,
    intro: str,
    table: str,
    csv_table: str,
    command: str,
    fields: Mapping[str, Any],
) -> None:
    """Writes `stem`.md, .csv and .json, each atomically: the Markdown under a header of the
    command, date and machine, the JSON a record of those, the package versions and the
    protocol, then `fields`.

    Args:
      stem: the files' path without its suffix.
      title: the Markdown's heading.
      intro: the paragraph between the header and the table.
      table: the Markdown table.
      csv_table: the CSV text.
      command: the command line that produced them.
      fields: the JSON record's own entries, in order.
    """
    date = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
    device = f"{platform.machine()}, {os.cpu_count()} CPU cores, {platform.platform()}"
    header = f"# {title}\n\n`{command}`\n\n{date}; {device}\n\n{intro}\n\n"
    atomic_write(stem.with_suffix(".md"), header + table + "\n")
    atomic_write(stem.with_suffix(".csv"), csv_table)
    record = {
        "command": command,
        "date": date,
        "device": device,
        "versions": package_versions(VERSIONED_PACKAGES),
        "protocol": _protocol_record(),
        **fields,
    }
    atomic_write(stem.with_suffix(".json"), json.dumps(record, indent=1))


def write_results(out: Path, rows: Sequence[Mapping[str, Any]], command: str) -> str:
    """Writes the four `RESULT_FILES` into `out`, each atomically; returns the Markdown table.

    Args:
      out: the folder (made if missing).
      rows: the result rows (`protocol.evaluate_method`'s values).
      command: the command line that produced them, recorded in the Markdown and JSON.
    """
    out.mkdir(parents=True, exist_ok=True)
    table = markdown_table(rows)
    intro = (
        f"Protocol: {POLICY_INSTANCES} instances per policy (training seed), "
        f"{BASELINE_INSTANCES} per baseline unless --episodes says otherwise; a run is a seed "
        f"(policy) or a block of {POLICY_INSTANCES} instances (baseline). Errors are the final "
        "true-tooltip errors, length the control steps taken. Success is the pose criterion "
        "as the episode ends, not counted where the tool is deeper in the head than its "
        "max_penetration at that step (removed by depth); engaged: the tool holds the head as "
        "the episode ends (docs/TASKS.md); deepest: the deepest tool-into-head penetration "
        "of any step."
    )
    fields = {"results": list(rows), "tool_means": tool_means(rows), "sim_gaps": sim_gaps(rows)}
    write_tables(
        out / "results", "Evaluation results", intro, table, csv_text(rows), command, fields
    )
    atomic_write(out / "success_bars.png", plot_success(rows))
    return table
