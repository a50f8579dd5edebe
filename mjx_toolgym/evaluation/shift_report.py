"""The robustness evaluation's outputs: Markdown and CSV tables, the JSON record, a heat map.

`write_shift_results` writes the four `SHIFT_FILES` into a folder, each atomically;
`keep_earlier_shift_results` first renames an earlier robustness evaluation's four there by
their time, as `report.keep_earlier_results` does for the plain evaluation's.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mjx_toolgym._cli import atomic_write, keep_earlier_files
from mjx_toolgym.evaluation.report import _percent, task_note, write_tables

SHIFT_FILES = ("shift.md", "shift.csv", "shift.json", "shift_heatmap.png")
CSV_FIELDS = (
    "tool",
    "method",
    "shift",
    "shift_physics",
    "clamped",
    "runs",
    "instances",
    "success",
    "success_std",
    "success_drop",
    "pos_error_mm",
    "yaw_error_deg",
    "length",
)


def _series(rows: Sequence[Mapping[str, Any]]) -> list[tuple[str, str]]:
    """The (tool, method) pairs, in the rows' order: the heat map's rows."""
    return list(dict.fromkeys((r["tool"], r["method"]) for r in rows))


def _shifts(rows: Sequence[Mapping[str, Any]]) -> list[tuple[str, str]]:
    """The (name, label) of the shifts, in the rows' order: the heat map's columns."""
    return list(dict.fromkeys((r["shift"], r["shift_label"]) for r in rows))


def success_grid(rows: Sequence[Mapping[str, Any]]) -> tuple[np.ndarray, np.ndarray]:
    """(success %, clamped) per (tool and method, shift), NaN and False where none ran."""
    series, shifts = _series(rows), [name for name, _ in _shifts(rows)]
    values = np.full((len(series), len(shifts)), np.nan)
    clamped = np.zeros(values.shape, bool)
    for r in rows:
        i, j = series.index((r["tool"], r["method"])), shifts.index(r["shift"])
        values[i, j], clamped[i, j] = 100.0 * r["success"], r["clamped"]
    return values, clamped


def _summary_lines(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """Success % per (tool, method) and shift, one line each; * marks a clamped shift."""
    shifts = _shifts(rows)
    values, clamped = success_grid(rows)
    lines = [
        "| tool | method | " + " | ".join(label for _, label in shifts) + " |",
        "|---|---|" + "---:|" * len(shifts),
    ]
    for (tool, method), row, marks in zip(_series(rows), values, clamped, strict=True):
        cells = [
            "" if np.isnan(v) else f"{v:.1f}{'*' if m else ''}"
            for v, m in zip(row, marks, strict=True)
        ]
        lines.append(f"| {tool} | {method} | " + " | ".join(cells) + " |")
    return lines


def _detail_lines(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """A line per (tool, method, shift): what it sets, success, its drop and the errors."""
    lines = [
        "| tool | method | shift | physics | success % | ± std (runs) | drop (points) "
        "| pos err mm | yaw err deg | length |",
        "|---|---|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['tool']} | {r['method']} | {r['shift_label']}{'*' if r['clamped'] else ''} | "
            f"{r['shift_physics']} | {_percent(r['success'])} | ± {_percent(r['success_std'])} "
            f"({r['runs']}) | {100 * r['success_drop']:+.1f} | {r['pos_error_mm']:.1f} | "
            f"{r['yaw_error_deg']:.1f} | {r['length']:.1f} |"
        )
    return lines


def shift_notes(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The clamp notes of the rows' shifts, once each."""
    return list(dict.fromkeys(r["note"] for r in rows if r["note"]))


def markdown_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """Success per shift, the detail per (tool, method, shift), the clamps and the task."""
    notes = [f"- {note}." for note in shift_notes(rows)]
    if notes:
        notes.insert(0, "\\* clamped to the head's limits:")
    # One row per (tool, method): their shifts share its task.
    tasks = task_note(list({(r["tool"], r["method"]): r for r in rows}.values()))
    parts = [*_summary_lines(rows), "", *_detail_lines(rows), ""]
    return "\n".join([*parts, *notes, *([""] if notes else []), tasks])


def csv_text(rows: Sequence[Mapping[str, Any]]) -> str:
    """One CSV line per (tool, method, shift)."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, CSV_FIELDS, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: row[k] for k in CSV_FIELDS})
    return buffer.getvalue()


def plot_heatmap(rows: Sequence[Mapping[str, Any]]) -> bytes:
    """The success % per (tool and method) and shift as a heat map, PNG; * marks a clamp."""
    from matplotlib.figure import Figure  # lazy: only the plot needs matplotlib

    series, shifts = _series(rows), _shifts(rows)
    values, clamped = success_grid(rows)
    fig = Figure(figsize=(2.4 + 1.05 * len(shifts), 1.9 + 0.45 * len(series)))
    ax = fig.add_subplot()
    image = ax.imshow(values, cmap="RdYlGn", vmin=0.0, vmax=100.0, aspect="auto")
    for i, j in np.ndindex(values.shape):
        if not np.isnan(values[i, j]):
            text = f"{values[i, j]:.0f}{'*' if clamped[i, j] else ''}"
            dark = not 20.0 <= values[i, j] <= 80.0  # the colour map's ends
            color = "white" if dark else "black"
            ax.text(j, i, text, ha="center", va="center", fontsize="small", color=color)
    ax.set_xticks(np.arange(len(shifts)), [label for _, label in shifts], rotation=30, ha="right")
    ax.set_yticks(np.arange(len(series)), [f"{t.replace('_', ' ')}: {m}" for t, m in series])
    fig.colorbar(image, ax=ax, label="success %")
    title = "Success under shifted physics (classic MuJoCo)"
    if clamped.any():
        title += "; * clamped to the head's limit"
    ax.set_title(title, fontsize="medium")
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=120)
    return buffer.getvalue()


def keep_earlier_shift_results(out: Path) -> list[Path]:
    """Renames an earlier robustness evaluation's `SHIFT_FILES` in `out` by their time."""
    return keep_earlier_files(out / name for name in SHIFT_FILES)


def write_shift_results(out: Path, rows: Sequence[Mapping[str, Any]], command: str) -> str:
    """Writes the four `SHIFT_FILES` into `out`, each atomically; returns the Markdown table.

    Args:
      out: the folder (made if missing).
      rows: `shift.run_shifts`'s rows.
      command: the command line that produced them, recorded in the Markdown and JSON.
    """
    out.mkdir(parents=True, exist_ok=True)
    table = markdown_table(rows)
    intro = (
        "Each method on the protocol's instances (the plain evaluation's) in classic MuJoCo, "
        "once per shifted physics, each a fixed draw of the physics randomisation. Success is "
        "the protocol's engagement at the episode's end; the drop is nominal minus shifted "
        "success, in points; errors are the final true-tooltip errors. The clearance is a "
        "side."
    )
    fields = {"notes": shift_notes(rows), "results": list(rows)}
    write_tables(
        out / "shift", "Robustness evaluation", intro, table, csv_text(rows), command, fields
    )
    atomic_write(out / "shift_heatmap.png", plot_heatmap(rows))
    return table
