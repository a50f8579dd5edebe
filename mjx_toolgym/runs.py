"""The run folder: its file names, its record (config.json), its checkpoints, resume checks.

A training run's folder holds `config.json` (the settings, package versions and device, and
a list of resumes), `metrics.jsonl` and TensorBoard events, `checkpoints/` (orbax),
`final_eval.json` and the exported `policy.npz`. Everything that reads or writes those
names goes through this module.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mjx_toolgym._cli import UsageError, atomic_write, package_versions
from mjx_toolgym.config import TrainConfig
from mjx_toolgym.policy import POLICY_FILE
from mjx_toolgym.tasks import CONTACT_BEFORE_OPTION

if TYPE_CHECKING:  # orbax loads with the checkpoint module, only when a run needs it
    from mjx_toolgym.sac.checkpoint import CheckpointManager

CONFIG_FILE = "config.json"
"""The run's record: `{"config": ..., "versions": ..., "device": ..., "resumes": [...]}`."""
CHECKPOINTS_DIR = "checkpoints"
FINAL_EVAL_FILE = "final_eval.json"
__all__ = ["POLICY_FILE"]  # re-exported: a run folder's policy file is named here too


def default_run_dir(config: TrainConfig) -> Path:
    """runs/<tool>_<anchor|noanchor>_s<seed>."""
    return (
        Path("runs") / f"{config.tool}_{'anchor' if config.anchor else 'noanchor'}_s{config.seed}"
    )


def saved_settings(run_dir: Path) -> dict[str, Any] | None:
    """The settings of the run saved in `run_dir`, as `make_train_config` keywords.

    A setting the record lacks was added after the run was written, so the run had its
    default (`contact`: `CONTACT_BEFORE_OPTION`); a key this version does not know is
    dropped.

    Returns:
      The settings, or None if `run_dir` holds no readable run record.
    """
    saved_file = run_dir / CONFIG_FILE
    if not saved_file.is_file():
        return None
    try:
        saved = read_saved_config(saved_file, "")
    except UsageError:
        return None  # a damaged record: check_run_dir names it
    if not isinstance(saved, dict):
        return None
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    return {k: v for k, v in _filled_record(saved).items() if k in known}


def _filled_record(saved: dict[str, Any]) -> dict[str, Any]:
    """A saved run's record with the settings added after it was written at their value then."""
    return {**config_record(TrainConfig()), "contact": CONTACT_BEFORE_OPTION, **saved}


RUN_PACKAGES = (
    "mjx_toolgym",
    "jax",
    "jaxlib",
    "mujoco",
    "mujoco-mjx",
    "flax",
    "optax",
    "orbax-checkpoint",
    "brax",
    "numpy",
)
"""The packages whose versions a run records."""


def config_record(config: TrainConfig) -> dict[str, Any]:
    return {
        k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(config).items()
    }


def read_saved_config(saved_file: Path, fix: str) -> dict[str, Any]:
    """The `config` record of a saved run's config file.

    Raises:
      UsageError: the file is not JSON or has no `config`; the message ends with `fix`.
    """
    try:
        return json.loads(saved_file.read_text())["config"]
    except (json.JSONDecodeError, KeyError, TypeError) as err:
        raise UsageError(f"{saved_file} is corrupt ({err}); {fix}") from err


def check_run_dir(run_dir: Path, config: TrainConfig, resume: bool) -> None:
    """Refuses a run dir holding another run (without --resume) or a different config."""
    saved_file = run_dir / CONFIG_FILE
    if not saved_file.is_file():
        if resume:
            raise UsageError(
                f"--resume: {run_dir} holds no run ({CONFIG_FILE} missing); drop --resume "
                "to start a new run there"
            )
        if run_dir.exists() and any(run_dir.iterdir()):
            raise UsageError(
                f"--run-dir={str(run_dir)!r} exists and is not empty; choose a new --run-dir"
            )
        return
    saved = read_saved_config(saved_file, "choose a new --run-dir")
    if not resume:
        held = f"already holds a run (tool={saved.get('tool')!r}, seed={saved.get('seed')!r})"
        if latest_checkpoint_epoch(run_dir) is None:
            raise UsageError(
                f"--run-dir={str(run_dir)!r} {held} with no checkpoint yet; if it stopped "
                f"before its first checkpoint there is nothing to resume: move or delete "
                f"{run_dir} to start afresh there, or choose another --run-dir"
            )
        raise UsageError(
            f"--run-dir={str(run_dir)!r} {held}; pass --resume to continue it or choose "
            "another --run-dir"
        )
    changed = first_changed_setting(saved, config)
    if changed is not None:
        key, value, before = changed
        raise UsageError(
            f"--resume: {key}={value!r} differs from the saved run's {before!r} in "
            f"{run_dir}; use the saved value or a new --run-dir"
        )


def checkpoints_dir(run_dir: Path) -> Path:
    """Where the run in `run_dir` keeps its checkpoints."""
    return (run_dir / CHECKPOINTS_DIR).absolute()


def latest_checkpoint_epoch(run_dir: Path) -> int | None:
    """The newest checkpointed epoch of the run in `run_dir` (None: none), creating nothing."""
    from mjx_toolgym.sac.checkpoint import CheckpointManager

    manager = CheckpointManager.open_existing(checkpoints_dir(run_dir))
    return manager.latest_epoch() if manager is not None else None


