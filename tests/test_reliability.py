"""Reliability: exact resume, determinism, the NaN guards, corrupt checkpoints, bad input."""

import json
import random
import shutil
import signal
import site
import subprocess
import sys
import time
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from train_runs import REPO, start_until_first_checkpoint, subprocess_env, train_cmd

from mjx_toolgym import config as run_config
from mjx_toolgym.policy import load_policy
from mjx_toolgym.sac.checkpoint import CheckpointManager
from mjx_toolgym.train import main

# Timing fields differ between runs by nature; everything else in a metrics row must not.
TIMING_KEYS = {"steps_per_s", "epoch_steps_per_s", "wall_s"}


def _metrics(run_dir):
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in row.items() if k not in TIMING_KEYS} for row in rows]


def _policy_arrays(run_dir):
    with np.load(run_dir / "policy.npz") as data:
        return {k: data[k] for k in data.files if k != "metadata"}


def _cli(*argv: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "mjx_toolgym.train", *argv],
        env=subprocess_env(),
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_killed_run_resumes_bit_exact_with_its_buffer(reference_run, tmp_path, capsys):
    """Same seed, same run: killed at a random point after its first checkpoint and resumed
    with a bare --resume (its own settings, its buffer), a run ends with the uninterrupted
    reference run's metrics and actor; the refusals around it change nothing."""
    run_dir = tmp_path / "killed"
    proc = start_until_first_checkpoint(run_dir, "--total-steps", "200", "--checkpoint-buffer")
    time.sleep(random.uniform(0.0, 0.5))  # a random point after the first checkpoint
    killed = proc.poll() is None
    if killed:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    saved = json.loads((run_dir / "config.json").read_text())
    # Without --resume the run dir is refused, and nothing in it changes (in this process:
    # the CLI's checks of a run dir come before anything is built).
    before = (run_dir / "config.json").read_text()
    assert main(train_cmd(run_dir)[3:]) == 2 and "--resume" in capsys.readouterr().err
    assert (run_dir / "config.json").read_text() == before
    # Another tool's config in the same dir is refused even with --resume.
    assert main(train_cmd(run_dir, "--tool", "screwdriver", "--resume")[3:]) == 2
    assert "tool='screwdriver'" in capsys.readouterr().err
    if killed:
        # A bare --resume continues the run with its own settings (none of TINY_FLAGS given).
        resumed = _cli("--run-dir", str(run_dir), "--resume")
        assert resumed.returncode == 0, resumed.stdout + resumed.stderr
        assert "resumed from epoch" in resumed.stdout and "with its replay buffer" in resumed.stdout
        assert "held-out success" in resumed.stdout and "after 200 env steps (" in resumed.stdout
        record = json.loads((run_dir / "config.json").read_text())
        assert record["config"] == saved["config"] and record["started"] == saved["started"]
        [resume] = record["resumes"]
        assert 1 <= resume["from_epoch"] < 10 and resume["versions"]["jax"]
    # (A machine fast enough to finish first leaves an uninterrupted rerun: the same check.)
    assert _metrics(run_dir) == _metrics(reference_run)
    for name, array in _policy_arrays(reference_run).items():
        np.testing.assert_array_equal(_policy_arrays(run_dir)[name], array)
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert all(r["epoch_steps_per_s"] > 0 and r["steps_per_s"] > 0 for r in rows)
    # The run is done: resuming it again trains nothing, so it is refused and nothing changes.
    finished = {f: (run_dir / f).read_bytes() for f in ("final_eval.json", "policy.npz")}
    assert main(["--run-dir", str(run_dir), "--resume"]) == 2
    err = capsys.readouterr().err
    assert "--total-steps=200 is already done" in err
    assert "pass a larger --total-steps" in err and err.count("\n") == 1
    assert {f: (run_dir / f).read_bytes() for f in finished} == finished
    policy = load_policy(run_dir / "policy.npz", tool="normal_wrench", observation_size=15)
    assert policy(np.zeros(15)).shape == (4,)


