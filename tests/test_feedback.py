"""The contact feedback (mjx_toolgym.feedback): the wrist force/torque reading, the previous
action and the pose history in the observation, in classic MuJoCo and MJX alike; the
default that changes nothing; the asymmetric critic; the options' checks."""

from __future__ import annotations

import dataclasses
import json
import math
import re
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import toy_env
from conftest import SMALL_BATCH
from test_parity import FREE_TOL

import mjx_toolgym
from mjx_toolgym import evaluate, feedback, training
from mjx_toolgym import obs as obs_lib
from mjx_toolgym import policy as policy_lib
from mjx_toolgym import train as train_cli
from mjx_toolgym._cli import UsageError
from mjx_toolgym.bench.kernels import learner_inputs
from mjx_toolgym.classic import make_classic_env
from mjx_toolgym.config import make_train_config
from mjx_toolgym.evaluation.protocol import policy_label
from mjx_toolgym.policy import export_policy, load_policy, policy_task, task_observation_size
from mjx_toolgym.sac import fused, networks, replay, trainer, update
from mjx_toolgym.tasks import FEEDBACK_OPTIONS, MOVING_GRASP, make_task_config, task_overrides

TOOL = "normal_wrench"
ACTIONS = np.array(
    [
        [0.5, -0.25, 0.1, 0.3],
        [1.5, 0.0, -2.0, -0.4],  # clipped to [-1, 1] as the env applies it
        [0.0, 0.5, 0.25, 0.0],
        [-0.3, -0.3, 0.0, 1.0],
    ]
)
ALL_ON = {"wrist_ft": True, "prev_action": True, "pose_history": 2}
WRENCH_TOL = 1e-5
"""The scaled wrench's MJX-to-classic gap in free motion (measured up to 2e-7 over a step of
readings near 0.02); a wrist site left where the moving grasp put the tool is off by 1e-4."""


def test_the_default_observation_is_the_papers_15_numbers():
    env = make_classic_env(TOOL)
    assert env.observation_space.shape == (15,) and env.obs_layout == obs_lib.OBS_LAYOUT
    assert env.model.nsensor == 0
    assert make_classic_env(TOOL, wrist_ft=True).model.nsite == env.model.nsite + 1
    assert mjx_toolgym.make_env(TOOL).observation_size == obs_lib.OBSERVATION_SIZE == 15
    on = make_classic_env(TOOL, **ALL_ON)
    obs, _ = env.reset(seed=3)
    obs_on, _ = on.reset(seed=3)
    assert obs.shape == (15,)
    # The sensors and their site change no physics: the first 15 numbers stay the same.
    np.testing.assert_array_equal(obs_on[:15], obs)
    for action in ACTIONS:
        obs, *_ = env.step(action)
        obs_on, *_ = on.step(action)
        np.testing.assert_array_equal(obs_on[:15], obs)


@pytest.mark.parametrize(
    "options, size, parts",
    [
        ({"wrist_ft": True}, 21, {"wrench": (15, 21)}),
        ({"prev_action": True}, 19, {"prev_action": (15, 19)}),
        ({"pose_history": 3}, 27, {"pose_history": (15, 27)}),
        (ALL_ON, 33, {"wrench": (15, 21), "prev_action": (21, 25), "pose_history": (25, 33)}),
    ],
    ids=["wrist_ft", "prev_action", "pose_history", "all"],
)
def test_each_option_appends_its_part(options, size, parts):
    config = make_task_config(**options)
    assert feedback.observation_size(config) == size
    layout = feedback.observation_layout(config)
    assert {k: (s.start, s.stop) for k, s in layout.items() if k not in obs_lib.OBS_LAYOUT} == parts
    env = make_classic_env(TOOL, **options)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.shape == obs.shape == (size,)
    assert env.obs_layout == layout


