"""The ToolGym tasks in classic (C) MuJoCo, float64: the reference physics, as Gymnasium envs.

Same MJCF, same options, and the same observation, reward, noise and success code
(`mjx_toolgym.obs`) as the MJX env; only the stepping is C MuJoCo's.

`render_mode="human"` shows the env in MuJoCo's interactive viewer (`launch_viewer`, which
`python -m mjx_toolgym.play` opens too); `render_mode="rgb_array"` renders offscreen.
"""

from __future__ import annotations

import os
import sys
import threading
import time
import weakref
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from mjx_toolgym import feedback, randomize
from mjx_toolgym import obs as obs_lib
from mjx_toolgym.assets import load_model, tooltip_offset
from mjx_toolgym.assets import model_path as packaged_model
from mjx_toolgym.engagement import engagement, engagement_geometry
from mjx_toolgym.tasks import (
    TaskConfig,
    check_reach,
    make_task_config,
    moving_grasp,
    tool_spec,
)

# The warnings mj_step raises, and resets the Data on, when the simulation diverges.
_BAD_STATE_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
)


class ViewerUnavailable(RuntimeError):
    """MuJoCo's interactive viewer cannot open here (no display); the message says why."""


# The threads each open viewer runs on, joined when it closes (`close_viewer`).
_VIEWER_THREADS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _display_problem() -> str | None:
    """Why GLFW cannot open a window here (None if it can): no display, or one not reachable."""
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        return "no display (DISPLAY is unset)"
    try:
        import glfw
    except ImportError as err:
        return f"GLFW is not available ({err})"
    reporting, glfw.ERROR_REPORTING = glfw.ERROR_REPORTING, "ignore"
    try:
        if glfw.init():
            return None
        _, description = glfw.get_error()
    finally:
        glfw.ERROR_REPORTING = reporting
    return (description or b"GLFW could not start").decode(errors="replace")


def launch_viewer(model: mujoco.MjModel, data: mujoco.MjData, key_callback=None):
    """Opens MuJoCo's passive viewer on `model` and `data`; its UI panels start hidden.

    Args:
      model, data: what the viewer shows; `handle.sync()` draws `data`'s current state.
      key_callback: called with the GLFW key code of every key press, on the viewer's thread.

    Returns:
      The `mujoco.viewer.Handle`; close it with `close_viewer`.

    Raises:
      ViewerUnavailable: no display to open a window on, or the viewer refused to start.
    """
    problem = _display_problem()
    if problem is not None:
        raise ViewerUnavailable(f"cannot open MuJoCo's viewer: {problem}")
    import mujoco.viewer

    before = set(threading.enumerate())
    try:
        handle = mujoco.viewer.launch_passive(
            model, data, key_callback=key_callback, show_left_ui=False, show_right_ui=False
        )
    except RuntimeError as err:  # macOS outside mjpython
        raise ViewerUnavailable(f"cannot open MuJoCo's viewer: {err}") from err
    _VIEWER_THREADS[handle] = set(threading.enumerate()) - before
    return handle


def close_viewer(handle: Any, timeout: float = 5.0) -> None:
    """Closes a viewer from `launch_viewer` and waits for its window to be gone.

    Waiting matters: a process that exits while the viewer's thread still holds its GL
    context can crash on the way out.
    """
    handle.close()
    for thread in _VIEWER_THREADS.pop(handle, ()):
        if thread is not threading.current_thread():
            thread.join(timeout)


