"""MJX against classic MuJoCo: the same episodes and action sequences, step by step.

Tolerances were measured (2026-12-13, this repo's models, mujoco 4.0.1 / mujoco-mjx 3.17.0 on
the CPU) and carry a margin:
- free motion: the tooltip trajectories agree to about 2e-7 m over 80 control steps (float32
  against float64 roundoff); tolerance 1e-5 m.
- contact, the expert's insertion: MJX's and C MuJoCo's collision routines differ (box-mesh
  gives up to 4 contacts in MJX, more in C). On the MJCF's stiff contact the socket's
  tooltips split by 7.6e-4 m, its walls rubbing on the head; on the soft contact (the
  default, tasks.CONTACT_SOLIMP) every tool's stay within 3e-7 m up to
  the episode's end (measured 2026-12-18: 6.7e-8, 1.3e-7, 2.5e-7 and 2.8e-7 m for the open-end,
  pipe and socket wrench and the screwdriver); tolerance CONTACT_TOL = 1e-5 m, where 3e-3 m
  (twice the screwdriver's success window) let an MJX-only contact change through.
- jammed contact (the expert with a 15 degree yaw error pushing a jaw onto a corner): the
  trajectories agree to 1e-7 m until the jam, then split by up to 3.5e-2 m within 60 steps:
  which way the tool slips off a corner is a bifurcation that 1e-7 m decides. There the test
  compares outcomes: the same biased expert, closed loop on both physics, fails on both.
- engagement and the deepest penetration (`mjx_toolgym.engagement`, MJX's from its contact
  distances): the same flag at every step and the deepest penetration within 5e-8 m on the
  replayed insertions, within 5e-6 m on the jammed ones until their split; tolerance
  PENETRATION_TOL = 2e-5 m.

Each tool's 112 episodes run as one batch (100 of the expert, 6 of free motion, 6 jammed), so
its jitted reset and step (the shared `mjx_env` fixture's) compile once per run. Each tool's
pair of programs takes about a minute to compile on a CPU core, so the main suite checks the
open-end wrench and the tests marked slow the other three.
"""

import math
from typing import NamedTuple

import jax
import numpy as np
import pytest
from conftest import PARITY_BATCH

import mjx_toolgym
from mjx_toolgym import obs as obs_lib
from mjx_toolgym.expert import make_expert

FREE_TOL = 1e-5
CONTACT_TOL = 1e-5
PENETRATION_TOL = 2e-5  # m; measured up to 5e-6 m before a jammed episode's split
JAMMED_PENETRATION_TOL = {"screwdriver": 2e-4}
"""m, where a tool's jammed episodes need more: the screwdriver's blade, 15 degrees off, rests
on the slot's rim, where MJX's convex clipping and C MuJoCo's CCD put the deepest point
differently. Measured 2026-12-22 (seed 11's jammed episodes): MJX 0.22-0.25 mm against C
MuJoCo's 0.09 mm on four of six, gaps up to 1.64e-4 m, the tooltips within 1e-5 m; both far
under the 1 mm bound."""
ENGAGE = 100  # the expert's engagement is judged on 100 episodes, as the paper's protocol
REPLAYED = 6
# One batch per tool holds every case, so each tool's reset and step compile once:
EXPERT = np.arange(ENGAGE)  # the expert as it is; the first REPLAYED are replayed (contact)
FREE = np.arange(ENGAGE, ENGAGE + REPLAYED)  # random actions on top: free motion
JAMMED = np.arange(ENGAGE + REPLAYED, ENGAGE + 2 * REPLAYED)  # a 15 degree yaw bias
JAM_BIAS = math.radians(15.0)
assert PARITY_BATCH == ENGAGE + 2 * REPLAYED


class Rollout(NamedTuple):
    """An MJX rollout: each env's episode, and per step (time, env) its action, qpos, success,
    engagement and deepest penetration so far."""

    episodes: dict
    actions: np.ndarray
    qpos: np.ndarray
    success: np.ndarray
    engaged: np.ndarray
    deepest: np.ndarray


