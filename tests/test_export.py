"""Exported policies: numpy matches the JAX actor, runs without jax, refuses the wrong file."""

import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_toolgym import TOOLS
from mjx_toolgym import config as run_config
from mjx_toolgym.export import main as export_main
from mjx_toolgym.policy import (
    FORMAT_VERSION,
    LOG_STD_RANGE,
    PolicyFileError,
    export_policy,
    load_policy,
)
from mjx_toolgym.sac import networks


def _trained_like(tool, seed, anchor=True, hidden=(64, 64)):
    """Random actor params and a normaliser fitted to random observations (no training)."""
    config = run_config.make_train_config(tool=tool, anchor=anchor, hidden=hidden, seed=seed)
    nets = networks.make_networks(15, 4, config.hidden)
    actor_params, _ = networks.init_params(nets, jax.random.PRNGKey(seed), 15, 4)
    rng = np.random.default_rng(seed)
    norm = networks.init_normalizer(15)
    norm = networks.update_normalizer(
        norm, jnp.asarray(rng.normal(0.1, 0.05, (64, 15)), jnp.float32)
    )
    return config, nets, actor_params, norm


@pytest.mark.parametrize("tool", TOOLS)
def test_numpy_policy_matches_the_jax_actor(tool, tmp_path):
    config, nets, actor_params, norm = _trained_like(tool, seed=TOOLS.index(tool))
    path = export_policy(tmp_path / "policy.npz", actor_params, norm, config)
    policy = load_policy(path, tool=tool, observation_size=15)
    obs = np.random.default_rng(7).normal(0.1, 0.1, (256, 15)).astype(np.float32)
    expected = networks.deterministic_action(
        actor_params, nets.actor, networks.normalize(norm, jnp.asarray(obs))
    )
    np.testing.assert_allclose(policy(obs), np.asarray(expected), atol=1e-5)
    np.testing.assert_allclose(policy(obs[3]), np.asarray(expected[3]), atol=1e-5)
    # The log-std head comes along: sampled actions follow the training distribution.
    mean, log_std = nets.actor.apply(actor_params, networks.normalize(norm, jnp.asarray(obs)))
    got_mean, got_log_std = policy.distribution(obs)
    np.testing.assert_allclose(got_mean, np.asarray(mean), atol=1e-5)
    np.testing.assert_allclose(got_log_std, np.asarray(log_std), atol=1e-5)
    assert LOG_STD_RANGE == (networks.LOG_STD_MIN, networks.LOG_STD_MAX)
    draws = policy.sample(obs, np.random.default_rng(0))
    noise = np.random.default_rng(0).standard_normal(got_mean.shape)
    np.testing.assert_allclose(draws, np.tanh(got_mean + np.exp(got_log_std) * noise), atol=1e-6)
    assert draws.shape == (256, 4) and not np.allclose(draws, policy(obs))
    assert (policy.tool, policy.anchor, policy.observation_size, policy.action_size) == (
        tool,
        True,
        15,
        4,
    )
    meta = policy.metadata
    assert meta["architecture"]["hidden"] == [64, 64]
    assert meta["obs_layout"]["ee_pose"] == [0, 5] and meta["action_scale"]["pos_m"] > 0
    assert "jax" in meta["versions"] and meta["format_version"] == FORMAT_VERSION


