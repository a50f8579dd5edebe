"""train/reproduce_paper.py end to end at CPU sizes: train a unit, skip it, evaluate it."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "train" / "reproduce_paper.py"


@pytest.fixture(scope="module")
def reproduce():
    spec = importlib.util.spec_from_file_location("reproduce_paper", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_bad_options_exit_2_before_anything_runs(reproduce, tmp_path, capsys):
    runs = tmp_path / "runs"
    assert reproduce.main(["--eval-only", "--skip-eval", "--runs-dir", str(runs)]) == 2
    assert "exclude each other" in capsys.readouterr().err
    assert reproduce.main(["--eval-only", "--runs-dir", str(runs), "--out", str(tmp_path)]) == 2
    assert "no finished unit" in capsys.readouterr().err
    # argparse's own errors and a bad config are one line each, naming the option.
    assert reproduce.main(["--tools", "hammer", "--runs-dir", str(runs)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "hammer" in err and "--help" in err
    assert reproduce.main(["--config", "no_such_config", "--runs-dir", str(runs)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--config='no_such_config'" in err and "gpu" in err
    assert reproduce.main(["--total-steps", "-5", "--runs-dir", str(runs)]) == 2
    assert "total_steps" in capsys.readouterr().err
    assert not runs.exists()


@pytest.mark.slow
def test_trains_seeds_together_skips_finished_units_and_evaluates(reproduce, tmp_path, capsys):
    runs, out = tmp_path / "runs", tmp_path / "results"
    common = ["--quick", "--tools", "normal_wrench", "--seeds", "0", "1"]
    common += ["--runs-dir", str(runs), "--out", str(out)]
    assert reproduce.main([*common, "--skip-eval", "--total-steps", "1600"]) == 0
    anchor = runs / "normal_wrench_anchor"
    done = json.loads((anchor / "done.json").read_text())
    assert done["seeds"] == [0, 1] and done["env_steps_per_seed"] == 1600
    assert len(done["final_eval"]["eval_success"]) == 2
    first = {seed: np.load(anchor / f"seed{seed}" / "policy.npz") for seed in (0, 1)}
    # Two seeds trained in one vmapped program still get their own networks.
    weights = [k for k in first[0].files if np.asarray(first[0][k]).ndim == 2][0]
    assert not np.array_equal(first[0][weights], first[1][weights])
    assert (runs / "normal_wrench_noanchor" / "done.json").is_file()
    for seed in (0, 1):
        rows = (anchor / f"seed{seed}" / "metrics.jsonl").read_text().splitlines()
        assert [json.loads(r)["env_steps"] for r in rows] == [800, 1600]
    capsys.readouterr()

    assert reproduce.main([*common, "--skip-eval", "--total-steps", "1600"]) == 0
    assert capsys.readouterr().out.count("done already, skipping") == 2
    # One arm of the ablation alone (a device call's lane).
    assert (
        reproduce.main([*common, "--skip-eval", "--anchor", "without", "--total-steps", "1600"])
        == 0
    )
    assert capsys.readouterr().out.count("done already, skipping") == 1
    units = json.loads((out / "training.json").read_text())
    assert [u["unit"] for u in units] == ["normal_wrench_noanchor"]

    # Classic MuJoCo only (the reference engine): MJX would compile every tool's env again.
    evaluate = ["--eval-only", "--eval-episodes", "2", "--eval-physics", "mujoco"]
    assert reproduce.main([*common, *evaluate]) == 0
    table = json.loads((out / "paper" / "results.json").read_text())
    text = json.dumps(table)
    for method in ("SAC", "PC", "PC+Prior"):
        assert f'"{method}"' in text
    assert (out / "paper" / "success_bars.png").is_file()
    assert len(json.loads((out / "training.json").read_text())) == 2
    capsys.readouterr()

    # A longer --total-steps extends a finished unit from its last checkpoint.
    extend = ["--skip-eval", "--anchor", "with", "--total-steps", "3200", "--checkpoint-buffer"]
    assert reproduce.main([*common, *extend]) == 0
    assert "extending from 1,600 to 3,200 env steps per seed" in capsys.readouterr().out
    extended = json.loads((anchor / "done.json").read_text())
    assert extended["env_steps_per_seed"] == 3200
    assert extended["wall_s_total"] > extended["wall_s_this_session"] > 0
    rows = (anchor / "seed0" / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(r)["env_steps"] for r in rows] == [800, 1600, 2400, 3200]
    assert not np.array_equal(np.load(anchor / "seed0" / "policy.npz")[weights], first[0][weights])