def test_nonfinite_physics_never_reaches_the_learner(tiny_train):
    config, _, init, epoch = tiny_train
    state = init(jax.random.PRNGKey(3))
    # Epoch 1 fills the buffer past learning_starts, so epoch 2 takes gradient steps.
    state, _ = epoch(state)
    data = state.env_state.pipeline_state
    poisoned = data.qvel.at[0].set(jnp.full((4,), 1e30))
    state = state.replace(
        env_state=state.env_state.replace(pipeline_state=data.replace(qvel=poisoned))
    )
    size_before = int(state.replay.size)
    state, metrics = epoch(state)
    assert float(metrics["nonfinite"]) >= 1  # counted
    # The rolled-back steps' transitions are left out of the buffer, not written as zeros.
    steps = config.num_envs * config.steps_per_epoch
    assert size_before + steps <= config.buffer_capacity  # (no wrap-around in this check)
    assert int(state.replay.size) == size_before + steps - int(metrics["nonfinite"])
    filled = np.asarray(state.replay.rows[: int(state.replay.size)])
    assert not np.any(np.all(filled == 0.0, axis=1))
    assert all(bool(jnp.isfinite(v)) for v in metrics.values())  # losses and Q finite
    for leaf in jax.tree_util.tree_leaves(state.replay):
        assert bool(jnp.all(jnp.isfinite(leaf)))
    for leaf in jax.tree_util.tree_leaves((state.actor_params, state.critic_params)):
        assert bool(jnp.all(jnp.isfinite(leaf)))
    assert bool(jnp.all(jnp.isfinite(state.env_state.obs)))  # the env was reset


def test_corrupt_checkpoint_falls_back_to_the_previous(tiny_train, tmp_path):
    _, _, init, epoch = tiny_train
    manager = CheckpointManager(tmp_path / "checkpoints")
    state = init(jax.random.PRNGKey(5))
    state, _ = epoch(state)
    manager.save(1, state, with_buffer=False)
    good_key = np.asarray(state.key)
    state, _ = epoch(state)
    manager.save(2, state, with_buffer=False)
    for file in (tmp_path / "checkpoints" / "2").rglob("*"):
        if file.is_file():
            file.write_bytes(b"garbage")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        restored, epoch_number, note = manager.restore_latest(init(jax.random.PRNGKey(0)), False)
    assert epoch_number == 1 and "epoch 1" in note and "starts empty" in note
    assert any("failed to load" in str(w.message) for w in caught)
    np.testing.assert_array_equal(np.asarray(restored.key), good_key)
    # The damaged epoch is kept aside, so the resumed run can save epoch 2 again.
    assert "checkpoints_damaged/2" in note and (tmp_path / "checkpoints_damaged" / "2").is_dir()
    manager.save(2, restored, with_buffer=False)
    again, epoch_number, _ = CheckpointManager(tmp_path / "checkpoints").restore_latest(
        init(jax.random.PRNGKey(0)), False
    )
    assert epoch_number == 2
    np.testing.assert_array_equal(np.asarray(again.key), good_key)


def test_a_checkpoint_from_before_the_averaged_actor_still_loads(tiny_train, tmp_path):
    """Such a checkpoint holds the train state's other fields; a default run restores it."""
    import dataclasses
    import typing

    import flax.struct
    import orbax.checkpoint as ocp

    from mjx_toolgym.sac import checkpoint
    from mjx_toolgym.sac.trainer import TrainState

    _, _, init, epoch = tiny_train
    state, _ = epoch(init(jax.random.PRNGKey(6)))
    earlier = [
        f.name for f in dataclasses.fields(TrainState) if f.name not in checkpoint.LATER_FIELDS
    ]
    annotations = {"__annotations__": dict.fromkeys(earlier, typing.Any)}
    before = flax.struct.dataclass(type("TrainState", (), annotations))
    old = before(**{name: getattr(state, name) for name in earlier}).replace(replay=None)
    writer = ocp.CheckpointManager(
        tmp_path / "checkpoints",
        item_names=("state", "replay"),
        options=ocp.CheckpointManagerOptions(create=True, enable_async_checkpointing=False),
    )
    state_item = ocp.args.StandardSave(checkpoint._strip_empty(old))
    writer.save(1, args=ocp.args.Composite(state=state_item))
    writer.wait_until_finished()
    writer.close()
    manager = CheckpointManager(tmp_path / "checkpoints")
    restored, epoch_number, _ = manager.restore_latest(init(jax.random.PRNGKey(0)), False)
    assert epoch_number == 1 and restored.eval_actor_params is None
    leaves = jax.tree_util.tree_leaves
    for a, b in zip(
        leaves(restored.replace(replay=None)), leaves(state.replace(replay=None)), strict=True
    ):
        np.testing.assert_array_equal(a, b)


