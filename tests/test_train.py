"""The trainer and the `python -m mjx_toolgym.train` CLI: compile once, pure train(), errors,
kill and resume."""

import dataclasses
import importlib.util
import json
import subprocess
import types

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from train_runs import (  # noqa: F401  (REPO, TINY_FLAGS: tests/test_parallel.py)
    REPO,
    TINY,
    TINY_FLAGS,
    start_until_first_checkpoint,
    subprocess_env,
    train_cmd,
)

from mjx_toolgym import config as run_config
from mjx_toolgym import training
from mjx_toolgym.policy import load_policy
from mjx_toolgym.sac import trainer
from mjx_toolgym.tasks import CONTACT_BEFORE_OPTION
from mjx_toolgym.train import main


def test_epoch_compiles_once(tiny_train):
    config, _, init, epoch = tiny_train
    state = init(jax.random.PRNGKey(0))
    first = state
    state, metrics = epoch(state)
    compiled = epoch._cache_size()  # the fixture's program, shared by the tests of a worker
    for _ in range(2):
        state, metrics = epoch(state)
    assert epoch._cache_size() == compiled  # later epochs trace and compile nothing
    # The state is donated: its buffers (the replay buffer above all) are reused, not copied.
    assert first.replay.rows.is_deleted()
    assert int(state.env_steps) == 3 * config.num_envs * config.steps_per_epoch
    assert int(state.grad_steps) > 0  # learning started after the 20 warm-up transitions
    assert all(bool(jnp.isfinite(v)) for v in metrics.values())
    # The stored transitions: row (step t, env e) is t * num_envs + e. Within an episode its
    # next_obs is the next row's obs; at an episode's end it is the true final observation
    # (the env's `final_obs`), not the next episode's first, which the next row holds.
    steps, envs = 3 * config.steps_per_epoch, config.num_envs
    assert int(state.replay.size) == steps * envs
    data = state.replay.data
    obs, next_obs = (
        np.asarray(x[: steps * envs]).reshape(steps, envs, -1) for x in (data.obs, data.next_obs)
    )
    ended = np.asarray(data.terminated + data.truncated)[: steps * envs].reshape(steps, envs)
    assert set(np.unique(ended)) <= {0.0, 1.0}
    assert (
        ended[: config.episode_length].any(axis=0).all()
    )  # the time limit ends every first episode
    for t in range(steps - 1):
        for e in range(envs):
            same = np.array_equal(next_obs[t, e], obs[t + 1, e])
            assert same == (not ended[t, e]), (t, e)


@pytest.mark.slow  # a second epoch program (the select gate) to compile
def test_learn_gate_select_trains_as_cond_does(tiny_train):
    """The select gate runs the warm-up's gradient steps and drops them: the same training."""
    _, _, init, cond_epoch = tiny_train
    select_fns = training.make_train_fns(run_config.make_train_config(**TINY, learn_gate="select"))
    finals = []
    for epoch in (cond_epoch, jax.jit(select_fns.epoch)):
        state = init(jax.random.PRNGKey(5))
        # On the host: the fixture's epoch consumes (donates) the state it is given.
        start_actor = jax.tree_util.tree_map(np.asarray, state.actor_params)
        for _ in range(2):  # the buffer reaches learning_starts=20 at the fifth env step
            state, metrics = epoch(state)
        finals.append((state, metrics, start_actor))
    (cond, cond_metrics, start), (select, select_metrics, _) = finals
    # 10 env steps, of which the first 4 found fewer than 20 transitions in the buffer.
    assert int(cond.grad_steps) == int(select.grad_steps) == 6
    leaves = jax.tree_util.tree_leaves
    assert not np.allclose(leaves(cond.actor_params)[0], leaves(start)[0])
    for name in ("actor_params", "critic_params", "target_critic_params", "log_alpha"):
        for a, b in zip(leaves(getattr(cond, name)), leaves(getattr(select, name)), strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6, err_msg=name)
    np.testing.assert_allclose(
        cond_metrics["critic_loss"], select_metrics["critic_loss"], rtol=1e-4
    )


