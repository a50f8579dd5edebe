"""What the training tests share: the tiny settings, the CLI command, and runs made once.

`tiny_train` compiles the tiny configuration's `init` and `epoch` once per test run for
every module that steps it; `reference_run` is the one uninterrupted CLI run (a subprocess,
the replay buffer in its checkpoints) that the tests which only read a run's outputs share.
Subprocess runs of the same settings then load the compiled programs from the persistent
cache (conftest) instead of compiling them again.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mjx_toolgym import config as run_config
from mjx_toolgym import runs, training
from mjx_toolgym.sac import parallel

REPO = Path(__file__).resolve().parent.parent

TINY = dict(
    num_envs=4,
    total_steps=4 * 5 * 4,
    steps_per_epoch=5,
    batch_size=16,
    grad_steps_per_env_step=1,
    buffer_capacity=512,
    warmup_steps=20,
    learning_starts=20,
    hidden=(16, 16),
    eval_episodes=4,
    eval_every=2,
    checkpoint_every=1,
    episode_length=10,
)
"""The smallest run that fills the buffer, learns, evaluates and checkpoints."""


def _flags(settings: dict) -> list[str]:
    flags = []
    for name, value in settings.items():
        flags.append("--" + name.replace("_", "-"))
        flags += [str(v) for v in value] if isinstance(value, tuple) else [str(value)]
    return flags


def _library_defaults_of_cli_config() -> dict:
    """`TrainConfig`'s own defaults of the settings the CLI's default config sets and TINY not.

    A CLI run without `--config` starts from `train_args.DEFAULT_CONFIG`; with these flags too it
    trains what `make_train_config(**TINY)` builds, so its programs are `tiny_train`'s.
    """
    import tomllib

    from mjx_toolgym.train_args import DEFAULT_CONFIG, configs_dir

    keys = tomllib.loads((configs_dir() / f"{DEFAULT_CONFIG}.toml").read_text())
    defaults = run_config.TrainConfig()
    return {key: getattr(defaults, key) for key in keys if key not in TINY}


TINY_FLAGS = _flags({**TINY, **_library_defaults_of_cli_config()})
"""`TINY` as `python -m mjx_toolgym.train` flags (over the default config's settings)."""


def train_cmd(run_dir: Path, *extra: str) -> list[str]:
    """The CLI command of a tiny run into `run_dir` (`extra` flags override TINY's)."""
    return [
        sys.executable,
        "-m",
        "mjx_toolgym.train",
        *TINY_FLAGS,
        "--run-dir",
        str(run_dir),
        *extra,
    ]


def subprocess_env() -> dict[str, str]:
    """The environment of a CLI subprocess: the test run's persistent compile cache."""
    env = dict(os.environ)
    env.setdefault(
        "JAX_COMPILATION_CACHE_DIR",
        os.environ.get("MJX_TOOLGYM_JAX_CACHE", str(REPO / ".jax_cache")),
    )
    return env


def run_cli(run_dir: Path, *extra: str, timeout: float = 900) -> subprocess.CompletedProcess:
    """Runs a tiny training run to its end; fails the test with its output if it fails."""
    done = subprocess.run(
        train_cmd(run_dir, *extra),
        env=subprocess_env(),
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    return done


def start_until_first_checkpoint(run_dir: Path, *flags: str, timeout: float = 600):
    """Starts a tiny run; returns its process once its first checkpoint is finished (orbax's
    newest complete step, not a folder still being written), or once it ended or `timeout`
    seconds passed."""
    proc = subprocess.Popen(
        train_cmd(run_dir, *flags),
        env=subprocess_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None:
        if (run_dir / runs.CHECKPOINTS_DIR).is_dir() and runs.latest_checkpoint_epoch(run_dir):
            break
        time.sleep(0.2)
    return proc


@pytest.fixture(scope="session")
def tiny_train():
    """(config, fns, jitted init, jitted epoch) of `TINY`, compiled once per test run.

    They are the CLI's own programs (`training.jit_train_fns`, the epoch donating its
    state), so the CLI runs of these settings load them from the persistent cache.
    """
    config = run_config.make_train_config(**TINY)
    programs = training.jit_train_fns(config, parallel.make_mesh(config.devices))
    return config, programs.fns, programs.init, programs.epoch


@pytest.fixture(scope="session")
def reference_run(tmp_path_factory):
    """One uninterrupted tiny CLI run of 200 env steps with the buffer in its checkpoints."""
    run_dir = tmp_path_factory.mktemp("reference") / "run"
    run_cli(run_dir, "--total-steps", "200", "--checkpoint-buffer")
    return run_dir