def test_learner_blow_up_stops_the_cli_and_saves_nothing_of_it(tiny_train, tmp_path, capsys):
    """A temperature of 1e30 makes the first gradient step's critic loss non-finite (the
    tiny run learns from its 20th transition, in epoch 1): the run stops with exit 1 and
    writes neither the bad state nor a policy. The start temperature is an input of `init`
    only, so the epoch is the tiny run's compiled one. That earlier checkpoints survive a
    later blow-up is `tests/test_loop.py`'s divergence test."""
    run_dir = tmp_path / "run"
    code = main(train_cmd(run_dir, "--total-steps", "200", "--init-alpha", "1e30")[3:])
    err = capsys.readouterr().err.strip()
    assert code == 1, err
    assert "training diverged at epoch 1" in err and "non-finite critic_loss" in err, err
    assert "the last good checkpoint is none (left untouched)" in err
    checkpoints = run_dir / "checkpoints"
    assert not checkpoints.exists() or not any(p.name.isdigit() for p in checkpoints.iterdir())
    assert not (run_dir / "policy.npz").exists()
    assert json.loads((run_dir / "config.json").read_text())["config"]["init_alpha"] == 1e30


def test_resume_without_checkpoints_is_a_usage_error(tmp_path, capsys):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "config.json").write_text(
        json.dumps({"config": {**run_config.TrainConfig().__dict__, "hidden": [256, 256]}})
    )
    assert main(["--run-dir", str(run_dir), "--resume"]) == 2
    err = capsys.readouterr().err.strip()
    assert "no checkpoint" in err and "start without --resume" in err
    assert len(err.splitlines()) == 1


def test_memory_check_refuses_with_the_numbers(monkeypatch, capsys, tmp_path):
    from mjx_toolgym.sac import replay

    monkeypatch.setattr(replay, "device_free_bytes", lambda device=None: 10 * 2**20)
    flags = ["--buffer-capacity", "100000", "--run-dir", str(tmp_path / "run")]
    assert main(flags) == 2
    captured = capsys.readouterr()
    assert "replay buffer 100,000 transitions" in captured.out and "env batch" in captured.out
    assert "GiB free" in captured.err and "buffer_capacity=100000" in captured.err
    assert not (tmp_path / "run").exists()


def test_broken_model_file_names_the_file(tmp_path):
    from mjx_toolgym import make_env

    bad = tmp_path / "broken.xml"
    bad.write_text("<mujoco><worldbody><body></mujoco>")
    with pytest.raises(ValueError, match="broken.xml failed to load"):
        make_env("normal_wrench", model_path=str(bad))


CLI_MODULES = ("train", "evaluate", "export", "render", "play", "export_mjcf", "bench")
"""The commands, each `python -m mjx_toolgym.<name>` and its `console_script(name)`."""


def console_script(command: str) -> str:
    """The console script of `python -m mjx_toolgym.<command>` (pyproject's [project.scripts])."""
    return "mjx-toolgym-" + command.replace("_", "-")


