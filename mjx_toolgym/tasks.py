"""The four ToolGym tasks: one `ToolSpec` row per tool and the task configuration.

Everything a task needs beyond its MJCF (noise ranges, success tolerances, the head's
symmetry, the approach direction) lives here, in one place, and is documented with its reason
in docs/TASKS.md. This module imports neither jax nor mujoco.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

from mjx_toolgym.randomize import Randomization, resolve

TOOLS = ("normal_wrench", "pipe_wrench", "ratchet_wrench", "screwdriver")
"""Names of the four tasks, in the paper's order."""

HEX_PERIOD = math.pi / 3
SLOT_PERIOD = math.pi
YAW_NOISE = math.pi / 16


@dataclasses.dataclass(frozen=True)
class ToolSpec:
    """Everything about one tool that is not physics.

    Attributes:
      name: the tool's name, one of `TOOLS`.
      model_file: the MJCF file in `models/`.
      screw: "hex" (M10 hex head) or "slot" (slotted cheese head).
      symmetry_period: yaw period of the screw head in radians (60 deg hex, 180 deg slot).
      approach: "side" (slide on horizontally along the tool's +x) or "top" (come down).
      noise_box: (x_min, y_min, x_max, y_max) of the fake tooltip centre in the tool frame,
        metres: the region enclosed by the tooltip's working surfaces.
      yaw_noise: half-width of the uniform yaw noise, radians.
      success_pos_tol: largest true-tooltip position error counted as engaged, metres.
      success_yaw_tol: largest yaw error (modulo the symmetry) counted as engaged, radians.
      pre_pose_distance: how far behind the target the approach starts, metres (expert,
        PC+Prior): along -x of the tool for "side", above for "top".
      max_penetration: deepest tool-into-head penetration the tests accept, metres.
    """

    name: str
    model_file: str
    screw: str
    symmetry_period: float
    approach: str
    noise_box: tuple[float, float, float, float]
    yaw_noise: float
    success_pos_tol: float
    success_yaw_tol: float
    pre_pose_distance: float
    max_penetration: float


TOOL_SPECS: Mapping[str, ToolSpec] = {
    "normal_wrench": ToolSpec(
        name="normal_wrench",
        model_file="normal_wrench.xml",
        screw="hex",
        symmetry_period=HEX_PERIOD,
        approach="side",
        noise_box=(-0.0092, -0.0085, 0.0108, 0.0085),
        yaw_noise=YAW_NOISE,
        success_pos_tol=0.003,
        success_yaw_tol=math.radians(5.0),
        pre_pose_distance=0.03,
        max_penetration=0.001,
    ),
    "pipe_wrench": ToolSpec(
        name="pipe_wrench",
        model_file="pipe_wrench.xml",
        screw="hex",
        symmetry_period=HEX_PERIOD,
        approach="side",
        noise_box=(-0.0092, -0.00875, 0.0208, 0.01125),
        yaw_noise=YAW_NOISE,
        success_pos_tol=0.004,
        success_yaw_tol=math.radians(10.0),
        pre_pose_distance=0.04,
        max_penetration=0.001,
    ),
    "ratchet_wrench": ToolSpec(
        name="ratchet_wrench",
        model_file="ratchet_wrench.xml",
        screw="hex",
        symmetry_period=HEX_PERIOD,
        approach="top",
        noise_box=(-0.0085, -0.0085, 0.0085, 0.0085),
        yaw_noise=YAW_NOISE,
        success_pos_tol=0.002,
        success_yaw_tol=math.radians(5.0),
        pre_pose_distance=0.02,
        max_penetration=0.001,
    ),
    "screwdriver": ToolSpec(
        name="screwdriver",
        model_file="screwdriver.xml",
        screw="slot",
        symmetry_period=SLOT_PERIOD,
        approach="top",
        noise_box=(-0.003, -0.00075, 0.003, 0.00075),
        yaw_noise=YAW_NOISE,
        success_pos_tol=0.0015,
        success_yaw_tol=math.radians(8.0),
        pre_pose_distance=0.015,
        max_penetration=0.001,
    ),
}


