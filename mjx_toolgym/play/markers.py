"""What the viewer draws over the scene: the markers and the text overlay, as functions of a
classic env's state.

The markers are `python -m mjx_toolgym.render`'s (`render.scene`): a sphere with an arrow
along its yaw for the TRUE tooltip (green), the OBSERVED tooltip the policy sees (red: true +
noise in the tool frame) and the target, the screw head's centre at the yaw nearest the
tool's (blue). They go into the viewer's user scene, which it draws over the model's geoms.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from mjx_toolgym.play.keys import COMMAND_HELP, TELEOP_HELP
from mjx_toolgym.render import scene as scene_lib

MARKER_GEOMS = 6
"""Geoms the markers take in the user scene: a sphere and an arrow for each of three."""
MARKER_LEGEND = (
    ("green", "true tooltip"),
    ("red", "observed tooltip"),
    ("blue", "target"),
)


def hide_model_sites(option: Any) -> None:
    """Hides the model's own sites (a small tooltip and screw sphere) in a `mujoco.MjvOption`,
    so the markers are the only ones drawn; the viewer's Shift+0..5 shows them again."""
    option.sitegroup[:] = 0


def camera_view(camera: Any) -> tuple:
    """The pose of a `mujoco.MjvCamera`, to tell whether it moved since it was set."""
    return (
        int(camera.type),
        tuple(float(x) for x in camera.lookat),
        float(camera.distance),
        float(camera.azimuth),
        float(camera.elevation),
    )


def aim_camera(camera: Any, markers: scene_lib.Markers) -> tuple:
    """Turns `camera` into render's follow camera of `markers` (the tooltip and the target in
    view); returns its `camera_view`."""
    view = scene_lib.follow_camera(markers)
    camera.type = view.type
    camera.lookat[:] = view.lookat
    camera.distance, camera.azimuth, camera.elevation = (
        view.distance,
        view.azimuth,
        view.elevation,
    )
    return camera_view(camera)


def draw_markers(scene: Any, env: Any) -> scene_lib.Markers:
    """Replaces the geoms of `scene` (a `mujoco.MjvScene`) with the markers of `env`'s state.

    Args:
      scene: the viewer's user scene (`handle.user_scn`).
      env: a `ClassicToolEnv` with an episode running.

    Returns:
      The marker poses drawn: the target first, then the true and the observed tooltip.
    """
    markers = scene_lib.env_markers(env)
    scene.ngeom = 0
    scene_lib.draw_markers(scene, markers)
    return markers


@dataclasses.dataclass(frozen=True)
class Status:
    """What the overlay reports.

    Attributes:
      tool, label: the task and the controller's name.
      episode: the running episode's number, from 0.
      episodes: how many episodes the command runs (None: until the window closes).
      step, episode_length: control steps taken and the episode's limit.
      info: the env's last info (`success`, `pos_error` in metres, `yaw_error` in radians).
      noise, grasp: whether the observation noise and the moving grasp are on.
      paused: whether the loop is paused.
      keyboard: whether the keyboard drives the tool (its keys are listed then).
    """

    tool: str
    label: str
    episode: int
    episodes: int | None
    step: int
    episode_length: int
    info: dict[str, Any]
    noise: bool
    grasp: bool
    paused: bool
    keyboard: bool = False


def _on_off(flag: bool) -> str:
    return "on" if flag else "off"


def status_lines(status: Status) -> list[tuple[str, str]]:
    """The overlay's (name, value) rows for `status`."""
    info = status.info
    of = f" of {status.episodes}" if status.episodes is not None else ""
    state = "paused" if status.paused else "running"
    return [
        ("tool", status.tool),
        ("controller", status.label),
        ("episode", f"{status.episode + 1}{of}"),
        ("step", f"{status.step} / {status.episode_length} ({state})"),
        ("success", "YES" if info["success"] else "no"),
        ("position error", f"{info['pos_error'] * 1000:.1f} mm"),
        ("yaw error", f"{math.degrees(info['yaw_error']):.1f} deg"),
        ("noise", _on_off(status.noise)),
        ("moving grasp", _on_off(status.grasp)),
    ]


def help_lines(keyboard: bool) -> list[tuple[str, str]]:
    """The keys and the marker colours, as (key or colour, meaning) rows."""
    rows = list(COMMAND_HELP)
    if keyboard:
        rows += TELEOP_HELP
    return rows + list(MARKER_LEGEND)


def _columns(rows: list[tuple[str, str]]) -> tuple[str, str]:
    return "\n".join(r[0] for r in rows), "\n".join(r[1] for r in rows)


def overlay_texts(status: Status) -> list[tuple[Any, Any, str, str]]:
    """The viewer's overlay (`handle.set_texts`): the status top left, the keys bottom right.

    Returns:
      (font, grid position, left column, right column) tuples.
    """
    import mujoco

    font, grid = mujoco.mjtFontScale, mujoco.mjtGridPos
    return [
        (font.mjFONTSCALE_150, grid.mjGRID_TOPLEFT, *_columns(status_lines(status))),
        (font.mjFONTSCALE_100, grid.mjGRID_BOTTOMRIGHT, *_columns(help_lines(status.keyboard))),
    ]
