"""The MJX env: shapes, noise, auto-reset, the non-finite guard, bad arguments."""

import importlib.util

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import PARITY_BATCH, SMALL_BATCH

import mjx_toolgym
from mjx_toolgym import obs as obs_lib
from mjx_toolgym.tasks import MOVING_GRASP, tool_spec

ROLLOUT_TOOL = "normal_wrench"
NUM_ENVS = SMALL_BATCH
NUM_STEPS = 20
EPISODE_LENGTH = 5  # short episodes, so 20 steps hold several auto-resets


@pytest.fixture(scope="module")
def rollout():
    """A jitted, vmapped reset + 20 random steps of one tool, with auto-reset every 5 steps.

    One tool: the wrapper and the step are the same code for every tool, and every tool's
    physics is stepped (and checked finite) against classic MuJoCo in tests/test_parity.py.
    """
    env = mjx_toolgym.make_env(ROLLOUT_TOOL, episode_length=EPISODE_LENGTH)

    @jax.jit
    def run(key):
        states, history = mjx_toolgym.env.random_rollout(env, key, NUM_ENVS, NUM_STEPS)
        first = jax.vmap(env.reset)(jax.random.split(jax.random.split(key)[0], NUM_ENVS))
        return first, history

    return env, run


def test_shapes_and_finite(rollout):
    env, run = rollout
    first, history = run(jax.random.PRNGKey(0))
    assert first.obs.shape == (NUM_ENVS, env.observation_size)
    assert history.obs.shape == (NUM_STEPS, NUM_ENVS, env.observation_size)
    assert history.reward.shape == (NUM_STEPS, NUM_ENVS)
    assert env.action_size == 4 and env.observation_size == 15
    for leaf in (history.obs, history.reward, history.info["final_obs"], history.done):
        assert bool(jnp.all(jnp.isfinite(leaf)))
    assert set(history.metrics) >= {"success", "pos_error", "yaw_error", "nonfinite"}
    assert float(history.metrics["nonfinite"].sum()) == 0.0
    # The reward is the paper's, of the transition's own errors (at an episode's end, the
    # ended episode's, though obs is already the next one's).
    metrics = history.metrics
    np.testing.assert_allclose(
        history.reward,
        -5.0 * metrics["pos_error"] - 4.0 * metrics["yaw_error"],
        rtol=1e-5,
        atol=1e-6,
    )
    # Observation and physics state stay together through the auto-resets: the observed
    # end-effector is the state's (x, y, z, yaw), the reset's physics state included.
    qpos = np.asarray(history.pipeline_state.qpos)
    np.testing.assert_allclose(history.obs[..., 0:3], qpos[..., 0:3], atol=1e-6)
    yaw = np.stack([np.cos(qpos[..., 3]), np.sin(qpos[..., 3])], axis=-1)
    np.testing.assert_allclose(history.obs[..., 3:5], yaw, atol=1e-5)


def test_noise_bounds_differ_across_envs_and_resets(rollout):
    env, run = rollout
    first, history = run(jax.random.PRNGKey(1))
    spec = env.tool_spec
    noise = np.asarray(history.info["noise"])  # (steps, envs, 3)
    x_min, y_min, x_max, y_max = spec.noise_box
    assert np.all((noise[..., 0] >= x_min) & (noise[..., 0] <= x_max))
    assert np.all((noise[..., 1] >= y_min) & (noise[..., 1] <= y_max))
    assert np.all(np.abs(noise[..., 2]) <= spec.yaw_noise)
    # Different across the envs of one batch.
    assert len(np.unique(np.round(np.asarray(first.info["noise"][:, 2]), 7))) == NUM_ENVS
    # Resampled at every auto-reset: episodes end at steps 5, 10, 15, 20.
    done = np.asarray(history.done)
    assert done[EPISODE_LENGTH - 1].all()
    # The state after the last step of an episode already holds the next episode's noise.
    for t in range(EPISODE_LENGTH - 1, NUM_STEPS - 1, EPISODE_LENGTH):
        assert np.all(noise[t] != noise[t - 1]), f"noise not resampled at step {t}"
        # Within an episode the noise stays fixed.
        assert np.all(noise[t] == noise[t + EPISODE_LENGTH - 1])
    # The transition keeps the true final observation; obs is already the next episode's.
    t = EPISODE_LENGTH - 1
    final_obs, new_obs = history.info["final_obs"][t], history.obs[t]
    assert not np.allclose(final_obs, new_obs)
    assert np.allclose(history.info["final_obs"][t - 1], history.obs[t - 1])


