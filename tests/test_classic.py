"""The classic MuJoCo twin: Gymnasium's checker, the expert's success, penetration."""

import math

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mjx_toolgym
from mjx_toolgym.expert import expert_policy

EPISODES = 100


def run_expert(tool, yaw_bias=0.0, episodes=EPISODES):
    """Runs the expert for `episodes` seeds; returns (successes, deepest penetration, m)."""
    env = mjx_toolgym.make_classic_env(tool)
    policy = expert_policy(tool, yaw_bias=yaw_bias)
    successes, deepest = 0, 0.0
    for seed in range(episodes):
        observation, info = env.reset(seed=1000 + seed)
        terminated = truncated = False
        while not (terminated or truncated):
            observation, _, terminated, truncated, info = env.step(policy(observation))
            if env.data.ncon:
                deepest = max(deepest, float(-env.data.contact.dist[: env.data.ncon].min()))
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