def _expected_history(poses, k):
    """The k poses before the newest of `poses`, newest first, padded with the first."""
    return np.array([poses[max(len(poses) - 1 - i, 0)] for i in range(k)])


def test_prev_action_and_pose_history_follow_a_scripted_sequence():
    env = make_classic_env(TOOL, prev_action=True, pose_history=3)
    layout = env.obs_layout
    for seed in (0, 1):  # the second reset starts afresh
        obs, _ = env.reset(seed=seed)
        poses = [env.data.qpos[:4].copy()]
        assert not obs[layout["prev_action"]].any()
        history = obs[layout["pose_history"]].reshape(3, 4)
        np.testing.assert_array_equal(history, np.tile(poses[0], (3, 1)))
        for action in ACTIONS:
            obs, *_ = env.step(action)
            np.testing.assert_array_equal(obs[layout["prev_action"]], np.clip(action, -1, 1))
            history = obs[layout["pose_history"]].reshape(3, 4)
            np.testing.assert_array_equal(history, _expected_history(poses, 3))
            poses.append(env.data.qpos[:4].copy())
        # The anchor's pose is the newest of them: the history shows it one step later.
        np.testing.assert_array_equal(history[0], poses[-2])


def test_without_the_anchor_the_history_is_zeros_as_the_pose_is():
    env = make_classic_env(TOOL, anchor=False, pose_history=2, prev_action=True)
    env.reset(seed=0)
    obs, *_ = env.step(ACTIONS[0])
    assert not obs[env.obs_layout["pose_history"]].any()
    assert not obs[env.obs_layout["ee_pose"]].any()
    np.testing.assert_array_equal(obs[env.obs_layout["prev_action"]], ACTIONS[0])


def test_the_history_shows_the_pose_noise_its_observation_had():
    env = make_classic_env(TOOL, pose_history=1, randomize={"ee_pos_noise": 0.01})
    obs, _ = env.reset(seed=0)
    shown = obs[env.obs_layout["ee_pose"]][:3]
    obs, *_ = env.step(ACTIONS[0])
    np.testing.assert_array_equal(obs[env.obs_layout["pose_history"]][:3], shown)


def _pressed_episode(env):
    """The open-end wrench 6 mm behind an unturned head at its height, no tooltip noise."""
    offset = env.tooltip_offset
    return {
        "screw_pos": np.array([0.0, 0.0, 0.01]),
        "screw_yaw": np.array(0.0),
        "qpos": np.array([-0.006 - offset[0], 0.0, 0.01 - offset[2], 0.0]),
        "noise": np.zeros(3),
    }


def test_the_wrist_reads_zero_at_rest_and_the_push_when_pressed_onto_the_head():
    env = make_classic_env(TOOL, wrist_ft=True, success_terminates=False)
    part = env.obs_layout["wrench"]
    obs, _ = env.reset(seed=0)
    # At rest, out of contact and with gravity off (docs/TASKS.md), nothing loads the mount.
    assert np.abs(obs[part]).max() < 1e-9
    obs, *_ = env.step(np.zeros(4))
    assert np.abs(obs[part]).max() < 1e-9
    env.reset(options={"episode": _pressed_episode(env)})
    for _ in range(15):
        obs, _, _, _, info = env.step(np.array([0.3, 0.0, 0.0, 0.0]))
    assert info["penetration"] > 0  # the throat is on the head
    force = obs[part][:3] * feedback.FORCE_SCALE
    torque = obs[part][3:] * feedback.TORQUE_SCALE
    # The servo's lead of 0.3 x 8 mm at 2500 N/m: 6 N along the jaws, the head pushing back.
    assert 4.0 < abs(force[0]) < 8.0 and np.abs(force[1:]).max() < 0.2 * abs(force[0])
    # ... 5 cm below the flange: about 0.3 N m about y.
    assert 0.2 < abs(torque[1]) < 0.4