@pytest.mark.parametrize("tool", mjx_toolgym.TOOLS)
def test_every_tools_noise_stays_in_its_bounds(tool, mjx_env):
    env = mjx_env(tool, auto_reset=False).env
    spec = env.tool_spec
    keys = jax.random.split(jax.random.PRNGKey(2), 256)
    noise = np.asarray(jax.vmap(env.sample_episode)(keys)["noise"])
    x_min, y_min, x_max, y_max = spec.noise_box
    assert np.all((noise[:, 0] >= x_min) & (noise[:, 0] <= x_max))
    assert np.all((noise[:, 1] >= y_min) & (noise[:, 1] <= y_max))
    assert np.all(np.abs(noise[:, 2]) <= spec.yaw_noise)
    # The draws fill the box, not a corner of it.
    assert noise[:, 0].max() - noise[:, 0].min() > 0.8 * (x_max - x_min)
    assert noise[:, 2].max() - noise[:, 2].min() > 1.6 * spec.yaw_noise


def test_identical_keys_give_identical_noise(rollout):
    _, run = rollout
    a = run(jax.random.PRNGKey(7))[1].info["noise"]
    b = run(jax.random.PRNGKey(7))[1].info["noise"]
    c = run(jax.random.PRNGKey(8))[1].info["noise"]
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    # Each env's noise comes from its own key: its reset key's first half, then, at the
    # auto-reset, the first half of the key its reset kept (the second half).
    env = rollout[0]
    reset_keys = jax.random.split(jax.random.split(jax.random.PRNGKey(7))[0], NUM_ENVS)
    for i in (0, NUM_ENVS - 1):
        episode_key, kept_key = jax.random.split(reset_keys[i])
        np.testing.assert_allclose(a[0, i], env.sample_episode(episode_key)["noise"], atol=1e-7)
        next_episode_key = jax.random.split(kept_key)[0]
        np.testing.assert_allclose(
            a[EPISODE_LENGTH - 1, i], env.sample_episode(next_episode_key)["noise"], atol=1e-7
        )


def test_observation_layout_and_anchor():
    env = mjx_toolgym.make_env("normal_wrench", auto_reset=False)
    no_anchor = mjx_toolgym.make_env("normal_wrench", auto_reset=False, anchor=False)
    key = jax.random.PRNGKey(3)
    episode = env.sample_episode(key)
    state = env.reset_to(episode, key, forward=False)
    blind = no_anchor.reset_to(episode, key, forward=False)
    layout = env.obs_layout
    assert list(layout) == ["ee_pose", "tooltip_pose", "screw_pose"]
    ee = state.obs[layout["ee_pose"]]
    np.testing.assert_allclose(ee[:3], episode["qpos"][:3], atol=1e-6)
    np.testing.assert_allclose(
        ee[3:], [np.cos(episode["qpos"][3]), np.sin(episode["qpos"][3])], atol=1e-6
    )
    np.testing.assert_array_equal(blind.obs[layout["ee_pose"]], np.zeros(5))
    np.testing.assert_array_equal(blind.obs[5:], state.obs[5:])
    screw = state.obs[layout["screw_pose"]]
    np.testing.assert_allclose(screw[:3], episode["screw_pos"], atol=1e-6)
    # The observed tooltip is off the true one by the noise, rotated into the tool frame.
    true_tip, true_yaw = obs_lib.tooltip_pose(np, np.asarray(episode["qpos"]), env.tooltip_offset)
    observed = state.obs[layout["tooltip_pose"]]
    offset_world = np.asarray(observed[:3]) - true_tip
    c, s = np.cos(true_yaw), np.sin(true_yaw)
    in_tool = np.array(
        [c * offset_world[0] + s * offset_world[1], -s * offset_world[0] + c * offset_world[1]]
    )
    np.testing.assert_allclose(in_tool, episode["noise"][:2], atol=1e-6)
    # Its yaw is off by the yaw noise; the screw's yaw is encoded the same way.
    noisy_yaw = true_yaw + episode["noise"][2]
    np.testing.assert_allclose(observed[3:], [np.cos(noisy_yaw), np.sin(noisy_yaw)], atol=1e-6)
    yaw = episode["screw_yaw"]
    np.testing.assert_allclose(screw[3:], [np.cos(yaw), np.sin(yaw)], atol=1e-6)
    assert env.mj_model is not None and env.mjx_model is not None


