"""A scripted expert per tool: proof that each task is solvable, reused by tests and baselines.

The expert ignores the noisy tooltip: it computes the true tooltip from the anchor (the true
end-effector pose) and the tool's known offset, then engages along the tool's approach
direction. With `use_anchor=False` the same controller steers the *observed* tooltip instead;
that is the PC+Prior baseline (`mjx_toolgym.baselines`).

The controller is stateless (a function of the observation only), so it runs batched, under
`jit`, in MJX and in classic MuJoCo alike. It picks a waypoint in the goal frame (the screw's
frame, turned to the yaw nearest the tool's under the head's symmetry):
  - side approach (open-end and pipe wrench): transit to a point `d` behind the head and 2 cm
    above it, descend there once aligned, then slide forward onto the head;
  - top approach (socket, screwdriver): hover `d` above the head, descend once aligned.
and moves toward it with a proportional step.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from mjx_toolgym import obs as obs_lib
from mjx_toolgym.tasks import TaskConfig, ToolSpec, make_task_config, tool_spec

TRANSIT_HEIGHT = 0.02
"""Height of the side-approach transit above the head's centre, metres."""


def _namespace(x: Any):
    if isinstance(x, np.ndarray):
        return np
    import jax.numpy as jnp

    return jnp


def _yaw_of(xp: Any, pose: Any) -> Any:
    return xp.arctan2(pose[..., 4], pose[..., 3])


def engage_action(
    xp: Any,
    tip_pos: Any,
    tip_yaw: Any,
    screw_pos: Any,
    screw_yaw: Any,
    spec: ToolSpec,
    config: TaskConfig,
    yaw_bias: float = 0.0,
) -> Any:
    """The engaging action (..., 4) that brings a tooltip at (tip_pos, tip_yaw) onto the screw.

    Args:
      xp: numpy or jax.numpy.
      tip_pos, tip_yaw: the tooltip pose the controller believes in.
      screw_pos, screw_yaw: the target.
      spec: the tool.
      config: the task config (action scales).
      yaw_bias: a deliberate yaw error added to the goal, radians (tests).
    """
    period = spec.symmetry_period
    goal_yaw = tip_yaw - obs_lib.wrap_angle(xp, tip_yaw - screw_yaw, period) + yaw_bias
    yaw_err = obs_lib.wrap_angle(xp, goal_yaw - tip_yaw)
    rel = obs_lib.rotate_z(xp, -goal_yaw, tip_pos - screw_pos)
    a, b, c = rel[..., 0], rel[..., 1], rel[..., 2]
    d = spec.pre_pose_distance
    zero = xp.zeros_like(a)
    if spec.approach == "side":
        lateral_ok = (xp.abs(b) < 0.001) & (xp.abs(yaw_err) < math.radians(1.5))
        on_line = lateral_ok & (xp.abs(c) < 0.001) & (a <= 0.002)
        in_column = lateral_ok & (a < -(d - 0.005))
        way_a = xp.where(on_line, zero, zero - d)
        way_c = xp.where(on_line | in_column, zero, zero + TRANSIT_HEIGHT)
    else:
        # Looser once descending, so small contact drift does not send the tool back up.
        tol = xp.where(c < 0.8 * d, 0.0008, 0.0004)
        aligned = (xp.abs(a) < tol) & (xp.abs(b) < tol) & (xp.abs(yaw_err) < math.radians(1.0))
        way_a = zero
        way_c = xp.where(aligned, zero, zero + d)
    waypoint_rel = xp.stack([way_a, zero, way_c], axis=-1)
    waypoint = screw_pos + obs_lib.rotate_z(xp, goal_yaw, waypoint_rel)
    move = (waypoint - tip_pos) / config.action_scale_pos
    # Scale the whole step down together so the tool moves along the line to the waypoint.
    largest = xp.max(xp.abs(move), axis=-1, keepdims=True)
    move = move / xp.maximum(largest, 1.0)
    turn = xp.clip(yaw_err / config.action_scale_yaw, -1.0, 1.0)
    return xp.concatenate([move, turn[..., None]], axis=-1)


def make_expert(
    spec: ToolSpec,
    config: TaskConfig,
    tooltip_offset: np.ndarray,
    use_anchor: bool = True,
    yaw_bias: float = 0.0,
) -> Callable[[Any], Any]:
    """The expert (or, with `use_anchor=False`, the PC+Prior controller) as `obs -> action`."""
    offset = np.asarray(tooltip_offset, np.float32)
    tip_part = obs_lib.OBS_LAYOUT["tooltip_pose"]
    ee_part = obs_lib.OBS_LAYOUT["ee_pose"]
    screw_part = obs_lib.OBS_LAYOUT["screw_pose"]

    def policy(observation: Any) -> Any:
        xp = _namespace(observation)
        if use_anchor:
            ee_pose = observation[..., ee_part]
            qpos = xp.concatenate([ee_pose[..., 0:3], _yaw_of(xp, ee_pose)[..., None]], -1)
            tip_pos, tip_yaw = obs_lib.tooltip_pose(xp, qpos, xp.asarray(offset))
        else:
            tip_pose = observation[..., tip_part]
            tip_pos, tip_yaw = tip_pose[..., 0:3], _yaw_of(xp, tip_pose)
        screw_pose = observation[..., screw_part]
        return engage_action(
            xp,
            tip_pos,
            tip_yaw,
            screw_pose[..., 0:3],
            _yaw_of(xp, screw_pose),
            spec,
            config,
            yaw_bias,
        )

    return policy


def expert_policy(tool: str, yaw_bias: float = 0.0, **overrides: Any) -> Callable[[Any], Any]:
    """The scripted expert of `tool`: a function `obs -> action` for numpy or jax arrays.

    It needs the anchor: build the env with `anchor=True` (the default).

    Args:
      tool: one of `TOOLS`.
      yaw_bias: a deliberate yaw error in the goal, radians (0 for the real expert).
      **overrides: the env's `TaskConfig` fields (the action scales matter).
    """
    from mjx_toolgym.assets import load_model, tooltip_offset

    spec = tool_spec(tool)
    config = make_task_config(**overrides)
    return make_expert(spec, config, tooltip_offset(load_model(tool)), True, yaw_bias)
