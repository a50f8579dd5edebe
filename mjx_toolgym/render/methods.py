"""What a video shows: the policy to run (an exported file, a shipped policy, or a scripted
method) and the classic env it runs in."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from mjx_toolgym._cli import UsageError

METHODS = ("pc", "pc_prior", "expert")
"""The scripted methods of `--baseline`: the two baselines and the anchor-using expert."""
DEFAULT_TOOL = "normal_wrench"
"""The task of a scripted method when `--tool` is not given."""


@dataclasses.dataclass(frozen=True)
class Method:
    """A policy to run, with the env it needs.

    Attributes:
      label: the name shown in captions.
      tool: the task.
      policy: `obs -> action`, numpy.
      env_overrides: the `TaskConfig` overrides to build the env with.
    """

    label: str
    tool: str
    policy: Callable[[np.ndarray], np.ndarray]
    env_overrides: dict[str, Any]


@dataclasses.dataclass(frozen=True)
class Pretrained:
    """A shipped policy (`mjx_toolgym.policy.load_pretrained`'s arguments)."""

    tool: str
    anchor: bool = True
    seed: int = 0


def make_method(
    baseline: str | None,
    policy_path: str | None,
    tool: str | None,
    yaw_bias_deg: float = 0.0,
    overrides: dict[str, Any] | None = None,
    pretrained: Pretrained | None = None,
) -> Method:
    """Builds the policy of `--policy`, `--pretrained` or `--baseline` (default: the expert).

    Args:
      baseline: a scripted method, one of `METHODS`.
      policy_path: an exported policy file.
      tool: the task (default: the policy's, else `DEFAULT_TOOL`).
      yaw_bias_deg: a yaw error for the expert to add, degrees.
      overrides: task options (`episode_length`, `noise_scale`) that take precedence.
      pretrained: a shipped policy.

    Raises:
      UsageError: a missing or wrong policy file, an unknown tool or baseline, a yaw bias
        without the expert, a bad task option.
    """
    from mjx_toolgym.tasks import make_task_config, tool_spec

    overrides = dict(overrides or {})
    if tool is not None:
        try:
            tool_spec(tool)
        except ValueError as err:
            raise UsageError(f"--tool: {err}") from err
    if (policy_path is not None or pretrained is not None) and yaw_bias_deg:
        raise UsageError("--yaw-bias applies to --baseline expert only; drop it")
    if policy_path is not None:
        method = _file_method(policy_path, tool, overrides)
    elif pretrained is not None:
        method = _pretrained_method(pretrained, tool, overrides)
    else:
        baseline, tool = baseline or "expert", tool or DEFAULT_TOOL
        method = _scripted_method(baseline, tool, yaw_bias_deg, overrides)
    try:
        make_task_config(**method.env_overrides)
    except ValueError as err:
        raise UsageError(str(err)) from err
    return method


def _policy_env(policy: Any, overrides: dict[str, Any]) -> dict[str, Any]:
    """The task a loaded policy is judged on, with the command line's settings on top.

    evaluate judges it on `policy_task` (its recorded contact, moving grasp, ...), so its
    videos and galleries show the episodes evaluate's numbers describe; a file without
    `task_overrides` still gets its training config's episode length and noise scale.
    """
    from mjx_toolgym.policy import policy_task

    trained = policy.metadata.get("train_config", {})
    env_overrides = {k: trained[k] for k in ("episode_length", "noise_scale") if k in trained}
    env_overrides.update(policy_task(policy, {}))
    env_overrides.update(overrides, anchor=policy.anchor)
    return env_overrides


def _file_method(policy_path: str, tool: str | None, overrides: dict[str, Any]) -> Method:
    """The method of `--policy FILE`."""
    from mjx_toolgym.policy import PolicyFileError, load_policy

    try:
        policy = load_policy(policy_path, tool=tool)
    except PolicyFileError as err:
        raise UsageError(f"--policy: {err}") from err
    # A run's export is always policy.npz: its folder names it better.
    file = Path(policy_path)
    label = f"policy {file.parent.name if file.stem == 'policy' else file.stem}"
    return Method(label, policy.tool, policy, _policy_env(policy, overrides))


def pretrained_file(choice: Pretrained) -> Path:
    """The shipped file of `choice`, checked to exist.

    Raises:
      UsageError: an unknown tool or seed, or no such file shipped; the message names the
        flags and the files that are shipped.
    """
    from mjx_toolgym.policy import pretrained_path

    try:
        path = pretrained_path(choice.tool, choice.anchor, choice.seed)
    except (ValueError, FileNotFoundError) as err:
        raise UsageError(f"--pretrained: {err}") from err
    if not path.is_file():
        shipped = sorted(p.stem for p in path.parent.glob(f"{choice.tool}_*.npz"))
        listed = f"shipped for {choice.tool}: {', '.join(shipped) or 'none'}"
        if not choice.anchor:
            raise UsageError(
                f"--no-anchor: no policy trained without the anchor is shipped for "
                f"{choice.tool} ({path} is missing); drop --no-anchor ({listed})"
            )
        raise UsageError(
            f"--pretrained {choice.tool}: the shipped policy {path} is missing; reinstall "
            f"mjx_toolgym or clone the repository ({listed})"
        )
    return path


def _pretrained_method(choice: Pretrained, tool: str | None, overrides: dict[str, Any]) -> Method:
    """The method of `--pretrained TOOL`."""
    from mjx_toolgym.policy import PolicyFileError, load_pretrained

    if tool is not None and tool != choice.tool:
        raise UsageError(
            f"--tool={tool!r} with --pretrained {choice.tool}: the shipped policy's task is "
            f"{choice.tool}; drop --tool"
        )
    pretrained_file(choice)
    try:
        policy = load_pretrained(choice.tool, anchor=choice.anchor, seed=choice.seed)
    except PolicyFileError as err:
        raise UsageError(f"--pretrained: {err}") from err
    kind = "anchor" if choice.anchor else "no anchor"
    label = f"pretrained, {kind}, seed {choice.seed}"
    return Method(label, policy.tool, policy, _policy_env(policy, overrides))


def _scripted_method(
    baseline: str, tool: str, yaw_bias_deg: float, overrides: dict[str, Any]
) -> Method:
    """The method of `--baseline NAME` (the expert when no method flag is given)."""
    if baseline not in METHODS:
        raise UsageError(f"--baseline={baseline!r}: choose one of {', '.join(METHODS)}")
    if yaw_bias_deg and baseline != "expert":
        raise UsageError("--yaw-bias applies to --baseline expert only; drop it")
    label = f"expert, {yaw_bias_deg:g} deg yaw bias" if yaw_bias_deg else _label(baseline)
    policy = _scripted(baseline, tool, yaw_bias_deg, overrides)
    return Method(label, tool, policy, overrides)


def _label(name: str) -> str:
    """A scripted method's caption name (the baselines' own labels where available)."""
    if name == "expert":
        return name
    try:
        from mjx_toolgym.baselines import BASELINE_LABELS
    except ImportError:
        return name
    return BASELINE_LABELS.get(name, name)


def _scripted(name: str, tool: str, yaw_bias_deg: float, overrides: dict[str, Any]):
    """The scripted policy `name` of `tool`."""
    task_overrides = {k: v for k, v in overrides.items() if k != "anchor"}
    try:
        if name == "expert":
            from mjx_toolgym.expert import expert_policy

            return expert_policy(tool, math.radians(yaw_bias_deg), **task_overrides)
        try:
            from mjx_toolgym.baselines import make_baseline
        except ImportError as err:
            raise UsageError(
                f"--baseline={name}: mjx_toolgym.baselines is not available ({err}); "
                "use --baseline expert or --policy"
            ) from err
        return make_baseline(name, tool, **task_overrides)
    except ValueError as err:
        raise UsageError(str(err)) from err


def make_env(method: Method):
    """The classic env `method` runs in."""
    from mjx_toolgym.classic import make_classic_env

    return make_classic_env(method.tool, **method.env_overrides)


def add_pretrained_flags(parser: Any) -> None:
    """Adds `--pretrained-seed` and `--no-anchor`, which pick a shipped policy for
    `--pretrained` (the flags `render` and `play` share; `make_method` reads them)."""
    from mjx_toolgym.policy import PRETRAINED_SEEDS

    parser.add_argument(
        "--pretrained-seed",
        type=int,
        choices=PRETRAINED_SEEDS,
        metavar="N",
        help=f"--pretrained: the training seed, one of {', '.join(map(str, PRETRAINED_SEEDS))} (0)",
    )
    parser.add_argument(
        "--no-anchor",
        action="store_true",
        help="--pretrained: the policy trained without the anchor (where one is shipped)",
    )
