"""Observation, noise, reward and success, written once over an array namespace.

Every function takes `xp` (`numpy` or `jax.numpy`) as its first argument, so the MJX env and
the classic MuJoCo env call the same code and cannot drift. Poses are (x, y, z, yaw) in the
world frame; the observation encodes each as (x, y, z, cos yaw, sin yaw).
"""

from __future__ import annotations

import math
from typing import Any

from mjx_toolgym.tasks import CTRL_HIGH, CTRL_LOW, TaskConfig, ToolSpec

POSE_SIZE = 5
OBS_LAYOUT = {
    "ee_pose": slice(0, 5),
    "tooltip_pose": slice(5, 10),
    "screw_pose": slice(10, 15),
}
"""Slice of the observation that holds each part."""
OBSERVATION_SIZE = 15
ACTION_SIZE = 4
NUM_EPISODE_UNIFORMS = 11
"""Uniform draws that fix one episode: screw pose (4), start pose (4), noise (3)."""
NUM_GRASP_UNIFORMS = 3
"""Further uniform draws of the moving grasp (x, y, yaw), taken only when it is on."""
FEATURES = {"raw": OBSERVATION_SIZE, "relative": OBSERVATION_SIZE + 2 * POSE_SIZE}
"""The networks' input encodings (`TrainConfig.features`) and the input size of each."""


def wrap_angle(xp: Any, angle: Any, period: float = 2 * math.pi) -> Any:
    """Wraps `angle` into [-period/2, period/2)."""
    return xp.mod(angle + period / 2, period) - period / 2


def yaw_error(xp: Any, yaw: Any, target_yaw: Any, period: float) -> Any:
    """Absolute yaw error modulo the head's symmetry period, in [0, period/2]."""
    return xp.abs(wrap_angle(xp, yaw - target_yaw, period))


def rotate_z(xp: Any, yaw: Any, vec: Any) -> Any:
    """Rotates the 3-vectors `vec` (..., 3) about z by `yaw` (...)."""
    c, s = xp.cos(yaw), xp.sin(yaw)
    x, y = vec[..., 0], vec[..., 1]
    z = xp.zeros_like(c * x) + vec[..., 2]  # broadcast when only one side is batched
    return xp.stack([c * x - s * y, s * x + c * y, z], axis=-1)


def relative_pose(xp: Any, frame: Any, pose: Any) -> Any:
    """`pose` seen from `frame`, both encoded poses (..., 5): (x, y, z, cos yaw, sin yaw).

    The position difference is rotated by minus the frame's yaw into the frame; the relative
    yaw's cos and sin come from the angle-difference identities on the two (cos, sin) pairs.
    """
    dx, dy, dz = (pose[..., i] - frame[..., i] for i in range(3))
    fc, fs, pc, ps = frame[..., 3], frame[..., 4], pose[..., 3], pose[..., 4]
    return xp.stack(
        [fc * dx + fs * dy, fc * dy - fs * dx, dz, pc * fc + ps * fs, ps * fc - pc * fs], axis=-1
    )


def network_inputs(xp: Any, obs: Any, features: str) -> Any:
    """What the networks see of the observations `obs` (..., n) under encoding `features`.

    "raw" is the observation itself (the same array). "relative" appends to it the screw's
    pose relative to the observed end-effector pose, in that pose's frame, and the screw's
    pose relative to the observed (noisy) tooltip, in its frame (`relative_pose`): 10 more
    inputs, after the contact feedback where the observation has it (25 without).
    Without the anchor the observed end-effector pose is zeros, and so are the first
    block's entries that depend on its yaw.

    Raises:
      ValueError: `features` is not one of `FEATURES`.
    """
    if features == "raw":
        return obs
    if features != "relative":
        raise ValueError(f"features={features!r}: choose one of {', '.join(FEATURES)}")
    screw = obs[..., OBS_LAYOUT["screw_pose"]]
    return xp.concatenate(
        [
            obs,
            relative_pose(xp, obs[..., OBS_LAYOUT["ee_pose"]], screw),
            relative_pose(xp, obs[..., OBS_LAYOUT["tooltip_pose"]], screw),
        ],
        axis=-1,
    )