def test_the_wrist_stays_at_the_flange_under_the_moving_grasp():
    env = make_classic_env(TOOL, wrist_ft=True, **MOVING_GRASP)
    site = env.model.site(feedback.WRIST_SITE).id
    for seed in (0, 1):
        env.reset(seed=seed)
        assert np.abs(env.episode["grasp"]).min() > 0
        yaw = env.data.qpos[3]
        np.testing.assert_allclose(env.data.site_xpos[site], env.data.qpos[:3], atol=1e-12)
        rz = [[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]]
        np.testing.assert_allclose(env.data.site_xmat[site].reshape(3, 3), rz, atol=1e-12)


def _numpy_episodes(states) -> dict:
    info = states.info
    episode = {name: np.asarray(info[name]) for name in ("screw_pos", "screw_yaw", "noise")}
    return {
        "qpos": np.asarray(states.pipeline_state.qpos),
        "grasp": np.asarray(info["grasp"]),
        **episode,
    }


def _classic_run(options, episode, actions):
    """The classic env's observations from `episode` through `actions` (the first at reset)."""
    env = make_classic_env(TOOL, **options)
    obs, _ = env.reset(options={"episode": episode})
    return [obs] + [env.step(action)[0] for action in actions]


ONE_STEP = {**ALL_ON, **MOVING_GRASP, "episode_length": 1}
"""Every option, the moving grasp (the MJX env moves the wrist site per env) and episodes of
one step, so that one compiled step is a step and an auto-reset."""


@pytest.fixture(scope="module")
def one_step(mjx_env):
    """The MJX env of `ONE_STEP`, `SMALL_BATCH` envs started and stepped once by `ACTIONS[1]`
    (past the bounds: the env clips it).

    Started as the auto-reset starts an episode (no forward pass, whose program would cost as
    much as the step's): the observation reads only qpos, and a tool at rest reads no wrench.
    """
    fns = mjx_env(TOOL, **ONE_STEP)
    bare = fns.env.unwrapped

    def start(key):
        state = bare.reset_to(bare.sample_episode(key), key, forward=False)
        return state.replace(info={**state.info, "final_obs": state.obs})

    keys = jax.random.split(jax.random.PRNGKey(5), SMALL_BATCH)
    states = jax.jit(jax.vmap(start))(keys)
    actions = jnp.tile(jnp.asarray(ACTIONS[1], jnp.float32), (SMALL_BATCH, 1))
    return fns.env, states, fns.step(states, actions)


def test_the_mjx_env_observes_as_the_classic_one_under_the_moving_grasp(one_step):
    env, states, stepped = one_step
    assert env.observation_size == 33 and states.obs.shape == (SMALL_BATCH, 33)
    assert env.obs_layout == make_classic_env(TOOL, **ALL_ON).obs_layout
    wrench = env.obs_layout["wrench"]
    rest = np.r_[0 : wrench.start, wrench.stop : 33]
    episodes = _numpy_episodes(states)
    assert np.abs(episodes["grasp"]).min() > 0
    loaded = 0.0
    for i in range(SMALL_BATCH):
        classic = _classic_run(ONE_STEP, {k: v[i] for k, v in episodes.items()}, ACTIONS[1:2])
        # The step's observation is `final_obs`: the step ended the episode.
        for mjx_obs, c_obs in zip((states.obs, stepped.info["final_obs"]), classic, strict=True):
            mjx_obs = np.asarray(mjx_obs[i])
            np.testing.assert_allclose(mjx_obs[rest], c_obs[rest], atol=FREE_TOL)
            np.testing.assert_allclose(mjx_obs[wrench], c_obs[wrench], atol=WRENCH_TOL)
        loaded = max(loaded, float(np.abs(classic[-1][wrench]).max()))
    assert loaded > 0.01  # the accelerating tool loads the mount: the readings are not zeros