class ClassicToolEnv(gym.Env):
    """One ToolGym task in C MuJoCo with Gymnasium's API.

    Like Gymnasium's MuJoCo envs it exposes `model` and `data`; `info["success"]`,
    `info["pos_error"]` and `info["yaw_error"]` come with every reset and step, and so do
    `info["engaged"]`, `info["penetration"]` (the state's deepest tool-into-head contact, m)
    and `info["deepest_penetration"]` (the deepest so far in the episode). Seed it with
    `reset(seed=...)`; `reset(options={"episode": ep})` starts a given episode (a dict as
    `ToolEnv.sample_episode` returns), which is how MJX and C rollouts are compared.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 50}

    def __init__(
        self,
        tool: str,
        config: TaskConfig,
        model_path: str | None = None,
        render_mode: str | None = None,
    ):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(
                f"render_mode={render_mode!r}: use render_mode='human' (MuJoCo's viewer), "
                "'rgb_array' (render() returns the frame) or None"
            )
        self.tool = tool
        self.tool_spec = tool_spec(tool)
        self.config = config
        self.model = load_model(tool, config, model_path)
        self.data = mujoco.MjData(self.model)
        self.tooltip_offset = tooltip_offset(self.model)
        check_reach(config, self.tooltip_offset)
        self._tool_body = self.model.body("tool").id
        self._nominal_tool_pos = self.model.body_pos[self._tool_body].copy()
        self.obs_layout = feedback.observation_layout(config)
        self._wrench = feedback.wrench_slice(self.model) if config.wrist_ft else None
        self._wrist_site = self.model.site(feedback.WRIST_SITE).id if config.wrist_ft else None
        self._feedback: dict[str, np.ndarray] = {}
        self._observed_noise = None
        self.engagement = engagement_geometry(self.model, self.tool_spec)
        self.render_mode = render_mode
        self._renderer = None
        self._viewer = None
        self._last_frame = 0.0
        self.observation_space = gym.spaces.Box(
            -np.inf, np.inf, (feedback.observation_size(config),), np.float64
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (obs_lib.ACTION_SIZE,), np.float32)
        self._episode: dict[str, np.ndarray] | None = None
        self._episode_step = 0
        self._randomizer = None
        if config.randomize.enabled:
            source = model_path if model_path is not None else packaged_model(tool)
            self._randomizer = randomize.ClassicRandomizer(self.model, config.randomize, source)
            self._actions = np.zeros((config.randomize.action_delay[1], obs_lib.ACTION_SIZE))
        self._deepest = 0.0

    def sample_episode(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """Draws one episode's screw pose, start pose, noise and grasp from `rng`."""
        u = rng.random(obs_lib.NUM_EPISODE_UNIFORMS)
        episode = obs_lib.episode_from_uniforms(
            np, u, self.tool_spec, self.config, self.tooltip_offset
        )
        if moving_grasp(self.config):
            grasp_u = rng.random(obs_lib.NUM_GRASP_UNIFORMS)
            episode["grasp"] = obs_lib.grasp_from_uniforms(np, grasp_u, self.config)
        else:
            episode["grasp"] = np.zeros(3)
        if self._randomizer is not None:
            episode.update(randomize.sample(rng, self.config.randomize))
        return episode

    def _pose_noise(self) -> np.ndarray | None:
        """The randomisation's noise on this observation's poses (None without it)."""
        ranges = self.config.randomize
        if not ranges.noisy:
            return None
        return randomize.pose_noise(np, self.np_random.random(randomize.NUM_NOISE_UNIFORMS), ranges)

    def _observe(self) -> tuple[np.ndarray, float, dict[str, Any]]:
        """Draws this observation's pose noise and measures the state."""
        # Kept: the pose history records the pose as this observation shows it.
        self._observed_noise = self._pose_noise()
        return self._measure()

    def _measure(self) -> tuple[np.ndarray, float, dict[str, Any]]:
        ep = self._episode
        qpos = self.data.qpos.copy()
        wrench = None if self._wrench is None else self.data.sensordata[self._wrench]
        observation = obs_lib.build_observation(
            np,
            qpos,
            self.tooltip_offset,
            ep["noise"],
            ep["screw_pos"],
            ep["screw_yaw"],
            self.config.anchor,
            ep["grasp"],
            self._observed_noise,
            feedback.observation(np, self.config, self._feedback, wrench),
        )
        pos_err, yaw_err = obs_lib.task_errors(
            np,
            qpos,
            self.tooltip_offset,
            ep["screw_pos"],
            ep["screw_yaw"],
            self.tool_spec,
            ep["grasp"],
        )
        engaged, depth = engagement(
            np,
            qpos,
            self.tooltip_offset,
            ep["screw_pos"],
            ep["screw_yaw"],
            self.engagement,
            self.data.contact.dist[: self.data.ncon],
            ep["grasp"],
        )
        self._deepest = max(self._deepest, float(depth))
        info = {
            "success": bool(obs_lib.is_success(np, pos_err, yaw_err, self.tool_spec)),
            "pos_error": float(pos_err),
            "yaw_error": float(yaw_err),
            "nonfinite": False,
            "engaged": bool(engaged),
            "penetration": float(depth),
            "deepest_penetration": self._deepest,
        }
        return observation, float(obs_lib.reward(np, pos_err, yaw_err)), info

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Starts an episode: from `options["episode"]` if given, else drawn from the seed.

        An episode's `grasp` moves the tool in the hand only where the config has a moving
        grasp (`tasks.moving_grasp`), and its randomisation draw (`randomize.DRAW_FIELDS`;
        a missing entry is neutral) applies only where the config randomises; elsewhere
        they are ignored, as in `ToolEnv.reset_to`. Observation noise comes from the env's
        generator (`np_random`, seeded by `seed`).
        """
        super().reset(seed=seed)
        if options and "episode" in options:
            episode = {k: np.asarray(v, np.float64) for k, v in options["episode"].items()}
        else:
            episode = self.sample_episode(self.np_random)
        if "grasp" not in episode or not moving_grasp(self.config):
            # A fixed-grasp env holds the tool at its nominal pose whatever the episode says,
            # as the MJX env does (it compiles no per-env model then).
            episode["grasp"] = np.zeros(3)
        if self._randomizer is not None:
            episode.update(randomize.draw_of(episode))
            self._randomizer.apply(self.model, episode)
            self._actions[:] = 0.0
        self._episode = episode
        self._episode_step = 0
        self._deepest = 0.0
        # The moving grasp moves the tool body itself (as the MJX env does per env).
        pos, quat = obs_lib.grasped_tool_pose(np, self._nominal_tool_pos, episode["grasp"])
        self.model.body_pos[self._tool_body] = pos
        self.model.body_quat[self._tool_body] = quat
        if self._wrist_site is not None:
            pos, quat = feedback.wrist_site_pose(np, self._nominal_tool_pos, episode["grasp"])
            self.model.site_pos[self._wrist_site] = pos
            self.model.site_quat[self._wrist_site] = quat
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = episode["qpos"]
        self.data.ctrl[:] = episode["qpos"]
        self.data.mocap_pos[0] = episode["screw_pos"]
        self.data.mocap_quat[0] = obs_lib.screw_quat(np, episode["screw_yaw"])
        mujoco.mj_forward(self.model, self.data)
        self._observed_noise = self._pose_noise()
        self._feedback = {}
        if feedback.has_state(self.config):
            pose = feedback.observed_ee_pose(np, self.data.qpos.copy(), self._observed_noise)
            self._feedback = feedback.init_state(np, self.config, pose)
        observation, _, info = self._measure()
        if self.render_mode == "human":
            self.render()
        return observation, info

    def _take_bad_state_warnings(self) -> list[int]:
        """Returns the counts of MuJoCo's bad-state warnings and zeroes them."""
        numbers = [int(self.data.warning[w].number) for w in _BAD_STATE_WARNINGS]
        for w in _BAD_STATE_WARNINGS:
            self.data.warning[w].number = 0
        return numbers

    def step(self, action: np.ndarray):
        """Advances one control step; returns (obs, reward, terminated, truncated, info)."""
        if self._episode is None:
            raise RuntimeError("call reset() before step()")
        qpos_before = self.data.qpos.copy()
        qvel_before = self.data.qvel.copy()
        ctrl_before = self.data.ctrl.copy()
        time_before = self.data.time
        action = np.asarray(action, np.float64)
        if self._feedback:
            pose = feedback.observed_ee_pose(np, qpos_before, self._observed_noise)
            self._feedback = feedback.advance(np, self._feedback, self.config, action, pose)
        if self.config.randomize.applies("action_delay"):
            delay = self._episode["action_delay"]
            action, self._actions = randomize.delayed_action(np, action, self._actions, delay)
        ctrl = obs_lib.next_ctrl(np, qpos_before, action, self.config)
        self.data.ctrl[:] = ctrl
        # On a NaN, Inf or huge (> 1e10) qpos, qvel or qacc, mj_step warns and resets the whole
        # Data itself (qpos to the model's default, the screw's mocap to its default pose), so
        # the state after the step is finite but not this episode's: only its warning counters
        # tell. They are zeroed for the step and added back after it, since mj_resetData zeroes
        # them and then counts its warning from 1, which a before/after comparison would miss.
        bad_state_warnings = self._take_bad_state_warnings()
        for _ in range(self.config.substeps):
            mujoco.mj_step(self.model, self.data)
        diverged = any(self.data.warning[w].number for w in _BAD_STATE_WARNINGS)
        for w, number in zip(_BAD_STATE_WARNINGS, bad_state_warnings, strict=True):
            self.data.warning[w].number += number
        finite = not diverged and bool(
            np.all(np.isfinite(self.data.qpos))
            and np.all(np.isfinite(self.data.qvel))
            and np.all(np.isfinite(ctrl))
        )
        if not finite:
            # Back to the state before the step, as the MJX env does; the mocap too, which
            # MuJoCo's own reset has moved.
            self.data.qpos[:] = qpos_before
            self.data.qvel[:] = qvel_before
            self.data.ctrl[:] = ctrl_before
            self.data.time = time_before
            self.data.mocap_pos[0] = self._episode["screw_pos"]
            self.data.mocap_quat[0] = obs_lib.screw_quat(np, self._episode["screw_yaw"])
            mujoco.mj_forward(self.model, self.data)
        self._episode_step += 1
        observation, reward, info = self._observe()
        info["nonfinite"] = not finite
        terminated = info["success"] and self.config.success_terminates and finite
        truncated = (self._episode_step >= self.config.episode_length or not finite) and (
            not terminated
        )
        if self.render_mode == "human":
            self.render()
        return observation, reward, terminated, truncated, info

    @property
    def viewer(self):
        """`render_mode="human"`'s MuJoCo viewer (`launch_viewer`); None until it opens."""
        return self._viewer

    @property
    def episode(self) -> dict[str, np.ndarray] | None:
        """The running episode's parameters (screw pose, start pose, noise)."""
        return self._episode

    def render(self, camera: str = "overview", width: int = 480, height: int = 360):
        """An RGB frame (height, width, 3) of the current state, rendered offscreen.

        In `render_mode="human"` it shows the state in MuJoCo's viewer instead (opened on the
        first call, as `reset` and `step` make it) at `render_fps` at most, and returns None;
        `camera`, `width` and `height` apply offscreen only.

        Raises:
          ViewerUnavailable: human mode on a machine with no display.
        """
        if self.render_mode == "human":
            return self._render_human()
        renderer = self._renderer
        if renderer is None or (renderer.width, renderer.height) != (width, height):
            self._renderer = mujoco.Renderer(self.model, height=height, width=width)
        self._renderer.update_scene(self.data, camera=camera)
        return self._renderer.render()

    def _render_human(self) -> None:
        """Syncs the viewer with the state, paced to `render_fps` as Gymnasium's envs are."""
        if self._viewer is None:
            self._viewer = launch_viewer(self.model, self.data)
        pause = 1.0 / self.metadata["render_fps"] - (time.perf_counter() - self._last_frame)
        if pause > 0:
            time.sleep(pause)
        self._viewer.sync()
        self._last_frame = time.perf_counter()

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if self._viewer is not None:
            close_viewer(self._viewer)
            self._viewer = None


def make_classic_env(
    tool: str, *, model_path: str | None = None, render_mode: str | None = None, **overrides
) -> ClassicToolEnv:
    """Builds the classic MuJoCo (float64) twin of `make_env(tool, **overrides)`.

    Raises:
      ValueError: an unknown tool or option, or an out-of-range value.
    """
    spec = tool_spec(tool)
    return ClassicToolEnv(spec.name, make_task_config(**overrides), model_path, render_mode)
