"""The live loop of `python -m mjx_toolgym.play`: episodes of a controller in a classic env,
shown in a viewer at real-time speed, with the viewer's keys handled between steps.

`run_episodes` takes any viewer-like object with MuJoCo's passive viewer's `user_scn`,
`cam`, `opt`, `lock`, `set_texts`, `sync` and `is_running`: the command passes the viewer
itself (`classic.launch_viewer`). Key presses reach the loop through a `KeyQueue`, the viewer's key
callback, called on the viewer's thread (`channels`); the loop takes them between steps.

Episodes are drawn as `python -m mjx_toolgym.render` draws them (`env.sample_episode` from
`numpy.random.default_rng(seed)`), so episode k of a seed is the same in both.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from mjx_toolgym.play import keys as keys_lib
from mjx_toolgym.play.channels import KeyQueue, OverlayPoster
from mjx_toolgym.play.controllers import Controller, KeyboardController
from mjx_toolgym.play.markers import (
    Status,
    aim_camera,
    camera_view,
    draw_markers,
    hide_model_sites,
    overlay_texts,
)
from mjx_toolgym.tasks import MOVING_GRASP, moving_grasp

TEXT_PERIOD = 0.1
"""Seconds between overlay updates."""
END_HOLD = 0.5
"""Seconds an episode's last state stays on screen (real-time only)."""
PAUSED_PERIOD = 0.02
"""Seconds between redraws while paused."""


@dataclasses.dataclass(frozen=True)
class EpisodeSummary:
    """How one episode ended: its number, steps, success and the true errors (m, rad)."""

    index: int
    steps: int
    success: bool
    pos_error: float
    yaw_error: float


class _Pacer:
    """Sleeps so that one control step takes `period` seconds of wall time (when real-time)."""

    def __init__(self, period: float, realtime: bool):
        self.period, self.realtime = period, realtime
        self._next = time.perf_counter()

    def wait(self) -> None:
        """Sleeps until one period after the last deadline; no catching up after a late step."""
        if not self.realtime:
            return
        now = time.perf_counter()
        self._next = max(self._next + self.period, now)
        time.sleep(self._next - now)


class _Loop:
    """The state of `run_episodes`: the episode, its step, the toggles, the viewer's texts."""

    def __init__(
        self,
        env: Any,
        controller: Controller,
        viewer: Any,
        keys: KeyQueue,
        overlay: OverlayPoster,
        seed: int,
        episodes: int | None,
    ):
        self.env, self.controller, self.viewer, self.keys = env, controller, viewer, keys
        self.overlay, self.episodes = overlay, episodes
        self.rng = np.random.default_rng(seed)
        self.noise, self.paused, self.steps_asked = True, False, 0
        self.grasp = moving_grasp(env.config)
        self.grasp_config = env.config if self.grasp else _with_grasp(env.config)
        self.plain_config = _without_grasp(env.config)
        self.index, self.step = 0, 0
        self.drawn: dict[str, np.ndarray] = {}
        self.observation, self.info = None, {}
        self._texts_at = -np.inf
        self._aimed: tuple | None = None
        with viewer.lock():
            hide_model_sites(viewer.opt)

    def start(self, new: bool = True) -> None:
        """Starts an episode: a new draw, or the current one again (after a toggle)."""
        if new:
            self.drawn = self.env.sample_episode(self.rng)
        episode = dict(self.drawn)
        if not self.noise:
            episode["noise"] = np.zeros_like(episode["noise"])
        self.observation, self.info = self.env.reset(options={"episode": episode})
        self.controller.reset()
        self.step = 0
        self.aim()
        self.show(texts=True)

    def aim(self) -> None:
        """Frames the tooltip and the target, unless the camera was moved since last framed."""
        with self.viewer.lock():
            camera = self.viewer.cam
            if self._aimed is None or camera_view(camera) == self._aimed:
                self._aimed = aim_camera(camera, draw_markers(self.viewer.user_scn, self.env))

    def take_keys(self) -> None:
        """Applies the key presses queued since the last step."""
        for key in self.keys.drain():
            command = keys_lib.COMMAND_KEYS.get(key)
            if command is None:
                self.controller.on_key(key)
            elif command == keys_lib.PAUSE:
                self.paused, self.steps_asked = not self.paused, 0
                self.show(texts=True)
            elif command == keys_lib.STEP:
                self.steps_asked += int(self.paused)
            elif command == keys_lib.RESET:
                self.start()
            elif command == keys_lib.NOISE:
                self.noise = not self.noise
                self.start(new=False)
            elif command == keys_lib.GRASP:
                self.toggle_grasp()

    def toggle_grasp(self) -> None:
        """Turns the moving grasp on or off, then runs the current episode again."""
        self.grasp = not self.grasp
        self.env.config = self.grasp_config if self.grasp else self.plain_config
        # A grasp of the new setting (zero when off) for the current episode.
        self.drawn["grasp"] = self.env.sample_episode(self.rng)["grasp"]
        self.start(new=False)

    def advance(self) -> bool:
        """One control step; True when it ended the episode."""
        action = self.controller.act(self.observation)
        self.observation, _, terminated, truncated, self.info = self.env.step(action)
        self.step += 1
        return terminated or truncated

    def show(self, texts: bool = False) -> None:
        """Draws the markers, the overlay (at most every `TEXT_PERIOD` unless `texts`), syncs."""
        draw_markers(self.viewer.user_scn, self.env)
        now = time.perf_counter()
        if texts or now - self._texts_at >= TEXT_PERIOD:
            self.overlay.put(overlay_texts(self.status()))
            self._texts_at = now
        self.viewer.sync()

    def status(self) -> Status:
        """What the overlay shows now."""
        return Status(
            tool=self.env.tool,
            label=self.controller.label,
            episode=self.index,
            episodes=self.episodes,
            step=self.step,
            episode_length=self.env.config.episode_length,
            info=self.info,
            noise=self.noise,
            grasp=self.grasp,
            paused=self.paused,
            keyboard=isinstance(self.controller, KeyboardController),
        )

    def summary(self) -> EpisodeSummary:
        """The running episode's outcome so far."""
        info = self.info
        return EpisodeSummary(
            self.index, self.step, bool(info["success"]), info["pos_error"], info["yaw_error"]
        )


