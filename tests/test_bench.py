"""The benchmark: one tiny in-process run that the tests below read, its parts' logic on
stand-ins (no compile), and its handling of bad input (before anything is built)."""

import contextlib
import json
import math
import re
import types
from typing import NamedTuple

import jax
import jax.numpy as jnp
import pytest

from mjx_toolgym import _compat, bench
from mjx_toolgym._compat import quiet_mjx
from mjx_toolgym.bench import cli, comparison, env_throughput, report, training
from mjx_toolgym.bench.peers import brax as brax_peer
from mjx_toolgym.config import TrainConfig
from mjx_toolgym.env import make_env
from mjx_toolgym.sac import trainer as sac_trainer
from mjx_toolgym.training import make_envs

ENV_ARGV = [
    *("--num-envs", "2", "--steps", "3", "--classic-steps", "50", "--repeats", "1"),
    *("--bare-c-steps", "20", "--bare-c-threads", "1"),
]
# The same settings as tests/test_brax_peer.py's brax run (whose episode length and buffer
# are the project's defaults): 4 envs, a prefill of 8 transitions, epochs of 20 steps; the
# slow tests below load the small run's compiles from the persistent cache (conftest).
TRAIN_ARGV = [
    "--train",
    "--train-envs",
    "4",
    "--train-batch",
    "8",
    "--train-utd",
    "1",
    "--train-steps",
    "20",
    "--train-epochs",
    "2",
    "--train-hidden",
    "32,32",
    "--train-lr",
    "1e-3",
    "--train-discount",
    "0.97",
    "--train-eval-envs",
    "4",
]
RESULT_FILE, TABLE_FILE = "bench_normal_wrench_jax.json", "bench_normal_wrench_jax.md"


def _without_physics(env):
    """`env` with its MJX physics skipped: the tool holds still, and reset runs no forward
    pass. The trainers' code (the project's SAC, brax's SAC and its wrappers) runs as is,
    and compiles in seconds rather than minutes."""
    tool_env = env.unwrapped
    tool_env._physics = lambda data, ctrl, *_: data.replace(ctrl=ctrl)

    def reset(rng):
        episode_key, next_key = jax.random.split(rng)
        return tool_env.reset_to(tool_env.sample_episode(episode_key), next_key, forward=False)

    tool_env.reset = reset
    return env


@contextlib.contextmanager
def _no_physics():
    """The bench with every env it builds (its own, the trainers') without physics."""

    def train_fns(config):
        return sac_trainer.make_train_fns(config, *map(_without_physics, make_envs(config)))

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(cli, "make_env", lambda *a, **k: _without_physics(make_env(*a, **k)))
        patch.setattr(training, "make_train_fns", train_fns)
        patch.setattr(brax_peer, "make_env", lambda *a, **k: _without_physics(make_env(*a, **k)))
        yield


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """The whole bench once, through the console script's entry point: the env part, the
    classic part and both trainers' throughput.

    The envs skip their physics (`_without_physics`) but for the bench's own loop of it, the
    bare `vmap(mjx.step)`: the bench's code and the trainers' run as they are, without
    minutes of compiling MJX. Each part on the real physics is tested where it lives: the
    project's trainer in tests/test_train.py, brax's SAC in tests/test_brax_peer.py.
    """
    out = tmp_path_factory.mktemp("bench")
    with _no_physics():
        assert bench.main([*ENV_ARGV, *TRAIN_ARGV, "--out", str(out)]) == 0
    result = json.loads((out / RESULT_FILE).read_text())
    return result, (out / TABLE_FILE).read_text()


def test_small_run_writes_the_env_part(small_run):
    result, _ = small_run
    assert {"mjx", "classic"} <= set(result) and "brax" in result["versions"]
    (row,) = result["mjx"]
    assert row["num_envs"] == 2
    for part in (row["env"], row["bare"], *result["classic"]):
        assert part["env_steps_per_s"] > 0 and part["physics_steps_per_s"] > 0
    assert row["env_over_bare"] > 0
    assert {"date", "command", "versions", "device", "cpu_count"} <= set(result)
    assert result["command"].startswith("python -m mjx_toolgym.bench --num-envs 2 --steps 3")
    assert result["complete"] is True


