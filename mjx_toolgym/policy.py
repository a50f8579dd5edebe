"""The numpy policy file: export, load, the task a policy belongs to, and shipped policies.

This module imports neither jax nor mujoco, so a trained policy runs anywhere numpy does.
The file (`.npz`) holds the actor's dense layers, the normaliser of its inputs, and a JSON
record of the format version, tool, anchor flag, observation layout, input encoding
(`features`: the policy maps each observation through `obs.network_inputs` before its
normaliser; a file without it is "raw"), the options of its run that shaped the actor
(`eval_actor_tau`: 0 for the trained actor itself, else the rate of the moving average it
is; `lr_schedule` and `lr_final_fraction`; `matmul_dtype`, the dtype of the JAX actor's
matmul operands; a file without them is `OPTIONS_BEFORE_RECORD`), action scaling,
architecture, the task it was trained on and package versions.

The file's arrays are float32 and `NumpyPolicy` computes in float32 whatever the run's
`matmul_dtype`: a policy trained with bfloat16 matmuls acts here at full precision, within
bfloat16's rounding of the actor that was evaluated in training.

The policies behind the results table ship with the package: `load_pretrained(tool)` loads
one by name (`results/paper/policies/` in a source checkout, `mjx_toolgym/pretrained/` in
an installed wheel).
"""

from __future__ import annotations

import dataclasses
import io
import json
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mjx_toolgym._cli import atomic_write, package_versions
from mjx_toolgym.obs import ACTION_SIZE, FEATURES, OBSERVATION_SIZE, network_inputs

FORMAT = "mjx_toolgym.policy"
FORMAT_VERSION = 1
POLICY_FILE = "policy.npz"
"""A training run's exported final policy, in its run folder."""
BEST_POLICY_FILE = "policy_best.npz"
"""Beside a grid seed's `POLICY_FILE`: its actor at the held-out evaluation with the highest
success so far (held-out instances are disjoint from the protocol's)."""
OPTIONS_BEFORE_RECORD = {
    "eval_actor_tau": 0.0,
    "lr_schedule": "constant",
    "lr_final_fraction": 0.1,
    "matmul_dtype": "float32",
}
"""The recorded run options of a policy file that does not record them: it was written
before they existed, so its run had their defaults (the trained actor, constant learning
rates, float32 matmuls; tests/test_export.py checks these are `TrainConfig`'s defaults)."""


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
      normalizer: the normaliser state (mean, var) of the actor's inputs (`config.features`).
      config: the run's `TrainConfig`.
      selection: how this actor was chosen among the run's (recorded as
        `metadata["selection"]`), e.g. its held-out success and env steps; None for the
        run's last actor.
      env_steps: the env steps the actor was trained for (`metadata["env_steps"]`), so a
        later export can tell an older actor from this one; None if unknown.

    Returns:
      The path written.

    Raises:
      ValueError: the normaliser's size is not the input size of `config.features`.
    """
    from mjx_toolgym import feedback
    from mjx_toolgym.tasks import make_task_config, task_overrides

    overrides = task_overrides(config)
    task = make_task_config(**overrides)
    layers = _dense_layers(actor_params)
    observation_size = feedback.observation_size(task)
    input_size = FEATURES[config.features] + observation_size - OBSERVATION_SIZE
    if np.shape(normalizer.mean) != (input_size,):
        raise ValueError(
            f"normalizer has size {np.shape(normalizer.mean)}; features={config.features!r} "
            f"gives the actor {input_size} inputs"
        )
    metadata = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "tool": config.tool,
        "anchor": bool(config.anchor),
        "observation_size": observation_size,
        "action_size": ACTION_SIZE,
        "obs_layout": {k: [s.start, s.stop] for k, s in feedback.observation_layout(task).items()},
        "features": config.features,
        "input_size": input_size,
        **{name: getattr(config, name) for name in OPTIONS_BEFORE_RECORD},
        "action_scale": {"pos_m": task.action_scale_pos, "yaw_rad": task.action_scale_yaw},
        "architecture": {
            "hidden": list(config.hidden),
            "activation": "relu",
            "output": "tanh(mean) of a tanh-Gaussian; the mean is the first half of the last layer",
            "dtype": "float32",
        },
        "normalize_obs": bool(config.normalize_obs),
        "task_overrides": overrides,
        "train_config": _train_record(config),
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
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, buffer.getvalue())
    return path


RECORDED_WHERE_ON = ("wrist_ft", "prev_action", "pose_history", "asymmetric_critic")
"""The run settings that a policy file's `train_config` holds only where they are on (the
contact feedback's and the asymmetric critic's); a reader takes a missing one as off."""


def _train_record(config: Any) -> dict[str, Any]:
    """The run's settings as `metadata["train_config"]` records them (JSON lists for tuples)."""
    record = {
        k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(config).items()
    }
    for name in RECORDED_WHERE_ON:
        if not record.get(name, True):
            del record[name]
    return record


