"""What drives the tool in `python -m mjx_toolgym.play`: a policy (an exported file, a shipped
policy, the scripted expert or a baseline) or the keyboard, each as `observation -> action`.

The policies are the ones `python -m mjx_toolgym.render` runs (`render.methods.make_method`),
with the same flags, task and error messages.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from mjx_toolgym._cli import UsageError
from mjx_toolgym.obs import ACTION_SIZE
from mjx_toolgym.play.keys import TELEOP_KEYS
from mjx_toolgym.render.methods import DEFAULT_TOOL, Pretrained, make_method

KEY_STEP = 1.0
"""The action of one key press, as a fraction of a full step (by default 8 mm, or 0.1 rad, of
servo target; the tool covers part of it before the next step takes its target from where
the tool is)."""
KEYBOARD_EPISODE_LENGTH = 3000
"""Control steps of a `--keyboard` episode (60 s) unless `--episode-length` is given."""


class Controller(Protocol):
    """Turns observations into actions; `label` names it in the viewer's overlay."""

    label: str

    def act(self, observation: np.ndarray) -> np.ndarray:
        """The action (4,) in [-1, 1] for `observation` (15,)."""
        ...

    def on_key(self, key: int) -> bool:
        """Takes a key press (a GLFW key code); True if the controller uses that key."""
        ...

    def reset(self) -> None:
        """Forgets what it held: called at the start of every episode."""
        ...


@dataclasses.dataclass
class PolicyController:
    """A stateless policy `obs -> action` (numpy) as a controller; it uses no key."""

    label: str
    policy: Callable[[np.ndarray], np.ndarray]

    def act(self, observation: np.ndarray) -> np.ndarray:
        """The policy's action, float64."""
        return np.asarray(self.policy(observation), np.float64)

    def on_key(self, key: int) -> bool:
        """Uses no key."""
        return False

    def reset(self) -> None:
        """Holds nothing."""


class KeyboardController:
    """Teleoperation: every key press of `keys.TELEOP_KEYS` moves the end-effector one nudge.

    A press adds `step` to its action component; each control step takes what is pending,
    at most a full step (1) per component, and keeps the rest for the next steps, so every
    press moves the tool by the same amount however fast the keys repeat.

    Args:
      step: the action of one press, in (0, 1].
    """

    label = "keyboard"

    def __init__(self, step: float = KEY_STEP):
        self.step = step
        self._pending = np.zeros(ACTION_SIZE)

    def act(self, observation: np.ndarray) -> np.ndarray:
        """The pending nudges, up to one full step per component (0 when no key was pressed)."""
        action = np.clip(self._pending, -1.0, 1.0)
        self._pending = self._pending - action
        return action

    def on_key(self, key: int) -> bool:
        """Adds a press of a teleoperation key; False for any other key."""
        if key not in TELEOP_KEYS:
            return False
        component, sign = TELEOP_KEYS[key]
        self._pending[component] += sign * self.step
        return True

    def reset(self) -> None:
        """Drops the nudges still pending."""
        self._pending = np.zeros(ACTION_SIZE)


@dataclasses.dataclass(frozen=True)
class Setup:
    """A controller with the task it runs on.

    Attributes:
      controller: what drives the tool.
      tool: the task.
      env_overrides: the `TaskConfig` overrides to build the classic env with.
    """

    controller: Controller
    tool: str
    env_overrides: dict[str, Any]


def make_setup(
    *,
    tool: str | None = None,
    policy: str | None = None,
    pretrained: Pretrained | None = None,
    baseline: str | None = None,
    keyboard: bool = False,
    overrides: dict[str, Any] | None = None,
) -> Setup:
    """Builds the controller of the command line's choice (the expert if none is given).

    Args:
      tool: the task (default: the policy's, else `render.methods.DEFAULT_TOOL`).
      policy: an exported policy file.
      pretrained: a shipped policy.
      baseline: `pc`, `pc_prior` or `expert`.
      keyboard: teleoperate from the keyboard.
      overrides: task options (`episode_length`, `noise_scale`) that take precedence.

    Raises:
      UsageError: a missing or wrong policy file, an unknown tool or baseline, a bad task
        option; the message names the flag.
    """
    overrides = dict(overrides or {})
    if keyboard:
        return _keyboard_setup(tool or DEFAULT_TOOL, overrides)
    if policy is None and pretrained is None:
        baseline = baseline or "expert"
    method = make_method(baseline, policy, tool, 0.0, overrides, pretrained=pretrained)
    return Setup(PolicyController(method.label, method.policy), method.tool, method.env_overrides)


def _keyboard_setup(tool: str, overrides: dict[str, Any]) -> Setup:
    """The keyboard's setup: the task with long episodes unless asked otherwise."""
    from mjx_toolgym.tasks import make_task_config, tool_spec

    try:
        tool_spec(tool)
    except ValueError as err:
        raise UsageError(f"--tool: {err}") from err
    env_overrides = {"episode_length": KEYBOARD_EPISODE_LENGTH, **overrides}
    try:
        make_task_config(**env_overrides)
    except ValueError as err:
        raise UsageError(str(err)) from err
    return Setup(KeyboardController(), tool, env_overrides)
