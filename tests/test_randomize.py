"""The physics randomisation: the draws, their effect in MJX and classic MuJoCo alike, the
action delay, the pose noise, the default that changes nothing, and the options' checks.

One MJX program pair serves every MJX test: the open-end wrench with the default set, auto
reset after `EPISODE_LENGTH` steps, started from a crafted pose 6 mm behind the head and
driven slowly onto it, so that the head's size shows where the throat stops. (The engines'
gap grows with the speed of impact, randomised or not: the same push at full speed on the
nominal model splits them by 8e-6 m, this one by 4e-6 m.)
"""

import json
import math

import jax
import numpy as np
import pytest
from conftest import SMALL_BATCH
from policy_files import write_policy
from test_parity import CONTACT_TOL

import mjx_toolgym
from mjx_toolgym import evaluate, randomize, runs
from mjx_toolgym import obs as obs_lib
from mjx_toolgym import train as train_cli
from mjx_toolgym.config import make_train_config
from mjx_toolgym.evaluation.protocol import eval_episodes
from mjx_toolgym.expert import expert_policy
from mjx_toolgym.play import cli as play_cli
from mjx_toolgym.randomize import DRAW_FIELDS, LIMITS, PRESETS, Randomization
from mjx_toolgym.tasks import make_task_config, task_overrides

TOOL = "normal_wrench"
EPISODE_LENGTH = 12
STEPS = 2 * EPISODE_LENGTH  # one auto-reset per env
PUSH = np.array([0.3, 0.0, 0.0, 0.0], np.float32)  # a 2.4 mm lead along the jaws' opening
HEAD_SCALES = (0.9, 1.03, 1.0, 1.02)  # the limits, nominal, and inside the default set
DELAYS = (0.0, 1.0, 2.0, 0.0)
DEFAULT = PRESETS["default"]


def _crafted(episodes, offset):
    """`episodes` (a batch) moved onto a line 6 mm behind an unturned head, at its height."""
    episodes = {k: np.asarray(v).copy() for k, v in episodes.items()}
    episodes["screw_pos"][:] = [0.0, 0.0, 0.01]
    episodes["screw_yaw"][:] = 0.0
    episodes["qpos"][:] = [-0.006 - offset[0], 0.0, 0.01 - offset[2], 0.0]
    episodes["head_scale"][:] = HEAD_SCALES
    episodes["action_delay"][:] = DELAYS
    return episodes


@pytest.fixture(scope="module")
def rollout():
    """(env, the crafted episodes, the states after each of `STEPS` pushes, as numpy)."""
    env = mjx_toolgym.make_env(
        TOOL, randomize="default", episode_length=EPISODE_LENGTH, success_terminates=False
    )

    def start(episode, key):
        state = env.env.reset_to(episode, key, forward=False)
        return state.replace(info={**state.info, "final_obs": state.obs})

    keys = jax.random.split(jax.random.PRNGKey(1), SMALL_BATCH)
    episodes = _crafted(jax.vmap(env.sample_episode)(keys), env.tooltip_offset)
    states = jax.jit(jax.vmap(start))(episodes, jax.random.split(jax.random.PRNGKey(2), 4))
    step = jax.jit(jax.vmap(env.step))
    history = []
    for _ in range(STEPS):
        states = step(states, np.tile(PUSH, (SMALL_BATCH, 1)))
        history.append(jax.tree_util.tree_map(np.asarray, states))
    return env, episodes, history


def _classic_replay(episode, steps):
    """The classic env's (qpos, obs) after each push of `episode`, and the env."""
    env = mjx_toolgym.make_classic_env(
        TOOL, randomize="default", episode_length=EPISODE_LENGTH, success_terminates=False
    )
    env.reset(
        seed=0, options={"episode": {k: np.asarray(v, np.float64) for k, v in episode.items()}}
    )
    qpos, obs = [], []
    for _ in range(steps):
        observation, *_ = env.step(PUSH.astype(np.float64))
        qpos.append(env.data.qpos.copy())
        obs.append(observation)
    return np.stack(qpos), np.stack(obs), env


def _check_within(draws, ranges):
    for name in DRAW_FIELDS:
        low, high = getattr(ranges, name)
        values = np.asarray(draws[name])
        assert np.all((values >= low) & (values <= high)), name
    assert set(np.unique(draws["action_delay"]).tolist()) == {0.0, 1.0, 2.0}