def test_nonfinite_state_ends_only_that_episode(mjx_env):
    # The bare env's jitted reset and step at the batch tests/test_parity.py compiles them.
    fns = mjx_env("normal_wrench", auto_reset=False)
    state = fns.reset(jax.random.split(jax.random.PRNGKey(4), PARITY_BATCH))
    qvel = np.asarray(state.pipeline_state.qvel).copy()
    qvel[0] = [np.inf, 0.0, 0.0, 0.0]
    state = state.replace(pipeline_state=state.pipeline_state.replace(qvel=qvel))
    stepped = fns.step(state, np.zeros((PARITY_BATCH, 4), np.float32))
    others = [0.0] * (PARITY_BATCH - 1)
    assert np.asarray(stepped.metrics["nonfinite"]).tolist() == [1.0, *others]
    assert np.asarray(stepped.done).tolist() == [1.0, *others]
    assert np.asarray(stepped.info["truncated"]).tolist() == [1.0, *others]
    assert np.all(np.isfinite(stepped.obs)) and np.all(np.isfinite(stepped.reward))
    # The diverged env keeps its last finite state (the pose it was in), not another one.
    np.testing.assert_array_equal(stepped.pipeline_state.qpos[0], state.pipeline_state.qpos[0])


def test_deepest_penetration_is_kept_within_an_episode_only(mjx_env):
    # The bare env's program again (tests/test_parity.py's batch): nothing new compiles.
    fns = mjx_env("normal_wrench", auto_reset=False)
    state = fns.reset(jax.random.split(jax.random.PRNGKey(5), PARITY_BATCH))
    # Half the envs are mid-episode with a deep contact behind them, half start an episode
    # (as the auto-reset leaves them: episode_step 0, the ended episode's metrics).
    step = np.where(np.arange(PARITY_BATCH) % 2 == 0, 3, 0).astype(np.int32)
    deep = np.full(PARITY_BATCH, 4e-4, np.float32)
    state = state.replace(
        metrics={**state.metrics, "deepest_penetration": deep},
        info={**state.info, "episode_step": step},
    )
    stepped = fns.step(state, np.zeros((PARITY_BATCH, 4), np.float32))
    np.testing.assert_array_equal(stepped.metrics["penetration"], 0.0)  # in free space
    deepest = np.asarray(stepped.metrics["deepest_penetration"])
    np.testing.assert_array_equal(deepest, np.where(step > 0, deep, 0.0))
    assert {"engaged", "penetration", "deepest_penetration"} <= set(stepped.metrics)


