"""The classic-MuJoCo training envs and the SAC's host epoch (impl "classic")."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest
from train_runs import TINY as CLI_TINY
from train_runs import run_cli

from mjx_toolgym.classic import make_classic_env
from mjx_toolgym.classic_batch import BatchedClassicEnv, unsupported_options
from mjx_toolgym.config import make_train_config
from mjx_toolgym.sac import host
from mjx_toolgym.tasks import make_task_config

TINY_STEPS = CLI_TINY["total_steps"]

TINY = {
    "impl": "classic",
    "num_envs": 4,
    "total_steps": 40,
    "steps_per_epoch": 5,
    "batch_size": 16,
    "grad_steps_per_env_step": 1,
    "buffer_capacity": 256,
    "warmup_steps": 20,
    "learning_starts": 20,
    "hidden": (16, 16),
    "eval_episodes": 2,
}


def _reference_envs(batch: BatchedClassicEnv, tool: str, **overrides):
    """One `ClassicToolEnv` per env of `batch`, each restarted on an episode `batch` starts too."""
    refs, first = [], []
    for index in range(batch.num_envs):
        episode = batch.sample_episode()
        batch.reset_env(index, episode)
        ref = make_classic_env(tool, **overrides)
        first.append(ref.reset(options={"episode": episode})[0])
        refs.append(ref)
    return refs, np.stack(first)


@pytest.mark.parametrize("tool", ["normal_wrench", "screwdriver"])
def test_steps_like_the_classic_env_through_the_episode_end(tool):
    overrides = {"episode_length": 12}
    batch = BatchedClassicEnv(tool, make_task_config(**overrides), 3, seed=5)
    refs, first = _reference_envs(batch, tool, **overrides)
    np.testing.assert_allclose(batch.observe(), first, atol=1e-6)
    rng = np.random.default_rng(0)
    ended = np.zeros(3, bool)
    for _ in range(12):
        action = rng.uniform(-1, 1, (3, 4)).astype(np.float32)
        step = batch.step(action)
        for index, ref in enumerate(refs):
            if ended[index]:
                continue
            obs, reward, terminated, truncated, _ = ref.step(action[index])
            np.testing.assert_allclose(step.final_obs[index], obs, atol=1e-6)
            assert step.reward[index] == pytest.approx(reward, abs=1e-6)
            assert (step.terminated[index], step.truncated[index]) == (terminated, truncated)
            ended[index] = terminated or truncated
    assert ended.all()  # every env's episode ended, by its length at the latest


def test_an_ended_episode_is_replaced_by_a_fresh_one():
    batch = BatchedClassicEnv("normal_wrench", make_task_config(episode_length=2), 2, seed=1)
    batch.reset()
    before = batch.state_dict()
    batch.step(np.zeros((2, 4)))
    step = batch.step(np.zeros((2, 4)))
    after = batch.state_dict()
    np.testing.assert_array_equal(step.truncated, [1.0, 1.0])
    np.testing.assert_array_equal(after["episode_step"], [0, 0])
    assert not np.allclose(after["screw_pos"], before["screw_pos"])
    # The step's obs is the new episode's first; final_obs the old one's last.
    np.testing.assert_allclose(step.obs, batch.observe())
    assert not np.allclose(step.obs, step.final_obs)


def test_seeded_envs_draw_the_same_episodes():
    first = BatchedClassicEnv("pipe_wrench", make_task_config(), 3, seed=7).reset()
    again = BatchedClassicEnv("pipe_wrench", make_task_config(), 3, seed=7).reset()
    other = BatchedClassicEnv("pipe_wrench", make_task_config(), 3, seed=8).reset()
    np.testing.assert_array_equal(first, again)
    assert not np.allclose(first, other)


def test_refuses_what_it_does_not_simulate():
    config = make_task_config(grasp_pos_range=0.003, prev_action=True)
    assert unsupported_options(config) == ["the moving grasp", "prev_action"]
    with pytest.raises(ValueError, match="the moving grasp, prev_action: the classic-MuJoCo"):
        BatchedClassicEnv("normal_wrench", config, 2)
    batch = BatchedClassicEnv("normal_wrench", make_task_config(), 2)
    batch.reset()
    with pytest.raises(ValueError, match=r"action shape \(3, 4\): expected \(2, 4\)"):
        batch.step(np.zeros((3, 4)))


@pytest.mark.parametrize(
    ("overrides", "field", "fix"),
    [
        ({"moving_grasp": True}, "impl", "do not simulate the moving grasp"),
        ({"randomize": True}, "impl", "the physics randomisation"),
        ({"wrist_ft": True}, "impl", "wrist_ft"),
        ({"devices": 2}, "devices", "set devices=1"),
    ],
)
def test_config_refuses_classic_with(overrides, field, fix):
    with pytest.raises(ValueError, match=rf"^{field}=.*{fix}"):
        make_train_config(impl="classic", **overrides)


def test_auto_impl_is_classic_where_it_simulates_the_task():
    assert make_train_config(impl="auto").impl == "classic"
    assert make_train_config(impl="auto", prev_action=True).impl == "jax"
    assert make_train_config(impl="auto", devices=2).impl == "jax"


def test_config_names_every_impl():
    with pytest.raises(ValueError, match="impl='c': choose one of jax, warp, classic"):
        make_train_config(impl="c")


@pytest.fixture(scope="module")
def host_fns():
    """The host-epoch train functions of TINY, with MJX held-out episodes left unbuilt."""
    config = make_train_config(**TINY)
    batch = BatchedClassicEnv(config.tool, make_task_config(), config.num_envs, seed=config.seed)
    return config, batch, host.make_host_train_fns(config, batch, eval_env=None)


def test_host_epochs_fill_the_buffer_and_learn(host_fns):
    config, batch, fns = host_fns
    state = fns.init(jax.random.PRNGKey(0))
    state, first = fns.epoch(state)
    state, second = fns.epoch(state)
    per_epoch = config.num_envs * config.steps_per_epoch
    assert int(state.env_steps) == 2 * per_epoch
    assert int(state.replay.size) == 2 * per_epoch
    # Learning starts once 20 transitions are in (after the first epoch's last step, as in
    # the jitted epoch): one gradient step then, and one after each step of the second.
    assert int(state.grad_steps) == 1 + config.steps_per_epoch
    assert float(first["episodes"]) == 0.0 and float(second["critic_loss"]) > 0.0
    assert all(np.isfinite(float(v)) for v in second.values())
    # The state keeps the observations the envs are in, which the next action is taken on.
    np.testing.assert_allclose(np.asarray(state.env_state), batch.observe())


def test_host_epoch_records_the_envs_transitions():
    config = make_train_config(**{**TINY, "grad_steps_per_env_step": 0, "num_envs": 2})
    batch = BatchedClassicEnv(config.tool, make_task_config(), 2, seed=3)
    fns = host.make_host_train_fns(config, batch, eval_env=None)
    state = fns.init(jax.random.PRNGKey(1))
    replayed = BatchedClassicEnv(config.tool, make_task_config(), 2, seed=3)
    start = replayed.reset()
    state, metrics = fns.epoch(state)
    rows = np.asarray(state.replay.rows)[: 2 * config.steps_per_epoch]
    obs_size = batch.observation_size
    actions = rows[:, obs_size : obs_size + 4]
    np.testing.assert_allclose(rows[:2, :obs_size], start, atol=1e-6)
    # Stepping a twin on the recorded actions gives the recorded next observations.
    for t in range(config.steps_per_epoch):
        step = replayed.step(actions[2 * t : 2 * t + 2])
        recorded = rows[2 * t : 2 * t + 2]
        np.testing.assert_allclose(recorded[:, obs_size + 4], step.reward, atol=1e-6)
        np.testing.assert_allclose(recorded[:, obs_size + 5 : 2 * obs_size + 5], step.final_obs)
    assert float(metrics["nonfinite"]) == 0.0


def test_host_env_must_have_the_configs_envs(host_fns):
    config, _, _ = host_fns
    with pytest.raises(ValueError, match="num_envs=4: the host env has 3 envs"):
        host.make_host_train_fns(
            config, BatchedClassicEnv(config.tool, make_task_config(), 3), eval_env=None
        )


def test_the_cli_trains_on_classic_envs_and_its_policy_is_judged_in_classic_mujoco(tmp_path):
    """The train command end to end on impl "classic": the run, its policy file and the
    protocol's evaluation of it in C MuJoCo, and the closing pointers."""
    from mjx_toolgym import evaluate
    from mjx_toolgym.policy import load_policy

    run_dir = tmp_path / "run"
    done = run_cli(run_dir, "--impl", "classic")
    final = json.loads((run_dir / "final_eval.json").read_text())
    assert final["env_steps"] == TINY_STEPS and np.isfinite(final["eval_pos_error"])
    assert json.loads((run_dir / "config.json").read_text())["config"]["impl"] == "classic"
    assert f"--policy {run_dir / 'policy.npz'}" in done.stdout
    assert "--pretrained normal_wrench" in done.stdout
    assert load_policy(run_dir / "policy.npz") is not None
    out = tmp_path / "eval"
    args = ["--policy", str(run_dir / "policy.npz"), "--episodes", "2", "--out", str(out)]
    assert evaluate.main(args) == 0
    assert (out / "results.json").is_file()
