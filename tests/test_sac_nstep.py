"""n-step transitions (sac/nstep.py): the returns by hand, the buffer's discount column, the
trainer's window on a toy env, the horizon and the setting's checks."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import toy_env
from train_runs import TINY

from mjx_toolgym.config import make_train_config
from mjx_toolgym.sac import nstep
from mjx_toolgym.sac.replay import Transition, init_replay, insert, row_width, sample
from mjx_toolgym.sac.schedules import gradient_step_horizon

GAMMA = 0.5


def _trajectory():
    """Seven steps of two envs; obs[t] = t, next_obs[t] = 10 + t, reward[t] = t + 1.

    Env 0: step 2 terminates (an episode of steps 0-2), step 4 is truncated (steps 3-4),
    then steps 5-6. Env 1: step 1 is a rolled-back physics step (truncated, not kept),
    nothing else ends.
    """
    t = jnp.arange(7, dtype=jnp.float32)
    two = jnp.stack([t, t], axis=1)  # (7 steps, 2 envs)
    terminated = jnp.zeros((7, 2)).at[2, 0].set(1.0)
    truncated = jnp.zeros((7, 2)).at[4, 0].set(1.0).at[1, 1].set(1.0)
    keep = jnp.ones((7, 2), bool).at[1, 1].set(False)
    steps = Transition(
        obs=two[..., None],
        action=jnp.zeros((7, 2, 1)),
        reward=two + 1.0,
        next_obs=10.0 + two[..., None],
        terminated=terminated,
        truncated=truncated,
    )
    return steps, keep


def _run_window(n_step):
    """Every env step's output of `advance`, the window starting empty."""
    steps, keep = _trajectory()
    window = nstep.init_window(n_step, 2, 1, 1)
    out = []
    for t in range(7):
        step = jax.tree_util.tree_map(lambda x, t=t: x[t], steps)
        window, complete, kept = nstep.advance(window, step, keep[t], GAMMA)
        out.append((complete, np.asarray(kept)))
    return out


def test_three_step_returns_by_hand_stop_at_terminations_truncations_and_rolled_back_steps():
    out = _run_window(3)
    # Nothing is complete before the window holds three steps.
    assert not out[0][1].any() and not out[1][1].any()
    # (env step it is emitted at, env, row of: step it starts at, return, next_obs,
    #  terminated, truncated, discount)
    expected = [
        # env 0: steps 0-2 end in a termination: no bootstrap past it.
        (2, 0, (0, 1 + 0.5 * 2 + 0.25 * 3, 12, 1, 0, 0.125)),
        (3, 0, (1, 2 + 0.5 * 3, 12, 1, 0, 0.25)),
        (4, 0, (2, 3, 12, 1, 0, 0.5)),
        # steps 3-4 end in a truncation: bootstrapped from its final observation.
        (5, 0, (3, 4 + 0.5 * 5, 14, 0, 1, 0.25)),
        (6, 0, (4, 5, 14, 0, 1, 0.5)),
        # env 1: the rolled-back step 1 cuts step 0's window before it.
        (2, 1, (0, 1, 10, 0, 0, 0.5)),
        (4, 1, (2, 3 + 0.5 * 4 + 0.25 * 5, 14, 0, 0, 0.125)),
        (5, 1, (3, 4 + 0.5 * 5 + 0.25 * 6, 15, 0, 0, 0.125)),
        (6, 1, (4, 5 + 0.5 * 6 + 0.25 * 7, 16, 0, 0, 0.125)),
    ]
    for at, env, (start, ret, next_obs, terminated, truncated, discount) in expected:
        complete, kept = out[at]
        assert kept[env], (at, env)
        got = [
            complete.obs[env, 0],
            complete.reward[env],
            complete.next_obs[env, 0],
            complete.terminated[env],
            complete.truncated[env],
            complete.discount[env],
        ]
        np.testing.assert_allclose(got, [start, ret, next_obs, terminated, truncated, discount])
    # The rolled-back step itself never enters the buffer.
    assert not out[3][1][1]


def test_one_step_windows_are_the_one_step_transitions():
    steps, keep = _trajectory()
    complete, kept = nstep.n_step_transition(
        jax.tree_util.tree_map(lambda x: x[:1], steps), keep[:1], GAMMA
    )
    np.testing.assert_array_equal(complete.reward, steps.reward[0])
    np.testing.assert_array_equal(complete.next_obs, steps.next_obs[0])
    np.testing.assert_array_equal(complete.discount, [GAMMA, GAMMA])
    np.testing.assert_array_equal(kept, keep[0])
    assert nstep.init_window(1, 4, 3, 2) is None


