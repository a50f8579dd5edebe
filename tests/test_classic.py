"""The classic MuJoCo twin: Gymnasium's checker, the expert's success, penetration, and its
render modes (human: MuJoCo's viewer, on a virtual display)."""

import math
import time

import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from test_play import virtual_display  # noqa: F401  (the Xvfb display fixture)

import mjx_toolgym
from mjx_toolgym.expert import expert_policy
from mjx_toolgym.tasks import MOVING_GRASP

EPISODES = 100


def run_expert(tool, yaw_bias=0.0, episodes=EPISODES):
    """Runs the expert for `episodes` seeds; returns (successes, deepest penetration, m)."""
    env = mjx_toolgym.make_classic_env(tool)
    policy = expert_policy(tool, yaw_bias=yaw_bias)
    successes, deepest = 0, 0.0
    for seed in range(episodes):
        observation, info = env.reset(seed=1000 + seed)
        terminated = truncated = False
        steps = 0
        while not (terminated or truncated):
            observation, reward, terminated, truncated, info = env.step(policy(observation))
            steps += 1
            # The paper's reward, of the step's own true errors.
            assert reward == pytest.approx(-5 * info["pos_error"] - 4 * info["yaw_error"])
            if env.data.ncon:
                deepest = max(deepest, float(-env.data.contact.dist[: env.data.ncon].min()))
        # An episode ends by success (terminated) or by the time limit (truncated), not both.
        assert terminated == bool(info["success"]) and truncated == (not terminated)
        assert terminated or steps == env.config.episode_length
        successes += info["success"]
    return successes, deepest, env


@pytest.mark.parametrize("tool", mjx_toolgym.TOOLS)
def test_gymnasium_env_checker(tool):
    env = mjx_toolgym.make_classic_env(tool)
    check_env(env, skip_render_check=True)
    _, info = env.reset(seed=0)
    assert {"success", "pos_error", "yaw_error"} <= set(info)
    assert env.model.opt.timestep == pytest.approx(0.004)
    assert env.data.qpos.dtype == np.float64


@pytest.mark.parametrize("tool", mjx_toolgym.TOOLS)
def test_expert_engages_in_classic_mujoco(tool):
    successes, deepest, env = run_expert(tool)
    assert successes >= 95, f"{tool}: expert engaged on {successes}/100"
    assert deepest <= env.tool_spec.max_penetration


@pytest.mark.parametrize("tool", mjx_toolgym.TOOLS)
def test_expert_with_15_degree_yaw_error_does_not_engage(tool):
    successes, deepest, env = run_expert(tool, yaw_bias=math.radians(15.0), episodes=20)
    assert successes == 0
    # Jammed against the head with the servos pushing: still no deeper than documented.
    assert 0.0 < deepest <= env.tool_spec.max_penetration


def test_same_seed_same_episode():
    env = mjx_toolgym.make_classic_env("screwdriver")
    a, _ = env.reset(seed=5)
    b, _ = env.reset(seed=5)
    c, _ = env.reset(seed=6)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