@dataclasses.dataclass(frozen=True)
class TaskConfig:
    """Settings shared by the MJX and the classic env; `make_env(tool, **overrides)` sets them.

    Attributes:
      anchor: keep the true end-effector pose in the observation; False zeroes it (the
        paper's "DRL w/o Anchor").
      noise_scale: multiplies the tool's noise ranges (1 = the paper's; 0 = no noise).
      episode_length: control steps before truncation.
      substeps: physics steps per control step (4 ms each).
      action_scale_pos: end-effector translation per unit action and control step, metres.
      action_scale_yaw: end-effector yaw per unit action and control step, radians.
      screw_xy_range: the screw's x and y are uniform in [-r, r], metres.
      screw_z_range: (low, high) of the screw head's height, metres.
      screw_yaw_periods: the screw's yaw is uniform over this many symmetry periods, centred on
        0 (1 covers every physically distinct pose).
      start_xy_range: the tooltip starts with x and y uniform in [-r, r], metres.
      start_z_range: (low, high) of the tooltip's start height, metres.
      start_yaw_range: the end-effector's start yaw is uniform in [-r, r], radians.
      success_terminates: end the episode (termination, no bootstrap) once engaged.
      grasp_pos_range: the moving grasp (past the paper): at every reset the tool shifts in
        the end-effector's x-y plane by up to this much (uniform in [-r, r] per axis),
        metres; 0 = the paper's fixed grasp.
      grasp_yaw_range: the moving grasp's yaw: the tool turns about its tooltip by up to
        this much relative to the end-effector (uniform in [-r, r]), radians.
      contact: the tool-screw contact's softness, a key of `CONTACT_SOLIMP`: "soft" (the
        default: MJX resolves the same contacts as classic MuJoCo) or "stiff" (the MJCF's
        own); docs/DESIGN.md says why.
      iterations: constraint solver iterations (None keeps the MJCF's).
      ls_iterations: solver line-search iterations (None keeps the MJCF's).
      randomize: the physics randomisation (past the paper; `randomize.Randomization`):
        `make_task_config` takes a preset name ("none", the default, or "default", the set
        docs/TASKS.md documents), a mapping of ranges or an instance.
      wrist_ft: append the wrist force/torque reading to the observation (`feedback`:
        MuJoCo's force and torque sensors at the tool mount, scaled to O(1)).
      prev_action: append the previous action to the observation (zeros after a reset).
      pose_history: append the end-effector's (x, y, z, yaw) at the last this many
        observations, newest first (the reset pose at a reset); 0 appends none.
    """

    anchor: bool = True
    noise_scale: float = 1.0
    episode_length: int = 80
    substeps: int = 5
    action_scale_pos: float = 0.008
    action_scale_yaw: float = 0.1
    screw_xy_range: float = 0.04
    screw_z_range: tuple[float, float] = (0.0, 0.015)
    screw_yaw_periods: float = 1.0
    start_xy_range: float = 0.05
    start_z_range: tuple[float, float] = (0.035, 0.06)
    start_yaw_range: float = math.pi / 6
    success_terminates: bool = True
    grasp_pos_range: float = 0.0
    grasp_yaw_range: float = 0.0
    contact: str = "soft"
    iterations: int | None = None
    ls_iterations: int | None = None
    randomize: Randomization = Randomization()
    wrist_ft: bool = False
    prev_action: bool = False
    pose_history: int = 0


# Bounds on the end-effector's commanded pose (x, y, z, yaw): keep the tool near the workspace.
CTRL_LOW = (-0.3, -0.3, -0.1, -math.pi)
CTRL_HIGH = (0.3, 0.3, 0.3, math.pi)


CONTACT_SOLIMP = {"soft": (0.8, 0.9), "stiff": (0.99, 0.999)}
"""Every geom's solimp (dmin, dmax) per contact setting; width, midpoint, power and solref
stay the MJCF's. "stiff" is the MJCF's own. "soft" lets a resting jaw sink about 8 um instead
of 0.3 um, above the 1 um floor under which MJX 3.17's convex collision drops contact points,
so MJX and classic MuJoCo resolve the same contacts (docs/diagnostics/contact_softness.py:
100/100 outcomes agree on the normal wrench instead of 80; deepest contact 0.62 mm)."""