def test_bad_arguments_name_the_value():
    with pytest.raises(ValueError, match=r"'hammer'.*normal_wrench, pipe_wrench"):
        mjx_toolgym.make_env("hammer")
    with pytest.raises(ValueError, match="unknown task option 'episode_lenght'"):
        mjx_toolgym.make_env("screwdriver", episode_lenght=10)
    with pytest.raises(ValueError, match="episode_length=0"):
        mjx_toolgym.make_env("screwdriver", episode_length=0)
    with pytest.raises(ValueError, match="noise_scale=-1"):
        mjx_toolgym.make_classic_env("screwdriver", noise_scale=-1)
    with pytest.raises(ValueError, match="start_z_range"):
        mjx_toolgym.make_env("pipe_wrench", start_z_range=(0.0, 0.01))
    with pytest.raises(ValueError, match="failed to load"):
        mjx_toolgym.make_env("pipe_wrench", model_path=__file__)
    assert tool_spec("screwdriver").screw == "slot"
    with pytest.raises(ValueError, match=r"impl='cpp': choose one of jax, warp"):
        mjx_toolgym.make_env("screwdriver", impl="cpp")
    with pytest.raises(ValueError, match=r"warp_num_envs=None: impl 'warp' needs"):
        mjx_toolgym.make_env("screwdriver", impl="warp")
    with pytest.raises(ValueError, match=r"warp_num_envs=0: must be a positive integer"):
        mjx_toolgym.make_env("screwdriver", impl="warp", warp_num_envs=0)
    with pytest.raises(ValueError, match=r"warp_num_envs=8: only impl 'warp' takes it"):
        mjx_toolgym.make_env("screwdriver", warp_num_envs=8)
    if importlib.util.find_spec("warp") is None:  # the line a user without warp-lang gets
        with pytest.raises(ValueError, match=r"impl='warp': warp is not importable .*warp-lang"):
            mjx_toolgym.make_env("screwdriver", impl="warp", warp_num_envs=8)


@pytest.mark.slow
@pytest.mark.parametrize("grasp", ["fixed", "moving"])
def test_warp_env_steps_as_the_jax_env(grasp):
    """The env on MuJoCo Warp (its CPU device here) gives the JAX env's rollout.

    Needs warp-lang (not a dependency: `pip install warp-lang==1.18.0`, the version MJX pins);
    its first CPU kernel build takes minutes. Auto-resets every 5 steps are inside the run.
    With the moving grasp each env's model holds the tool elsewhere (per-env `body_pos` and
    `body_quat` under `vmap`); Warp must place it as JAX does.
    """
    pytest.importorskip("warp")
    overrides = MOVING_GRASP if grasp == "moving" else {}
    rollouts = {}
    for impl, sizes in (("jax", {}), ("warp", {"warp_num_envs": 4})):
        env = mjx_toolgym.make_env(
            "normal_wrench", episode_length=5, impl=impl, **sizes, **overrides
        )
        run = jax.jit(lambda key, env=env: mjx_toolgym.env.random_rollout(env, key, 4, 12)[1])
        rollouts[impl] = run(jax.random.PRNGKey(3))
    jax_run, warp_run = rollouts["jax"], rollouts["warp"]
    assert float(jnp.sum(jax_run.done)) >= 8  # two resets per env
    np.testing.assert_allclose(warp_run.reward, jax_run.reward, atol=1e-4)
    np.testing.assert_allclose(warp_run.pipeline_state.qpos, jax_run.pipeline_state.qpos, atol=1e-4)
    np.testing.assert_array_equal(warp_run.done, jax_run.done)
    # Body positions (the tool's included) after every step, not only the joints.
    np.testing.assert_allclose(warp_run.pipeline_state.xpos, jax_run.pipeline_state.xpos, atol=1e-4)
    if grasp == "moving":  # the grasps differ between envs, so the check above has teeth
        assert float(jnp.std(jax_run.info["grasp"][0, :, 2])) > 1e-3


def test_moving_grasp_key_shares_no_block_with_the_episode_draw():
    # threefry builds element i of a draw of `key` from the block `fold_in(key, i)` (the XOR
    # of its two words): the grasp's key must come from none of them.
    env = mjx_toolgym.make_env("normal_wrench", auto_reset=False, **MOVING_GRASP)
    key = jax.random.PRNGKey(3)
    bits = set(np.asarray(jax.random.bits(key, (11,), jnp.uint32)).tolist())
    blocks = [np.asarray(jax.random.fold_in(key, i)) for i in range(20)]
    reused = [i for i, block in enumerate(blocks) if int(block[0] ^ block[1]) in bits]
    assert reused == list(range(11))  # the premise: blocks 0-10 are the draw's
    grasp = env.sample_episode(key)["grasp"]
    expected_u = jax.random.uniform(blocks[11], (3,))
    np.testing.assert_allclose(grasp[0], -0.003 + 0.006 * expected_u[0], rtol=1e-5)