def test_the_mjx_auto_reset_starts_the_feedback_afresh(one_step):
    env, states, stepped = one_step
    assert np.asarray(stepped.done).all()
    # The carried feedback keeps its structure through the step: a scan can carry it.
    assert jax.tree_util.tree_structure(stepped) == jax.tree_util.tree_structure(states)
    assert stepped.info["feedback"]["prev_action"].shape == (SMALL_BATCH, 4)
    assert stepped.info["feedback"]["poses"].shape == (SMALL_BATCH, 2, 4)
    layout, fresh = env.obs_layout, np.asarray(stepped.obs)
    ended = np.asarray(stepped.info["final_obs"])
    clipped = np.clip(ACTIONS[1], -1, 1).astype(np.float32)
    np.testing.assert_array_equal(
        ended[:, layout["prev_action"]], np.tile(clipped, (SMALL_BATCH, 1))
    )
    # A new episode: at rest (no wrench), no previous action, every entry the reset pose.
    assert not fresh[:, layout["wrench"]].any() and not fresh[:, layout["prev_action"]].any()
    np.testing.assert_array_equal(
        fresh[:, layout["pose_history"]].reshape(SMALL_BATCH, 2, 4),
        np.repeat(np.asarray(stepped.pipeline_state.qpos)[:, None, :4], 2, 1),
    )
    assert not np.allclose(fresh[:, layout["ee_pose"]], ended[:, layout["ee_pose"]])


@pytest.mark.slow  # a second MJX reset and step to compile (about 25 s on 2 cores)
def test_mjx_and_classic_agree_on_the_feedback(mjx_env):
    """Four steps from the same episodes; the fourth ends them (episode_length 4), so the
    MJX env's auto-reset starts its feedback afresh."""
    options = {**ALL_ON, "episode_length": len(ACTIONS)}
    fns = mjx_env(TOOL, **options)
    states = fns.reset(jax.random.split(jax.random.PRNGKey(5), SMALL_BATCH))
    episodes = _numpy_episodes(states)
    observed = [np.asarray(states.obs)]
    for action in ACTIONS:
        states = fns.step(states, jnp.tile(jnp.asarray(action, jnp.float32), (SMALL_BATCH, 1)))
        # The episode's last observation is `final_obs`: `obs` is the next episode's first.
        observed.append(np.asarray(states.info["final_obs"]))
    assert np.asarray(states.done).all()
    layout = fns.env.obs_layout
    wrench = layout["wrench"]
    rest = np.r_[0 : wrench.start, wrench.stop : observed[0].shape[-1]]
    moved = 0.0
    for i in range(SMALL_BATCH):
        env = make_classic_env(TOOL, **options)
        obs, _ = env.reset(options={"episode": {k: v[i] for k, v in episodes.items()}})
        classic = [obs]
        for action in ACTIONS:
            classic.append(env.step(action)[0])
        for mjx_obs, c_obs in zip(observed, classic, strict=True):
            np.testing.assert_allclose(mjx_obs[i, rest], c_obs[rest], atol=FREE_TOL)
            np.testing.assert_allclose(mjx_obs[i, wrench], c_obs[wrench], atol=WRENCH_TOL)
            moved = max(moved, float(np.abs(c_obs[wrench]).max()))
    assert moved > 0.01  # the accelerating tool loads the mount: the readings are not zeros
    fresh = np.asarray(states.obs)
    # A new episode: at rest (no wrench), no previous action, every entry the reset pose.
    assert not fresh[:, wrench].any() and not fresh[:, layout["prev_action"]].any()
    poses = fresh[:, layout["pose_history"]].reshape(SMALL_BATCH, 2, 4)
    ee = fresh[:, layout["ee_pose"]]
    np.testing.assert_allclose(poses[:, :, :3], np.repeat(ee[:, None, :3], 2, 1), atol=1e-6)
    yaw = np.arctan2(ee[:, 4], ee[:, 3])
    np.testing.assert_allclose(poses[:, :, 3], np.repeat(yaw[:, None], 2, 1), atol=1e-5)