CONTACT_BEFORE_OPTION = "stiff"
"""The contact of a policy file that records none: it was trained before the option existed."""


FEEDBACK_OPTIONS = ("wrist_ft", "prev_action", "pose_history")
"""The task options of the contact feedback (`mjx_toolgym.feedback`), `TrainConfig` fields too."""
MAX_POSE_HISTORY = 16
"""The most past poses `pose_history` may observe (64 numbers beside the 15)."""


MOVING_GRASP = {"grasp_pos_range": 0.003, "grasp_yaw_range": math.radians(3.0)}
"""The moving-grasp setting of the experiments (docs/RESULTS.md): 3 mm and 3 degrees."""


def moving_grasp(config: TaskConfig) -> bool:
    """Whether `config` perturbs the grasp at every reset."""
    return config.grasp_pos_range > 0 or config.grasp_yaw_range > 0


def task_overrides(train_config: Any) -> dict[str, Any]:
    """The `TaskConfig` overrides a training run (a `TrainConfig`) trains and is judged on.

    The export records them, so evaluation rebuilds the same task for a policy.
    """
    overrides = {
        "anchor": bool(train_config.anchor),
        "episode_length": int(train_config.episode_length),
        "noise_scale": float(train_config.noise_scale),
        "contact": str(getattr(train_config, "contact", TaskConfig.contact)),
    }
    if getattr(train_config, "moving_grasp", False):
        overrides.update(MOVING_GRASP)
    if getattr(train_config, "randomize", False):
        overrides["randomize"] = "default"
    # Only where on: a run with them off records (and builds) the task it names without them.
    for name in FEEDBACK_OPTIONS:
        value = getattr(train_config, name, False)
        if value:
            overrides[name] = value
    return overrides


def tool_spec(tool: str) -> ToolSpec:
    """Returns the `ToolSpec` of `tool`.

    Raises:
      ValueError: `tool` is not one of `TOOLS`; the message lists the valid names.
    """
    if tool not in TOOL_SPECS:
        raise ValueError(f"tool={tool!r} is not a ToolGym task; choose one of: {', '.join(TOOLS)}")
    return TOOL_SPECS[tool]


def check_reach(config: TaskConfig, tooltip_offset: Any) -> None:
    """Refuses sampling ranges that would need the end-effector past its servo's bounds.

    `next_ctrl` clips every commanded pose to `CTRL_LOW`..`CTRL_HIGH`, so a start pose past
    them makes the first zero action a jump, and a screw past them cannot be reached. Both
    envs call this once they know the tool's tooltip offset (the end-effector sits that far
    from the tooltip, in any direction the yaw gives it, plus the moving grasp's shift).

    Raises:
      ValueError: naming the range, its value and the largest this tool allows.
    """
    offset = [float(v) for v in tooltip_offset]
    arm = math.hypot(offset[0], offset[1]) + math.sqrt(2.0) * config.grasp_pos_range
    reach_xy = CTRL_HIGH[0] - arm
    for name in ("screw_xy_range", "start_xy_range"):
        value = getattr(config, name)
        if value > reach_xy + 1e-12:
            raise ValueError(
                f"{name}={value!r} is out of reach: the end-effector sits up to {arm:.3f} m "
                f"from this tool's tooltip and its servo stops at +-{CTRL_HIGH[0]} m in x and "
                f"y, so this tool allows at most {reach_xy:.3f}; lower {name}"
            )
    # The tooltip is `offset[2]` below (negative) the end-effector whatever the yaw.
    z_low, z_high = CTRL_LOW[2] + offset[2], CTRL_HIGH[2] + offset[2]
    for name in ("screw_z_range", "start_z_range"):
        low, high = getattr(config, name)
        if low < z_low - 1e-12 or high > z_high + 1e-12:
            raise ValueError(
                f"{name}={(low, high)!r} is out of reach: with this tool the end-effector's "
                f"servo range in z ({CTRL_LOW[2]}, {CTRL_HIGH[2]}) puts the tooltip within "
                f"({z_low:.3f}, {z_high:.3f}); keep {name} inside it"
            )