def test_drawn_parameters_lie_within_their_ranges_and_fill_them():
    env = mjx_toolgym.make_env(TOOL, auto_reset=False, randomize="default")
    keys = jax.random.split(jax.random.PRNGKey(0), 256)
    drawn = jax.tree_util.tree_map(np.asarray, jax.vmap(env.sample_episode)(keys))
    _check_within(drawn, DEFAULT)
    for name in randomize.SCALE_FIELDS:
        low, high = getattr(DEFAULT, name)
        assert np.unique(drawn[name]).size == 256  # every env its own
        assert drawn[name].std() > (high - low) / 4, name  # a uniform's is (high - low) / 3.5
    classic = mjx_toolgym.make_classic_env(TOOL, randomize="default")
    rng = np.random.default_rng(0)
    episodes = [classic.sample_episode(rng) for _ in range(256)]
    _check_within({k: [ep[k] for ep in episodes] for k in DRAW_FIELDS}, DEFAULT)


def test_draws_differ_across_envs_and_resets(rollout):
    _, episodes, history = rollout
    first, after = history[0].info["randomize"], history[-1].info["randomize"]
    for name in randomize.SCALE_FIELDS:
        np.testing.assert_array_equal(first[name], np.asarray(episodes[name], np.float32))
        assert np.unique(after[name]).size == SMALL_BATCH, name  # redrawn per env...
        assert not np.any(np.isclose(after[name], first[name])), name  # ...at the auto-reset
    # An ended episode's queue of delayed actions is emptied with it.
    np.testing.assert_array_equal(history[EPISODE_LENGTH - 1].info["randomize"]["actions"], 0.0)


def test_identical_keys_give_identical_draws():
    env = mjx_toolgym.make_env(TOOL, auto_reset=False, randomize="default")
    key = jax.random.PRNGKey(7)
    a, b = env.sample_episode(key), env.sample_episode(key)
    c = env.sample_episode(jax.random.PRNGKey(8))
    for name in DRAW_FIELDS[:-1]:
        assert float(a[name]) == float(b[name]) != float(c[name])
    classic = mjx_toolgym.make_classic_env(TOOL, randomize="default")
    first, _ = classic.reset(seed=3)
    drawn = dict(classic.episode)
    again, _ = classic.reset(seed=3)
    np.testing.assert_array_equal(first, again)  # the pose noise too
    assert all(np.array_equal(drawn[k], classic.episode[k]) for k in DRAW_FIELDS)
    classic.reset(seed=4)
    assert classic.episode["friction"] != drawn["friction"]


def test_mjx_and_classic_agree_on_a_randomised_draw(rollout):
    env, episodes, history = rollout
    offset = env.tooltip_offset
    stops = []
    for i in range(SMALL_BATCH):
        episode = {k: v[i] for k, v in episodes.items()}
        qpos, obs, classic = _classic_replay(episode, EPISODE_LENGTH - 1)
        for t in range(EPISODE_LENGTH - 1):
            mjx_qpos = history[t].pipeline_state.qpos[i].astype(np.float64)
            gap = np.linalg.norm(
                obs_lib.tooltip_pose(np, qpos[t], offset)[0]
                - obs_lib.tooltip_pose(np, mjx_qpos, offset)[0]
            )
            assert gap <= CONTACT_TOL, (i, t, gap)
            # The tooltip's observation has no pose noise; the others' is drawn per engine.
            mjx_obs = history[t].obs[i]
            np.testing.assert_allclose(obs[t][5:10], mjx_obs[5:10], atol=CONTACT_TOL)
            noise = 2 * DEFAULT.ee_pos_noise + CONTACT_TOL
            np.testing.assert_allclose(obs[t][:3], mjx_obs[:3], atol=noise)
            yaws = [math.atan2(o[4], o[3]) for o in (obs[t], mjx_obs)]
            assert abs(yaws[0] - yaws[1]) <= 2 * DEFAULT.ee_yaw_noise + 1e-5
        assert classic.data.ncon > 0  # pushed against the head
        stops.append(obs_lib.tooltip_pose(np, qpos[-1], offset)[0][0])
    # The throat stops on a corner of the head, 9.24 mm x scale from its centre: a smaller
    # head lets the tooltip further on (differences from the scale alone, beyond the gains').
    corner = 0.009238
    assert stops[0] - stops[2] == pytest.approx(corner * (1.0 - HEAD_SCALES[0]), abs=3e-4)
    assert stops[1] < stops[3] < stops[2] < stops[0]


