"""Exported policies: one self-describing `.npz` file, run with numpy alone.

This module imports neither jax nor mujoco, so a trained policy runs anywhere numpy does.
The file holds the actor's dense layers, the observation normaliser, and a JSON record of
the format version, tool, anchor flag, observation layout, action scaling, architecture and
package versions. `python -m mjx_toolgym.export RUN_DIR` writes it from a run's checkpoint.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from mjx_toolgym._cli import package_versions, print_error, program_name

PROG = "python -m mjx_toolgym.export"
FORMAT = "mjx_toolgym.policy"
FORMAT_VERSION = 1


class PolicyFileError(ValueError):
    """An exported policy that cannot be used as asked; the message says why."""


def _dense_layers(actor_params: Any) -> list[tuple[np.ndarray, np.ndarray]]:
    """The actor's (kernel, bias) pairs in order, from its Flax param tree."""
    tree = actor_params["params"] if "params" in actor_params else actor_params
    mlp = tree["MLP_0"]
    names = sorted(mlp, key=lambda n: int(n.split("_")[-1]))
    return [
        (np.asarray(mlp[n]["kernel"], np.float32), np.asarray(mlp[n]["bias"], np.float32))
        for n in names
    ]


def export_policy(
    path: str | Path,
    actor_params: Any,
    normalizer: Any,
    config: Any,
    selection: dict[str, Any] | None = None,
    env_steps: int | None = None,
) -> Path:
    """Writes the deterministic policy of a trained actor to `path` (atomically).

    Args:
      path: the `.npz` file to write.
      actor_params: the actor's Flax params.
      normalizer: the observation normaliser state (mean, var).
      config: the run's `TrainConfig`.
      selection: how this actor was chosen among the run's (recorded as
        `metadata["selection"]`), e.g. its held-out success and env steps; None for the
        run's last actor.
      env_steps: the env steps the actor was trained for (`metadata["env_steps"]`), so a
        later export can tell an older actor from this one; None if unknown.

    Returns:
      The path written.
    """
    from mjx_toolgym.obs import ACTION_SIZE, OBS_LAYOUT, OBSERVATION_SIZE
    from mjx_toolgym.tasks import make_task_config, task_overrides

    overrides = task_overrides(config)
    task = make_task_config(**overrides)
    layers = _dense_layers(actor_params)
    metadata = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "tool": config.tool,
        "anchor": bool(config.anchor),
        "observation_size": OBSERVATION_SIZE,
        "action_size": ACTION_SIZE,
        "obs_layout": {k: [s.start, s.stop] for k, s in OBS_LAYOUT.items()},
        "action_scale": {"pos_m": task.action_scale_pos, "yaw_rad": task.action_scale_yaw},
        "architecture": {
            "hidden": list(config.hidden),
            "activation": "relu",
            "output": "tanh(mean) of a tanh-Gaussian; the mean is the first half of the last layer",
        },
        "normalize_obs": bool(config.normalize_obs),
        "task_overrides": overrides,
        "train_config": {
            k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(config).items()
        },
        "selection": selection,
        "env_steps": None if env_steps is None else int(env_steps),
        "versions": package_versions(
            ("mjx_toolgym", "jax", "flax", "mujoco", "mujoco-mjx", "numpy"), python=False
        ),
    }
    arrays = {f"kernel_{i}": k for i, (k, _) in enumerate(layers)}
    arrays.update({f"bias_{i}": b for i, (_, b) in enumerate(layers)})
    arrays["norm_mean"] = np.asarray(normalizer.mean, np.float32)
    arrays["norm_var"] = np.asarray(normalizer.var, np.float32)
    arrays["metadata"] = np.frombuffer(json.dumps(metadata).encode(), np.uint8)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)
    return path


LOG_STD_RANGE = (-5.0, 2.0)
"""The actor's log-std bounds (`sac.networks.LOG_STD_MIN/MAX`, kept here so that a policy
runs without jax; tests/test_export.py checks they agree)."""


