"""brax's own SAC trains on the project's env: the proof that it is a real brax `Env`.

Also pins down how brax's training wrappers meet `ToolEnv` (the reasons behind
`peers.brax.run_brax_sac`'s setup; its module docstring has them in full). The bench's small
run (tests/test_bench.py) trains brax's SAC through the same runner and checks its result.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.wrappers import training as brax_wrappers

from mjx_toolgym.bench.peers import brax as brax_peer
from mjx_toolgym.config import TrainConfig
from mjx_toolgym.env import make_env

# The same settings as the `--train` runs of tests/test_bench.py (whose episode length and
# buffer are the project's defaults): its small run trains brax's SAC through the same
# runner on the env without physics, and checks the same evaluations.
TINY = dict(
    tool="normal_wrench",
    num_envs=4,
    batch_size=8,
    grad_updates_per_step=1,
    hidden=(32, 32),
    lr=1e-3,
    discount=0.97,
    episode_length=TrainConfig().episode_length,
    num_eval_envs=4,
    min_replay_size=8,
    max_replay_size=TrainConfig().buffer_capacity,
)
STEPS_PER_EPOCH = 20
EPOCHS = 3


@pytest.mark.slow
def test_brax_sac_trains_on_the_unchanged_env():
    # Slow: tests/test_bench.py's small run, in the main suite, trains brax's SAC with these
    # settings through the same `run_brax_sac` and checks its evaluations, on the env without
    # its physics; this one trains on the real physics and pins down the progress calls.
    seen = []
    num_timesteps = 8 + EPOCHS * TINY["num_envs"] * STEPS_PER_EPOCH
    run = brax_peer.run_brax_sac(
        **TINY,
        num_timesteps=num_timesteps,
        num_evals=EPOCHS + 1,
        progress_fn=lambda step, metrics: seen.append(step),
    )
    assert seen == [0, 88, 168, 248]
    assert run["env_steps"] == num_timesteps and run["stopped"] == "done"
    assert run["env_steps_per_epoch"] == TINY["num_envs"] * STEPS_PER_EPOCH
    for name in ("total_s", "first_eval_s", "first_train_eval_s", "epoch_s"):
        assert run[name] > 0, name
    assert run["env_steps_per_s"] > 0 and run["grad_steps_per_s"] > 0
    assert math.isclose(run["grad_steps_per_s"], run["env_steps_per_s"] / TINY["num_envs"])
    assert math.isfinite(run["final_eval_reward"]) and run["final_eval_reward"] < 0
    assert 0.0 <= run["final_eval_success"] <= 1.0
    assert len(run["evals"]) == EPOCHS + 1


def _cheap_env(**overrides):
    """A ToolEnv whose physics is skipped (the tool holds still, and reset runs no forward
    pass): the time-limit and auto-reset logic under test is all in `ToolEnv.step` and the
    info it keeps, and this compiles in seconds."""
    env = make_env("normal_wrench", auto_reset=False, **overrides)
    env._physics = lambda data, ctrl, *_: data.replace(ctrl=ctrl)

    def reset(rng):
        episode_key, next_key = jax.random.split(rng)
        return env.reset_to(env.sample_episode(episode_key), next_key, forward=False)

    env.reset = reset
    return env


def _brax_rollout(env, num_steps, episode_length):
    wrapped = brax_wrappers.wrap(env, episode_length=episode_length)

    @jax.jit
    def run(key):
        state = wrapped.reset(jax.random.split(key, 1))

        def body(state, _):
            state = wrapped.step(state, jnp.zeros((1, env.action_size)))
            return state, (state.done[0], state.info["truncation"][0])

        return jax.lax.scan(body, state, None, num_steps)[1]

    done, truncation = run(jax.random.PRNGKey(0))
    return np.asarray(done).tolist(), np.asarray(truncation).tolist()


def test_brax_wrappers_need_the_envs_own_time_limit_off():
    # ToolEnv's own limit at the same length: its done reaches brax at the time limit, so
    # brax's truncation flag is 0 (learned as terminal), and brax's auto-reset leaves
    # info["episode_step"] counting, so every step after the first episode ends one.
    done, truncation = _brax_rollout(_cheap_env(episode_length=2), 6, episode_length=2)
    assert done == [0, 1, 1, 1, 1, 1]
    assert truncation == [0, 0, 0, 0, 0, 0]
    # run_brax_sac's setup: ToolEnv's own limit never fires, brax's EpisodeWrapper owns it.
    env = _cheap_env(episode_length=brax_peer.NO_TIME_LIMIT)
    done, truncation = _brax_rollout(env, 6, episode_length=2)
    assert done == [0, 1, 0, 1, 0, 1]
    assert truncation == [0, 1, 0, 1, 0, 1]


def _eval_step_shape(env):
    eval_env = brax_wrappers.EvalWrapper(brax_wrappers.wrap(env, episode_length=2))
    state = jax.eval_shape(eval_env.reset, jax.random.split(jax.random.PRNGKey(0), 1))
    return jax.eval_shape(eval_env.step, state, jnp.zeros((1, env.action_size)))


def test_brax_eval_wrapper_can_step_the_env():
    # brax's EvalWrapper adds a `reward` metric; the env must carry it through its step.
    stepped = _eval_step_shape(_cheap_env())
    assert {"success", "reward"} <= set(stepped.metrics)


def test_summary_takes_steady_rates_from_brax_training_walltime():
    # Prefill 8 steps; epochs of 80 env steps: the first takes 4 s (compile), later ones 0.5 s.
    def row(wall, steps, walltime, sps):
        return dict(
            wall_s=wall,
            env_steps=steps,
            eval_reward=-1.0,
            eval_success=0.25,
            train_walltime=walltime,
            train_sps=sps,
        )

    records = [
        row(10.0, 0, math.nan, math.nan),
        row(16.0, 88, 5.0, 80 / 4.0),
        row(17.0, 168, 5.5, 160.0),
        row(18.0, 248, 6.0, 160.0),
    ]
    out = brax_peer._summarize(records, 18.5, 4, 2, None, "done")
    assert out["first_eval_s"] == 10.0 and out["first_train_eval_s"] == 16.0
    assert math.isclose(out["first_epoch_s"], 4.0) and math.isclose(out["prefill_s"], 1.0)
    assert math.isclose(out["epoch_s"], 0.5) and math.isclose(out["epoch_compile_s"], 3.5)
    assert math.isclose(out["env_steps_per_s"], 160.0)
    assert math.isclose(out["grad_steps_per_s"], 160.0 / 4 * 2)
    assert out["env_steps"] == 248 and out["final_eval_success"] == 0.25