LOG_STD_RANGE = (-5.0, 2.0)
"""The actor's log-std bounds (`sac.networks.LOG_STD_MIN/MAX`, kept here so that a policy
runs without jax; tests/test_export.py checks they agree)."""


class NumpyPolicy:
    """A loaded policy: `policy(obs) -> action`, deterministic, for (n,) or (N, n) inputs.

    `n` is its `observation_size`: 15, plus the contact feedback its task records
    (`feedback.observation_size`), which the env of that task (`policy_task`) appends.

    `policy.sample(obs, rng)` draws from the same tanh-Gaussian the policy trained with.
    Each observation goes through `obs.network_inputs` of the policy's `features`, then the
    normaliser and the layers.

    Attributes:
      tool, anchor, observation_size, action_size, features, eval_actor_tau, lr_schedule,
      lr_final_fraction, matmul_dtype (the training actor's; this one computes in float32),
      metadata.
    """

    def __init__(self, arrays: dict[str, np.ndarray], metadata: dict[str, Any]):
        self.metadata = metadata
        self.tool = metadata["tool"]
        self.anchor = metadata["anchor"]
        self.observation_size = metadata["observation_size"]
        self.action_size = metadata["action_size"]
        self.features = metadata.get("features", "raw")
        before = OPTIONS_BEFORE_RECORD
        self.eval_actor_tau = metadata.get("eval_actor_tau", before["eval_actor_tau"])
        self.lr_schedule = metadata.get("lr_schedule", before["lr_schedule"])
        self.lr_final_fraction = metadata.get("lr_final_fraction", before["lr_final_fraction"])
        self.matmul_dtype = metadata.get("matmul_dtype", before["matmul_dtype"])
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
                f"{anchor} the anchor) expects {self.observation_size}: take it from an env "
                "of the policy's task (mjx_toolgym.policy.policy_task: its tool, anchor and "
                "contact feedback)"
            )
        x = network_inputs(np, x, self.features)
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
        inside = path / POLICY_FILE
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
    if metadata.get("features", "raw") not in FEATURES:
        raise PolicyFileError(
            f"{path} encodes its inputs as features={metadata['features']!r}; this "
            f"mjx_toolgym knows {', '.join(FEATURES)}"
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


def policy_task(policy: NumpyPolicy, overrides: Mapping[str, Any]) -> dict[str, Any]:
    """The task a policy is judged on: the one it was trained on (its file records it).

    Args:
      policy: a loaded policy (`load_policy`).
      overrides: task overrides that take precedence (evaluate's `--moving-grasp` and such).

    Returns:
      `TaskConfig` overrides, without `anchor` (the policy's own anchor flag decides it).
    """
    from mjx_toolgym.tasks import CONTACT_BEFORE_OPTION

    recorded = dict(policy.metadata.get("task_overrides", {}))
    recorded.pop("anchor", None)
    recorded.setdefault("contact", CONTACT_BEFORE_OPTION)
    return {**recorded, **overrides}


def task_observation_size(policy: NumpyPolicy) -> int:
    """The observation size of the task a policy was trained on (`policy_task`): 15 plus
    the contact feedback its file records (`feedback.observation_size`).

    Raises:
      PolicyFileError: the file records a task this mjx_toolgym refuses; the message
        names the option.
    """
    from mjx_toolgym.feedback import observation_size
    from mjx_toolgym.tasks import make_task_config

    try:
        task = make_task_config(**policy_task(policy, {}))
    except ValueError as err:
        raise PolicyFileError(
            f"the policy's recorded task is not a valid task ({err}); export it again with "
            "python -m mjx_toolgym.export RUN_DIR"
        ) from err
    return observation_size(task)


_PACKAGE_DIR = Path(__file__).resolve().parent
PRETRAINED_SEEDS = (0, 1, 2)
"""The seeds of the shipped policies: the fixed-grasp grid's three per tool and method."""


def pretrained_dir() -> Path:
    """The folder of the shipped policies (the installed one first, then the source tree's).

    Raises:
      FileNotFoundError: neither folder exists; the message says how to get them.
    """
    for candidate in (
        _PACKAGE_DIR / "pretrained",
        _PACKAGE_DIR.parent / "results" / "paper" / "policies",
    ):
        if candidate.is_dir() and any(candidate.glob("*.npz")):
            return candidate
    raise FileNotFoundError(
        f"mjx_toolgym's shipped policies are missing: looked in {_PACKAGE_DIR / 'pretrained'} "
        f"and {_PACKAGE_DIR.parent / 'results' / 'paper' / 'policies'}; reinstall the package "
        "(pip install mjx_toolgym) or clone the repository"
    )


def pretrained_path(tool: str, anchor: bool = True, seed: int = 0) -> Path:
    """The file of the shipped policy of `tool`, `anchor` and `seed`.

    Raises:
      ValueError: an unknown tool or a seed without a shipped policy; the message lists the
        valid ones.
    """
    from mjx_toolgym.tasks import TOOLS

    if tool not in TOOLS:
        raise ValueError(f"tool={tool!r} has no shipped policy; choose one of: {', '.join(TOOLS)}")
    if isinstance(seed, bool) or seed not in PRETRAINED_SEEDS:
        raise ValueError(
            f"seed={seed!r} has no shipped policy; choose one of: "
            f"{', '.join(map(str, PRETRAINED_SEEDS))}"
        )
    method = "anchor" if anchor else "noanchor"
    return pretrained_dir() / f"{tool}_{method}_seed{seed}.npz"


def load_pretrained(tool: str, anchor: bool = True, seed: int = 0) -> NumpyPolicy:
    """The shipped policy that the results table (docs/RESULTS.md) was computed from.

    Args:
      tool: one of `mjx_toolgym.TOOLS`.
      anchor: the anchor method's policy (True) or the "SAC without anchor" one.
      seed: the training seed, one of `PRETRAINED_SEEDS`.

    Raises:
      ValueError: an unknown tool or seed.
      PolicyFileError: the file is missing or damaged.
    """
    path = pretrained_path(tool, anchor, seed)
    if not path.is_file():
        method = "with" if anchor else "without"
        raise PolicyFileError(
            f"no shipped policy for {tool} {method} the anchor, seed {seed} ({path} is "
            f"missing): the package ships {len(shipped_policies())} policies "
            "(mjx_toolgym.policy.shipped_policies() names them); train "
            f"this one with python train/reproduce_paper.py --preset paper --tools {tool} "
            f"--anchor {method}"
        )
    return load_policy(path, tool=tool)


def shipped_policies() -> list[str]:
    """The shipped policy files' names without `.npz` (`{tool}_{anchor|noanchor}_seed{N}`)."""
    try:
        folder = pretrained_dir()
    except FileNotFoundError:
        return []
    return sorted(p.stem for p in folder.glob("*.npz"))