@pytest.mark.parametrize("bad_velocity", [np.inf, 1e11])
def test_diverged_step_is_rolled_back_and_truncated(bad_velocity, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warning to ./MUJOCO_LOG.TXT
    # MuJoCo resets the Data itself on a bad state (1e11 is finite but past its 1e10 limit),
    # which leaves the state finite and the screw at its default pose: the env must still
    # see the divergence, as the MJX env does (tests/test_env.py), and put the episode back.
    env = mjx_toolgym.make_classic_env("normal_wrench")
    observation, _ = env.reset(seed=3)
    qpos, screw_pos = env.data.qpos.copy(), env.data.mocap_pos[0].copy()
    warning = env.data.warning[mujoco.mjtWarning.mjWARN_BADQVEL]
    warning.number = 2  # earlier warnings are kept, not overwritten
    env.data.qvel[0] = bad_velocity
    after, reward, terminated, truncated, info = env.step(np.zeros(4))
    assert info["nonfinite"] and truncated and not terminated
    np.testing.assert_array_equal(env.data.qpos, qpos)
    np.testing.assert_array_equal(env.data.mocap_pos[0], screw_pos)
    np.testing.assert_allclose(after, observation, atol=1e-12)
    assert np.isfinite(reward)
    assert env.data.warning[mujoco.mjtWarning.mjWARN_BADQVEL].number == 3
    # The next episode steps normally.
    env.reset(seed=4)
    *_, info = env.step(np.zeros(4))
    assert not info["nonfinite"]


def test_fixed_grasp_env_ignores_an_episodes_grasp():
    # As the MJX env does: only a moving-grasp config moves the tool in the hand.
    env = mjx_toolgym.make_classic_env("normal_wrench")
    episode = env.sample_episode(np.random.default_rng(0))
    plain, _ = env.reset(options={"episode": episode})
    shifted, _ = env.reset(options={"episode": {**episode, "grasp": np.array([3e-3, -2e-3, 0.05])}})
    np.testing.assert_array_equal(shifted, plain)
    moving = mjx_toolgym.make_classic_env("normal_wrench", **MOVING_GRASP)
    nominal, _ = moving.reset(options={"episode": {**episode, "grasp": np.zeros(3)}})
    moved, _ = moving.reset(
        options={"episode": {**episode, "grasp": np.array([3e-3, -2e-3, 0.05])}}
    )
    assert not np.allclose(moved, nominal)


def test_each_tool_is_made_through_gymnasiums_registry():
    import subprocess
    import sys

    import gymnasium

    # Registered on `import mjx_toolgym`, which still leaves mujoco unloaded.
    code = "import sys, mjx_toolgym; assert 'mujoco' not in sys.modules; print('ok')"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.stdout == "ok\n", done.stderr
    assert set(mjx_toolgym.GYMNASIUM_IDS) == set(mjx_toolgym.TOOLS)
    for tool, env_id in mjx_toolgym.GYMNASIUM_IDS.items():
        made = gymnasium.make(env_id)
        assert made.unwrapped.tool == tool and made.spec.max_episode_steps is None
        observation, _ = made.reset(seed=3)
        direct, _ = mjx_toolgym.make_classic_env(tool).reset(seed=3)
        np.testing.assert_array_equal(observation, direct)  # the same env, the same episode
    # Keywords are the task's options; a wrong one or a mode it cannot render is refused.
    no_anchor = gymnasium.make("mjx_toolgym/Screwdriver-v0", anchor=False, episode_length=3)
    observation, _ = no_anchor.reset(seed=0)
    assert not observation[no_anchor.unwrapped.obs_layout["ee_pose"]].any()
    steps = 0
    truncated = False
    while not truncated:
        *_, truncated, _ = no_anchor.step(np.zeros(4, np.float32))
        steps += 1
    assert steps == 3  # the task's own episode length, no TimeLimit over it
    # Gymnasium's vector API builds from the id too, the options passed to every env.
    vector = gymnasium.make_vec("mjx_toolgym/RatchetWrench-v0", num_envs=2, anchor=False)
    observations, _ = vector.reset(seed=[1, 2])
    assert observations.shape == (2, 15) and not observations[:, :5].any()
    assert not np.array_equal(observations[0], observations[1])  # a seed per env
    vector.close()
    with pytest.raises(ValueError, match="unknown task option 'anchr'"):
        gymnasium.make("mjx_toolgym/NormalWrench-v0", anchr=False)
    with pytest.raises(ValueError, match="render_mode='ansi'.*'human'.*'rgb_array'"):
        gymnasium.make("mjx_toolgym/NormalWrench-v0", render_mode="ansi")


def test_render_follows_a_change_of_frame_size():
    env = mjx_toolgym.make_classic_env("normal_wrench", render_mode="rgb_array")
    env.reset(seed=0)
    assert env.render(width=64, height=48).shape == (48, 64, 3)
    assert env.render(width=64, height=32).shape == (32, 64, 3)  # same width, new height
    env.close()


def test_human_mode_shows_the_env_in_mujocos_viewer(virtual_display):  # noqa: F811
    import gymnasium

    steps = 5
    env = gymnasium.make("mjx_toolgym/NormalWrench-v0", render_mode="human", episode_length=steps)
    plain = mjx_toolgym.make_classic_env("normal_wrench", episode_length=steps)
    observation, _ = env.reset(seed=0)  # opens the viewer
    viewer = env.unwrapped.viewer
    assert viewer.is_running() and viewer.d is env.unwrapped.data
    np.testing.assert_array_equal(observation, plain.reset(seed=0)[0])
    start = time.perf_counter()
    for _ in range(steps):
        action = np.full(4, 0.5, np.float32)
        observation, *_ = env.step(action)  # synced every step, at render_fps at most
        np.testing.assert_array_equal(observation, plain.step(action)[0])  # same physics
    assert time.perf_counter() - start >= (steps - 1) / env.metadata["render_fps"]
    assert env.render() is None
    env.close()
    assert not viewer.is_running() and env.unwrapped.viewer is None


def test_human_mode_without_a_display_says_so(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    env = mjx_toolgym.make_classic_env("normal_wrench", render_mode="human")
    with pytest.raises(mjx_toolgym.classic.ViewerUnavailable, match="DISPLAY is unset"):
        env.reset(seed=0)
    env.close()