def test_the_action_delay_delays_in_both_physics(rollout):
    _, episodes, history = rollout
    start = episodes["qpos"][:, 0]
    moved = np.stack([h.pipeline_state.qpos[:, 0] for h in history]) - start > 1e-4
    first_move = np.argmax(moved, axis=0)  # the step whose action first took effect
    np.testing.assert_array_equal(first_move, np.asarray(DELAYS, int))
    # Classic MuJoCo: one push, then nothing; it moves the tool d steps later.
    env = mjx_toolgym.make_classic_env(TOOL, randomize={"action_delay": (0, 2)})
    for delay in (0, 1, 2):
        episode = env.sample_episode(np.random.default_rng(0))
        env.reset(options={"episode": {**episode, "action_delay": float(delay)}})
        xs = [env.data.qpos[0]]
        for t in range(4):
            env.step(PUSH if t == 0 else np.zeros(4))
            xs.append(env.data.qpos[0])
        steps = np.diff(xs)
        assert np.argmax(steps > 1e-4) == delay and np.all(steps[:delay] == 0.0)


def test_pose_noise_is_bounded_and_fresh_at_every_observation(rollout):
    _, _, history = rollout
    obs = np.stack([h.obs for h in history])
    qpos = np.stack([h.pipeline_state.qpos for h in history])
    screw = np.stack([h.info["screw_pos"] for h in history])
    ee_error = obs[..., 0:3] - qpos[..., 0:3]
    screw_error = obs[..., 10:13] - screw
    assert np.all(np.abs(ee_error) <= DEFAULT.ee_pos_noise + 1e-6)
    assert np.all(np.abs(screw_error) <= DEFAULT.screw_pos_noise + 1e-6)
    yaw_error = np.arctan2(obs[..., 4], obs[..., 3]) - qpos[..., 3]
    assert np.all(np.abs(yaw_error) <= DEFAULT.ee_yaw_noise + 1e-5)
    assert np.abs(ee_error).max() > DEFAULT.ee_pos_noise / 2  # it is there...
    assert np.all(np.abs(np.diff(screw_error, axis=0)).max(axis=-1) > 0)  # ...and new each step
    # Classic MuJoCo draws it from its generator, within the same bounds.
    env = mjx_toolgym.make_classic_env(TOOL, randomize="default")
    observation, _ = env.reset(seed=1)
    errors = []
    for _ in range(5):
        errors.append(observation[10:13] - env.episode["screw_pos"])
        observation, *_ = env.step(np.zeros(4))
    errors = np.stack(errors)
    assert np.all(np.abs(errors) <= DEFAULT.screw_pos_noise) and np.unique(errors).size == 15


def test_off_by_default_and_none_changes_nothing():
    assert make_task_config().randomize == Randomization() == PRESETS["none"]
    assert not Randomization().enabled and DEFAULT.enabled
    plain = mjx_toolgym.make_env(TOOL, auto_reset=False)
    none = mjx_toolgym.make_env(TOOL, auto_reset=False, randomize="none")
    key = jax.random.PRNGKey(0)
    episode = plain.sample_episode(key)
    assert set(episode) == {"screw_pos", "screw_yaw", "qpos", "noise", "grasp"}
    state = jax.eval_shape(lambda k: plain.reset_to(episode, k, forward=False), key)
    assert "randomize" not in state.info
    # The same program: an env is built from its task config alone, and "none" gives the
    # default's config; with no draw in the state, a step that read one would fail to trace
    # (the plain step is traced and run across the suite, tests/test_env.py).
    assert none.config == plain.config
    classic = mjx_toolgym.make_classic_env(TOOL, randomize="none")
    classic.reset(seed=0)
    assert set(classic.episode) == set(episode) and classic._randomizer is None
    # A default run records no randomisation in its task, so its policy's task is unchanged.
    assert "randomize" not in task_overrides(make_train_config())


@pytest.mark.parametrize(
    "value, message",
    [
        ("wild", r"randomize='wild' is not a preset; choose one of: none, default"),
        ({"frictio": (1, 2)}, r"unknown field 'frictio'; valid fields: friction, head_scale"),
        ({"friction": (0.0, 2.0)}, r"randomize.friction=\(0.0, 2.0\) is out of range: .*0.1"),
        ({"head_scale": (0.8, 1.0)}, r"randomize.head_scale=\(0.8, 1.0\) .*0.9 <= low"),
        ({"head_scale": (1.0, 1.05)}, r"head_scale=\(1.0, 1.05\) .*high <= 1.03"),
        ({"servo_gain": (1.2, 1.1)}, r"servo_gain=\(1.2, 1.1\) .*low <= high"),
        ({"action_delay": (0, 3)}, r"action_delay=\(0, 3\) .*pair of integers .*<= 2"),
        ({"action_delay": (0.5, 1)}, r"action_delay=\(0.5, 1\) .*pair of integers"),
        ({"tool_mass": 1.5}, r"tool_mass=1.5 is out of range: it must be a \(low, high\) pair"),
        ({"ee_pos_noise": -0.001}, r"ee_pos_noise=-0.001 is out of range: .*half-width"),
        (3, r"randomize=3 must be a preset name \(none, default\), a mapping"),
    ],
)
def test_bad_options_fail_with_a_clear_message(value, message):
    with pytest.raises(ValueError, match=message):
        mjx_toolgym.make_env(TOOL, randomize=value)
    with pytest.raises(ValueError, match=message):
        mjx_toolgym.make_classic_env(TOOL, randomize=value)


