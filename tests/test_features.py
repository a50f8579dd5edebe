"""The networks' input encodings (`--features`): the relative poses on hand-made poses, numpy
and jax.numpy alike, "raw" as the identity, a relative run's training and its numpy policy."""

import dataclasses
import json
import math
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from train_runs import TINY

from mjx_toolgym import config as run_config
from mjx_toolgym import obs as obs_lib
from mjx_toolgym import training
from mjx_toolgym.policy import PolicyFileError, export_policy, load_policy
from mjx_toolgym.train import main


def _pose(x, y, z, yaw_deg):
    yaw = math.radians(yaw_deg)
    return [x, y, z, math.cos(yaw), math.sin(yaw)]


def _obs(ee, tip, screw):
    return np.asarray(_pose(*ee) + _pose(*tip) + _pose(*screw), np.float32)


@pytest.mark.parametrize("xp", [np, jnp])
def test_relative_poses_on_hand_made_poses(xp):
    # The ee at yaw 90 deg, the screw 1 cm along world x from it and 2 cm above, turned by
    # 30 deg: in the ee's frame the screw sits 1 cm along -y, turned by -60 deg. The observed
    # tooltip 1 cm beyond the screw along x, at yaw 180 deg: the screw is 1 cm along the
    # tooltip's x, turned by -150 deg.
    obs = _obs(ee=(0.0, 0.0, 0.1, 90.0), tip=(0.02, 0.0, 0.1, 180.0), screw=(0.01, 0.0, 0.12, 30.0))
    inputs = np.asarray(obs_lib.network_inputs(xp, xp.asarray(obs), "relative"))
    assert inputs.shape == (obs_lib.FEATURES["relative"],) == (25,)
    np.testing.assert_array_equal(inputs[:15], obs)
    rel_ee, rel_tip = inputs[15:20], inputs[20:25]
    np.testing.assert_allclose(rel_ee, _pose(0.0, -0.01, 0.02, -60.0), atol=1e-7)
    np.testing.assert_allclose(rel_tip, _pose(0.01, 0.0, 0.02, -150.0), atol=1e-7)


def test_relative_poses_match_rotation_and_angle_difference():
    """Against rotate_z by minus the frame's yaw and the wrapped yaw difference (atan2)."""
    rng = np.random.default_rng(3)
    obs = np.concatenate(
        [
            obs_lib.pose_vector(np, rng.uniform(-0.2, 0.2, (64, 3)), rng.uniform(-4, 4, 64))
            for _ in range(3)
        ],
        axis=-1,
    )
    inputs = obs_lib.network_inputs(np, obs, "relative")
    for block, frame in ((slice(15, 20), "ee_pose"), (slice(20, 25), "tooltip_pose")):
        f = obs[:, obs_lib.OBS_LAYOUT[frame]]
        s = obs[:, obs_lib.OBS_LAYOUT["screw_pose"]]
        f_yaw, s_yaw = np.arctan2(f[:, 4], f[:, 3]), np.arctan2(s[:, 4], s[:, 3])
        pos = obs_lib.rotate_z(np, -f_yaw, s[:, :3] - f[:, :3])
        rel = inputs[:, block]
        np.testing.assert_allclose(rel[:, :3], pos, atol=1e-12)
        got_yaw = np.arctan2(rel[:, 4], rel[:, 3])
        np.testing.assert_allclose(
            obs_lib.wrap_angle(np, got_yaw - (s_yaw - f_yaw)), 0.0, atol=1e-12
        )
        np.testing.assert_allclose(np.hypot(rel[:, 3], rel[:, 4]), 1.0, atol=1e-12)


@pytest.mark.parametrize("shape", [(), (7,), (2, 3)])
def test_numpy_and_jax_agree_on_any_batch_shape(shape):
    obs = np.random.default_rng(1).normal(0.0, 0.5, (*shape, 15)).astype(np.float32)
    numpy_inputs = obs_lib.network_inputs(np, obs, "relative")
    jax_inputs = np.asarray(obs_lib.network_inputs(jnp, jnp.asarray(obs), "relative"))
    assert numpy_inputs.shape == jax_inputs.shape == (*shape, 25)
    assert numpy_inputs.dtype == np.float32
    np.testing.assert_allclose(numpy_inputs, jax_inputs, rtol=1e-6, atol=1e-7)


def test_raw_is_the_observation_itself_and_unknown_encodings_are_refused():
    obs = np.random.default_rng(2).normal(size=(4, 15))
    assert obs_lib.network_inputs(np, obs, "raw") is obs
    assert obs_lib.FEATURES["raw"] == obs_lib.OBSERVATION_SIZE
    with pytest.raises(ValueError, match=r"features='polar': choose one of raw, relative"):
        obs_lib.network_inputs(np, obs, "polar")