@pytest.mark.slow
def test_wheel_installs_and_runs_outside_the_repo(tmp_path):
    # Build from a copy of the sources: an in-place build leaves build/ and *.egg-info in the
    # checkout, whose stale files a later wheel would pick up.
    source = tmp_path / "source"
    shutil.copytree(
        REPO,
        source,
        ignore=shutil.ignore_patterns(
            ".git",
            ".*cache",
            ".ci-venv",
            ".whl",
            "runs",
            "build",
            "dist",
            "*.egg-info",
            "__pycache__",
            "results",
            "notebooks",
            "img",
        ),
    )
    # Of results/, the wheel ships the policies behind the results table only.
    shutil.copytree(REPO / "results" / "paper" / "policies", source / "results/paper/policies")
    wheels = tmp_path / "wheels"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-w",
            str(wheels),
            str(source),
        ],
        check=True,
        capture_output=True,
    )
    (wheel,) = wheels.glob("mjx_toolgym-*.whl")
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    python = venv / "bin" / "python"
    # The fresh venv sees this venv's dependencies through a .pth of plain paths, whose own
    # .pth files (the editable install's finder among them) are not run: so mjx_toolgym can
    # only come from the wheel.
    purelib = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    parent = [p for p in site.getsitepackages() if Path(p).is_dir()]
    (Path(purelib) / "parent_deps.pth").write_text("\n".join(parent) + "\n")
    subprocess.run(
        [str(python), "-m", "pip", "install", "--no-deps", "--force-reinstall", str(wheel)],
        check=True,
        capture_output=True,
    )
    script = (
        "import pathlib, jax, mjx_toolgym\n"
        "from mjx_toolgym.train_args import configs_dir\n"
        "here = pathlib.Path(mjx_toolgym.__file__).resolve()\n"
        f"assert str(here).startswith({str(venv.resolve())!r}), here\n"
        "assert (configs_dir() / 'gpu.toml').is_file()\n"
        "shipped = mjx_toolgym.load_pretrained('screwdriver', anchor=False, seed=2)\n"
        "assert str(mjx_toolgym.policy.pretrained_dir()).startswith("
        f"{str(venv.resolve())!r}), mjx_toolgym.policy.pretrained_dir()\n"
        "assert len(mjx_toolgym.policy.shipped_policies()) == 24\n"
        # Every tool's MJX model loads from the wheel and traces; one is compiled and stepped
        # (op by op, un-jitted, an MJX step takes minutes on a CPU).
        "for tool in mjx_toolgym.TOOLS:\n"
        "    env = mjx_toolgym.make_env(tool)\n"
        "    run = lambda key: env.step(env.reset(key), jax.numpy.zeros(4))\n"
        "    key = jax.random.PRNGKey(0)\n"
        "    if tool == 'normal_wrench':\n"
        "        s = jax.jit(run)(key)\n"
        "        assert bool(jax.numpy.all(jax.numpy.isfinite(s.obs)))\n"
        "    else:\n"
        "        assert jax.eval_shape(run, key).obs.shape == (15,)\n"
        "    c = mjx_toolgym.make_classic_env(tool)\n"
        "    c.reset(seed=0); c.step(c.action_space.sample())\n"
        "print('ok', here)\n"
    )
    done = subprocess.run(
        [str(python), "-c", script], cwd=tmp_path, capture_output=True, text=True, timeout=900
    )
    assert done.returncode == 0 and "ok" in done.stdout, done.stdout + done.stderr
    # The console scripts (`mjx-toolgym-train` is `python -m mjx_toolgym.train`, ...).
    for command in CLI_MODULES:
        script_path = venv / "bin" / console_script(command)
        helped = subprocess.run(
            [str(script_path), "--help"], cwd=tmp_path, capture_output=True, text=True
        )
        # Usage and errors name the command as typed, not `python -m mjx_toolgym.<name>`.
        usage = f"usage: {console_script(command)} "
        assert helped.returncode == 0 and usage in helped.stdout, command + helped.stderr
        refused = subprocess.run(
            [str(script_path), "--no-such-flag"], cwd=tmp_path, capture_output=True, text=True
        )
        assert refused.returncode == 2 and len(refused.stderr.strip().splitlines()) == 1
        assert refused.stderr.startswith(f"{console_script(command)}: error: "), refused.stderr


@pytest.mark.parametrize("command", CLI_MODULES)
def test_usage_and_errors_name_the_command_as_typed(command, monkeypatch, capsys):
    """Through the console script, its name; through `python -m`, the module form."""
    import importlib

    command_main = importlib.import_module(f"mjx_toolgym.{command}").main
    for argv0, shown in [
        (f"/venv/bin/{console_script(command)}", console_script(command)),
        (str(REPO / "mjx_toolgym" / f"{command}.py"), f"python -m mjx_toolgym.{command}"),
    ]:
        monkeypatch.setattr(sys, "argv", [argv0])
        assert command_main(["--no-such-flag"]) == 2
        out, err = capsys.readouterr()
        assert err.startswith(f"{shown}: error: "), err  # export: "RUN_DIR required" first
        assert err.count("\n") == 1 and not out
        with pytest.raises(SystemExit) as exited:
            command_main(["--help"])
        assert exited.value.code == 0
        assert capsys.readouterr().out.startswith(f"usage: {shown} ")


def test_every_command_prints_its_versions_on_stdout(capsys):
    import importlib

    from mjx_toolgym import __version__

    sys.path.insert(0, str(REPO))
    try:
        reproduce_paper = importlib.import_module("train.reproduce_paper")
    finally:
        sys.path.remove(str(REPO))
    mains = [importlib.import_module(f"mjx_toolgym.{name}").main for name in CLI_MODULES]
    for command_main in [*mains, reproduce_paper.main]:
        with pytest.raises(SystemExit) as exited:
            command_main(["--version"])
        assert exited.value.code in (0, None)
        out, err = capsys.readouterr()
        assert out.startswith(f"mjx_toolgym {__version__} (python ") and not err
        assert "mujoco-mjx 3." in out and "jax " in out