def test_small_run_times_both_trainers(small_run):
    train = small_run[0]["train"]
    assert train["settings"]["num_envs"] == 4 and train["settings"]["hidden"] == [32, 32]
    _check_trainer_rows(train, ("project", "brax"))
    assert train["brax"]["first_eval_s"] > 0
    # Prefill of 2 steps (8 transitions in 4 envs), then one epoch of 20: brax is timed from
    # step 22, the project from the next epoch boundary.
    assert (train["brax"]["timed_from_step"], train["project"]["timed_from_step"]) == (22, 40)
    assert "time_to_threshold" not in train


def test_small_run_writes_the_table(small_run):
    _, table = small_run
    assert "| project SAC |" in table and "| brax SAC |" in table
    assert "(2 timed), seed 0, project warm-up uniform" in table
    assert "| MJX env (auto-reset) | 2 |" in table
    assert "| bare C MuJoCo (mujoco.rollout), 1 thread | 1 |" in table
    assert "partial" not in table


def test_small_run_trains_brax_sac_through_its_peer(small_run):
    # The bench's brax row is `peers.brax.run_brax_sac`'s own result: its evaluations come
    # after the prefill (8 transitions) and each epoch of 80 env steps (tests/test_brax_peer.py
    # has the same run on the real physics, slow).
    run = small_run[0]["train"]["brax"]
    assert [row["env_steps"] for row in run["evals"]] == [0, 88, 168, 248]
    assert run["env_steps"] == 248 and run["stopped"] == "done"
    assert run["env_steps_per_epoch"] == 4 * 20
    for name in ("total_s", "first_eval_s", "first_train_eval_s", "epoch_s"):
        assert run[name] > 0, name
    assert run["env_steps_per_s"] > 0 and run["grad_steps_per_s"] > 0
    assert math.isclose(run["grad_steps_per_s"], run["env_steps_per_s"] / 4)
    assert math.isfinite(run["final_eval_reward"]) and run["final_eval_reward"] < 0
    assert 0.0 <= run["final_eval_success"] <= 1.0


def _check_trainer_rows(train, names, timed_epochs=None):
    for name in names:
        part = train[name]
        for key in ("first_epoch_s", "epoch_s", "env_steps_per_s", "grad_steps_per_s"):
            assert part[key] > 0, (name, key)
        assert part["epoch_compile_s"] >= 0
        epochs = train["settings"]["timed_epochs"] if timed_epochs is None else timed_epochs
        assert len(part["epoch_times_s"]) == epochs, name
        assert part["env_steps_per_epoch"] == 4 * 20


def _fake_mjx_row(env, num_envs, steps, repeats):
    part = {"compile_s": 1.0, "seconds": 1.0, "env_steps_per_s": 6.0, "physics_steps_per_s": 60.0}
    return {"num_envs": num_envs, "env": part, "bare": part, "env_over_bare": 1.0}


def test_a_run_stopped_midway_keeps_what_it_measured(tmp_path, monkeypatch):
    def stopped(*args, **kwargs):
        raise KeyboardInterrupt  # what a time limit's SIGINT does to the classic part

    # The env part is measured (here a stand-in for its compiles), then the run stops.
    monkeypatch.setattr(env_throughput, "bench_mjx", _fake_mjx_row)
    monkeypatch.setattr(env_throughput, "bench_classic", stopped)
    # An earlier, complete run's files in the same folder are kept under their time.
    earlier = '{"complete": true}\n'
    (tmp_path / RESULT_FILE).write_text(earlier)
    (tmp_path / TABLE_FILE).write_text("earlier table\n")
    argv = ["--num-envs", "2", "--steps", "3", "--repeats", "1", "--out", str(tmp_path)]
    with pytest.raises(KeyboardInterrupt):
        bench.main(argv)
    (kept_json,) = tmp_path.glob("bench_normal_wrench_jax.2*.json")
    (kept_md,) = tmp_path.glob("bench_normal_wrench_jax.2*.md")
    assert kept_json.read_text() == earlier and kept_md.read_text() == "earlier table\n"
    result = json.loads((tmp_path / RESULT_FILE).read_text())
    assert result["complete"] is False and result["classic"] == []
    (row,) = result["mjx"]
    assert row["num_envs"] == 2 and row["env"]["env_steps_per_s"] > 0
    table = (tmp_path / TABLE_FILE).read_text()
    assert "partial" in table and "| MJX env (auto-reset) | 2 |" in table
    # Written whole and renamed: no temporary file is left behind.
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [RESULT_FILE, TABLE_FILE, kept_json.name, kept_md.name]
    )


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["--num-envs", "0"], "--num-envs"),
        (["--num-envs", "a"], "--num-envs"),
        (["--tool", "hammer"], "--tool"),
        (["--impl", "cpp"], "--impl"),
        (["--out", "/proc/bench"], "--out"),
        (["--out", __file__], "--out"),
    ],
)
def test_bad_input_exits_2_naming_the_flag(argv, flag, capsys):
    assert bench.main(argv) == 2
    err = capsys.readouterr().err
    assert flag in err and argv[1] in err and err.count("\n") == 1