def test_learn_gate_and_critic_layout_reject_unknown_values():
    with pytest.raises(ValueError, match="learn_gate='if'.*cond, select"):
        run_config.make_train_config(learn_gate="if")
    with pytest.raises(ValueError, match="critic_layout='fused'.*stacked, separate"):
        run_config.make_train_config(critic_layout="fused")
    with pytest.raises(ValueError, match="cuda_graphs='none'.*xla, off, kernels"):
        run_config.make_train_config(cuda_graphs="none")


def test_a_resumed_run_may_change_its_cuda_graphs_not_its_learn_gate():
    from mjx_toolgym.runs import config_record, first_changed_setting

    saved = config_record(run_config.make_train_config())
    # The same computation, launched differently: a resume may switch it.
    assert first_changed_setting(saved, run_config.make_train_config(cuda_graphs="off")) is None
    changed = first_changed_setting(saved, run_config.make_train_config(learn_gate="select"))
    assert changed == ("learn_gate", "select", "cond")


def test_impl_rejects_unknown_values_and_warp_on_several_devices():
    with pytest.raises(ValueError, match=r"impl='cpp': choose one of jax, warp"):
        run_config.make_train_config(impl="cpp")
    with pytest.raises(ValueError, match=r"devices=2: impl 'warp' trains on one device"):
        run_config.make_train_config(impl="warp", devices=2)
    if importlib.util.find_spec("warp") is None:
        with pytest.raises(ValueError, match=r"impl='warp': warp is not importable.*1\.18\.0"):
            run_config.make_train_config(impl="warp")


