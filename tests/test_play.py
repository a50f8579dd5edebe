"""`python -m mjx_toolgym.play`: MuJoCo's passive viewer for real, on a virtual display (Xvfb),
driven by the scripted expert, a shipped policy and scripted key presses; and the one-line
failure where there is no display. Classic MuJoCo only: nothing here compiles a JAX program.
"""

from __future__ import annotations

import os
import select
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable

import mujoco
import numpy as np
import pytest

from mjx_toolgym import obs as obs_lib
from mjx_toolgym.classic import close_viewer, launch_viewer, make_classic_env
from mjx_toolgym.play import keys, main
from mjx_toolgym.play.channels import KeyQueue
from mjx_toolgym.play.controllers import (
    KEYBOARD_EPISODE_LENGTH,
    KeyboardController,
    PolicyController,
    make_setup,
)
from mjx_toolgym.play.markers import MARKER_GEOMS, Status, overlay_texts
from mjx_toolgym.play.runner import run_episodes
from mjx_toolgym.render.methods import Pretrained
from mjx_toolgym.tasks import moving_grasp

EPISODE_LENGTH = 15
"""Control steps of the tests' episodes: 0.3 s at real-time speed."""


def _xvfb_display_number(process: subprocess.Popen, fd: int, timeout: float = 20.0) -> str:
    """The display number Xvfb writes to `fd` (`-displayfd`) once it accepts clients."""
    ready, _, _ = select.select([fd], [], [], timeout)
    number = os.read(fd, 64).decode().strip() if ready else ""
    if not number:
        process.kill()
        raise RuntimeError(f"Xvfb did not start in {timeout:.0f} s (exit {process.poll()})")
    return number


