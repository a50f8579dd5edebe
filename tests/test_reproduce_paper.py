"""train/reproduce_paper.py end to end at CPU sizes: train a unit, skip it, evaluate it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mjx_toolgym.policy import load_policy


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
    # Warp cannot take the seeds' vmap (or is not installed): refused either way, by name.
    assert reproduce.main(["--set", 'impl="warp"', "--tag", "w", "--runs-dir", str(runs)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "impl='warp'" in err
    # Seeds, the instance count and the output folder are checked before any training.
    for argv, message in (
        (["--seeds", "0", "0"], "--seeds 0 0: give each seed once"),
        (["--seeds", "1073741824"], "--seeds: 1073741824 is out of range"),
        (["--seeds", "-1"], "--seeds: -1 is out of range"),
        (["--eval-episodes", "0"], "--eval-episodes=0: must be a positive"),
        (["--out", "/proc/out"], "--out='/proc/out': cannot write in /proc"),
        (["--out", __file__], "is a file, not a folder"),
    ):
        assert reproduce.main(["--quick", *argv, "--runs-dir", str(runs)]) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, (argv, err)
    assert not runs.exists()


def test_quick_defaults_away_from_the_committed_results(reproduce, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert reproduce.main(["--quick", "--eval-only"]) == 2
    err = capsys.readouterr().err
    assert "--runs-dir='runs/paper_quick' holds no finished unit" in err
    assert not (tmp_path / "results").exists()
    assert reproduce.main(["--eval-only"]) == 2  # the full grid's defaults are unchanged
    assert "--runs-dir='runs/paper' holds no finished unit" in capsys.readouterr().err


def test_a_unit_is_not_resumed_or_skipped_under_other_seeds(reproduce, tmp_path, capsys):
    unit = tmp_path / "runs" / "normal_wrench_anchor"
    unit.mkdir(parents=True)
    record = {"unit": unit.name, "seeds": [0, 1, 2], "env_steps_per_seed": 10**9}
    (unit / "done.json").write_text(json.dumps(record))
    from mjx_toolgym.config import make_train_config
    from mjx_toolgym.runs import config_record

    config = make_train_config(**reproduce.QUICK, tool="normal_wrench", anchor=True)
    saved = {"config": config_record(config), "seeds": [0, 1, 2]}
    (unit / "config.json").write_text(json.dumps(saved))
    argv = ["--quick", "--tools", "normal_wrench", "--anchor", "with", "--skip-eval"]
    argv += ["--runs-dir", str(tmp_path / "runs"), "--out", str(tmp_path / "out")]
    assert reproduce.main([*argv, "--seeds", "0", "1", "2", "3"]) == 2
    err = capsys.readouterr().err
    assert "--seeds 0 1 2 3 differ from the seeds 0 1 2" in err and err.count("\n") == 1
    assert json.loads((unit / "done.json").read_text()) == record
    # A damaged record names itself, for training and for --eval-only alike.
    (unit / "done.json").write_text('{"unit": "normal_wr')
    for extra in ([], ["--eval-only"]):
        args = [a for a in argv if a != "--skip-eval"] + extra
        assert reproduce.main(args) == 2
        err = capsys.readouterr().err
        assert "done.json is damaged" in err and err.count("\n") == 1


def test_select_best_needs_the_best_policy_files(reproduce, tmp_path, capsys):
    unit = tmp_path / "runs" / "normal_wrench_anchor"
    (unit / "seed0").mkdir(parents=True)
    (unit / "done.json").write_text(
        '{"unit": "normal_wrench_anchor", "seeds": [0], "moving_grasp": false, '
        '"contact": "soft", "env_steps_per_seed": 10}'
    )
    argv = ["--eval-only", "--select", "best", "--tools", "normal_wrench", "--anchor", "with"]
    argv += ["--runs-dir", str(tmp_path / "runs"), "--out", str(tmp_path / "out")]
    assert reproduce.main(argv) == 2
    err = capsys.readouterr().err
    assert "policy_best.npz is missing" in err and "--select final" in err
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_trains_seeds_together_skips_finished_units_and_evaluates(reproduce, tmp_path, capsys):
    runs, out = tmp_path / "runs", tmp_path / "results"
    # One arm of the ablation (a GPU job's lane): the other arm is the same program with the
    # anchor's inputs zeroed, and a second vmapped unit to compile.
    common = ["--quick", "--tools", "normal_wrench", "--anchor", "with", "--seeds", "0", "1"]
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
    assert not (runs / "normal_wrench_noanchor").exists()  # the arm not asked for
    for seed in (0, 1):
        rows = (anchor / f"seed{seed}" / "metrics.jsonl").read_text().splitlines()
        assert [json.loads(r)["env_steps"] for r in rows] == [800, 1600]
        # The best held-out actor so far is kept beside the final one, with how it was chosen.
        evals = [json.loads(r) for r in rows]
        evals = [(r["eval_success"], r["env_steps"]) for r in evals if "eval_success" in r]
        best = max(evals, key=lambda e: e[0])  # the first of equals, as the rule keeps
        selection = load_policy(anchor / f"seed{seed}" / "policy_best.npz").metadata["selection"]
        assert (selection["held_out_success"], selection["env_steps"]) == best
        assert reproduce.best_score(anchor / f"seed{seed}" / "policy_best.npz") == best[0]
    capsys.readouterr()

    assert reproduce.main([*common, "--skip-eval", "--total-steps", "1600"]) == 0
    assert (
        capsys.readouterr().out.count(
            "done already (1,600 env steps per seed, --total-steps 1,600), skipping"
        )
        == 1
    )
    units = json.loads((out / "training.json").read_text())
    assert [u["unit"] for u in units] == ["normal_wrench_anchor"]
    # The earlier call's summary is kept under its time, not replaced.
    kept = [json.loads(f.read_text()) for f in out.glob("training.2*.json")]
    assert kept and all([u["unit"] for u in units] == ["normal_wrench_anchor"] for units in kept)

    # Classic MuJoCo only (the reference engine): MJX would compile every tool's env again.
    evaluate = ["--eval-only", "--eval-episodes", "2", "--eval-physics", "mujoco"]
    assert reproduce.main([*common, *evaluate]) == 0
    table = json.loads((out / "paper" / "results.json").read_text())
    text = json.dumps(table)
    for method in ("SAC", "PC", "PC+Prior"):
        assert f'"{method}"' in text
    # The baselines ran on the grid's tool only, beside its policies.
    assert {row["tool"] for row in table["results"]} == {"normal_wrench"}
    assert (out / "paper" / "success_bars.png").is_file()
    assert len(json.loads((out / "training.json").read_text())) == 1
    capsys.readouterr()
    best_out = tmp_path / "best"
    argv = [*common[:-2], "--out", str(best_out), *evaluate, "--select", "best"]
    assert reproduce.main(argv) == 0
    assert "policy_best.npz" in capsys.readouterr().out
    assert (best_out / "paper" / "results.json").is_file()

    # A longer --total-steps extends a finished unit from its last checkpoint.
    extend = ["--skip-eval", "--total-steps", "3200", "--checkpoint-buffer"]
    assert reproduce.main([*common, *extend]) == 0
    assert "extending from 1,600 to 3,200 env steps per seed" in capsys.readouterr().out
    extended = json.loads((anchor / "done.json").read_text())
    assert extended["env_steps_per_seed"] == 3200
    assert extended["wall_s_total"] > extended["wall_s_last_run"] > 0
    rows = (anchor / "seed0" / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(r)["env_steps"] for r in rows] == [800, 1600, 2400, 3200]
    assert not np.array_equal(np.load(anchor / "seed0" / "policy.npz")[weights], first[0][weights])


def test_a_presets_unit_settings_apply_to_their_units_under_the_command_line(reproduce):
    """train/grids/paper.toml: the averaged actor for the anchor arm, not for the other one."""
    preset = reproduce.load_preset("paper")

    def unit_config(argv, tool, anchor):
        args = reproduce.build_parser().parse_args(["--preset", "paper", *argv])
        base = reproduce._base_settings(args, preset)
        return reproduce._unit_config(base, preset, args, tool, anchor, False)

    anchor = unit_config([], "screwdriver", True)
    noanchor = unit_config([], "screwdriver", False)
    assert (anchor.eval_actor_tau, anchor.total_steps) == (1e-4, 20_480_000)
    assert (noanchor.eval_actor_tau, noanchor.total_steps) == (0.0, 4_096_000)
    assert unit_config([], "pipe_wrench", True).total_steps == 7_168_000
    # The command line's settings win over the unit's.
    forced = unit_config(["--set", "eval_actor_tau=1e-3", "--tag", "t"], "screwdriver", False)
    assert forced.eval_actor_tau == 1e-3
    assert unit_config(["--total-steps", "8192"], "screwdriver", True).total_steps == 8192