def test_the_setting_is_validated_and_defines_the_run(tmp_path, capsys):
    from mjx_toolgym.runs import config_record, first_changed_setting

    assert run_config.TrainConfig().features == "raw"
    with pytest.raises(ValueError, match=r"^features='polar': choose one of raw, relative$"):
        run_config.make_train_config(features="polar")
    assert main(["--features", "polar", "--run-dir", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip()
    assert "--features='polar': choose one of raw, relative" in err, err
    assert len(err.splitlines()) == 1 and not (tmp_path / "run").exists()
    # A run's encoding is part of it: a resume may not change it; older records are raw.
    saved = config_record(run_config.make_train_config())
    relative = run_config.make_train_config(features="relative")
    assert first_changed_setting(saved, relative) == ("features", "relative", "raw")
    del saved["features"]
    assert first_changed_setting(saved, run_config.make_train_config()) is None


def test_a_resumed_run_keeps_its_encoding(tmp_path):
    from mjx_toolgym.train import parse_args

    run = tmp_path / "run"
    run.mkdir()
    saved = run_config.make_train_config(num_envs=4, hidden=(16, 16), features="relative")
    record = {"config": {**dataclasses.asdict(saved), "hidden": [16, 16]}}
    (run / "config.json").write_text(json.dumps(record))
    config, *_ = parse_args(["--run-dir", str(run), "--resume"])
    assert config.features == "relative"


def test_the_trainer_refuses_an_encoding_without_its_function():
    from mjx_toolgym.sac import trainer

    config = run_config.make_train_config(**TINY, features="relative")
    env, eval_env = training.make_envs(config)
    with pytest.raises(ValueError, match="features='relative' needs the input_fn"):
        trainer.make_train_fns(config, env, eval_env)


@pytest.fixture(scope="module")
def relative_run():
    """(config, fns, state, metrics) after one jitted epoch of the tiny run with relative
    features: `init` and `epoch` in one program."""
    config = run_config.make_train_config(**{**TINY, "total_steps": 20}, features="relative")
    fns = training.make_train_fns(config)
    state, metrics = jax.jit(lambda key: fns.epoch(fns.init(key)))(jax.random.PRNGKey(0))
    return config, fns, state, metrics


@pytest.fixture(scope="module")
def relative_start():
    """(config, fns, state, obs): a tiny relative run's initial state, its normaliser fed
    the network inputs of the envs' first observations (`obs`); one `init` to compile."""
    from mjx_toolgym.sac import networks

    config = run_config.make_train_config(**TINY, features="relative")
    fns = training.make_train_fns(config)
    state = jax.jit(fns.init)(jax.random.PRNGKey(0))
    obs = np.asarray(state.env_state.obs)
    inputs = jnp.asarray(obs_lib.network_inputs(np, obs, "relative"))
    state = state.replace(normalizer=networks.update_normalizer(state.normalizer, inputs))
    return config, fns, state, obs


@pytest.mark.slow  # one more training epoch to compile (about a minute on 2 cores)
def test_a_relative_run_trains(relative_run):
    config, _, state, metrics = relative_run
    assert config.num_epochs == 1
    # The buffer keeps the paper's observation; the normaliser and the networks see 25.
    assert state.replay.obs_size == obs_lib.OBSERVATION_SIZE
    assert state.normalizer.mean.shape == (25,) and float(state.normalizer.count) == 20
    kernel = state.actor_params["params"]["MLP_0"]["Dense_0"]["kernel"]
    assert kernel.shape == (25, 16)
    stored = np.asarray(state.replay.data.obs[:20])
    inputs = obs_lib.network_inputs(np, stored, "relative")
    np.testing.assert_allclose(state.normalizer.mean, inputs.mean(axis=0), rtol=1e-4, atol=1e-6)
    # The buffer reached learning_starts=20 at the fifth env step: one gradient step.
    assert int(state.grad_steps) == 1 and float(metrics["params_finite"]) == 1.0
    assert all(np.isfinite(np.asarray(v)).all() for v in metrics.values())


def test_the_numpy_policy_of_a_relative_run_matches_the_jax_policy(relative_start, tmp_path):
    config, fns, state, obs = relative_start
    assert float(state.normalizer.count) == len(obs) == config.num_envs
    path = export_policy(tmp_path / "policy.npz", state.actor_params, state.normalizer, config)
    policy = load_policy(path, observation_size=15)
    assert policy.features == "relative" and policy.metadata["input_size"] == 25
    expected = jax.jit(fns.policy)(state.actor_params, state.normalizer, jnp.asarray(obs))
    np.testing.assert_allclose(policy(obs), np.asarray(expected), atol=1e-5)
    np.testing.assert_allclose(policy(obs[3]), np.asarray(expected[3]), atol=1e-5)
    # Without jax: the encoding is numpy's.
    script = (
        "import sys, numpy as np\n"
        "sys.modules['jax'] = None\n"
        "sys.modules['mujoco'] = None\n"
        "from mjx_toolgym import load_policy\n"
        f"print(load_policy({str(path)!r})(np.asarray({obs[:2].tolist()!r})).tolist())\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    np.testing.assert_allclose(json.loads(done.stdout), np.asarray(expected[:2]), atol=1e-5)
    # A normaliser of the wrong size for the encoding is refused before anything is written.
    raw = dataclasses.replace(config, features="raw")
    with pytest.raises(ValueError, match="gives the actor 15 inputs"):
        export_policy(tmp_path / "bad.npz", state.actor_params, state.normalizer, raw)
    assert not (tmp_path / "bad.npz").exists()


def _rewrite_metadata(path, out, change):
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    meta = json.loads(arrays["metadata"].tobytes().decode())
    change(meta)
    arrays["metadata"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    np.savez(out, **arrays)
    return out


def test_a_policy_file_without_the_encoding_loads_as_raw(tmp_path):
    from policy_files import write_policy

    path = write_policy(tmp_path / "policy.npz", "normal_wrench")
    assert load_policy(path).metadata["features"] == "raw"
    older = _rewrite_metadata(path, tmp_path / "older.npz", lambda m: m.pop("features"))
    policy = load_policy(older)
    assert policy.features == "raw"
    obs = np.random.default_rng(0).normal(0.0, 0.1, (5, 15))
    np.testing.assert_array_equal(policy(obs), load_policy(path)(obs))
    unknown = _rewrite_metadata(
        path, tmp_path / "unknown.npz", lambda m: m.update(features="polar")
    )
    with pytest.raises(PolicyFileError, match="features='polar'; this mjx_toolgym knows raw"):
        load_policy(unknown)