def test_policy_runs_with_jax_unimportable(tmp_path):
    config, _, actor_params, norm = _trained_like("screwdriver", seed=11, anchor=False)
    path = export_policy(tmp_path / "policy.npz", actor_params, norm, config)
    expected = load_policy(path)(np.full(15, 0.05))
    script = (
        "import sys, numpy as np\n"
        "sys.modules['jax'] = None  # any 'import jax' now raises ImportError\n"
        "sys.modules['mujoco'] = None\n"
        "from mjx_toolgym import load_policy\n"
        f"p = load_policy({str(path)!r})\n"
        "assert p.tool == 'screwdriver' and p.anchor is False\n"
        "print(p(np.full(15, 0.05)).tolist(), p(np.zeros((3, 15))).shape)\n"
        "assert 'jax' not in {m.split('.')[0] for m, v in sys.modules.items() if v}\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    values, shape = done.stdout.strip().rsplit(" (", 1)
    np.testing.assert_allclose(json.loads(values), expected, atol=1e-7)
    assert shape == "3, 4)"


def _rewrite_metadata(path, out, **changes):
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    meta = json.loads(arrays["metadata"].tobytes().decode())
    meta.update(changes)
    arrays["metadata"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    np.savez(out, **arrays)
    return out


def test_wrong_files_are_refused_with_the_reason(tmp_path):
    config, _, actor_params, norm = _trained_like("normal_wrench", seed=2)
    path = export_policy(tmp_path / "policy.npz", actor_params, norm, config)
    with pytest.raises(PolicyFileError, match="for tool 'normal_wrench'; expected 'pipe_wrench'"):
        load_policy(path, tool="pipe_wrench")
    with pytest.raises(PolicyFileError, match="size 15; expected 21"):
        load_policy(path, observation_size=21)
    with pytest.raises(PolicyFileError, match="does not exist"):
        load_policy(tmp_path / "missing.npz")
    old = _rewrite_metadata(path, tmp_path / "old.npz", format_version=FORMAT_VERSION + 1)
    with pytest.raises(PolicyFileError, match="format version"):
        load_policy(old)
    other = _rewrite_metadata(path, tmp_path / "other.npz", format="sb3.zip")
    with pytest.raises(PolicyFileError, match="format 'sb3.zip'"):
        load_policy(other)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(PolicyFileError, match="not an mjx_toolgym policy file"):
        load_policy(junk)
    with pytest.raises(ValueError, match="observation has size 3") as wrong_input:
        load_policy(path)(np.zeros(3))
    assert not isinstance(wrong_input.value, PolicyFileError)  # the file is fine


def test_a_folder_or_a_file_of_another_kind_is_named_as_such(tmp_path):
    config, _, actor_params, norm = _trained_like("normal_wrench", seed=2)
    run = tmp_path / "run"
    run.mkdir()
    with pytest.raises(PolicyFileError, match="it holds no policy.npz: export one with") as err:
        load_policy(run)
    assert f"{run} is a folder, not a policy file" in str(err.value)
    assert f"python -m mjx_toolgym.export {run}" in str(err.value)
    export_policy(run / "policy.npz", actor_params, norm, config)
    with pytest.raises(PolicyFileError, match=f"a folder, not a policy file; pass {run}/policy"):
        load_policy(run)
    # Neither numpy's pickle refusal nor a bare array's traceback: what the file is not.
    csv, npy = tmp_path / "results.csv", tmp_path / "array.npy"
    csv.write_text("tool,method\nnormal_wrench,SAC\n")
    np.save(npy, np.zeros(3))
    for path in (csv, npy):
        with pytest.raises(PolicyFileError, match="not an .npz archive") as err:
            load_policy(path)
        assert "pickle" not in str(err.value) and "\n" not in str(err.value)


def test_export_of_a_file_says_it_takes_the_run_folder(tmp_path, capsys):
    from mjx_toolgym.runs import config_record

    config, _, actor_params, norm = _trained_like("normal_wrench", seed=2)
    run = tmp_path / "run"
    policy = export_policy(run / "policy.npz", actor_params, norm, config)
    before = policy.read_bytes()
    (run / "config.json").write_text(json.dumps({"config": config_record(config)}))
    assert export_main([str(policy)]) == 2
    err = capsys.readouterr().err.strip()
    assert f"{policy} is a file, not a run folder" in err and len(err.splitlines()) == 1
    assert f"pass its folder: python -m mjx_toolgym.export {run}" in err
    assert policy.read_bytes() == before
    stray = tmp_path / "stray.npz"
    stray.write_bytes(before)
    assert export_main([str(stray)]) == 2
    assert "give the training run's folder (the one holding config.json)" in capsys.readouterr().err


def test_export_cli_writes_the_checkpointed_actor(tiny_train, tmp_path, capsys):
    from mjx_toolgym.runs import config_record
    from mjx_toolgym.sac.checkpoint import CheckpointManager

    config, _, init, _ = tiny_train
    state = init(jax.random.PRNGKey(4))
    run_dir = tmp_path / "run"
    CheckpointManager(run_dir / "checkpoints").save(1, state, with_buffer=False)
    (run_dir / "config.json").write_text(json.dumps({"config": config_record(config)}))
    assert export_main([str(run_dir)]) == 0
    policy = load_policy(run_dir / "policy.npz", tool="normal_wrench")
    obs = np.linspace(-1, 1, 15, dtype=np.float32)
    expected = networks.deterministic_action(
        state.actor_params,
        networks.make_networks(15, 4, (16, 16)).actor,
        networks.normalize(state.normalizer, jnp.asarray(obs)),
    )
    np.testing.assert_allclose(policy(obs), np.asarray(expected), atol=1e-5)
    assert export_main([str(tmp_path / "nothing")]) == 2
    assert "holds no training run" in capsys.readouterr().err
    # A run that has not finished an epoch: the fix is export's, not train's.
    unfinished = tmp_path / "unfinished"
    unfinished.mkdir()
    (unfinished / "config.json").write_text(json.dumps({"config": config_record(config)}))
    assert export_main([str(unfinished)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "has not finished an epoch" in err
    assert "start without --resume" not in err
    assert sorted(p.name for p in unfinished.iterdir()) == ["config.json"]  # nothing written
    # One killed after it made its checkpoint folder, before the first save: the same line.
    (unfinished / "checkpoints").mkdir()
    assert export_main([str(unfinished)]) == 2
    assert "has not finished an epoch" in capsys.readouterr().err


def test_export_keeps_a_newer_policy_when_the_newest_checkpoint_is_damaged(
    tiny_train, tmp_path, capsys
):
    import warnings

    from mjx_toolgym.runs import config_record
    from mjx_toolgym.sac.checkpoint import CheckpointManager

    config, _, init, _ = tiny_train
    state = init(jax.random.PRNGKey(4))
    run_dir = tmp_path / "run"
    manager = CheckpointManager(run_dir / "checkpoints")
    manager.save(1, state.replace(env_steps=jnp.asarray(40, state.env_steps.dtype)), False)
    manager.save(2, state.replace(env_steps=jnp.asarray(80, state.env_steps.dtype)), False)
    (run_dir / "config.json").write_text(json.dumps({"config": config_record(config)}))
    assert export_main([str(run_dir)]) == 0
    assert "exported epoch 2 (80 env steps)" in capsys.readouterr().out
    policy_file = run_dir / "policy.npz"
    assert load_policy(policy_file).metadata["env_steps"] == 80
    written = policy_file.read_bytes()
    for file in (run_dir / "checkpoints" / "2").rglob("*"):
        if file.is_file():
            file.write_bytes(b"garbage")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the checkpoint's own "failed to load" warning
        assert export_main([str(run_dir)]) == 2
    err = capsys.readouterr().err.strip()
    assert "holds an actor trained for 80 env steps" in err and "--out PATH" in err
    assert "(epoch 1, 40 env steps; the damaged checkpoint(s) moved to " in err
    assert len(err.splitlines()) == 1 and policy_file.read_bytes() == written
    older = tmp_path / "older.npz"
    assert export_main([str(run_dir), "--out", str(older)]) == 0
    out = capsys.readouterr().out
    assert "exported epoch 1 (40 env steps)\n" in out  # the damaged one already set aside
    assert load_policy(older).metadata["env_steps"] == 40


def test_export_keeps_a_policy_whose_training_length_is_not_recorded(tiny_train, tmp_path, capsys):
    from mjx_toolgym.runs import config_record
    from mjx_toolgym.sac.checkpoint import CheckpointManager

    config, _, init, _ = tiny_train
    state = init(jax.random.PRNGKey(5))
    run_dir = tmp_path / "run"
    CheckpointManager(run_dir / "checkpoints").save(
        1, state.replace(env_steps=jnp.asarray(40, state.env_steps.dtype)), False
    )
    (run_dir / "config.json").write_text(json.dumps({"config": config_record(config)}))
    policy_file = run_dir / "policy.npz"
    export_policy(policy_file, state.actor_params, state.normalizer, config)  # no env_steps
    assert load_policy(policy_file).metadata["env_steps"] is None
    written = policy_file.read_bytes()
    assert export_main([str(run_dir)]) == 2
    err = capsys.readouterr().err.strip()
    assert "training length is not recorded" in err and "(epoch 1, 40 env steps)" in err
    assert "--out PATH" in err and len(err.splitlines()) == 1
    assert policy_file.read_bytes() == written
    policy_file.unlink()  # moved aside by the user: export now writes it
    assert export_main([str(run_dir)]) == 0
    assert load_policy(policy_file).metadata["env_steps"] == 40


@pytest.mark.parametrize(
    ("record", "needle"),
    [
        ("not json", "config.json is not a training run's record (Expecting value"),
        ('{"cfg": {}}', "config.json is not a training run's record (no 'config' entry)"),
        ('{"config": {"num_envs": "many"}}', "config.json is not a training run's record ("),
    ],
)
def test_export_cli_names_a_bad_record_and_exits_2(tmp_path, capsys, record, needle):
    (tmp_path / "config.json").write_text(record)
    assert export_main([str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and "restore it or train the run again" in err
    assert len(err.splitlines()) == 1 and not (tmp_path / "policy.npz").exists()


def test_export_cli_help_and_bad_arguments(tmp_path, capsys):
    with pytest.raises(SystemExit) as done:
        export_main(["--help"])
    assert done.value.code == 0 and "RUN_DIR" in capsys.readouterr().out
    assert export_main([]) == 2
    assert "the following arguments are required: RUN_DIR" in capsys.readouterr().err
    assert export_main([str(tmp_path), "--out", "/proc/policy.npz"]) == 2
    assert "--out='/proc/policy.npz': cannot write in /proc" in capsys.readouterr().err


def test_observations_far_outside_the_normaliser_are_clipped_as_in_training(tmp_path):
    config, nets, actor_params, norm = _trained_like("normal_wrench", seed=3)
    policy = load_policy(export_policy(tmp_path / "policy.npz", actor_params, norm, config))
    std = np.sqrt(np.asarray(norm.var) + 1e-8)
    base = np.asarray(norm.mean)
    far = np.stack([base + 12.0 * std, base - 30.0 * std, base + 1e4 * std]).astype(np.float32)
    expected = networks.deterministic_action(
        actor_params, nets.actor, networks.normalize(norm, jnp.asarray(far))
    )
    np.testing.assert_allclose(policy(far), np.asarray(expected), atol=1e-5)
    # Clipped: anything beyond 10 standard deviations acts as 10 does.
    np.testing.assert_allclose(policy(far[0]), policy(far[2]), atol=1e-6)


def test_the_file_records_the_late_learning_options_and_older_files_read_as_off(tmp_path):
    from policy_files import write_policy

    from mjx_toolgym.policy import OPTIONS_BEFORE_RECORD

    defaults = run_config.TrainConfig()
    assert {name: getattr(defaults, name) for name in OPTIONS_BEFORE_RECORD} == (
        OPTIONS_BEFORE_RECORD
    )
    path = write_policy(
        tmp_path / "policy.npz",
        "screwdriver",
        eval_actor_tau=0.005,
        lr_schedule="linear",
        lr_final_fraction=0.25,
    )
    policy = load_policy(path)
    recorded = (policy.eval_actor_tau, policy.lr_schedule, policy.lr_final_fraction)
    assert recorded == (0.005, "linear", 0.25)
    assert policy.metadata["eval_actor_tau"] == 0.005
    # A file written before the options were recorded: the trained actor, constant rates.
    older = tmp_path / "older.npz"
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    meta = json.loads(arrays["metadata"].tobytes().decode())
    for name in OPTIONS_BEFORE_RECORD:
        del meta[name]
    arrays["metadata"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    np.savez(older, **arrays)
    policy = load_policy(older)
    assert (policy.eval_actor_tau, policy.lr_schedule, policy.lr_final_fraction) == (
        0.0,
        "constant",
        0.1,
    )


def test_a_bfloat16_actor_is_recorded_and_its_file_computes_in_float32(tmp_path):
    from policy_files import write_policy

    path = write_policy(tmp_path / "policy.npz", "normal_wrench", matmul_dtype="bfloat16")
    policy = load_policy(path)
    assert policy.matmul_dtype == "bfloat16"
    assert policy.metadata["architecture"]["dtype"] == "float32"
    obs = np.random.default_rng(0).normal(size=(5, 15))
    assert policy(obs).dtype == np.float32
    mean, log_std = policy.distribution(obs)
    assert mean.dtype == log_std.dtype == np.float32
    # The file's float32 layers are the JAX actor's at float32; its bfloat16 actor is close.
    params = _actor_params_in(path)
    for dtype, tolerance in (("float32", 1e-5), ("bfloat16", 0.05)):
        nets = networks.make_networks(15, 4, (16, 16), matmul_dtype=dtype)
        jax_mean, _ = jax.jit(nets.actor.apply)(params, jnp.asarray(obs, jnp.float32))
        np.testing.assert_allclose(mean, jax_mean, rtol=tolerance, atol=tolerance)
    assert load_policy(write_policy(tmp_path / "f32.npz", "normal_wrench")).matmul_dtype == (
        "float32"
    )


def _actor_params_in(path):
    """The actor's Flax params from a policy file's layers."""
    with np.load(path) as data:
        count = len([name for name in data.files if name.startswith("kernel_")])
        mlp = {
            f"Dense_{i}": {
                "kernel": jnp.asarray(data[f"kernel_{i}"]),
                "bias": jnp.asarray(data[f"bias_{i}"]),
            }
            for i in range(count)
        }
    return {"params": {"MLP_0": mlp}}