def tooltip_pose(xp: Any, qpos: Any, tooltip_offset: Any, grasp: Any = None) -> tuple[Any, Any]:
    """True tooltip (position, yaw) from the end-effector joints and the tool's offset.

    The end-effector body sits at the origin with slides x, y, z and a yaw hinge, so its pose
    is qpos[0:4]; the tool is rigid, its tooltip `tooltip_offset` away in the ee frame.

    Args:
      xp: numpy or jax.numpy.
      qpos: the joints (..., 4).
      tooltip_offset: the nominal tooltip position in the ee frame (3,).
      grasp: the moving grasp's (dx, dy, dyaw) (..., 3): the tool origin (its tooltip) shifted
        by (dx, dy) in the ee frame and turned by dyaw about it; None for the fixed grasp.
    """
    ee_pos, ee_yaw = qpos[..., 0:3], qpos[..., 3]
    if grasp is None:
        return ee_pos + rotate_z(xp, ee_yaw, tooltip_offset), ee_yaw
    shift = xp.concatenate([grasp[..., 0:2], xp.zeros_like(grasp[..., :1])], axis=-1)
    return ee_pos + rotate_z(xp, ee_yaw, tooltip_offset + shift), ee_yaw + grasp[..., 2]


def pose_vector(xp: Any, pos: Any, yaw: Any) -> Any:
    """Encodes a pose as (x, y, z, cos yaw, sin yaw)."""
    return xp.concatenate([pos, xp.stack([xp.cos(yaw), xp.sin(yaw)], axis=-1)], axis=-1)


def noisy_tooltip(xp: Any, tip_pos: Any, tip_yaw: Any, noise: Any) -> tuple[Any, Any]:
    """The observed tooltip: the fake centre (noise[0:2] in the tool frame), yaw + noise[2]."""
    offset = xp.concatenate([noise[..., 0:2], xp.zeros_like(noise[..., :1])], axis=-1)
    return tip_pos + rotate_z(xp, tip_yaw, offset), tip_yaw + noise[..., 2]


def build_observation(
    xp: Any,
    qpos: Any,
    tooltip_offset: Any,
    noise: Any,
    screw_pos: Any,
    screw_yaw: Any,
    anchor: bool,
    grasp: Any = None,
    pose_noise: Any = None,
    feedback: Any = None,
) -> Any:
    """The policy's observation: [ee pose (anchor), noisy tooltip pose, screw pose].

    The noisy tooltip is drawn around the true one, so under a moving grasp (`grasp`) it
    carries the grasp's offset while the anchor does not. `pose_noise` (..., 8), the
    randomisation's per-observation noise (`randomize.pose_noise`), is added to the
    observed end-effector's (x, y, z, yaw) and then the screw's; the tooltip is observed
    from the true pose, with its own noise only. `feedback` (..., k), the contact
    feedback's part (`feedback.observation`), follows them.
    """
    ee_pos, ee_yaw = qpos[..., 0:3], qpos[..., 3]
    if pose_noise is not None:
        ee_pos, ee_yaw = ee_pos + pose_noise[..., 0:3], ee_yaw + pose_noise[..., 3]
        screw_pos = screw_pos + pose_noise[..., 4:7]
        screw_yaw = screw_yaw + pose_noise[..., 7]
    ee_pose = pose_vector(xp, ee_pos, ee_yaw)
    if not anchor:
        ee_pose = xp.zeros_like(ee_pose)
    tip_pos, tip_yaw = tooltip_pose(xp, qpos, tooltip_offset, grasp)
    obs_pos, obs_yaw = noisy_tooltip(xp, tip_pos, tip_yaw, noise)
    parts = [ee_pose, pose_vector(xp, obs_pos, obs_yaw), pose_vector(xp, screw_pos, screw_yaw)]
    if feedback is not None:
        parts.append(feedback)
    return xp.concatenate(parts, axis=-1)


def task_errors(
    xp: Any,
    qpos: Any,
    tooltip_offset: Any,
    screw_pos: Any,
    screw_yaw: Any,
    spec: ToolSpec,
    grasp: Any = None,
) -> tuple[Any, Any]:
    """(position error in metres, yaw error in radians) of the true tooltip."""
    tip_pos, tip_yaw = tooltip_pose(xp, qpos, tooltip_offset, grasp)
    pos_err = xp.sqrt(xp.sum((tip_pos - screw_pos) ** 2, axis=-1))
    return pos_err, yaw_error(xp, tip_yaw, screw_yaw, spec.symmetry_period)