def test_task_overrides_record_the_options_only_where_on():
    assert not set(FEEDBACK_OPTIONS) & set(task_overrides(make_train_config()))
    config = make_train_config(wrist_ft=True, pose_history=2)
    overrides = task_overrides(config)
    assert overrides["wrist_ft"] is True and overrides["pose_history"] == 2
    assert "prev_action" not in overrides
    flags = ["--wrist-ft", "--prev-action", "--pose-history", "3", "--episode-length", "160"]
    config, *_ = train_cli.parse_args([*flags, "--moving-grasp", "--asymmetric-critic"])
    assert (config.wrist_ft, config.prev_action, config.pose_history) == (True, True, 3)
    assert config.asymmetric_critic and config.moving_grasp
    task = make_task_config(**task_overrides(config))
    assert task.wrist_ft and task.prev_action
    assert (task.pose_history, task.episode_length) == (3, 160)
    # The asymmetric critic is the trainer's, not the task's: the observation has no grasp.
    assert "asymmetric_critic" not in task_overrides(config)


@pytest.mark.parametrize(
    "options, message",
    [
        ({"pose_history": -1}, "pose_history=-1 is out of range: it must be in [0, 16]"),
        ({"pose_history": 17}, "pose_history=17 is out of range: it must be in [0, 16]"),
        ({"pose_history": 2.0}, "pose_history=2.0 must be an integer"),
        ({"pose_history": True}, "pose_history=True must be an integer"),
        ({"wrist_ft": "yes"}, "wrist_ft='yes' must be True or False"),
        ({"prev_action": 1}, "prev_action=1 must be True or False"),
    ],
)
def test_bad_feedback_options_fail_with_a_clear_message(options, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        make_task_config(**options)


def test_the_asymmetric_critic_needs_the_moving_grasp(capsys):
    with pytest.raises(ValueError, match=r"asymmetric_critic=True: .*set moving_grasp=True"):
        make_train_config(asymmetric_critic=True)
    assert make_train_config(asymmetric_critic=True, moving_grasp=True).asymmetric_critic
    assert train_cli.main(["--asymmetric-critic"]) == 2
    assert "--asymmetric-critic=True" in capsys.readouterr().err


def test_the_train_cli_names_a_bad_pose_history(capsys):
    assert train_cli.main(["--pose-history", "-1"]) == 2
    err = capsys.readouterr().err
    assert "--pose-history=-1 is out of range: it must be in [0, 16]" in err
    assert err.count("\n") == 1  # one line, no traceback


def _actor(inputs, hidden=(16, 16)):
    rng = np.random.default_rng(0)
    sizes = [inputs, *hidden, 8]
    return {
        "params": {
            "MLP_0": {
                f"Dense_{i}": {
                    "kernel": rng.normal(0.0, a**-0.5, (a, b)).astype(np.float32),
                    "bias": np.zeros(b, np.float32),
                }
                for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True))
            }
        }
    }


def test_the_policy_file_records_the_options_and_evaluate_rebuilds_the_task(tmp_path):
    config = make_train_config(tool=TOOL, hidden=(16, 16), prev_action=True, pose_history=2)
    norm = types.SimpleNamespace(mean=np.zeros(27), var=np.ones(27))
    path = export_policy(tmp_path / "policy.npz", _actor(27), norm, config)
    policy = load_policy(path)
    assert policy.observation_size == task_observation_size(policy) == 27
    assert policy.metadata["obs_layout"]["pose_history"] == [19, 27]
    task = policy_task(policy, {})
    assert task["prev_action"] is True and task["pose_history"] == 2
    env = make_classic_env(TOOL, **task)
    obs, _ = env.reset(seed=0)
    assert policy(obs).shape == (4,)
    (loaded,) = evaluate._load_policies([str(path)], None)
    assert loaded.observation_size == 27
    # A row of its own in evaluate's tables, beside the same method without the feedback.
    assert policy_label(loaded) == "SAC (previous action, 2 past poses)"
    # The relative encoding appends its 10 numbers after the whole observation.
    relative = dataclasses.replace(config, features="relative")
    norm = types.SimpleNamespace(mean=np.zeros(37), var=np.ones(37))
    path = export_policy(tmp_path / "relative.npz", _actor(37), norm, relative)
    assert load_policy(path)(obs).shape == (4,)