def _episodes(states) -> dict:
    """The episodes that `reset` started, as the classic env's `reset` takes them."""
    info = states.info
    episode = {name: info[name] for name in ("screw_pos", "screw_yaw", "noise", "grasp")}
    return {"qpos": states.pipeline_state.qpos, **episode}


def _roll_out(fns) -> Rollout:
    """One MJX rollout of a tool's bare env, 112 episodes: the expert, free motion, jammed.

    The expert runs on the host (numpy) between the jitted, vmapped steps: its actions are
    recorded, and the replays apply exactly those.
    """
    env = fns.env
    states = fns.reset(jax.random.split(jax.random.PRNGKey(11), PARITY_BATCH))
    episodes = jax.tree_util.tree_map(np.asarray, _episodes(states))
    yaw_bias = np.zeros(PARITY_BATCH, np.float32)
    yaw_bias[JAMMED] = JAM_BIAS
    policy = make_expert(env.tool_spec, env.config, env.tooltip_offset, True, yaw_bias)
    amp = np.zeros((PARITY_BATCH, 1), np.float32)
    amp[FREE] = 1.0
    shape = (env.config.episode_length, PARITY_BATCH, env.action_size)
    noise = np.random.default_rng(12).uniform(-1.0, 1.0, shape).astype(np.float32)
    steps = {name: [] for name in ("actions", "qpos", "success", "engaged", "deepest")}
    for step_noise in noise:
        action = np.clip(policy(np.asarray(states.obs)) + amp * step_noise, -1.0, 1.0)
        states = fns.step(states, action)
        steps["actions"].append(action)
        steps["qpos"].append(np.asarray(states.pipeline_state.qpos))
        for name, metric in (
            ("success", "success"),
            ("engaged", "engaged"),
            ("deepest", "deepest_penetration"),
        ):
            steps[name].append(np.asarray(states.metrics[metric]))
    return Rollout(episodes, **{name: np.stack(values) for name, values in steps.items()})


@pytest.fixture(scope="module")
def rollouts(mjx_env):
    """`rollouts(tool)`: that tool's `Rollout`, rolled out the first time a test asks for it.

    One tool at a time, so that pytest-xdist can hand the slow tools to both workers
    (tests/conftest.py puts each slow tool's tests in a group of its own).
    """
    done: dict[str, Rollout] = {}

    def get(tool: str) -> Rollout:
        if tool not in done:
            done[tool] = _roll_out(mjx_env(tool, auto_reset=False))
        return done[tool]

    return get


MAIN_SUITE_TOOL = "normal_wrench"
"""The tool whose parity the main suite checks; the others' compile is the slow tests'."""


@pytest.fixture(
    params=[
        tool if tool == MAIN_SUITE_TOOL else pytest.param(tool, marks=pytest.mark.slow)
        for tool in mjx_toolgym.TOOLS
    ]
)
def expert_rollout(request, rollouts, mjx_env):
    """(tool, its bare env, its rollout)."""
    tool = request.param
    return tool, mjx_env(tool, auto_reset=False).env, rollouts(tool)


def test_expert_engages_in_mjx(expert_rollout):
    tool, _, rollout = expert_rollout
    engaged = int(rollout.success[:, EXPERT].max(axis=0).sum())
    assert engaged >= 95, f"{tool}: MJX expert engaged on {engaged}/{ENGAGE}"
    assert np.all(np.isfinite(rollout.qpos))


def replay_in_classic(tool, rollout, envs):
    """Replays MJX's actions in C MuJoCo; returns the largest tooltip gap and flag agreement."""
    classic = mjx_toolgym.make_classic_env(tool)
    worst, agree = 0.0, 0
    for i in envs:
        episode = {k: np.asarray(v[i], np.float64) for k, v in rollout.episodes.items()}
        classic.reset(options={"episode": episode})
        mjx_success = rollout.success[:, i] > 0
        end = int(np.argmax(mjx_success)) if mjx_success.any() else len(mjx_success) - 1
        classic_success = False
        for t in range(end + 1):
            _, _, _, _, info = classic.step(np.asarray(rollout.actions[t, i], np.float64))
            classic_success |= info["success"]
            c_tip, _ = obs_lib.tooltip_pose(np, classic.data.qpos, classic.tooltip_offset)
            m_tip, _ = obs_lib.tooltip_pose(
                np, np.asarray(rollout.qpos[t, i], np.float64), classic.tooltip_offset
            )
            worst = max(worst, float(np.linalg.norm(c_tip - m_tip)))
        agree += classic_success == bool(mjx_success.any())
    return worst, agree