RESUMABLE_SETTINGS = frozenset(
    {
        "total_steps",
        "eval_every",
        "checkpoint_every",
        "checkpoint_buffer",
        "time_limit_s",
        "stop_at_success",
        "xla_deterministic",
        "cuda_graphs",
        "devices",
        "learner",
    }
)
"""Settings a run may change when it is resumed or extended (train longer, checkpoint more
often); every other setting defines the run and must match."""


def first_changed_setting(saved: dict[str, Any], config: TrainConfig) -> tuple | None:
    """The first defining setting of `config` that differs from a saved run's record.

    A setting the record lacks was added after the run was written, so the run had its
    default; `contact` alone is read as `CONTACT_BEFORE_OPTION`, the contact of every run
    before the option existed.

    Returns:
      (name, value in `config`, value the run had), or None if the run matches.
    """
    record = _filled_record(saved)
    for key, value in config_record(config).items():
        if key not in RESUMABLE_SETTINGS and record.get(key) != value:
            return key, value, record.get(key)
    return None


def check_resumable(run_dir: Path, config: TrainConfig) -> CheckpointManager:
    """Refuses a `--resume` with no checkpoint to start from or no epoch left to train.

    Returns:
      The run's `CheckpointManager`, opened once here for the resume to restore from.

    Raises:
      UsageError: the run stopped before its first checkpoint, or its newest checkpoint has
        reached `config.num_epochs` (a resume would train nothing yet rewrite the run's
        final files); the message says what to do instead.
    """
    from mjx_toolgym.sac.checkpoint import CheckpointManager

    manager = CheckpointManager.open_existing(checkpoints_dir(run_dir))
    latest = manager.latest_epoch() if manager is not None else None
    if latest is None:
        raise UsageError(
            f"--resume: no checkpoint in {run_dir / CHECKPOINTS_DIR}; if the run stopped before "
            f"its first one there is nothing to resume: move or delete {run_dir} and start "
            "without --resume to train afresh there, or choose another --run-dir"
        )
    if latest >= config.num_epochs:
        done = latest * config.num_envs * config.steps_per_epoch
        raise UsageError(
            f"--resume: --total-steps={config.total_steps:,} is already done in {run_dir} "
            f"(checkpoint of epoch {latest} of {config.num_epochs}, {done:,} env steps); pass "
            "a larger --total-steps to train it on"
        )
    return manager


def restore_run(
    manager: CheckpointManager, state: Any, config: TrainConfig, shardings: Any
) -> tuple[Any, int, str]:
    """A resumed run's state from its newest loadable checkpoint, placed on `shardings`.

    Args:
      manager: the run's `CheckpointManager` (`check_resumable`'s).
      state: a train state of the run's shapes (its fresh `init`) to restore into.
      config: the run's settings (`checkpoint_buffer`: whether the buffer is restored).
      shardings: the train state's shardings on the run's mesh.

    Returns:
      The state, its epoch, and a line saying what was restored.

    Raises:
      UsageError: no checkpoint could be loaded; the message says what to do instead.
    """
    import jax

    from mjx_toolgym.sac import checkpoint

    try:
        state, start_epoch, note = manager.restore_latest(state, config.checkpoint_buffer)
    except checkpoint.NoCheckpointError as err:
        raise UsageError(f"--resume: {err}; start without --resume") from err
    except ValueError as err:
        raise UsageError(f"--resume: {err}; start a new --run-dir") from err
    return jax.device_put(state, shardings), start_epoch, note


def record_resume(run_dir: Path, config: TrainConfig, from_epoch: int, device: str) -> None:
    """Brings the run's config file up to the resumed run's settings.

    Only `RESUMABLE_SETTINGS` can differ (check_run_dir refused the rest), but they are what
    `export` and a later `--resume` read: a run extended with a larger `--total-steps` must
    not keep the old one. Each resume is listed under `resumes` with its package versions.
    """
    saved_file = run_dir / CONFIG_FILE
    record = json.loads(saved_file.read_text())  # read by check_run_dir already
    record["config"] = config_record(config)
    record.setdefault("resumes", []).append(
        {
            "at": datetime.datetime.now().isoformat(timespec="seconds"),
            "from_epoch": from_epoch,
            "versions": package_versions(RUN_PACKAGES),
            "device": device,
        }
    )
    atomic_write(saved_file, json.dumps(record, indent=2))


def write_new_record(run_dir: Path, config: TrainConfig, config_file: str | None, device: str):
    """Creates `run_dir` and writes a new run's `config.json` (atomically)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    record = {
        "config": config_record(config),
        "config_file": config_file,
        "versions": package_versions(RUN_PACKAGES),
        "device": device,
        "started": datetime.datetime.now().isoformat(timespec="seconds"),
    }
    atomic_write(run_dir / CONFIG_FILE, json.dumps(record, indent=2))


def write_final_eval(run_dir: Path, summary: dict[str, Any]) -> None:
    """Writes the run's final held-out evaluation (`final_eval.json`, atomically)."""
    atomic_write(run_dir / FINAL_EVAL_FILE, json.dumps(summary, indent=2))