def _with_grasp(config: Any) -> Any:
    """`config` with the experiments' moving grasp (`tasks.MOVING_GRASP`)."""
    return dataclasses.replace(config, **MOVING_GRASP)


def _without_grasp(config: Any) -> Any:
    """`config` with the fixed grasp."""
    return dataclasses.replace(config, grasp_pos_range=0.0, grasp_yaw_range=0.0)


def run_episodes(
    env: Any,
    controller: Controller,
    viewer: Any,
    episodes: int | None = None,
    *,
    keys: KeyQueue | None = None,
    seed: int = 0,
    realtime: bool = True,
) -> list[EpisodeSummary]:
    """Runs episodes of `controller` in `env`, shown in `viewer`, until `episodes` have ended
    or the viewer's window is closed.

    Args:
      env: a `ClassicToolEnv`.
      controller: what drives the tool (`controllers`).
      viewer: MuJoCo's passive viewer handle, or an object with its `user_scn`, `cam`, `opt`,
        `lock`, `set_texts`, `sync` and `is_running`.
      episodes: how many episodes to finish; None: until the window is closed.
      keys: the viewer's key callback (`KeyQueue`); None: no keys.
      seed: seeds the episodes drawn.
      realtime: pace the steps to the task's control period (`substeps` x the timestep).

    Returns:
      The ended episodes' summaries, in order (one left by a reset key is not one). The env
      keeps the last episode's state and its task (`env.config`) as it was given.
    """
    if episodes is not None and episodes <= 0:
        return []
    overlay, config = OverlayPoster(viewer), env.config
    try:
        loop = _Loop(env, controller, viewer, keys or KeyQueue(), overlay, seed, episodes)
        return _run(loop, episodes, realtime)
    finally:
        overlay.close()
        env.config = config  # as it was before a moving-grasp toggle


def _run(loop: _Loop, episodes: int | None, realtime: bool) -> list[EpisodeSummary]:
    """`run_episodes`' loop: steps, keys and redraws until the episodes are done."""
    env, viewer = loop.env, loop.viewer
    pacer = _Pacer(env.config.substeps * env.model.opt.timestep, realtime)
    finished: list[EpisodeSummary] = []
    loop.start()
    while viewer.is_running():
        loop.take_keys()
        if loop.paused and not loop.steps_asked:
            loop.show()
            time.sleep(PAUSED_PERIOD)
            continue
        loop.steps_asked = max(loop.steps_asked - 1, 0)
        done = loop.advance()
        loop.show(texts=done)
        pacer.wait()
        if done:
            finished.append(loop.summary())
            _hold(viewer, END_HOLD if realtime else 0.0)
            if episodes is not None and len(finished) >= episodes:
                break
            loop.index += 1
            loop.start()
    return finished


def _hold(viewer: Any, seconds: float) -> None:
    """Leaves the last state on screen for `seconds`, or until the window is closed."""
    end = time.perf_counter() + seconds
    while viewer.is_running() and time.perf_counter() < end:
        time.sleep(min(PAUSED_PERIOD, max(end - time.perf_counter(), 0.0)))
