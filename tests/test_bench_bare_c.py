"""The bench's bare C MuJoCo row (`bench.bare_c`): it steps the classic env's own physics,
on the threads asked for, and reaches the JSON and the table. No MJX program is compiled:
the CLI test stands in for the MJX part."""

import json
import types

import mujoco
import numpy as np
import pytest

from mjx_toolgym import bench
from mjx_toolgym.bench import bare_c, cli, env_throughput, report
from mjx_toolgym.classic import make_classic_env
from mjx_toolgym.tasks import CTRL_HIGH, CTRL_LOW

TOOL = "normal_wrench"


def _env_state(env):
    state = np.empty(mujoco.mj_stateSize(env.model, bare_c.STATE_SPEC))
    mujoco.mj_getState(env.model, env.data, state, bare_c.STATE_SPEC)
    return state


@pytest.mark.parametrize("overrides", [{"substeps": 3}, {"grasp_pos_range": 0.003}])
def test_the_rollout_is_the_classic_env_stepped_with_mj_step(overrides):
    """Each rollout starts at a classic env reset (screw pose included) and holds each env
    step's servo targets for `substeps` mj_step calls: the same states, bit for bit."""
    seed, env_steps = 7, 4
    batch = bare_c.make_batch(TOOL, env_steps, rollouts=2, seed=seed, **overrides)
    substeps = batch.substeps
    states = bare_c.run_batch(batch, bare_c.make_datas(batch, 2))
    assert states.shape[:2] == (2, env_steps * substeps)
    env = make_classic_env(TOOL, **overrides)
    nu = env.model.nu
    for i in range(2):
        env.reset(seed=seed + i)
        assert np.array_equal(_env_state(env), batch.initial_state[i])
        # The screw's mocap pose rides in every control vector: the episode's own.
        screw = np.concatenate([env.data.mocap_pos[0], env.data.mocap_quat[0]])
        assert (batch.control[i, :, nu:] == screw).all()
        for t in range(env_steps):
            held = batch.control[i, t * substeps : (t + 1) * substeps]
            assert (held == held[0]).all()
            env.data.ctrl[:] = held[0, :nu]
            for _ in range(substeps):
                mujoco.mj_step(env.model, env.data)
            assert np.array_equal(_env_state(env), states[i, (t + 1) * substeps - 1]), (i, t)
        # It moved: the tool is not where it started.
        assert not np.allclose(env.data.qpos, batch.initial_state[i, 1:5])


def test_the_targets_walk_by_an_action_step_within_the_servo_range():
    env = make_classic_env(TOOL)
    start = np.array([[0.0, 0.0, 0.05, 0.0], [0.299, -0.299, 0.299, 3.14]])
    targets = bare_c.random_targets(start, env, 50, np.random.default_rng(0))
    assert targets.shape == (2, 50, 4)
    assert (targets >= CTRL_LOW).all() and (targets <= CTRL_HIGH).all()
    steps = np.abs(np.diff(np.concatenate([start[:, None], targets], axis=1), axis=1))
    scale = np.array([0.008, 0.008, 0.008, 0.1])
    assert (steps <= scale + 1e-12).all() and (steps.max(axis=(0, 1)) > 0.5 * scale).all()


@pytest.fixture
def rollout_calls(monkeypatch):
    """Records the number of MjData (threads) of every `mujoco.rollout.rollout` call."""
    calls = []
    real = bare_c.mj_rollout.rollout

    def recording(model, data, *args, **kwargs):
        calls.append(len(data))
        return real(model, data, *args, **kwargs)

    monkeypatch.setattr(bare_c.mj_rollout, "rollout", recording)
    return calls