def test_free_motion_matches_classic(expert_rollout):
    tool, _, rollout = expert_rollout
    # Random actions dominate: the tool wanders in free space above the head.
    worst, agree = replay_in_classic(tool, rollout, FREE)
    assert worst <= FREE_TOL, f"{tool}: free-motion gap {worst:.2e} m"
    assert agree == REPLAYED


def test_contact_insertion_matches_classic(expert_rollout):
    tool, _, rollout = expert_rollout
    worst, agree = replay_in_classic(tool, rollout, EXPERT[:REPLAYED])
    assert worst <= CONTACT_TOL, f"{tool}: contact gap {worst:.2e} m"
    assert agree == REPLAYED


def test_jammed_expert_fails_on_both_physics(expert_rollout):
    tool, env, rollout = expert_rollout
    classic = mjx_toolgym.make_classic_env(tool)
    policy = make_expert(env.tool_spec, env.config, env.tooltip_offset, True, JAM_BIAS)
    for i in JAMMED:
        episode = {k: np.asarray(v[i], np.float64) for k, v in rollout.episodes.items()}
        observation, info = classic.reset(options={"episode": episode})
        engaged = False
        for _ in range(env.config.episode_length):
            observation, _, _, _, info = classic.step(policy(observation))
            engaged |= info["success"]
        assert engaged == bool(rollout.success[:, i].max()) == False  # noqa: E712


def test_engagement_and_penetration_match_classic(expert_rollout):
    """MJX's `engaged` and deepest penetration (from its contacts) against classic MuJoCo's.

    Replayed actions, every step up to the episode's end (its first success, where the
    episode terminates, as `replay_in_classic` replays): the expert's insertions end engaged
    on both, their deepest penetrations 5e-8 m apart (measured 2026-12-22 on the open-end
    wrench); the jammed episodes agree until the tooltips split past CONTACT_TOL (at the
    split, the deepest penetrations were at most 5e-6 m apart, the screwdriver's
    JAMMED_PENETRATION_TOL aside), then the bifurcation decides.
    """
    tool, env, rollout = expert_rollout
    classic = mjx_toolgym.make_classic_env(tool)
    ends = {}
    for i in [*EXPERT[:REPLAYED], *JAMMED]:
        episode = {k: np.asarray(v[i], np.float64) for k, v in rollout.episodes.items()}
        classic.reset(options={"episode": episode})
        succeeded = rollout.success[:, i] > 0
        ends[i] = int(np.argmax(succeeded)) if succeeded.any() else len(succeeded) - 1
        for t in range(ends[i] + 1):
            _, _, _, _, info = classic.step(np.asarray(rollout.actions[t, i], np.float64))
            c_tip, _ = obs_lib.tooltip_pose(np, classic.data.qpos, classic.tooltip_offset)
            m_tip, _ = obs_lib.tooltip_pose(
                np, np.asarray(rollout.qpos[t, i], np.float64), classic.tooltip_offset
            )
            split = float(np.linalg.norm(c_tip - m_tip)) > CONTACT_TOL
            if split:
                break
            assert info["engaged"] == bool(rollout.engaged[t, i]), (tool, i, t)
            tolerance = PENETRATION_TOL
            if i in JAMMED:
                tolerance = JAMMED_PENETRATION_TOL.get(tool, PENETRATION_TOL)
            assert info["deepest_penetration"] == pytest.approx(
                float(rollout.deepest[t, i]), abs=tolerance
            ), (tool, i, t)
        assert i in JAMMED or not split, (tool, i, t)
    assert all(rollout.engaged[ends[i], i] for i in EXPERT[:REPLAYED])