def test_a_mapping_sets_some_ranges_and_leaves_the_rest_neutral():
    config = make_task_config(randomize={"friction": [0.5, 1.5], "action_delay": [1, 1]})
    assert config.randomize.friction == (0.5, 1.5) and config.randomize.action_delay == (1, 1)
    assert not config.randomize.applies("head_scale") and not config.randomize.noisy
    assert make_task_config(randomize=config.randomize) == config


def test_head_scale_at_its_limits_keeps_every_tool_fitting():
    # The aligned expert seats every tool on the largest and the smallest head, and jamming
    # on the largest (15 degrees off) stays as shallow as the tests accept.
    for tool in mjx_toolgym.TOOLS:
        for scale in LIMITS["head_scale"]:
            for yaw_bias, episodes in ((0.0, 4), (math.radians(15.0), 2)):
                if yaw_bias and scale < 1.0:
                    continue
                env = mjx_toolgym.make_classic_env(tool, randomize={"head_scale": (scale, scale)})
                policy = expert_policy(tool, yaw_bias=yaw_bias)
                successes, deepest = 0, 0.0
                for seed in range(episodes):
                    observation, _ = env.reset(seed=seed)
                    done = False
                    while not done:
                        observation, _, terminated, truncated, info = env.step(policy(observation))
                        done = terminated or truncated
                        if env.data.ncon:
                            dist = env.data.contact.dist[: env.data.ncon]
                            deepest = max(deepest, float(-dist.min()))
                    successes += info["success"]
                assert successes == (0 if yaw_bias else episodes), (tool, scale, yaw_bias)
                assert deepest <= env.tool_spec.max_penetration, (tool, scale, deepest)


def test_train_cli_records_randomize_for_the_run_and_its_policy(tmp_path):
    config, run_dir, _, _ = train_cli.parse_args(["--randomize", "--run-dir", str(tmp_path / "r")])
    assert config.randomize and not train_cli.parse_args([])[0].randomize
    assert runs.config_record(config)["randomize"] is True
    assert task_overrides(config)["randomize"] == "default"
    assert make_task_config(**task_overrides(config)).randomize == DEFAULT
    # The exported policy's task carries it, so evaluate and play judge it on that task.
    path = write_policy(tmp_path / "policy.npz", TOOL, randomize=True)
    args = evaluate.build_parser().parse_args(["--policy", str(path), "--episodes", "2"])
    (job,) = evaluate.plan_jobs(args)
    assert job.task_overrides["randomize"] == "default"
    assert set(DRAW_FIELDS) <= set(job.runs[0][1][0])
    setup = play_cli._setup(play_cli.build_parser().parse_args(["--policy", str(path)]))
    assert setup.env_overrides["randomize"] == "default"


def test_train_cli_refuses_randomize_on_warp(capsys):
    assert train_cli.main(["--randomize", "--impl", "warp"]) == 2
    assert "--randomize=True: the physics randomisation runs on impl 'jax' only" in (
        capsys.readouterr().err
    )


def test_evaluate_and_play_take_randomize(tmp_path):
    args = ["--baseline", "pc", "--tool", "screwdriver", "--episodes", "2", "--randomize"]
    assert evaluate.main([*args, "--out", str(tmp_path)]) == 0
    (row,) = json.loads((tmp_path / "results.json").read_text())["results"]
    assert row["task"]["randomize"] == "default" and row["instances"] == 2
    # Each instance draws its own parameters, from a stream of its own: the instances'
    # poses and noise stay the fixed protocol's, and the draws repeat.
    plain = eval_episodes("screwdriver", 25)
    drawn = eval_episodes("screwdriver", 25, randomize="default")
    again = eval_episodes("screwdriver", 25, randomize="default")
    for a, b, c in zip(plain, drawn, again, strict=True):
        assert all(np.array_equal(a[k], b[k]) for k in a)
        assert all(np.array_equal(b[k], c[k]) for k in b)
    assert len({float(ep["friction"]) for ep in drawn}) == 25
    setup = play_cli._setup(play_cli.build_parser().parse_args(["--randomize"]))
    assert setup.env_overrides["randomize"] == "default"