def _rewrite_metadata(path, **changes):
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    metadata = {**json.loads(arrays["metadata"].tobytes().decode()), **changes}
    arrays["metadata"] = np.frombuffer(json.dumps(metadata).encode(), np.uint8)
    np.savez(path, **arrays)


def test_a_policy_whose_task_gives_another_observation_is_refused(tmp_path):
    config = make_train_config(tool=TOOL, hidden=(16, 16))
    norm = types.SimpleNamespace(mean=np.zeros(15), var=np.ones(15))
    path = export_policy(tmp_path / "policy.npz", _actor(15), norm, config)
    # Off, the options leave the file's record as it is without them.
    recorded = load_policy(path).metadata
    assert not set(policy_lib.RECORDED_WHERE_ON) & set(recorded["train_config"])
    assert not set(FEEDBACK_OPTIONS) & set(recorded["task_overrides"])
    assert recorded["observation_size"] == 15 and policy_label(load_policy(path)) == "SAC"
    _rewrite_metadata(path, task_overrides={**recorded["task_overrides"], "pose_history": 2})
    with pytest.raises(UsageError, match=r"size 15; the task it records gives 23"):
        evaluate._load_policies([str(path)], None)
    _rewrite_metadata(path, task_overrides={**recorded["task_overrides"], "pose_history": -2})
    with pytest.raises(UsageError, match=r"recorded task is not a valid task \(pose_history=-2"):
        evaluate._load_policies([str(path)], None)


def test_the_exported_actor_of_an_asymmetric_critic_has_no_grasp_input(tmp_path):
    config = make_train_config(
        tool=TOOL, hidden=(16, 16), moving_grasp=True, asymmetric_critic=True
    )
    norm = types.SimpleNamespace(mean=np.zeros(15), var=np.ones(15))
    policy = load_policy(export_policy(tmp_path / "policy.npz", _actor(15), norm, config))
    assert policy.observation_size == policy.metadata["input_size"] == 15
    assert set(policy.metadata["obs_layout"]) == set(obs_lib.OBS_LAYOUT)
    assert policy.metadata["train_config"]["asymmetric_critic"] is True


def test_the_critic_extra_is_the_grasp_scaled_by_its_ranges():
    assert training.make_critic_extra(make_train_config(moving_grasp=True)) is None
    extra = training.make_critic_extra(make_train_config(moving_grasp=True, asymmetric_critic=True))
    grasp = jnp.asarray([[0.003, -0.0015, math.radians(3.0)]])
    state = types.SimpleNamespace(info={"grasp": grasp})
    assert extra.size == training.GRASP_SIZE == 3
    np.testing.assert_allclose(extra.fn(state), [[1.0, -0.5, 1.0]], rtol=1e-6)


TOY = dict(
    num_envs=2,
    total_steps=16,
    steps_per_epoch=8,
    batch_size=8,
    grad_steps_per_env_step=0,  # collection only: no gradient step to compile
    buffer_capacity=64,
    warmup_steps=8,
    learning_starts=8,
    hidden=(16,),
    eval_episodes=2,
)
TOY_EXTRA = trainer.CriticExtra(fn=lambda s: jnp.stack([s.info["t"] / 4.0] * 3, -1), size=3)
"""On the toy env (observation [t / 4, 0, 0]): t / 4 three times, the obs's first number."""


def _first_kernel(params):
    tree = params["params"]
    while "kernel" not in tree:
        tree = tree[sorted(tree)[0]]
    return tree["kernel"]