def test_the_target_bootstraps_with_each_rows_discount():
    from mjx_toolgym.sac import critic_target, init_params, make_networks

    nets = make_networks(1, 1, hidden=(8,))
    actor_params, critic_params = jax.jit(init_params, static_argnums=(0, 2, 3))(
        nets, jax.random.PRNGKey(0), 1, 1
    )
    out = _run_window(3)
    batch = jax.tree_util.tree_map(lambda *x: jnp.concatenate(x), *[out[t][0] for t in (2, 5)])
    key, log_alpha = jax.random.PRNGKey(1), jnp.log(0.2)
    target = jax.jit(critic_target)(
        critic_params, actor_params, log_alpha, batch, key, nets, batch.discount
    )
    one_step = jax.jit(critic_target)(
        critic_params, actor_params, log_alpha, batch.replace(reward=jnp.zeros(4)), key, nets, 1.0
    )
    # one_step is (1 - terminated) * soft value; the n-step target scales it by the row's.
    soft = np.asarray(one_step)
    by_hand = np.asarray(batch.reward) + np.asarray(batch.discount) * soft
    np.testing.assert_allclose(target, by_hand, rtol=1e-6, atol=1e-6)
    # Env 0's row at step 2 terminated: its target is its return alone.
    assert float(target[0]) == float(batch.reward[0])


def test_the_buffer_keeps_each_rows_discount():
    out = _run_window(3)
    complete, kept = out[5]
    state = insert(init_replay(8, 1, 1, discounted=True), complete, jnp.asarray(kept))
    assert state.rows.shape == (8, row_width(1, 1) + 1)
    np.testing.assert_array_equal(state.data.discount[:2], complete.discount)
    drawn = sample(state, jax.random.PRNGKey(0), 16)
    assert set(np.unique(np.asarray(drawn.discount))) == {0.125, 0.25}
    assert init_replay(8, 1, 1).data.discount is None


@pytest.fixture(scope="module")
def toy_run():
    """The toy env's init and one epoch at n_step 3 (2 envs, 8 env steps, learning)."""
    from mjx_toolgym.sac import trainer

    config = make_train_config(
        num_envs=2,
        total_steps=16,
        steps_per_epoch=8,
        batch_size=4,
        grad_steps_per_env_step=1,
        buffer_capacity=64,
        warmup_steps=8,
        learning_starts=4,
        hidden=(8,),
        eval_episodes=2,
        n_step=3,
        discount=GAMMA,
    )
    env = toy_env.ToyEnv()
    fns = trainer.make_train_fns(config, env, eval_env=env)
    state = jax.jit(fns.init)(jax.random.PRNGKey(0))
    after, metrics = jax.jit(fns.epoch)(state)
    return config, state, after, metrics


def test_the_trainer_fills_its_buffer_with_n_step_transitions(toy_run):
    config, start, after, metrics = toy_run
    assert start.replay.discounted and start.nstep_window.kept.shape == (2, 2)
    # Transitions enter two env steps late: 2 envs x (8 - 2) steps.
    assert int(after.replay.size) == 12
    rows = jax.tree_util.tree_map(lambda x: np.asarray(x)[:12], after.replay.data)
    # Each row spans m steps of one episode (the toy's time is obs[0] * LENGTH)...
    spans = np.rint((rows.next_obs[:, 0] - rows.obs[:, 0]) * toy_env.LENGTH)
    assert set(spans) <= {1, 2, 3} and 3 in spans and 1 in spans
    assert np.all(np.rint(rows.next_obs[:, 0] * toy_env.LENGTH) <= toy_env.LENGTH)
    # ...with the discounted return of m rewards of 1 and the bootstrap factor g^m.
    np.testing.assert_allclose(rows.discount, GAMMA**spans)
    np.testing.assert_allclose(rows.reward, (1 - GAMMA**spans) / (1 - GAMMA))
    # Short windows end in an episode's end, never mid-episode.
    short = spans < 3
    assert np.all((rows.terminated + rows.truncated)[short] > 0)
    assert np.isfinite(float(metrics["critic_loss"])) and int(after.grad_steps) > 0


def test_the_window_is_checkpointed_and_restored(toy_run, tmp_path):
    from mjx_toolgym.sac.checkpoint import CheckpointManager

    _, start, after, _ = toy_run
    manager = CheckpointManager(tmp_path / "checkpoints")
    manager.save(1, after, with_buffer=True)
    restored, epoch, _ = manager.restore_latest(start, with_buffer=True)
    assert epoch == 1
    for got, want in zip(
        jax.tree_util.tree_leaves(restored.nstep_window),
        jax.tree_util.tree_leaves(after.nstep_window),
        strict=True,
    ):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(restored.replay.rows, after.replay.rows)


def test_the_horizon_starts_n_step_minus_one_env_steps_later():
    # TINY learns from env step 5 on (tests/test_sac_schedules.py); with n_step 3, from 7.
    assert gradient_step_horizon(make_train_config(**TINY)) == 16
    assert gradient_step_horizon(make_train_config(**TINY, n_step=3)) == 14


@pytest.mark.parametrize("value", [0, 11])
def test_n_step_must_fit_an_episode(value):
    with pytest.raises(ValueError, match=rf"n_step={value}: must be in \[1, episode_length=10\]"):
        make_train_config(**{**TINY, "n_step": value})
    assert make_train_config().n_step == 1