def test_impl_warp_without_warp_exits_2_with_the_install_line(capsys, tmp_path):
    """Before anything is built: one line naming the package and version, or --impl jax."""
    try:
        import warp  # noqa: F401

        pytest.skip("warp-lang is installed here")
    except ImportError:
        pass
    assert bench.main(["--impl", "warp", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "--impl warp" in err and "warp-lang==1.18.0" in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


def test_impl_warp_when_mjx_could_not_load_mujoco_warp_exits_2_with_its_probe(
    monkeypatch, capsys, tmp_path
):
    """warp imports but MJX's probe failed: its line (kept off stdout at import) is the error."""
    monkeypatch.setattr(_compat, "check_warp_importable", lambda: "")
    monkeypatch.setattr(
        quiet_mjx, "WARP_PROBE_MESSAGE", "Failed to import mujoco_warp: version clash"
    )
    assert bench.main(["--impl", "warp", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "--impl warp: MJX could not load MuJoCo Warp" in err and "version clash" in err
    assert err.count("\n") == 1 and not (tmp_path / "out").exists()


def test_help_shows_every_default_and_the_comma_lists(capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.parse_args(["--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    text = " ".join(out.split())  # argparse wraps at the terminal width
    for flag, default in [
        ("--num-envs N[,N...] comma list:", "1,16,128"),
        ("--out OUT", "bench_results"),
        ("--classic-steps CLASSIC_STEPS", "2000"),
        ("--train-hidden N[,N...] comma list:", "256,256"),
        ("--train-learning-starts TRAIN_LEARNING_STARTS", "--train-batch"),
    ]:
        assert flag in text and f"(default: {default})" in text.split(flag, 1)[1], flag
    assert "--train-variant FIELD=VALUE[,FIELD=VALUE] comma list:" in text
    # Every option says its default, but --help and the switches (off unless given). Each
    # option's entry starts on a line of its own, indented two spaces.
    blocks = re.split(r"\n  (?=-)", out.split("options:", 1)[1])[1:]
    entries = {block.split()[0]: block for block in blocks}
    assert len(entries) == 30, sorted(entries)  # --help, --version and every flag
    for name, entry in entries.items():
        if name not in ("-h,", "--version", "--train", "--train-skip-throughput"):
            assert "(default: " in " ".join(entry.split()), name
    # The comma-list defaults are strings for --help, parsed by their flag's type.
    args = cli.parse_args([])
    assert (args.num_envs, args.train_hidden, args.train_seed) == ([1, 16, 128], (256, 256), [0])


def _settings(*argv):
    return comparison.train_settings(cli.parse_args(["--train", *argv]))


def test_the_table_says_why_the_project_has_no_first_eval():
    settings = _settings()
    row = {"epoch_compile_s": 1.0, "epoch_s": 2.0, "env_steps_per_s": 3.0, "grad_steps_per_s": 4}
    lines = report.train_table(
        {"settings": settings, "project": row, "brax": {**row, "first_eval_s": 51.4}}
    )
    assert "| project SAC | 1.0 | 2.000 | 3 | 4 | — |" in lines
    assert "| brax SAC | 1.0 | 2.000 | 3 | 4 | 51.4 |" in lines
    assert report.FIRST_EVAL_NOTE in lines and "brax only" in report.FIRST_EVAL_NOTE
    # A time-to-threshold-only section has no throughput table to annotate.
    assert report.FIRST_EVAL_NOTE not in report.train_table({"settings": settings})


def test_variants_are_the_default_then_each_named_build_once():
    assert _settings()["variants"] == [{}]
    both = _settings("--train-update-order", "both", "--train-variant", "learn_gate=select")
    assert both["variants"] == [{}, {"update_order": "simultaneous"}, {"learn_gate": "select"}]
    assert [comparison.project_key(v) for v in both["variants"]] == [
        "project",
        "project_simultaneous",
        "project_select",
    ]
    # A variant that restates the default is the default build, timed once.
    same = _settings("--train-variant", "learn_gate=cond,critic_layout=separate")
    assert same["variants"] == [{}, {"critic_layout": "separate"}]
    assert _settings("--train-variant", "learn_gate=cond")["variants"] == [{}]
    graphs = _settings("--train-variant", "cuda_graphs=off", "--train-variant", "cuda_graphs=xla")
    assert graphs["variants"] == [{}, {"cuda_graphs": "off"}]
    assert comparison.project_key(graphs["variants"][1]) == "project_off"
    only = _settings("--train-update-order", "simultaneous")
    assert only["variants"] == [{"update_order": "simultaneous"}]


def test_the_seed_reaches_both_trainers():
    # The seed sets each initial policy, and with it the physics' load (BENCHMARKS): both
    # trainers must get the same one.
    settings = _settings("--train-seed", "3")
    assert settings["seed"] == 3
    assert training.project_config("normal_wrench", settings).seed == 3
    assert training.brax_kwargs("normal_wrench", settings)["seed"] == 3
    assert _settings()["seed"] == TrainConfig().seed


def test_several_seeds_keep_the_first_as_the_seed():
    settings = _settings("--train-seed", "80,129,390")
    assert settings["seed"] == 80 and settings["seeds"] == [80, 129, 390]
    assert training.project_config("normal_wrench", settings).seed == 80
    assert _settings()["seeds"] == [0]


def _trainer_row(epoch_times_s, env_steps_per_epoch=1000):
    return {
        "env_steps_per_epoch": env_steps_per_epoch,
        "epoch_times_s": epoch_times_s,
        "env_steps_per_s": env_steps_per_epoch * len(epoch_times_s) / sum(epoch_times_s),
    }


def test_the_comparison_over_seeds_pools_every_timed_epoch():
    by_seed = [
        # seed 1: the project at half brax's rate; seed 2: at twice brax's, on longer epochs.
        {"seed": 1, "project": _trainer_row([2.0, 2.0]), "brax": _trainer_row([1.0, 1.0])},
        {"seed": 2, "project": _trainer_row([1.0, 1.0]), "brax": _trainer_row([2.0, 2.0])},
        {"seed": 3, "project": _trainer_row([1.0, 3.0]), "brax": _trainer_row([2.0, 2.0])},
    ]
    over = comparison.compare_over_seeds(by_seed)
    assert over["seeds"] == [1, 2, 3]
    # 6,000 env steps in 10 s each: equal, although the per-seed ratios are 0.5, 2 and 1.
    assert over["project_env_steps_per_s"] == pytest.approx(600.0)
    assert over["brax_env_steps_per_s"] == pytest.approx(600.0)
    assert over["project_over_brax"] == pytest.approx(1.0)
    assert over["per_seed_project_over_brax"] == pytest.approx([0.5, 2.0, 1.0])
    slower = comparison.compare_over_seeds(by_seed[:1])
    assert slower["project_over_brax"] == pytest.approx(0.5)


def test_each_trainer_runs_at_every_seed_back_to_back(monkeypatch):
    # Back to back, so that the later seeds' builds hit the persistent cache (the other
    # trainer's tracing in between renumbers the lowered module's functions); the sections
    # yielded on the way hold what was measured so far.
    calls = []

    def timed(name, seconds):
        def run(tool, settings, overrides=None):
            calls.append((name, settings["seed"]))
            return _trainer_row([seconds])

        return run

    monkeypatch.setattr(training, "bench_project_sac", timed("project", 1.0))
    monkeypatch.setattr(training, "bench_brax_sac", timed("brax", 2.0))
    args = cli.parse_args(["--train", "--train-seed", "4,2,9"])
    sections = list(comparison.bench_train("normal_wrench", args))
    assert calls == [(name, seed) for name in ("project", "brax") for seed in (4, 2, 9)]
    assert [len(s["by_seed"]) for s in sections] == [1, 2, 3, 3, 3, 3]
    assert "brax" not in sections[2] and "over_seeds" not in sections[2]
    assert sections[3]["brax"] == _trainer_row([2.0])  # the first seed's brax row
    assert sections[3]["over_seeds"]["seeds"] == [4]
    last = sections[-1]
    assert [row["seed"] for row in last["by_seed"]] == [4, 2, 9]
    assert last["over_seeds"]["seeds"] == [4, 2, 9]
    assert last["over_seeds"]["project_over_brax"] == pytest.approx(2.0)
    one = list(comparison.bench_train("normal_wrench", cli.parse_args(["--train"])))
    assert "by_seed" not in one[-1] and {"project", "brax"} <= set(one[-1])


def test_the_table_lists_each_seed_and_the_pooled_ratio():
    settings = _settings("--train-seed", "1,2")
    rows = [
        {"seed": 1, "project": _trainer_row([2.0]), "brax": _trainer_row([1.0])},
        {"seed": 2, "project": _trainer_row([1.0])},  # brax not yet timed at seed 2
    ]
    lines = report.train_table({"settings": settings, "by_seed": rows})
    assert "seeds 1, 2 (the rows below at 1)" in lines[0]
    assert "| 1 | 500 | 1,000 | 0.500 |" in lines and "| 2 | 1,000 |  |  |" in lines
    rows[1]["brax"] = _trainer_row([2.0])
    section = {
        "settings": settings,
        "by_seed": rows,
        "over_seeds": comparison.compare_over_seeds(rows),
    }
    assert "| pooled over 2 seeds | 667 | 667 | **1.000** |" in report.train_table(section)


@pytest.mark.parametrize(
    "learning_starts, untimed, project_from, brax_from",
    [
        (204800, 2, 200, 200),  # brax's prefill is one epoch: the windows coincide
        (100000, 2, 200, 149),  # a prefill of 49 steps: as close as whole epochs allow
        (2048, 2, 200, 101),
        (409600, 3, 300, 300),
    ],
)
def test_the_project_is_timed_from_where_brax_is(learning_starts, untimed, project_from, brax_from):
    # 2048 envs, 100 steps per epoch: brax times the epochs after its prefill and one more.
    settings = _settings(
        "--train-envs",
        "2048",
        "--train-batch",
        "2048",
        "--train-steps",
        "100",
        "--train-learning-starts",
        str(learning_starts),
    )
    assert training.project_untimed_epochs(settings) == untimed
    assert untimed * 100 == project_from and project_from >= brax_from
    assert training.brax_prefill_steps(settings) + 100 == brax_from
    # Every timed epoch of the project does all its gradient steps.
    assert untimed * 100 * 2048 >= learning_starts


def test_the_policy_warmup_fills_the_buffer_with_the_policy():
    # brax prefills with its policy; `--train-warmup policy` makes the project do the same
    # (no uniform steps), keeping when learning starts.
    def config(*argv):
        settings = _settings("--train-learning-starts", "4096", *argv)
        return training.project_config("normal_wrench", settings)

    own, like_brax = config(), config("--train-warmup", "policy")
    assert (own.warmup_steps, own.learning_starts) == (4096, 4096)
    assert (like_brax.warmup_steps, like_brax.learning_starts) == (0, 4096)


class _State(NamedTuple):
    """Stands in for the SAC's train state: what the time-to-threshold run reads of it."""

    env_steps: jnp.ndarray
    actor_params: jnp.ndarray
    normalizer: jnp.ndarray


def test_the_project_runs_to_the_threshold_in_the_host_loop(monkeypatch):
    # A stand-in for one build of the project's SAC (no compile of the real one): each epoch
    # adds 80 env steps and `success_per_epoch` to the held-out success.
    config = types.SimpleNamespace(eval_episodes=2, seed=0)

    def build(success_per_epoch):
        fns = types.SimpleNamespace(
            init=lambda key: _State(jnp.zeros((), jnp.int32), jnp.zeros(()), jnp.zeros(())),
            evaluate=lambda params, normalizer, keys: {"eval_success": params * success_per_epoch},
        )

        def epoch(state):
            state = _State(state.env_steps + 80, state.actor_params + 1, state.normalizer)
            return state, {"loss": jnp.zeros(())}

        return lambda tool, settings, overrides: (config, fns, epoch)

    settings = _settings()
    # Held-out success 0.25 per epoch: the threshold 0.7 is reached after the third epoch.
    monkeypatch.setattr(training, "_project_build", build(0.25))
    row = training.project_to_threshold("normal_wrench", settings, 0.7, 1e6)
    assert row["stopped"] == "threshold" and len(row["evals"]) == 3
    assert [e["env_steps"] for e in row["evals"]] == [80, 160, 240]
    assert row["threshold_s"] == row["evals"][-1]["wall_s"] and row["threshold_s"] > 0
    assert row["env_steps_at_threshold"] == 240 and row["final_eval_success"] == 0.75
    assert row["total_s"] >= row["threshold_s"]
    # Never reached: the run stops on time, after the first epoch past the limit.
    monkeypatch.setattr(training, "_project_build", build(0.0))
    row = training.project_to_threshold("normal_wrench", settings, 0.7, 1e-9)
    assert row["stopped"] == "time" and len(row["evals"]) == 1
    assert row["threshold_s"] is None and row["env_steps_at_threshold"] is None
    assert row["final_eval_success"] == 0.0


def test_a_threshold_only_section_has_no_throughput(monkeypatch):
    # Stand-ins for the runs (the slow test below runs them): the section and its table.
    def run(name):
        def to_threshold(tool, settings, threshold, seconds, overrides=None):
            evals = [{"wall_s": 0.6, "env_steps": 80, "eval_success": 0.5}]
            return training._threshold_row(evals, None, "time", 0.7)

        return to_threshold

    monkeypatch.setattr(training, "project_to_threshold", run("project"))
    monkeypatch.setattr(training, "brax_to_threshold", run("brax"))
    argv = ["--train", "--train-skip-throughput", "--train-update-order", "simultaneous"]
    argv += ["--train-success-threshold", "1", "--train-seconds", "0.5"]
    sections = list(comparison.bench_train("normal_wrench", cli.parse_args(argv)))
    assert len(sections) == 2 and "brax" not in sections[0]["time_to_threshold"]
    train = sections[-1]
    assert not any(key.startswith("project") for key in train) and "brax" not in train
    ttt = train["time_to_threshold"]
    assert (ttt["threshold"], ttt["seconds"]) == (1.0, 0.5) and "project" not in ttt
    assert {"project_simultaneous", "brax"} <= set(ttt)
    table = "\n".join(report.train_table(train))
    assert "steady epoch_s" not in table and "Time to held-out success >= 1" in table
    assert "| project SAC (simultaneous) |  |  | time | 0.50 |" in table


@pytest.mark.parametrize(
    "variant, message",
    [
        ("learn_gate=if", "learn_gate='if'"),
        ("seed=3", "FIELD one of update_order, learn_gate, critic_layout"),
        ("learn_gate", "FIELD=VALUE"),
        ("cuda_graphs=on", "cuda_graphs='on'"),
    ],
)
def test_a_bad_variant_exits_2_naming_it(variant, capsys, message):
    assert bench.main(["--train", "--train-variant", variant]) == 2
    err = capsys.readouterr().err
    assert "--train-variant" in err and message in err


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["--train", "--train-skip-throughput"], "--train-skip-throughput"),
        (["--train", "--train-seconds", "5"], "--train-success-threshold"),
        (["--train-success-threshold", "0.5", "--train-seconds", "5"], "--train"),
        (["--train", "--train-hidden", "32,x"], "--train-hidden"),
        (["--train", "--train-success-threshold", "2", "--train-seconds", "5"], "--train-suc"),
        (["--train", "--train-batch", "16", "--train-learning-starts", "8"], "--train-lea"),
        (["--train", "--train-update-order", "parallel"], "--train-update-order"),
        (["--train", "--train-seed", "-1"], "--train-seed"),
        (["--train", "--train-seed", "3,3"], "--train-seed"),
        (["--train", "--train-seed", "1073741824"], "--train-seed"),
        (["--train", "--train-seed", "1,x"], "--train-seed"),
        (["--train", "--train-warmup", "random"], "--train-warmup"),
    ],
)
def test_bad_train_input_exits_2_naming_the_flag(argv, flag, capsys):
    assert bench.main(argv) == 2
    err = capsys.readouterr().err
    assert flag in err and err.count("\n") == 1


@pytest.mark.slow
def test_several_seeds_and_a_variant_build_time_every_trainer_at_each(tmp_path):
    # Slow (a minute): both trainers at two seeds (the second seed's builds come from the
    # persistent cache: the seed is an argument of the compiled functions, not a constant in
    # them), and one build beside the default with every structural knob changed (each build
    # is a compile of the whole epoch), on the envs without their physics: the bench's logic
    # and the trainers' code run as they are, and the physics changes neither.
    variant = "update_order=simultaneous,learn_gate=select,critic_layout=separate"
    argv = [*ENV_ARGV, *TRAIN_ARGV, "--train-seed", "0,5", "--train-variant", variant]
    with _no_physics():
        assert bench.main([*argv, "--out", str(tmp_path)]) == 0
    train = json.loads((tmp_path / RESULT_FILE).read_text())["train"]
    key = "project_simultaneous_select_separate"
    assert train["settings"]["variants"] == [
        {},
        {"update_order": "simultaneous", "learn_gate": "select", "critic_layout": "separate"},
    ]
    _check_trainer_rows(train, ("project", key, "brax"))
    first, second = train["by_seed"]
    assert (first["seed"], second["seed"]) == (0, 5)
    assert first["project"] == train["project"] and first["brax"] == train["brax"]
    for name in ("project", "brax"):  # variants are timed at the first seed only
        _check_trainer_rows(second, (name,), timed_epochs=train["settings"]["timed_epochs"])
    assert key not in second
    over = train["over_seeds"]
    assert over["seeds"] == [0, 5] and len(over["per_seed_project_over_brax"]) == 2
    assert over["project_over_brax"] == pytest.approx(
        over["project_env_steps_per_s"] / over["brax_env_steps_per_s"]
    )
    assert min(over["per_seed_project_over_brax"]) <= over["project_over_brax"] * 1.0001
    assert max(over["per_seed_project_over_brax"]) >= over["project_over_brax"] * 0.9999
    table = (tmp_path / TABLE_FILE).read_text()
    assert "seeds 0, 5 (the rows below at 0)" in table and "| pooled over 2 seeds |" in table
    assert "| project SAC (simultaneous_select_separate) |" in table


@pytest.mark.slow
def test_threshold_only_run_skips_throughput_and_stops_on_time(tmp_path):
    # Slow (half a minute); its sections' logic is the main suite's, on stand-ins.
    argv = [*ENV_ARGV, *TRAIN_ARGV, "--train-skip-throughput", "--train-update-order"]
    argv += ["simultaneous", "--train-success-threshold", "1", "--train-seconds", "0.5"]
    with _no_physics():
        assert bench.main([*argv, "--out", str(tmp_path)]) == 0
    train = json.loads((tmp_path / RESULT_FILE).read_text())["train"]
    assert not any(key.startswith("project") for key in train) and "brax" not in train
    ttt = train["time_to_threshold"]
    assert "project" not in ttt
    for name in ("project_simultaneous", "brax"):
        _check_stopped_on_time(ttt[name])
    table = (tmp_path / TABLE_FILE).read_text()
    assert "steady epoch_s" not in table and "Time to held-out success >= 1" in table
    assert "| project SAC (simultaneous) |" in table


def _check_stopped_on_time(run):
    # A tiny run never reaches 100% held-out success: each stops at its first evaluation
    # past the half-second limit, with the success it measured there.
    assert run["stopped"] == "time" and run["threshold_s"] is None
    assert run["total_s"] >= 0.5 and len(run["evals"]) >= 1
    assert 0 <= run["final_eval_success"] <= 1