class NumpyPolicy:
    """A loaded policy: `policy(obs) -> action`, deterministic, for (15,) or (N, 15) inputs.

    `policy.sample(obs, rng)` draws from the same tanh-Gaussian the policy trained with.

    Attributes:
      tool, anchor, observation_size, action_size, metadata.
    """

    def __init__(self, arrays: dict[str, np.ndarray], metadata: dict[str, Any]):
        self.metadata = metadata
        self.tool = metadata["tool"]
        self.anchor = metadata["anchor"]
        self.observation_size = metadata["observation_size"]
        self.action_size = metadata["action_size"]
        count = len([k for k in arrays if k.startswith("kernel_")])
        self._layers = [(arrays[f"kernel_{i}"], arrays[f"bias_{i}"]) for i in range(count)]
        self._mean = arrays["norm_mean"]
        self._std = np.sqrt(arrays["norm_var"] + 1e-8)
        self._normalize = metadata["normalize_obs"]

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """The mean action, squashed: what the evaluation protocol runs.

        Raises:
          ValueError: `obs`'s last axis is not the policy's `observation_size`.
        """
        return np.tanh(self._outputs(obs)[..., : self.action_size])

    def sample(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """An action drawn from the policy's tanh-Gaussian, as in training; `rng` draws it."""
        mean, log_std = self.distribution(obs)
        return np.tanh(mean + np.exp(log_std) * rng.standard_normal(mean.shape))

    def distribution(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(mean, log_std) of the pre-tanh Gaussian, each (..., action_size)."""
        out = self._outputs(obs)
        size = self.action_size
        low, high = LOG_STD_RANGE
        # The actor's bounded log-std: a tanh rescale into [low, high] (networks.Actor).
        log_std = low + 0.5 * (high - low) * (np.tanh(out[..., size : 2 * size]) + 1.0)
        return out[..., :size], log_std

    def _outputs(self, obs: np.ndarray) -> np.ndarray:
        """The last layer's raw outputs: the mean, then the unbounded log-std."""
        x = np.asarray(obs, np.float32)
        if x.shape[-1] != self.observation_size:
            # The caller's input, not the file, is wrong: a plain ValueError.
            anchor = "with" if self.anchor else "without"
            raise ValueError(
                f"observation has size {x.shape[-1]}; this {self.tool} policy (trained "
                f"{anchor} the anchor) expects {self.observation_size}: build it with "
                "mjx_toolgym.obs.build_observation for the policy's tool and anchor setting"
            )
        if self._normalize:
            x = np.clip((x - self._mean) / self._std, -10.0, 10.0)
        for kernel, bias in self._layers[:-1]:
            x = np.maximum(x @ kernel + bias, 0.0)
        kernel, bias = self._layers[-1]
        return x @ kernel + bias


def load_policy(
    path: str | Path, tool: str | None = None, observation_size: int | None = None
) -> NumpyPolicy:
    """Loads an exported policy, checking it is what the caller expects.

    Args:
      path: the `.npz` file from `export_policy`.
      tool: if given, the tool the policy must be for.
      observation_size: if given, the observation size it must take.

    Raises:
      PolicyFileError: a missing file, a folder (e.g. a training run's), a file that is not
        an `.npz` archive, another format or version, another tool or observation size; the
        message says which and what was expected.
    """
    path = Path(path)
    if path.is_dir():
        # Most often a training run's folder, given where its exported file was meant.
        inside = path / "policy.npz"
        fix = (
            f"pass {inside}"
            if inside.is_file()
            else f"it holds no policy.npz: export one with python -m mjx_toolgym.export {path}"
        )
        raise PolicyFileError(f"{path} is a folder, not a policy file; {fix}")
    if not path.is_file():
        raise PolicyFileError(f"policy file {path} does not exist; give the path of a policy.npz")
    if not zipfile.is_zipfile(path):
        # np.load would read it as a pickle (and refuse) or as a bare .npy array, neither of
        # whose messages says what the file is not.
        raise PolicyFileError(
            f"{path} is not an mjx_toolgym policy file (not an .npz archive); give a "
            "policy.npz written by python -m mjx_toolgym.export RUN_DIR"
        )
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
        metadata = json.loads(arrays.pop("metadata").tobytes().decode())
    except (OSError, ValueError, KeyError) as err:
        raise PolicyFileError(
            f"{path} is not an mjx_toolgym policy file ({err}); export one with "
            "python -m mjx_toolgym.export RUN_DIR"
        ) from err
    if metadata.get("format") != FORMAT:
        raise PolicyFileError(f"{path} has format {metadata.get('format')!r}; expected {FORMAT!r}")
    if metadata.get("format_version") != FORMAT_VERSION:
        raise PolicyFileError(
            f"{path} has format version {metadata.get('format_version')!r}; this mjx_toolgym "
            f"reads version {FORMAT_VERSION}"
        )
    if tool is not None and metadata["tool"] != tool:
        raise PolicyFileError(
            f"{path} is a policy for tool {metadata['tool']!r}; expected {tool!r}"
        )
    if observation_size is not None and metadata["observation_size"] != observation_size:
        raise PolicyFileError(
            f"{path} takes observations of size {metadata['observation_size']}; expected "
            f"{observation_size}"
        )
    return NumpyPolicy(arrays, metadata)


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

    from mjx_toolgym.sac.checkpoint import CheckpointManager, NoCheckpointError
    from mjx_toolgym.sac.trainer import make_train_config, make_train_fns
    from mjx_toolgym.train import CONFIG_FILE_NAME

    run_dir = Path(run_dir)
    out = run_dir / "policy.npz" if out is None else Path(out)
    record_file = run_dir / CONFIG_FILE_NAME
    if run_dir.is_file():
        # Most often the run's policy.npz itself, given where its folder is meant.
        parent = run_dir.parent
        fix = (
            f"pass its folder: python -m mjx_toolgym.export {parent}"
            if (parent / CONFIG_FILE_NAME).is_file()
            else f"give the training run's folder (the one holding {CONFIG_FILE_NAME})"
        )
        raise PolicyFileError(
            f"{run_dir} is a file, not a run folder; export takes a training run's folder: {fix}"
        )
    if not record_file.is_file():
        raise PolicyFileError(f"{run_dir} holds no training run ({CONFIG_FILE_NAME} missing)")
    try:
        config = make_train_config(**json.loads(record_file.read_text())["config"])
    except (OSError, ValueError, KeyError, TypeError) as err:
        kind = f"no {err} entry" if isinstance(err, KeyError) else str(err)
        raise PolicyFileError(
            f"{record_file} is not a training run's record ({kind}); it is written by "
            "python -m mjx_toolgym.train: restore it or train the run again"
        ) from err
    fns = make_train_fns(config)
    template = jax.eval_shape(fns.init, jax.random.PRNGKey(0))
    template = jax.tree_util.tree_map(lambda s: np.zeros(s.shape, s.dtype), template)
    checkpoints = run_dir / "checkpoints"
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
    path = export_policy(out, state.actor_params, state.normalizer, config, env_steps=env_steps)
    if log is not None:
        log(f"exported epoch {epoch} ({env_steps:,} env steps){damaged}")
    return path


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