@pytest.mark.slow
def test_training_on_warp_follows_training_on_jax(tmp_path, capsys):
    """The trainer on MuJoCo Warp's env (its CPU device here): the same learning as on JAX,
    then the CLI's run on Warp, checkpointed and extended by a resume.

    Needs warp-lang (`pip install warp-lang==1.18.0`); its first CPU kernel build takes minutes.
    """
    pytest.importorskip("warp")
    histories = {}
    for impl in ("jax", "warp"):
        config = run_config.make_train_config(**TINY, impl=impl)
        _, history = jax.jit(lambda key, config=config: training.train(key, config))(
            jax.random.PRNGKey(0)
        )
        histories[impl] = jax.tree_util.tree_map(np.asarray, history)
    jax_run, warp_run = histories["jax"], histories["warp"]
    assert float(jax_run["critic_loss"][-1]) != float(jax_run["critic_loss"][1])  # it learns
    for name in ("reward", "critic_loss", "actor_loss", "q", "alpha"):
        np.testing.assert_allclose(warp_run[name], jax_run[name], rtol=1e-4, atol=1e-5)
    for name, value in jax_run["final_eval"].items():
        np.testing.assert_allclose(warp_run["final_eval"][name], value, rtol=1e-4, atol=1e-5)

    run_dir = tmp_path / "warp_run"
    first = train_cmd(run_dir, "--impl", "warp", "--total-steps", "40")
    done = subprocess.run(first, env=subprocess_env(), capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stdout + done.stderr
    extended = train_cmd(run_dir, "--impl", "warp", "--resume")  # TINY's 80 steps
    done = subprocess.run(
        extended, env=subprocess_env(), capture_output=True, text=True, timeout=900
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "resumed" in done.stdout.lower()
    assert load_policy(run_dir / "policy.npz") is not None
    # Switching the implementation is not a resume: the saved physics state is Warp's. (A
    # bare --resume takes the saved impl; the switch is asked for by the flag.)
    capsys.readouterr()
    assert main([*TINY_FLAGS, "--run-dir", str(run_dir), "--impl", "jax", "--resume"]) == 2
    assert "impl='jax' differs" in capsys.readouterr().err
    # All of a machine's devices (devices=0), when it has several: one line, nothing written.
    several = {**subprocess_env(), "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    many = subprocess.run(
        train_cmd(tmp_path / "two", "--impl", "warp"),
        env=several,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert many.returncode == 2 and "gives 2 devices: impl 'warp' trains on one" in many.stderr
    assert not (tmp_path / "two").exists()


@pytest.mark.parametrize("cuda_graphs", sorted(trainer.CUDA_GRAPHS))
def test_every_cuda_graphs_value_is_an_option_xla_accepts(cuda_graphs):
    # XLA refuses an unknown compile option or a bad value at compile time, on any device;
    # a CPU ignores the GPU ones, so the same config runs everywhere.
    options = trainer.epoch_compiler_options(run_config.make_train_config(cuda_graphs=cuda_graphs))
    double = jax.jit(lambda x: 2.0 * x, compiler_options=options)
    assert float(double(jnp.float32(1.5))) == 3.0


@pytest.mark.slow  # the whole run under vmap: the largest program of the suite to compile
def test_train_is_pure_and_vmaps_over_seeds():
    short = run_config.make_train_config(**{**TINY, "total_steps": 40})
    run = jax.jit(jax.vmap(lambda key: training.train(key, short)[1]))
    keys = jnp.stack([jax.random.PRNGKey(1), jax.random.PRNGKey(2), jax.random.PRNGKey(1)])
    history = run(keys)
    returns = np.asarray(history["critic_loss"])
    assert returns.shape == (3, short.num_epochs)
    np.testing.assert_array_equal(returns[0], returns[2])  # same seed, same run
    assert not np.array_equal(returns[0], returns[1])
    assert history["final_eval"]["eval_success"].shape == (3,)


def test_eval_keys_are_fixed_and_held_out():
    a, b = trainer.eval_keys(4), trainer.eval_keys(4)
    np.testing.assert_array_equal(a, b)
    train_key = jax.random.PRNGKey(0)
    assert not any(np.array_equal(k, train_key) for k in np.asarray(a))


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--num-envs", "0"], "--num-envs=0"),
        (["--batch-size", "1024", "--buffer-capacity", "512"], "--batch-size=1024"),
        (["--tool", "hammer"], "--tool='hammer'"),
        (["--config", "no_such_config"], "no_such_config"),
        (["--discount", "1.5"], "--discount=1.5"),
        (["--resume"], "holds no run"),
        (["--grasp-pos-range", "1"], "unrecognized"),
        (["--impl", "cpp"], "--impl='cpp'"),
        (["--actor-lr", "inf"], "--actor-lr=inf: must be a finite number"),
        (["--target-entropy-per-dim", "nan"], "--target-entropy-per-dim=nan: must be a finite"),
        (["--time-limit-s", "nan"], "--time-limit-s=nan"),
        (["--total-steps", str(2**32)], "--total-steps=4294967296: must be at most"),
        (["--eval-actor-tau", "2"], "--eval-actor-tau=2.0: must be 0 (evaluate the trained"),
        (["--lr-schedule", "step"], "--lr-schedule='step': choose one of constant, linear"),
        (["--lr-final-fraction", "-1"], "--lr-final-fraction=-1.0: must be in [0, 1]"),
        (["--stop-at-success", "2"], "--stop-at-success=2.0: must be a held-out success rate"),
    ],
)
def test_bad_values_exit_2(tmp_path, capsys, flags, message):
    assert main(flags + ["--run-dir", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "run").exists()


def test_config_file_with_unknown_key(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('tool = "screwdriver"\nnum_envz = 3\n')
    assert main(["--config", str(bad), "--run-dir", str(tmp_path / "run")]) == 2
    assert "unknown key 'num_envz'" in capsys.readouterr().err


@pytest.mark.parametrize(
    "line, message",
    [
        ('anchor = "false"', "anchor='false': must be true or false"),
        ('discount = "0.9"', "discount='0.9': must be a number"),
        ("hidden = 256", "hidden=256: must be a list of layer sizes"),
        ("num_envs = 2.5", "num_envs=2.5: must be an integer"),
    ],
)
def test_config_file_values_of_the_wrong_type(tmp_path, capsys, line, message):
    bad = tmp_path / "bad.toml"
    bad.write_text(line + "\n")
    assert main(["--config", str(bad), "--run-dir", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "run").exists()


def test_a_whole_number_in_a_config_file_keeps_its_flag_a_float(tmp_path):
    from mjx_toolgym.train import parse_args

    file = tmp_path / "whole.toml"
    file.write_text("init_alpha = 1\ntime_limit_s = 3600\n")
    config, *_ = parse_args(["--config", str(file)])
    assert config.init_alpha == 1.0 and isinstance(config.init_alpha, float)
    config, *_ = parse_args(["--config", str(file), "--init-alpha", "0.5"])
    assert config.init_alpha == 0.5 and config.time_limit_s == 3600.0


def test_packaged_configs_load():
    from mjx_toolgym.train_args import load_config_file

    for name in ("paper", "gpu"):
        run_config.make_train_config(**load_config_file(name))


def test_a_run_stopped_before_its_first_checkpoint_is_named_with_the_fix(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"config": {"tool": "normal_wrench"}}))
    for flags in ([], ["--resume"]):
        assert main(["--run-dir", str(run), *flags]) == 2
        err = capsys.readouterr().err.strip()
        assert "stopped before its first" in err and "nothing to resume" in err, err
        assert "move or delete" in err and len(err.splitlines()) == 1
    assert sorted(p.name for p in run.iterdir()) == ["config.json"]  # nothing created


def test_resume_takes_the_saved_settings_and_flags_over_them(tmp_path):
    from mjx_toolgym.train_args import DEFAULT_CONFIG, load_config_file, parse_args

    run = tmp_path / "run"
    run.mkdir()
    saved = run_config.make_train_config(
        num_envs=4, total_steps=80, hidden=(16, 16), seed=3, stop_at_success=0.9
    )
    record = {"config": {**dataclasses.asdict(saved), "hidden": [16, 16]}}
    del record["config"]["contact"]  # written before the option: the contact it had then
    (run / "config.json").write_text(json.dumps(record))
    config, *_ = parse_args(["--run-dir", str(run), "--resume"])
    assert config == dataclasses.replace(saved, contact=CONTACT_BEFORE_OPTION)
    config, *_ = parse_args(["--run-dir", str(run), "--resume", "--total-steps", "160"])
    assert config == dataclasses.replace(saved, contact=CONTACT_BEFORE_OPTION, total_steps=160)
    fresh, *_ = parse_args(["--run-dir", str(run)])  # not a resume: the default config
    assert fresh.num_envs == load_config_file(DEFAULT_CONFIG)["num_envs"] != saved.num_envs


def test_a_new_run_without_config_trains_the_cpu_default_on_classic_envs(tmp_path):
    from mjx_toolgym.train_args import DEFAULT_CONFIG, load_config_file, parse_args

    config, _, _, extra = parse_args(["--run-dir", str(tmp_path / "run")])
    assert config == run_config.make_train_config(**load_config_file(DEFAULT_CONFIG))
    assert (config.impl, extra["config_file"]) == ("classic", DEFAULT_CONFIG)
    # Where the classic envs do not simulate the task, "auto" trains on MJX.
    moving, *_ = parse_args(["--moving-grasp", "--run-dir", str(tmp_path / "moving")])
    assert (moving.impl, moving.n_step, moving.hidden) == ("jax", 3, (64, 64))
    # Another file replaces it whole: what it leaves out is TrainConfig's default.
    gpu, *_ = parse_args(["--config", "gpu", "--run-dir", str(tmp_path / "gpu")])
    assert (gpu.impl, gpu.n_step) == ("jax", 1)


@pytest.mark.parametrize("value", [0, 0.0, 0.25, 1, 1.0])
def test_stop_at_success_is_off_or_a_success_rate(value):
    assert run_config.make_train_config(stop_at_success=value).stop_at_success == value


@pytest.mark.parametrize("value", [-0.1, 1.5, float("nan")])
def test_stop_at_success_refuses_what_is_no_success_rate(value):
    with pytest.raises(ValueError, match=rf"^stop_at_success={value!r}: must be"):
        run_config.make_train_config(stop_at_success=value)


def test_a_resumed_run_may_change_its_stop_at_success():
    from mjx_toolgym.runs import config_record, first_changed_setting

    saved = config_record(run_config.make_train_config())
    assert first_changed_setting(saved, run_config.make_train_config(stop_at_success=0.9)) is None


def test_the_summary_says_why_the_run_stopped_and_when_it_reached_its_threshold():
    from mjx_toolgym.sac import loop
    from mjx_toolgym.train_progress import stop_record

    reached = loop.ThresholdReached(epoch=3, wall_s=12.5, env_steps=np.int32(600), eval_success=1.0)
    result = types.SimpleNamespace(stopped=loop.STOP_THRESHOLD, reached=reached)
    config = run_config.make_train_config(stop_at_success=0.9)
    assert stop_record(config, result) == {
        "stopped": "threshold",
        "stop_at_success": 0.9,
        "threshold_s": 12.5,
        "env_steps_at_threshold": 600,
    }
    never = types.SimpleNamespace(stopped=loop.STOP_TIME, reached=None)
    assert stop_record(config, never)["threshold_s"] is None
    assert stop_record(run_config.make_train_config(), never) == {"stopped": "time"}


@pytest.mark.slow  # two CLI processes, each tracing the three programs
def test_precompile_compiles_the_runs_programs_into_the_cache_and_writes_no_run(tmp_path):
    """`--precompile` puts the run's programs in the persistent cache: the same command in a
    new process (as a run of the same settings) finds all three there; neither writes a run.

    Separate processes, as users run them: within one process a second build of the same
    programs may lower to a differently numbered module, which the cache keys apart.
    """
    cache = tmp_path / "cache"
    command = train_cmd(tmp_path / "run", "--precompile")
    env = {**subprocess_env(), "JAX_COMPILATION_CACHE_DIR": str(cache)}
    first = subprocess.run(command, env=env, capture_output=True, text=True, timeout=900)
    assert first.returncode == 0, first.stdout + first.stderr
    assert "compiled in" in first.stdout and "side by side" in first.stdout, first.stdout
    assert all(f"{name} " in first.stdout for name in ("init", "epoch", "evaluate"))
    assert any(cache.iterdir())
    logged = {**env, "JAX_DEBUG_LOG_MODULES": "jax._src.compilation_cache,jax._src.compiler"}
    again = subprocess.run(command, env=logged, capture_output=True, text=True, timeout=900)
    assert again.returncode == 0, again.stdout + again.stderr
    hits = again.stderr.lower().count("persistent compilation cache hit")
    assert hits >= 3, again.stderr[-3000:]
    assert not (tmp_path / "run").exists()


def test_a_run_that_will_not_learn_is_warned_about():
    from mjx_toolgym.train import no_learning_warning

    short = run_config.make_train_config(num_envs=4, total_steps=2000, steps_per_epoch=50)
    warning = no_learning_warning(short, 0, short.num_epochs)
    assert "4,000 transitions" in warning and "only 2,000" in warning
    assert no_learning_warning(dataclasses.replace(short, total_steps=4000), 0, 20) == ""
    # A resume whose buffer starts empty must collect the learning start again.
    assert "only 1,000" in no_learning_warning(dataclasses.replace(short, total_steps=8000), 0, 5)
    assert no_learning_warning(dataclasses.replace(short, total_steps=8000), 3000, 5) == ""
    assert no_learning_warning(dataclasses.replace(short, grad_steps_per_env_step=0), 0, 10) == ""


def test_a_corrupt_saved_config_exits_2_and_is_left_alone(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text("{not json")
    assert main(["--resume", "--run-dir", str(run)]) == 2
    err = capsys.readouterr().err
    assert "config.json is corrupt" in err and "choose a new --run-dir" in err
    assert err.count("\n") == 1
    assert (run / "config.json").read_text() == "{not json"


DEFAULT_FIELDS = (
    "actor_params",
    "critic_params",
    "target_critic_params",
    "log_alpha",
    "actor_opt",
    "critic_opt",
    "alpha_opt",
    "normalizer",
    "replay",
    "env_state",
    "episode_return",
    "key",
    "env_steps",
    "grad_steps",
)
"""The train state's fields with the late-curve options off (no averaged actor, constant
learning rates)."""


def test_the_default_train_state_carries_nothing_of_the_late_curve_options(tiny_train):
    config, _, init, _ = tiny_train
    shape = jax.eval_shape(init, jax.random.PRNGKey(0))
    assert shape.eval_actor_params is None  # no averaged actor: not a leaf more
    holding = [path[0].name for path, _ in jax.tree_util.tree_leaves_with_path(shape)]
    assert list(dict.fromkeys(holding)) == list(DEFAULT_FIELDS)
    # Constant learning rates: the optimiser states of a plain Adam (no schedule's count).
    structure = jax.tree_util.tree_structure
    for params, opt, rate in (
        (shape.actor_params, shape.actor_opt, config.actor_lr),
        (shape.critic_params, shape.critic_opt, config.critic_lr),
    ):
        assert structure(opt) == structure(jax.eval_shape(optax.adam(rate).init, params))


def test_a_run_takes_the_gradient_steps_its_learning_rate_schedule_counts(tiny_train):
    from mjx_toolgym.sac.schedules import gradient_step_horizon

    config, _, init, epoch = tiny_train
    state = init(jax.random.PRNGKey(2))
    for _ in range(config.num_epochs):
        state, _ = epoch(state)
    assert int(state.grad_steps) == gradient_step_horizon(config) == 16


def test_the_run_exports_the_averaged_actor_and_records_the_options(tmp_path, capsys):
    import time
    import types

    from policy_files import EMPTY_NORMALIZER, actor_params

    from mjx_toolgym import train as train_cli
    from mjx_toolgym.sac import loop

    config = run_config.make_train_config(**TINY, eval_actor_tau=0.5, lr_schedule="cosine")
    trained, averaged = actor_params(seed=1), actor_params(seed=2)
    state = types.SimpleNamespace(
        actor_params=trained,
        eval_actor_params=averaged,
        normalizer=EMPTY_NORMALIZER,
        env_steps=80,
        grad_steps=16,
    )
    result = loop.LoopResult(state, 4, {"eval_success": 0.0}, loop.STOP_DONE)
    train_cli._finish(config, tmp_path, result, time.perf_counter(), compile_s={})
    with np.load(tmp_path / "policy.npz") as arrays:
        exported = arrays["kernel_0"]
    np.testing.assert_array_equal(exported, averaged["params"]["MLP_0"]["Dense_0"]["kernel"])
    policy = load_policy(tmp_path / "policy.npz")
    assert (policy.eval_actor_tau, policy.lr_schedule, policy.lr_final_fraction) == (
        0.5,
        "cosine",
        0.1,
    )


@pytest.mark.slow  # an epoch with the averaged actor and a decaying learning rate to compile
def test_the_averaged_actor_and_the_decay_resume_bit_exact_and_export_the_average(tmp_path):
    from mjx_toolgym.export import export_run
    from mjx_toolgym.runs import config_record
    from mjx_toolgym.sac.checkpoint import CheckpointManager
    from mjx_toolgym.sac.schedules import gradient_step_horizon

    config = run_config.make_train_config(
        **TINY, eval_actor_tau=0.2, lr_schedule="linear", lr_final_fraction=0.0
    )
    fns = training.make_train_fns(config)
    init, epoch = jax.jit(fns.init), jax.jit(fns.epoch)
    leaves = jax.tree_util.tree_leaves
    state = init(jax.random.PRNGKey(0))
    for a, b in zip(leaves(state.eval_actor_params), leaves(state.actor_params), strict=True):
        np.testing.assert_array_equal(a, b)  # the average starts at the initial actor
    for _ in range(2):
        state, _ = epoch(state)
    run_dir = tmp_path / "run"
    CheckpointManager(run_dir / "checkpoints").save(2, state, with_buffer=True)
    (run_dir / "config.json").write_text(json.dumps({"config": config_record(config)}))
    saved, straight = state, state
    for _ in range(2):
        straight, _ = epoch(straight)
    manager = CheckpointManager(run_dir / "checkpoints")
    resumed, epoch_at, _ = manager.restore_latest(init(jax.random.PRNGKey(1)), with_buffer=True)
    for _ in range(2):
        resumed, _ = epoch(resumed)
    assert epoch_at == 2 and int(straight.grad_steps) == gradient_step_horizon(config)
    for a, b in zip(leaves(straight), leaves(resumed), strict=True):
        np.testing.assert_array_equal(a, b)
    # The schedule's count, in the checkpointed optimiser state, reached the horizon.
    counts = optax.tree_utils.tree_get_all_with_path(resumed.actor_opt, "count")
    assert [int(count) for _, count in counts] == [16, 16]
    # Export writes the checkpoint's average, not its trained actor.
    export_run(run_dir, log=None)
    with np.load(run_dir / "policy.npz") as arrays:
        exported = arrays["kernel_0"]

    def kernel(params):
        return np.asarray(params["params"]["MLP_0"]["Dense_0"]["kernel"])

    np.testing.assert_array_equal(exported, kernel(saved.eval_actor_params))
    assert not np.array_equal(exported, kernel(saved.actor_params))