def _check_range(name: str, value: Any, low: float, high: float | None = None) -> None:
    if high is None:
        ok = value > low
        want = f"> {low}"
    else:
        ok = low <= value <= high
        want = f"in [{low}, {high}]"
    if not ok:
        raise ValueError(f"{name}={value!r} is out of range: it must be {want}")


def _check_interval(name: str, value: Any) -> None:
    if not (isinstance(value, (tuple, list)) and len(value) == 2 and value[0] <= value[1]):
        raise ValueError(f"{name}={value!r} must be a (low, high) pair with low <= high")


def make_task_config(**overrides: Any) -> TaskConfig:
    """Builds a validated `TaskConfig` from keyword overrides of its defaults.

    Raises:
      ValueError: an unknown field or an out-of-range value; the message names the field,
        the value and what is allowed.
    """
    fields = {f.name for f in dataclasses.fields(TaskConfig)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(
            f"unknown task option {unknown[0]!r}; valid options: {', '.join(sorted(fields))}"
        )
    if "screw_z_range" in overrides or "start_z_range" in overrides:
        overrides = {
            k: tuple(v) if k.endswith("_range") and isinstance(v, list) else v
            for k, v in overrides.items()
        }
    if "randomize" in overrides:
        overrides = {**overrides, "randomize": resolve(overrides["randomize"])}
    config = TaskConfig(**overrides)
    if not isinstance(config.episode_length, int) or isinstance(config.episode_length, bool):
        raise ValueError(f"episode_length={config.episode_length!r} must be an integer")
    if not isinstance(config.substeps, int) or isinstance(config.substeps, bool):
        raise ValueError(f"substeps={config.substeps!r} must be an integer")
    _check_range("episode_length", config.episode_length, 0)
    _check_range("substeps", config.substeps, 0)
    _check_range("noise_scale", config.noise_scale, 0.0, 10.0)
    _check_range("action_scale_pos", config.action_scale_pos, 0.0)
    _check_range("action_scale_yaw", config.action_scale_yaw, 0.0)
    _check_range("screw_xy_range", config.screw_xy_range, 0.0, 0.2)
    _check_range("start_xy_range", config.start_xy_range, 0.0, 0.2)
    _check_range("start_yaw_range", config.start_yaw_range, 0.0, math.pi)
    _check_range("screw_yaw_periods", config.screw_yaw_periods, 0.0, 12.0)
    _check_range("grasp_pos_range", config.grasp_pos_range, 0.0, 0.02)
    _check_range("grasp_yaw_range", config.grasp_yaw_range, 0.0, math.radians(20.0))
    _check_interval("screw_z_range", config.screw_z_range)
    _check_interval("start_z_range", config.start_z_range)
    if config.start_z_range[0] < config.screw_z_range[1] + 0.02:
        raise ValueError(
            f"start_z_range={config.start_z_range!r} starts less than 2 cm above the highest "
            f"screw (screw_z_range={config.screw_z_range!r}): the tool could start inside "
            "the head; raise start_z_range"
        )
    if config.contact not in CONTACT_SOLIMP:
        raise ValueError(
            f"contact={config.contact!r} is not a contact setting; choose one of: "
            f"{', '.join(CONTACT_SOLIMP)}"
        )
    for name in ("iterations", "ls_iterations"):
        value = getattr(config, name)
        if value is not None:
            _check_range(name, value, 0)
    _check_feedback(config)
    return config


def _check_feedback(config: TaskConfig) -> None:
    """The contact feedback's options: two switches and a count of past poses."""
    for name in ("wrist_ft", "prev_action"):
        value = getattr(config, name)
        if not isinstance(value, bool):
            raise ValueError(
                f"{name}={value!r} must be True or False; pass {name}=True to turn it on"
            )
    history = config.pose_history
    if not isinstance(history, int) or isinstance(history, bool):
        raise ValueError(
            f"pose_history={history!r} must be an integer: the number of past end-effector "
            f"poses observed, 0 to {MAX_POSE_HISTORY} (0: none)"
        )
    if not 0 <= history <= MAX_POSE_HISTORY:
        raise ValueError(
            f"pose_history={history!r} is out of range: it must be in [0, {MAX_POSE_HISTORY}] "
            "(the number of past end-effector poses observed; 0: none)"
        )
