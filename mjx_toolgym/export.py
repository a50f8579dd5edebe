"""`python -m mjx_toolgym.export RUN_DIR`: writes a run's policy file from its newest checkpoint.

The file format and its loader are `mjx_toolgym.policy`'s; this command restores the run's
newest loadable checkpoint and exports its actor.
"""

from __future__ import annotations

import functools
import json
import sys
from pathlib import Path
from typing import Any

from mjx_toolgym import runs
from mjx_toolgym._cli import print_error, program_name
from mjx_toolgym.policy import POLICY_FILE, PolicyFileError, export_policy, load_policy

PROG = "python -m mjx_toolgym.export"


def export_run(run_dir: str | Path, out: str | Path | None = None, log: Any = print) -> Path:
    """Exports the policy of the newest loadable checkpoint in `run_dir`.

    Args:
      run_dir: a training run's folder (its `config.json` and `checkpoints/`).
      out: the file to write; default `run_dir/policy.npz`.
      log: receives a line saying which checkpoint was exported (None: silent).

    Returns:
      The path written.

    Raises:
      PolicyFileError: a file as `run_dir`, no run, an unreadable `config.json`, no loadable
        checkpoint, or an `out` that holds an actor trained for more env steps than the
        checkpoint (the newest checkpoint was damaged): that file is kept, and the message
        says how to write the older actor elsewhere.
    """
    import jax
    import numpy as np

    from mjx_toolgym.config import make_train_config
    from mjx_toolgym.sac.checkpoint import CheckpointManager, NoCheckpointError
    from mjx_toolgym.sac.update import eval_actor

    run_dir = Path(run_dir)
    out = run_dir / POLICY_FILE if out is None else Path(out)
    record_file = run_dir / runs.CONFIG_FILE
    if run_dir.is_file():
        # Most often the run's policy.npz itself, given where its folder is meant.
        parent = run_dir.parent
        fix = (
            f"pass its folder: python -m mjx_toolgym.export {parent}"
            if (parent / runs.CONFIG_FILE).is_file()
            else f"give the training run's folder (the one holding {runs.CONFIG_FILE})"
        )
        raise PolicyFileError(
            f"{run_dir} is a file, not a run folder; export takes a training run's folder: {fix}"
        )
    if not record_file.is_file():
        raise PolicyFileError(f"{run_dir} holds no training run ({runs.CONFIG_FILE} missing)")
    try:
        config = make_train_config(**json.loads(record_file.read_text())["config"])
    except (OSError, ValueError, KeyError, TypeError) as err:
        kind = f"no {err} entry" if isinstance(err, KeyError) else str(err)
        raise PolicyFileError(
            f"{record_file} is not a training run's record ({kind}); it is written by "
            "python -m mjx_toolgym.train: restore it or train the run again"
        ) from err
    template = jax.tree_util.tree_map(lambda s: np.zeros(s.shape, s.dtype), _state_shape(config))
    checkpoints = runs.checkpoints_dir(run_dir)
    not_yet = (
        "the run has not finished an epoch yet; export it once it has (a run stopped before "
        "its first checkpoint has nothing to export or resume: train it again)"
    )
    # Export writes nothing but the policy file: not even an empty checkpoints folder.
    manager = CheckpointManager.open_existing(checkpoints)
    if manager is None:
        raise PolicyFileError(f"no checkpoint in {checkpoints.absolute()}: {not_yet}")
    try:
        state, epoch, _ = manager.restore_latest(template, False)
    except NoCheckpointError as err:
        raise PolicyFileError(f"{err}: {not_yet}") from err
    except ValueError as err:
        raise PolicyFileError(f"{err}: nothing to export from {run_dir}") from err
    env_steps = int(state.env_steps)
    damaged = f"; {manager.set_aside_note}" if manager.set_aside_note else ""
    _check_not_newer(out, env_steps, f"epoch {epoch}, {env_steps:,} env steps{damaged}")
    path = export_policy(out, eval_actor(state), state.normalizer, config, env_steps=env_steps)
    if log is not None:
        log(f"exported epoch {epoch} ({env_steps:,} env steps){damaged}")
    return path


@functools.lru_cache(maxsize=4)
def _state_shape(config: Any) -> Any:
    """The train state's shapes and dtypes under `config`, which orbax restores into.

    Memoised: tracing the envs' reset takes seconds, and a process that exports several runs
    of one setting (a grid's seeds, the tests) needs it once.
    """
    import jax

    from mjx_toolgym.training import make_train_fns

    return jax.eval_shape(make_train_fns(config).init, jax.random.PRNGKey(0))


def _check_not_newer(out: Path, env_steps: int, checkpoint: str) -> None:
    """Refuses to replace a policy file that holds an actor trained for longer (or unknown)."""
    if not out.is_file():
        return
    try:
        recorded = load_policy(out).metadata.get("env_steps")
    except PolicyFileError:
        return  # not a policy (or a damaged one): nothing of value to keep
    if recorded is None:
        # Written before export recorded env_steps, or by export_policy without them: the
        # checkpoint's actor may be the older one, so the file is not ours to replace.
        raise PolicyFileError(
            f"{out} holds an actor whose training length is not recorded, so export cannot "
            f"tell whether the newest loadable checkpoint ({checkpoint}) is newer; it is "
            "kept. Move it aside, or write the checkpoint's actor elsewhere with --out PATH"
        )
    if recorded > env_steps:
        raise PolicyFileError(
            f"{out} holds an actor trained for {recorded:,} env steps, more than the newest "
            f"loadable checkpoint ({checkpoint}); it is kept. Write the checkpoint's actor "
            "elsewhere with --out PATH"
        )


def build_parser():
    """The CLI's argument parser (errors are one line, exit 2)."""
    from mjx_toolgym._cli import one_line_parser

    parser = one_line_parser(
        prog=program_name(PROG),
        description="Export the policy of a training run's newest loadable checkpoint to a "
        "numpy-only policy.npz (run by python -m mjx_toolgym.evaluate).",
    )
    parser.add_argument("run_dir", metavar="RUN_DIR", help="the training run's folder")
    parser.add_argument("--out", help="the file to write (default RUN_DIR/policy.npz)")
    return parser


def main(argv: list[str] | None = None) -> int:
    """`python -m mjx_toolgym.export RUN_DIR [--out PATH]`; returns the exit code."""
    from mjx_toolgym._cli import UsageError, check_out_file

    argv = sys.argv[1:] if argv is None else argv
    try:
        args = build_parser().parse_args(argv)
        if args.out is not None:
            check_out_file("--out", args.out)
        print(f"wrote {export_run(args.run_dir, args.out)}")
    except (UsageError, PolicyFileError, ValueError) as err:
        print_error(PROG, err)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
