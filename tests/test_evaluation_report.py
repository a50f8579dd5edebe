"""The evaluation's outputs: the Markdown table, its task note, means, gaps, CSV, files."""

import csv
import io
import json

import pytest

from mjx_toolgym.evaluation import report


def row(tool, method, physics, success, instance_success, **extra):
    return {
        "tool": tool,
        "method": method,
        "physics": physics,
        "runs": 1,
        "instances": len(instance_success),
        "success": success,
        "success_std": 0.0,
        "run_success": [success],
        "pos_error_mm": 1.0,
        "yaw_error_deg": 2.0,
        "length": 30.0,
        "engaged": 0.25,
        "pose_success": success,
        "penetration_removed": 0,
        "deepest_penetration_mm": 0.42,
        "instance_success": instance_success,
        **extra,
    }


ROWS = [
    row("normal_wrench", "SAC", "mujoco", 0.5, [1, 0, 1, 0]),
    row("normal_wrench", "SAC", "mjx", 0.75, [1, 1, 1, 0]),
    row("screwdriver", "SAC", "mujoco", 0.25, [0, 0, 1, 0]),
]


def test_the_table_names_the_task_each_row_was_judged_on():
    base = {"tool": "normal_wrench", "physics": "mujoco"}
    soft = {**base, "method": "SAC", "task": {"contact": "soft"}}
    assert report.task_note([soft, {**soft, "method": "PC"}]) == (
        "Task of every row: contact=soft."
    )
    moving = {
        **base,
        "method": "SAC w/o anchor",
        "task": {"contact": "stiff", "grasp_pos_range": 0.003},
    }
    assert report.task_note([soft, moving]) == (
        "Tasks: normal_wrench SAC (MuJoCo): contact=soft; normal_wrench SAC w/o anchor "
        "(MuJoCo): contact=stiff, grasp_pos_range=0.003."
    )
    assert report.task_note([{**base, "method": "PC"}]) == "Task of every row: the defaults."


def test_means_over_tools_and_the_engines_gap():
    (mujoco, mjx) = report.tool_means(ROWS)
    assert (mujoco["physics"], mujoco["tools"]) == ("mujoco", 2)
    assert mujoco["success"] == pytest.approx(0.375) and mjx["tools"] == 1
    (gap,) = report.sim_gaps(ROWS)
    assert gap["tool"] == "normal_wrench" and gap["gap"] == pytest.approx(0.25)
    assert gap["same_outcome"] == pytest.approx(0.75)  # 3 of 4 instances end alike
    table = report.markdown_table(ROWS)
    line = "| normal_wrench | SAC | MJX | 75.0 | ± 0.0 (1) | 25.0 | 1.0 | 2.0 | 30.0 | 0.42 | 0 |"
    assert line in table
    assert "| **mean of 2 tools** | SAC | MuJoCo | 37.5 | | 25.0 | 1.0 | 2.0 | 30.0 | | |" in table
    assert "| normal_wrench | SAC | 50.0 | 75.0 | +25.0 | 75.0 |" in table
    assert "mean of 1 tools" not in table and table.endswith("Task of every row: the defaults.")
    assert "MJX - MuJoCo" not in report.markdown_table(ROWS[:1])


def test_csv_has_a_line_per_row_with_its_runs(tmp_path):
    lines = list(csv.DictReader(io.StringIO(report.csv_text(ROWS))))
    assert [line["physics"] for line in lines] == ["mujoco", "mjx", "mujoco"]
    assert lines[0]["run_success"] == "0.5000" and "instance_success" not in lines[0]
    assert lines[0]["engaged"] == "0.25" and lines[0]["penetration_removed"] == "0"
    out = tmp_path / "eval"
    table = report.write_results(out, ROWS, "python -m mjx_toolgym.evaluate --x")
    assert sorted(p.name for p in out.iterdir()) == sorted(report.RESULT_FILES)
    record = json.loads((out / "results.json").read_text())
    assert record["command"] == "python -m mjx_toolgym.evaluate --x" and record["results"] == ROWS
    assert (out / "results.md").read_text().endswith(table + "\n")
    assert (out / "success_bars.png").read_bytes()[:4] == b"\x89PNG"
    assert not list(out.glob(".*"))  # no temporary file left behind
    kept = report.keep_earlier_results(out)
    assert [p.suffix for p in kept] == [".md", ".csv", ".json", ".png"]
    assert not any((out / name).exists() for name in report.RESULT_FILES)