def reward(xp: Any, pos_err: Any, yaw_err: Any) -> Any:
    """The paper's dense reward, -5 |n_r - n_s| - 4 |o_r - o_s|, on the true tooltip."""
    return -5.0 * pos_err - 4.0 * yaw_err


def is_success(xp: Any, pos_err: Any, yaw_err: Any, spec: ToolSpec) -> Any:
    """True where the true tooltip is engaged on the screw within the tool's tolerances."""
    return (pos_err <= spec.success_pos_tol) & (yaw_err <= spec.success_yaw_tol)


def _lerp(low: float, high: float, u: Any) -> Any:
    return low + (high - low) * u


def episode_from_uniforms(
    xp: Any, u: Any, spec: ToolSpec, config: TaskConfig, tooltip_offset: Any
) -> dict[str, Any]:
    """Maps `NUM_EPISODE_UNIFORMS` uniform draws in [0, 1) to one episode's parameters.

    Returns a dict with `screw_pos` (3,), `screw_yaw` (), `qpos` (4,) (the end-effector's
    start) and `noise` (3,) = (eta_x, eta_y, eta_theta) of the observed tooltip.
    """
    r = config.screw_xy_range
    screw_pos = xp.stack(
        [_lerp(-r, r, u[0]), _lerp(-r, r, u[1]), _lerp(*config.screw_z_range, u[2])]
    )
    yaw_half = 0.5 * config.screw_yaw_periods * spec.symmetry_period
    screw_yaw = _lerp(-yaw_half, yaw_half, u[3])
    s = config.start_xy_range
    start_tip = xp.stack(
        [_lerp(-s, s, u[4]), _lerp(-s, s, u[5]), _lerp(*config.start_z_range, u[6])]
    )
    start_yaw = _lerp(-config.start_yaw_range, config.start_yaw_range, u[7])
    ee_pos = start_tip - rotate_z(xp, start_yaw, tooltip_offset)
    qpos = xp.concatenate([ee_pos, xp.stack([start_yaw])])
    x_min, y_min, x_max, y_max = spec.noise_box
    k = config.noise_scale
    noise = xp.stack(
        [
            k * _lerp(x_min, x_max, u[8]),
            k * _lerp(y_min, y_max, u[9]),
            k * _lerp(-spec.yaw_noise, spec.yaw_noise, u[10]),
        ]
    )
    return {"screw_pos": screw_pos, "screw_yaw": screw_yaw, "qpos": qpos, "noise": noise}


def grasp_from_uniforms(xp: Any, u: Any, config: TaskConfig) -> Any:
    """Maps `NUM_GRASP_UNIFORMS` uniforms to the moving grasp's (dx, dy, dyaw) (3,)."""
    r, ry = config.grasp_pos_range, config.grasp_yaw_range
    return xp.stack([_lerp(-r, r, u[0]), _lerp(-r, r, u[1]), _lerp(-ry, ry, u[2])])


def grasped_tool_pose(xp: Any, nominal_pos: Any, grasp: Any) -> tuple[Any, Any]:
    """The tool body's (pos, quat) in the ee frame under `grasp`; its origin is the tooltip."""
    shift = xp.concatenate([grasp[..., 0:2], xp.zeros_like(grasp[..., :1])], axis=-1)
    return nominal_pos + shift, screw_quat(xp, grasp[..., 2])


def screw_quat(xp: Any, yaw: Any) -> Any:
    """Unit quaternion (w, x, y, z) of a rotation by `yaw` about z."""
    zero = xp.zeros_like(yaw)
    return xp.stack([xp.cos(yaw / 2), zero, zero, xp.sin(yaw / 2)], axis=-1)


def next_ctrl(xp: Any, qpos: Any, action: Any, config: TaskConfig) -> Any:
    """The servos' targets for `action`: the current pose plus the bounded, scaled increment.

    The increment is taken from the measured pose, not the last target, so a blocked tool
    does not wind up: the push on it stays at most kp times one action step.
    """
    scale = xp.asarray([config.action_scale_pos] * 3 + [config.action_scale_yaw], dtype=qpos.dtype)
    target = qpos[..., 0:4] + scale * xp.clip(action, -1.0, 1.0)
    return xp.clip(target, xp.asarray(CTRL_LOW, qpos.dtype), xp.asarray(CTRL_HIGH, qpos.dtype))
