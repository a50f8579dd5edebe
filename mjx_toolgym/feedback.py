"""Contact feedback (past the paper): a wrist force/torque reading, the previous action and
the end-effector's recent poses, appended to the observation.

Three task options, all off by default (`TaskConfig.wrist_ft`, `prev_action`,
`pose_history`); with them off the observation and every program are the paper's. On, the
observation is `obs.build_observation`'s 15 numbers followed by, in this order:

- `wrench` (6, `wrist_ft`): the force (N) and torque (N m) that the tool exerts on the
  end-effector at the mount, in the end-effector's frame, divided by `FORCE_SCALE` and
  `TORQUE_SCALE`. MuJoCo's `force` and `torque` sensors on the site `WRIST_SITE`, added to
  the tool body at the flange when the model is loaded (`add_wrist_sensor`), read in MJX
  from `data.sensordata` and in classic MuJoCo the same way.
- `prev_action` (4): the action given at the previous step, clipped to [-1, 1] (zeros after
  a reset); with the randomisation's action delay, the action given, not the one applied.
- `pose_history` (4 k): the end-effector's (x, y, z, yaw) at the k observations before
  this one, newest first, as the observation showed them (with the randomisation's pose
  noise); at a reset every entry is the reset pose. Without the anchor they are zeros, as
  the observed end-effector pose is.

Everything here is written over `xp` (numpy or jax.numpy), as `obs` is: both envs call it.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from mjx_toolgym.obs import ACTION_SIZE, OBS_LAYOUT, OBSERVATION_SIZE, rotate_z, screw_quat

WRIST_SITE = "wrist_ft"
FORCE_SENSOR = "wrist_force"
TORQUE_SENSOR = "wrist_torque"
FORCE_SCALE = 20.0
"""Newtons per unit of the observed force: the servos' push on a blocked tool (kp 2500 N/m
times one 8 mm action step), within their 25 N limit."""
TORQUE_SCALE = 3.0
"""Newton metres per unit of the observed torque: that push at 0.15 m, about the distance of
the tooltips (0.11 to 0.17 m) from the flange."""
WRENCH_SIZE = 6
POSE_ENTRY = 4
"""Numbers per pose of the history: x, y, z (m) and yaw (rad)."""


def observation_layout(config: Any) -> dict[str, slice]:
    """The slice of the observation that holds each part under `config` (a `TaskConfig`)."""
    layout = dict(OBS_LAYOUT)
    start = OBSERVATION_SIZE
    for name, size in _extra_parts(config):
        layout[name] = slice(start, start + size)
        start += size
    return layout


def observation_size(config: Any) -> int:
    """The observation's length under `config`: 15 plus the feedback's parts."""
    return OBSERVATION_SIZE + sum(size for _, size in _extra_parts(config))


def _extra_parts(config: Any) -> list[tuple[str, int]]:
    parts = []
    if config.wrist_ft:
        parts.append(("wrench", WRENCH_SIZE))
    if config.prev_action:
        parts.append(("prev_action", ACTION_SIZE))
    if config.pose_history:
        parts.append(("pose_history", POSE_ENTRY * config.pose_history))
    return parts


def describe(options: Mapping[str, Any]) -> str:
    """The feedback that task options (e.g. a policy's recorded `task_overrides`) observe,
    in words: "wrist F/T, previous action, 2 past poses"; "" with none on."""
    words = []
    if options.get("wrist_ft"):
        words.append("wrist F/T")
    if options.get("prev_action"):
        words.append("previous action")
    count = options.get("pose_history", 0)
    if count:
        words.append(f"{count} past pose{'s' if count > 1 else ''}")
    return ", ".join(words)


def has_state(config: Any) -> bool:
    """Whether the env carries feedback from step to step (the previous action or poses)."""
    return bool(config.prev_action or config.pose_history)


def add_wrist_sensor(spec: Any) -> None:
    """Adds the wrist site and its force and torque sensors to a task's `mujoco.MjSpec`.

    The site sits on the tool body at the end-effector's origin (the flange), unturned, so
    the sensors read the tool's load on the end-effector in the end-effector's frame.
    """
    import mujoco

    tool = spec.body("tool")
    tool.add_site(name=WRIST_SITE, pos=[-v for v in tool.pos], size=[0.003], group=5)
    for name, kind in ((FORCE_SENSOR, "FORCE"), (TORQUE_SENSOR, "TORQUE")):
        spec.add_sensor(
            name=name,
            type=getattr(mujoco.mjtSensor, f"mjSENS_{kind}"),
            objtype=mujoco.mjtObj.mjOBJ_SITE,
            objname=WRIST_SITE,
        )


def wrench_slice(model: Any) -> slice:
    """Where the wrist's force then torque lie in `sensordata` of `model` (a `MjModel`)."""
    force, torque = model.sensor(FORCE_SENSOR), model.sensor(TORQUE_SENSOR)
    start = int(force.adr[0])
    if int(torque.adr[0]) != start + 3:
        raise ValueError("the wrist's torque sensor must follow its force sensor")
    return slice(start, start + WRENCH_SIZE)


def wrist_site_pose(xp: Any, nominal_tool_pos: Any, grasp: Any) -> tuple[Any, Any]:
    """The wrist site's (pos, quat) in the tool body's frame under the moving grasp `grasp`.

    The grasp moves and turns the tool body in the hand; the sensor belongs to the robot,
    so the site is moved back to the flange, turned as the end-effector is.
    """
    shift = xp.concatenate([grasp[..., 0:2], xp.zeros_like(grasp[..., :1])], axis=-1)
    return rotate_z(xp, -grasp[..., 2], -(nominal_tool_pos + shift)), screw_quat(xp, -grasp[..., 2])


def wrist_reading(xp: Any, wrench: Any) -> Any:
    """The observed wrench: the sensors' force / `FORCE_SCALE`, torque / `TORQUE_SCALE`."""
    return xp.concatenate([wrench[..., 0:3] / FORCE_SCALE, wrench[..., 3:6] / TORQUE_SCALE], -1)


def observed_ee_pose(xp: Any, qpos: Any, pose_noise: Any = None) -> Any:
    """The end-effector's (x, y, z, yaw) as an observation shows it (its pose noise added)."""
    pose = qpos[..., 0:4]
    return pose if pose_noise is None else pose + pose_noise[..., 0:4]


def init_state(xp: Any, config: Any, pose: Any) -> dict[str, Any]:
    """The feedback carried from a reset: zero previous action, history of the reset `pose`."""
    state = {}
    if config.prev_action:
        state["prev_action"] = xp.zeros(pose.shape[:-1] + (ACTION_SIZE,), pose.dtype)
    if config.pose_history:
        state["poses"] = xp.stack([pose] * config.pose_history, axis=-2)
    return state


def advance(xp: Any, state: dict[str, Any], config: Any, action: Any, pose: Any) -> dict:
    """The feedback after a step given `action` from the observation that showed `pose`."""
    out = dict(state)
    if config.prev_action:
        out["prev_action"] = xp.clip(action, -1.0, 1.0).astype(state["prev_action"].dtype)
    if config.pose_history:
        poses = state["poses"]
        newest = pose[..., None, :].astype(poses.dtype)
        out["poses"] = xp.concatenate([newest, poses[..., :-1, :]], axis=-2)
    return out


def observation(xp: Any, config: Any, state: dict[str, Any], wrench: Any = None) -> Any:
    """The feedback's part of the observation (`observation_layout`); None with it all off.

    Args:
      xp: numpy or jax.numpy.
      config: the `TaskConfig`.
      state: the feedback carried (`init_state`, `advance`).
      wrench: the wrist sensors' readings (..., 6), force then torque; `wrist_ft` only.
    """
    parts = []
    if config.wrist_ft:
        parts.append(wrist_reading(xp, wrench))
    if config.prev_action:
        parts.append(state["prev_action"])
    if config.pose_history:
        poses = state["poses"] if config.anchor else xp.zeros_like(state["poses"])
        parts.append(poses.reshape(poses.shape[:-2] + (-1,)))
    return xp.concatenate(parts, axis=-1) if parts else None