def test_the_thread_count_is_honoured_and_the_steps_cut_into_episodes(rollout_calls):
    # 10 env steps per thread in episodes of 4: 3 rollouts of 4 steps per thread.
    row = bare_c.bench_bare_c(TOOL, 10, threads=2, repeats=2, episode_length=4, substeps=2)
    assert rollout_calls == [2, 2, 2]  # the warm-up, then two timed calls
    assert (row["threads"], row["rollouts"], row["rollout_env_steps"]) == (2, 6, 4)
    assert row["steps"] == 24 and len(row["times_s"]) == 2 and row["warmup_s"] > 0
    assert row["env_steps_per_s"] == pytest.approx(24 / row["seconds"])
    assert row["physics_steps_per_s"] == pytest.approx(2 * row["env_steps_per_s"])


def test_zero_threads_means_one_per_host_core(rollout_calls, monkeypatch):
    monkeypatch.setattr(bare_c.os, "cpu_count", lambda: 3)
    row = bare_c.bench_bare_c(TOOL, 2, threads=0, repeats=1)
    assert row["threads"] == 3 and rollout_calls == [3, 3] and row["rollouts"] == 3


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["--bare-c-threads", "-1"], "--bare-c-threads"),
        (["--bare-c-threads", "many"], "--bare-c-threads"),
        (["--bare-c-steps", "-5"], "--bare-c-steps"),
        (["--bare-c-steps", "1.5"], "--bare-c-steps"),
    ],
)
def test_bad_bare_c_input_exits_2_naming_the_flag(argv, flag, capsys):
    assert bench.main(argv) == 2
    err = capsys.readouterr().err
    assert flag in err and repr(argv[1]) in err and "give" in err and err.count("\n") == 1


def _mjx_row(num_envs, rate):
    part = {"compile_s": 1.0, "seconds": 1.0, "env_steps_per_s": rate, "physics_steps_per_s": 5}
    return {"num_envs": num_envs, "env": part, "bare": part, "env_over_bare": 1.0}


def test_the_cli_writes_the_bare_c_row_beside_the_classic_twin(tmp_path, monkeypatch):
    """The whole CLI with the MJX part stood in for: the bare C row is measured for real."""
    classic = {"procs": 1, "steps": 5, "seconds": 1.0, "env_steps_per_s": 5.0}
    parts = {"mjx": [_mjx_row(2, 900.0), _mjx_row(8, 1800.0)], "classic": [classic]}
    classic["physics_steps_per_s"] = 25.0
    config = make_classic_env(TOOL).config
    stand_in_env = types.SimpleNamespace(unwrapped=types.SimpleNamespace(config=config))
    monkeypatch.setattr(cli, "make_env", lambda tool: stand_in_env)
    monkeypatch.setattr(env_throughput, "bench_env_parts", lambda *args: iter([parts]))
    argv = ["--bare-c-steps", "3", "--bare-c-threads", "2", "--repeats", "1"]
    assert bench.main([*argv, "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "bench_normal_wrench_jax.json").read_text())
    row = result["bare_c"]
    assert (row["threads"], row["rollouts"], row["steps"]) == (2, 2, 6)
    ratio = result["mjx_over_bare_c"]
    assert ratio["num_envs"] == 8 and ratio["ratio"] == pytest.approx(
        1800.0 / row["env_steps_per_s"]
    )
    table = (tmp_path / "bench_normal_wrench_jax.md").read_text()
    lines = table.splitlines()
    classic_at = lines.index("| classic MuJoCo, 1 proc | 1 | | 5 | 25 | |")
    assert lines[classic_at + 1].startswith("| bare C MuJoCo (mujoco.rollout), 2 threads | 2 | |")
    assert f"**{ratio['ratio']:.2f}x** (8 envs, 1,800 against" in table


def test_no_bare_c_row_without_its_run():
    result = {"mjx": [_mjx_row(2, 900.0)]}
    assert report.mjx_over_bare_c(result) is None
    assert report._bare_c_lines(result) == ([], [])
    with_run = {
        **result,
        "bare_c": {"threads": 4, "env_steps_per_s": 300.0, "physics_steps_per_s": 1500.0},
    }
    assert report.mjx_over_bare_c(with_run)["ratio"] == pytest.approx(3.0)