@pytest.mark.parametrize("n_step", [1, 2])
def test_the_replay_keeps_the_critics_extra_beside_each_transition(n_step):
    env = toy_env.ToyEnv()
    config = make_train_config(**TOY, n_step=n_step)
    fns = trainer.make_train_fns(config, env, eval_env=env, critic_extra=TOY_EXTRA)
    state, _ = jax.jit(fns.epoch)(jax.jit(fns.init)(jax.random.PRNGKey(0)))
    obs, act = toy_env.OBS_SIZE, toy_env.ACTION_SIZE
    assert _first_kernel(state.actor_params).shape[-2] == obs
    assert _first_kernel(state.critic_params).shape[-2] == obs + 3 + act
    width = replay.row_width(obs, act, discounted=n_step > 1) + 3
    assert state.replay.rows.shape[-1] == width and state.replay.extra_size == 3
    rows, filled = state.replay.data, int(state.replay.size)
    assert filled > 0 and np.ptp(rows.obs[:filled, 0]) > 0
    # A transition's extra is the state's before its (first) step, as its obs is.
    np.testing.assert_allclose(rows.critic_extra[:filled], np.tile(rows.obs[:filled, :1], 3))
    # Without one: the critics see the actor's inputs, and the rows hold no extra column.
    plain = make_train_config(**TOY, n_step=n_step)
    bare = jax.eval_shape(
        trainer.make_train_fns(plain, env, eval_env=env).init, jax.random.PRNGKey(0)
    )
    assert _first_kernel(bare.critic_params).shape[-2] == obs + act
    assert bare.replay.rows.shape[-1] == width - 3 and bare.replay.extra_size == 0


LEARNER = make_train_config(batch_size=16, hidden=(16,), learner="fused")


@pytest.fixture(scope="module")
def learner_with_extra():
    """`bench.kernels.learner_inputs`'s state and batch, the critics taking 3 more inputs."""
    nets, optimizers, state, batch = learner_inputs(LEARNER, obs_size=3, action_size=2)
    init = jax.jit(networks.init_params, static_argnums=(0, 2, 3, 4))
    _, critic = init(nets, jax.random.PRNGKey(1), 3, 2, 3)
    state = state.replace(
        critic_params=critic,
        target_critic_params=jax.tree_util.tree_map(lambda x: 0.9 * x + 0.01, critic),
        critic_opt=optimizers.critic.init(critic),
    )
    extra = jax.random.uniform(jax.random.PRNGKey(2), (LEARNER.batch_size, 3), minval=-1)
    return nets, optimizers, state, batch.replace(critic_extra=extra)


@pytest.mark.parametrize("order", ["sequential", "simultaneous"])
def test_both_learners_give_the_critics_the_extra_alike(order, learner_with_extra):
    config = dataclasses.replace(LEARNER, update_order=order)
    nets, optimizers, state, batch = learner_with_extra
    key = jax.random.PRNGKey(7)

    @jax.jit
    def plain(batch):
        return update.sac_gradient_step(config, nets, optimizers, state, batch, key)[1]

    @jax.jit
    def fused_step(batch):
        learner, unravel = fused.flatten(state)
        target_entropy = update.target_entropy_at(config, state.env_steps)
        return fused.gradient_step(
            config, nets, optimizers, unravel, learner, batch, key, target_entropy
        )[1]

    metrics = plain(batch)
    for name, value in fused_step(batch).items():
        np.testing.assert_allclose(value, metrics[name], rtol=1e-5, atol=1e-6, err_msg=name)
    # The extra is read: other extras give other critic values and losses.
    moved = plain(batch.replace(critic_extra=-batch.critic_extra))
    assert not np.isclose(moved["critic_loss"], metrics["critic_loss"])
    assert not np.isclose(moved["actor_loss"], metrics["actor_loss"])