@pytest.fixture(scope="session")
def virtual_display():
    """A virtual X display (Xvfb on a free display number), set as DISPLAY for this process
    and its subprocesses; skips where the Xvfb binary is missing."""
    xvfb = shutil.which("Xvfb")
    if xvfb is None:
        pytest.skip("Xvfb is not installed (apt-get install xvfb): MuJoCo's viewer needs a display")
    read, write = os.pipe()
    process = subprocess.Popen(
        [xvfb, "-displayfd", str(write), "-screen", "0", "480x360x24", "-nolisten", "tcp"],
        pass_fds=(write,),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    os.close(write)
    # The pipe stays open while Xvfb runs: it writes to it again when it resets, and a
    # closed pipe would kill it.
    display = f":{_xvfb_display_number(process, read)}"
    before = os.environ.get("DISPLAY")
    os.environ["DISPLAY"] = display
    yield display
    # The viewers' GLFW keeps its connection to the display; end it before the display goes.
    if "glfw" in sys.modules:
        sys.modules["glfw"].terminate()
    if before is None:
        os.environ.pop("DISPLAY", None)
    else:
        os.environ["DISPLAY"] = before
    process.terminate()
    process.wait(10)
    os.close(read)


@pytest.fixture(scope="class")
def viewer(virtual_display):
    """A classic env with MuJoCo's passive viewer open on it, and the viewer's key queue.

    Class-scoped: the viewer renders all the time it is open, which would slow the tests of
    the command (other processes) if it stayed open for them."""
    env = make_classic_env("normal_wrench", episode_length=EPISODE_LENGTH)
    env.reset(seed=0)
    queue = KeyQueue()
    handle = launch_viewer(env.model, env.data, key_callback=queue)
    yield env, handle, queue
    close_viewer(handle)
    assert not handle.is_running()
    env.close()


class Scripted:
    """A controller that does what a user would at given steps (press keys through the
    viewer's key callback), and records when it was asked for each action."""

    def __init__(self, controller, script: dict[int, Callable[[], object]] | None = None):
        self.controller, self.script = controller, script or {}
        self.label = controller.label
        self.acts: list[float] = []

    def act(self, observation):
        if (event := self.script.get(len(self.acts))) is not None:
            event()
        self.acts.append(time.perf_counter())
        return self.controller.act(observation)

    def on_key(self, key):
        return self.controller.on_key(key)

    def reset(self):
        self.controller.reset()


def press(queue: KeyQueue, *codes: int) -> Callable[[], None]:
    """Presses `codes` in order, as the viewer calls its key callback."""
    return lambda: [queue(code) for code in codes]


def _expert(env):
    return make_setup(tool=env.tool, baseline="expert").controller


def _true_tooltip(env) -> np.ndarray:
    """The tooltip site's position, from MuJoCo's own kinematics of the current qpos."""
    mujoco.mj_kinematics(env.model, env.data)
    return env.data.site("tooltip").xpos.copy()


def _observed_tooltip(env) -> np.ndarray:
    ep = env.episode
    observation = obs_lib.build_observation(
        np,
        env.data.qpos,
        env.tooltip_offset,
        ep["noise"],
        ep["screw_pos"],
        ep["screw_yaw"],
        env.config.anchor,
        ep["grasp"],
    )
    return observation[obs_lib.OBS_LAYOUT["tooltip_pose"]][:3]


def _marker_centres(handle) -> list[np.ndarray]:
    """The sphere centres in the user scene: target, true tooltip, observed tooltip."""
    scene = handle.user_scn
    assert scene.ngeom == MARKER_GEOMS
    spheres = [scene.geoms[i] for i in range(scene.ngeom)][0::2]
    assert all(g.type == mujoco.mjtGeom.mjGEOM_SPHERE for g in spheres)
    return [np.array(g.pos) for g in spheres]


class TestTheViewer:
    """`run_episodes` with MuJoCo's passive viewer open on a virtual display."""

    def test_an_expert_episode_draws_the_markers_of_its_state(self, viewer):
        env, handle, queue = viewer
        start = time.perf_counter()
        results = run_episodes(env, _expert(env), handle, 1, keys=queue, seed=0)
        assert len(results) == 1 and results[0].steps == EPISODE_LENGTH
        assert time.perf_counter() - start >= EPISODE_LENGTH * 0.02  # real time: 20 ms a step
        target, true, observed = _marker_centres(handle)
        np.testing.assert_allclose(target, env.episode["screw_pos"], atol=1e-9)
        np.testing.assert_allclose(true, _true_tooltip(env), atol=1e-6)
        np.testing.assert_allclose(observed, _observed_tooltip(env), atol=1e-9)
        assert np.linalg.norm(observed - true) > 1e-4  # the noise shows
        assert handle.is_running()

    def test_keyboard_moves_the_end_effector_in_x_y_z_and_yaw(self, viewer):
        env, handle, queue = viewer
        run_episodes(env, KeyboardController(), handle, 1, keys=queue, realtime=False)
        rest = env.data.qpos[:4] - env.episode["qpos"]
        keyboard = Scripted(
            KeyboardController(),
            {0: press(queue, keys.RIGHT, keys.DOWN, keys.DOWN, keys.PAGE_UP, keys.HOME)},
        )
        run_episodes(env, keyboard, handle, 1, keys=queue, realtime=False)
        x, y, z, yaw = env.data.qpos[:4] - env.episode["qpos"] - rest
        assert np.abs(rest).max() < 5e-4  # no key: the end-effector holds its pose
        # A full step each in +x, +z and +yaw, two in -y (taken one per control step).
        assert x > 0.003 and z > 0.003 and yaw > 0.015
        np.testing.assert_allclose([y / x, z / x], [-2.0, 1.0], rtol=0.2)

    def test_pause_holds_the_loop_and_enter_steps_it(self, viewer):
        env, handle, queue = viewer
        resume = threading.Timer(0.4, queue, (keys.SPACE,))
        # During step 2: pause and ask for one step; during that step, resume in 0.4 s.
        expert = Scripted(_expert(env), {2: press(queue, keys.SPACE, keys.ENTER), 3: resume.start})
        results = run_episodes(env, expert, handle, 1, keys=queue, realtime=False)
        resume.join()
        gaps = np.diff(expert.acts)
        assert results[0].steps == EPISODE_LENGTH
        assert gaps[3] >= 0.35  # paused after the step Enter asked for, until Space
        assert np.delete(gaps, 3).max() < 0.3

    def test_noise_and_grasp_toggles_and_reset_restart_the_episode(self, viewer):
        env, handle, queue = viewer
        rng = np.random.default_rng(0)
        first, second = env.sample_episode(rng), env.sample_episode(rng)
        expert = Scripted(_expert(env), {3: press(queue, keys.F8), 6: press(queue, keys.F9)})
        results = run_episodes(env, expert, handle, 1, keys=queue, seed=0, realtime=False)
        # A key pressed during step k acts before step k + 1: F8 after 4 steps, F9 after 3
        # more; each starts the episode again, which then runs whole.
        assert len(expert.acts) == 4 + 3 + EPISODE_LENGTH
        assert results[0].steps == EPISODE_LENGTH
        np.testing.assert_array_equal(env.episode["screw_pos"], first["screw_pos"])
        assert not env.episode["noise"].any()  # F8: noise off
        assert np.abs(env.episode["grasp"]).max() > 0  # F9: a moving grasp drawn
        _, true, observed = _marker_centres(handle)
        np.testing.assert_allclose(observed, true, atol=1e-9)  # no noise: the two coincide
        np.testing.assert_allclose(true, _true_tooltip(env), atol=1e-6)  # the grasp's tooltip
        assert not moving_grasp(env.config)  # the env's task is left as it was
        # Backspace leaves the episode for the seed's next one.
        expert = Scripted(_expert(env), {1: press(queue, keys.BACKSPACE)})
        results = run_episodes(env, expert, handle, 1, keys=queue, seed=0, realtime=False)
        assert len(expert.acts) == 2 + EPISODE_LENGTH and len(results) == 1
        np.testing.assert_array_equal(env.episode["screw_pos"], second["screw_pos"])
        assert env.episode["noise"].any() and not env.episode["grasp"].any()


def test_the_overlay_shows_success_and_the_errors():
    info = {"success": True, "pos_error": 0.0012, "yaw_error": np.radians(2.5)}
    status = Status("screwdriver", "expert", 1, 3, 7, 80, info, True, False, paused=True)
    (_, _, names, values), (_, _, help_keys, _) = overlay_texts(status)
    rows = dict(zip(names.split("\n"), values.split("\n"), strict=True))
    assert rows["success"] == "YES" and rows["episode"] == "2 of 3"
    assert rows["position error"] == "1.2 mm" and rows["yaw error"] == "2.5 deg"
    assert rows["step"] == "7 / 80 (paused)" and rows["moving grasp"] == "off"
    assert "Backspace" in help_keys and "Page Up" not in help_keys  # teleop keys: keyboard only


def test_the_keys_are_glfws_codes():
    import glfw

    for name in ("SPACE", "ENTER", "BACKSPACE", "RIGHT", "LEFT", "UP", "DOWN", "PAGE_UP"):
        assert getattr(keys, name) == getattr(glfw, f"KEY_{name}")
    for name in ("PAGE_DOWN", "HOME", "END", "F8", "F9", "KP_ENTER"):
        assert getattr(keys, name) == getattr(glfw, f"KEY_{name}")


def test_the_setups_of_the_flags():
    seen = []
    controller = PolicyController("p", lambda obs: seen.append(obs) or np.ones(4, np.float32))
    assert controller.act(np.zeros(15)).dtype == np.float64 and len(seen) == 1
    assert not controller.on_key(keys.UP)
    keyboard = make_setup(tool="screwdriver", keyboard=True)
    assert isinstance(keyboard.controller, KeyboardController)
    assert keyboard.env_overrides == {"episode_length": KEYBOARD_EPISODE_LENGTH}
    short = make_setup(keyboard=True, overrides={"episode_length": 7})
    assert short.tool == "normal_wrench" and short.env_overrides == {"episode_length": 7}
    shipped = make_setup(pretrained=Pretrained("pipe_wrench"))
    assert shipped.tool == "pipe_wrench" and shipped.env_overrides["anchor"] is True
    assert make_setup(tool="screwdriver", baseline="pc").controller.label == "PC"


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--episodes", "0"], "--episodes=0: must be a positive number"),
        (["--pretrained-seed", "1"], "--pretrained-seed applies to --pretrained only"),
        (["--baseline", "expert"], "invalid choice: 'expert'"),
        (["--expert", "--keyboard"], "not allowed with argument"),
        (["--keyboard", "--tool", "hammer"], "--tool: "),
        (["--policy", "missing.npz"], "--policy: policy file missing.npz does not exist"),
    ],
)
def test_bad_flags_are_one_line_and_exit_2(argv, message, capsys):
    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert out == "" and len(err.splitlines()) == 1 and message in err, err


def _play(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "mjx_toolgym.play", *args],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )


def test_the_command_plays_an_expert_episode_and_exits_cleanly(virtual_display):
    done = _play("--tool", "ratchet_wrench", "--expert", "--episodes", "1", "--episode-length=15")
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("episode 0: 15 steps"), done.stdout


def test_the_command_plays_a_shipped_policy(virtual_display):
    done = _play("--pretrained", "normal_wrench", "--episodes", "1", "--seed", "0")
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert len(lines) == 1 and ", success (pos" in lines[0], done.stdout


@pytest.mark.parametrize("display", [None, ":987"])
def test_no_display_is_one_line_and_exit_2(display):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    if display is not None:
        env["DISPLAY"] = display  # no X server there
    done = _play("--expert", "--episodes", "1", env=env)
    assert done.returncode == 2 and done.stdout == ""
    lines = done.stderr.splitlines()
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith("python -m mjx_toolgym.play: error: cannot open MuJoCo's viewer")
    assert "python -m mjx_toolgym.render" in lines[0]
    assert ("DISPLAY is unset" if display is None else display) in lines[0]
