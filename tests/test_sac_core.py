"""Tests of the SAC core: tanh-Gaussian densities, critics, losses, replay, normaliser, a probe."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from mjx_toolgym.sac import (
    Transition,
    actor_loss,
    alpha_loss,
    bootstrap_mask,
    buffer_nbytes,
    check_fits,
    critic_loss,
    critic_target,
    deterministic_action,
    device_free_bytes,
    init_normalizer,
    init_params,
    init_replay,
    insert,
    make_networks,
    normalize,
    polyak_update,
    sample,
    sample_action,
    sample_rows,
    tanh_gaussian_log_prob,
    update_normalizer,
)
from mjx_toolgym.sac.replay import unpack

OBS_SIZE = 3
ACTION_SIZE = 2
UPDATE_ORDERS = ("sequential", "simultaneous")


@pytest.fixture(scope="module")
def nets():
    return make_networks(OBS_SIZE, ACTION_SIZE, hidden=(32, 32))


@pytest.fixture(scope="module")
def params(nets):
    # Jitted throughout: on CPU one compile beats dispatching every op of a net eagerly.
    return jax.jit(init_params, static_argnums=(0, 2, 3))(
        nets, jax.random.PRNGKey(0), OBS_SIZE, ACTION_SIZE
    )


def _reference_log_prob(mean, log_std, u):
    """log N(u; mean, std) - sum log(1 - tanh(u)^2), naively, in float64."""
    std = np.exp(log_std)
    gaussian = -0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * np.log(2 * np.pi)
    return np.sum(gaussian - np.log(1.0 - np.tanh(u) ** 2), axis=-1)


def _transitions(rewards, obs_size=OBS_SIZE, action_size=ACTION_SIZE, terminated=None):
    """Transitions whose every field is filled with that row's reward, to trace rows."""
    r = jnp.asarray(rewards, jnp.float32)
    n = r.shape[0]
    return Transition(
        obs=jnp.broadcast_to(r[:, None], (n, obs_size)),
        action=jnp.broadcast_to(r[:, None], (n, action_size)),
        reward=r,
        next_obs=jnp.broadcast_to(r[:, None], (n, obs_size)),
        terminated=jnp.zeros(n) if terminated is None else jnp.asarray(terminated, jnp.float32),
        truncated=jnp.zeros(n),
    )


def test_log_prob_matches_float64_reference():
    rng = np.random.default_rng(0)
    mean = rng.normal(size=(256, ACTION_SIZE))
    log_std = rng.uniform(-2.0, 0.5, size=mean.shape)
    u = mean + np.exp(log_std) * rng.normal(size=mean.shape)
    got = tanh_gaussian_log_prob(jnp.float32(mean), jnp.float32(log_std), jnp.float32(u))
    np.testing.assert_allclose(got, _reference_log_prob(mean, log_std, u), atol=1e-4, rtol=1e-5)


def test_log_prob_stays_finite_where_tanh_saturates():
    u = jnp.array([[-30.0], [30.0]])
    got = tanh_gaussian_log_prob(jnp.zeros_like(u), jnp.zeros_like(u), u)
    # log(1 - tanh(u)^2) -> 2 log 2 - 2|u| as |u| grows.
    expected = -0.5 * 30.0**2 - 0.5 * math.log(2 * math.pi) - (2 * math.log(2) - 60.0)
    np.testing.assert_allclose(got, [expected, expected], rtol=1e-6)


def test_tanh_gaussian_density_integrates_to_one():
    a = np.linspace(-1.0, 1.0, 40001)[1:-1]
    u = np.arctanh(a)
    mean, log_std = 0.4, math.log(0.8)
    logp = tanh_gaussian_log_prob(
        jnp.full((a.size, 1), mean, jnp.float32),
        jnp.full((a.size, 1), log_std, jnp.float32),
        jnp.asarray(u[:, None], jnp.float32),
    )
    assert np.trapezoid(np.exp(np.asarray(logp, np.float64)), a) == pytest.approx(1.0, abs=2e-3)


def test_sample_action_is_tanh_of_gaussian_with_its_log_prob(nets, params):
    actor_params, _ = params
    obs = jax.random.normal(jax.random.PRNGKey(1), (512, OBS_SIZE))
    action, log_prob = sample_action(actor_params, nets.actor, obs, jax.random.PRNGKey(2))
    mean, log_std = nets.actor.apply(actor_params, obs)
    assert action.shape == (512, ACTION_SIZE) and log_prob.shape == (512,)
    assert np.all(np.abs(action) <= 1.0)
    np.testing.assert_allclose(
        deterministic_action(actor_params, nets.actor, obs), np.tanh(mean), rtol=1e-6, atol=1e-7
    )
    # Recover u from the action; rows near +-1 lose too much precision to invert.
    a = np.asarray(action, np.float64)
    keep = np.all(np.abs(a) < 0.999, axis=-1)
    assert keep.mean() > 0.9
    reference = _reference_log_prob(np.asarray(mean), np.asarray(log_std), np.arctanh(a))
    np.testing.assert_allclose(np.asarray(log_prob)[keep], reference[keep], atol=1e-3)


def test_actor_log_std_bounded_for_extreme_inputs(nets, params):
    actor_params, _ = params
    obs = 1e4 * jax.random.normal(jax.random.PRNGKey(3), (64, OBS_SIZE))
    _, log_std = nets.actor.apply(actor_params, obs)
    assert np.all((log_std >= -5.0) & (log_std <= 2.0))


def test_twin_critics_are_independent(nets, params):
    _, critic_params = params
    obs = jax.random.normal(jax.random.PRNGKey(4), (4, 5, OBS_SIZE))
    action = jax.random.uniform(jax.random.PRNGKey(5), (4, 5, ACTION_SIZE), minval=-1, maxval=1)
    q = nets.critic.apply(critic_params, obs, action)
    assert q.shape == (4, 5, 2)
    assert not np.allclose(q[..., 0], q[..., 1])
    leaves = jax.tree_util.tree_leaves_with_path(critic_params)
    assert all(leaf.shape[0] == 2 for _, leaf in leaves)
    kernels = [leaf for path, leaf in leaves if "kernel" in jax.tree_util.keystr(path)]
    assert kernels and all(not np.allclose(k[0], k[1]) for k in kernels)


def test_polyak_update_matches_formula():
    rng = np.random.default_rng(1)
    target = {"a": rng.normal(size=(3, 4)), "b": [rng.normal(size=5), rng.normal(size=())]}
    online = jax.tree.map(lambda x: rng.normal(size=np.shape(x)), target)
    tau = 0.05
    got = polyak_update(jax.tree.map(jnp.float32, target), jax.tree.map(jnp.float32, online), tau)
    expected = jax.tree.map(lambda t, o: (1 - tau) * t + tau * o, target, online)
    jax.tree.map(lambda g, e: np.testing.assert_allclose(g, e, rtol=1e-5, atol=1e-6), got, expected)


@pytest.mark.parametrize("log_prob, direction", [(2.0, 1.0), (-2.0, -1.0)])
def test_temperature_rises_below_target_entropy_and_falls_above(log_prob, direction):
    # Target entropy -1: log_prob 2 means entropy -2 (below), log_prob -2 entropy 2 (above).
    opt = optax.adam(1e-2)
    log_alpha = jnp.float32(0.0)
    opt_state = opt.init(log_alpha)
    log_probs = jnp.full((16,), log_prob)
    for _ in range(5):
        grad = jax.grad(alpha_loss)(log_alpha, log_probs, -1.0)
        updates, opt_state = opt.update(grad, opt_state)
        log_alpha = optax.apply_updates(log_alpha, updates)
    assert direction * float(log_alpha) > 0.04


def test_critic_target_bootstraps_through_truncation_not_termination(nets, params):
    actor_params, critic_params = params
    target_params = jax.tree.map(lambda x: 0.5 * x + 0.1, critic_params)
    key = jax.random.PRNGKey(6)
    discount, log_alpha = 0.9, jnp.log(0.2)
    rng = np.random.default_rng(2)
    # Rows: terminated, truncated only, neither.
    batch = Transition(
        obs=jnp.asarray(rng.normal(size=(3, OBS_SIZE)), jnp.float32),
        action=jnp.asarray(rng.uniform(-1, 1, size=(3, ACTION_SIZE)), jnp.float32),
        reward=jnp.array([1.5, -0.25, 0.75]),
        next_obs=jnp.asarray(rng.normal(size=(3, OBS_SIZE)), jnp.float32),
        terminated=jnp.array([1.0, 0.0, 0.0]),
        truncated=jnp.array([0.0, 1.0, 0.0]),
    )
    np.testing.assert_array_equal(bootstrap_mask(batch.terminated), [0.0, 1.0, 1.0])

    next_action, next_log_prob = jax.jit(sample_action, static_argnums=1)(
        actor_params, nets.actor, batch.next_obs, key
    )
    next_q = np.min(jax.jit(nets.critic.apply)(target_params, batch.next_obs, next_action), -1)
    soft_value = next_q - 0.2 * np.asarray(next_log_prob)
    by_hand = np.asarray(batch.reward) + discount * np.array([0.0, 1.0, 1.0]) * soft_value

    target = jax.jit(critic_target)(
        target_params, actor_params, log_alpha, batch, key, nets, discount
    )
    assert float(target[0]) == float(batch.reward[0])
    assert abs(float(target[1] - batch.reward[1])) > 1e-3
    np.testing.assert_allclose(target, by_hand, rtol=1e-5, atol=1e-5)

    loss, aux = jax.jit(critic_loss)(
        critic_params, target_params, actor_params, log_alpha, batch, key, nets, discount
    )
    q = np.asarray(jax.jit(nets.critic.apply)(critic_params, batch.obs, batch.action))
    assert float(loss) == pytest.approx(
        float(np.mean(np.sum((q - by_hand[:, None]) ** 2, -1))), 1e-5
    )
    assert float(aux["target"]) == pytest.approx(float(by_hand.mean()), abs=1e-5)

    # Only the online critic is trained by this loss.
    grads = jax.jit(jax.grad(critic_loss, argnums=(1, 2), has_aux=True))(
        critic_params, target_params, actor_params, log_alpha, batch, key, nets, discount
    )[0]
    assert all(np.all(g == 0) for g in jax.tree.leaves(grads))


def test_actor_loss_reports_entropy_of_its_samples(nets, params):
    actor_params, critic_params = params
    obs = jax.random.normal(jax.random.PRNGKey(7), (64, OBS_SIZE))
    key = jax.random.PRNGKey(8)
    (loss, aux), grads = jax.jit(jax.value_and_grad(actor_loss, has_aux=True))(
        actor_params, critic_params, jnp.log(0.1), obs, key, nets
    )
    _, log_prob = jax.jit(sample_action, static_argnums=1)(actor_params, nets.actor, obs, key)
    assert float(aux["entropy"]) == pytest.approx(-float(jnp.mean(log_prob)), abs=1e-5)
    assert np.isfinite(float(loss))
    assert any(np.any(g != 0) for g in jax.tree.leaves(grads))


def test_replay_wraps_around():
    state = init_replay(5, OBS_SIZE, ACTION_SIZE)
    state = insert(state, _transitions([0.0, 1.0, 2.0]))
    assert (int(state.insert_pos), int(state.size)) == (3, 3)
    state = insert(state, _transitions([3.0, 4.0, 5.0, 6.0]))
    assert (int(state.insert_pos), int(state.size)) == (2, 5)
    np.testing.assert_array_equal(state.data.reward, [5.0, 6.0, 2.0, 3.0, 4.0])
    np.testing.assert_array_equal(state.data.obs[:, 0], [5.0, 6.0, 2.0, 3.0, 4.0])
    np.testing.assert_array_equal(state.data.action[:, 1], [5.0, 6.0, 2.0, 3.0, 4.0])


def test_replay_insert_leaves_out_rows_not_kept():
    insert_kept = jax.jit(insert)
    state = init_replay(5, OBS_SIZE, ACTION_SIZE)
    state = insert_kept(state, _transitions([1.0, 2.0, 3.0]), jnp.array([True, False, True]))
    assert (int(state.insert_pos), int(state.size)) == (2, 2)
    np.testing.assert_array_equal(state.data.reward, [1.0, 3.0, 0.0, 0.0, 0.0])
    # Kept rows wrap around as a plain insert does; a batch with none kept changes nothing.
    state = insert_kept(state, _transitions([4.0, 5.0, 6.0, 7.0]), jnp.array([True] * 4))
    assert (int(state.insert_pos), int(state.size)) == (1, 5)
    np.testing.assert_array_equal(state.data.reward, [7.0, 3.0, 4.0, 5.0, 6.0])
    same = insert_kept(state, _transitions([8.0, 9.0]), jnp.array([False, False]))
    np.testing.assert_array_equal(same.rows, state.rows)
    assert (int(same.insert_pos), int(same.size)) == (1, 5)
    # All kept: exactly a plain insert.
    plain = insert(state, _transitions([8.0, 9.0]))
    kept = insert_kept(state, _transitions([8.0, 9.0]), jnp.array([True, True]))
    np.testing.assert_array_equal(kept.rows, plain.rows)


def test_replay_samples_only_filled_rows():
    state = insert(init_replay(10, OBS_SIZE, ACTION_SIZE), _transitions([1.0, 2.0, 3.0, 4.0]))
    batch = jax.jit(sample, static_argnums=2)(state, jax.random.PRNGKey(9), 1000)
    assert batch.obs.shape == (1000, OBS_SIZE) and batch.action.shape == (1000, ACTION_SIZE)
    assert batch.reward.shape == batch.terminated.shape == (1000,)
    assert set(np.unique(batch.reward)) == {1.0, 2.0, 3.0, 4.0}
    # Fields of one sampled transition come from the same row.
    np.testing.assert_array_equal(batch.next_obs[:, 2], batch.reward)


def test_replay_samples_only_live_rows_after_wrapping_and_dropping():
    # Capacity 4, six rows in: 1 and 2 are overwritten, 3..6 are the live rows.
    state = insert(init_replay(4, OBS_SIZE, ACTION_SIZE), _transitions([1.0, 2.0, 3.0]))
    state = insert(state, _transitions([4.0, 5.0, 6.0]))
    sample_jit = jax.jit(sample, static_argnums=2)
    counts = np.unique(
        np.asarray(sample_jit(state, jax.random.PRNGKey(1), 4000).reward), return_counts=True
    )
    assert list(counts[0]) == [3.0, 4.0, 5.0, 6.0]
    assert counts[1].min() > 850  # uniform over the four: 1000 each expected
    # Rows left out by `keep` are never drawn; the kept ones overwrite the oldest.
    state = insert(state, _transitions([7.0, 8.0, 9.0]), jnp.array([False, True, False]))
    drawn = set(np.unique(np.asarray(sample_jit(state, jax.random.PRNGKey(2), 4000).reward)))
    assert drawn == {4.0, 5.0, 6.0, 8.0}


def test_replay_insert_is_jittable():
    state = jax.jit(insert)(init_replay(4, OBS_SIZE, ACTION_SIZE), _transitions([1.0, 2.0, 3.0]))
    state = jax.jit(insert)(state, _transitions([4.0, 5.0, 6.0]))
    np.testing.assert_array_equal(state.data.reward, [5.0, 6.0, 3.0, 4.0])
    assert (int(state.insert_pos), int(state.size)) == (2, 4)


def test_replay_packs_one_array_and_unpacks_exactly():
    batch = Transition(
        obs=jnp.arange(3 * OBS_SIZE, dtype=jnp.float32).reshape(3, OBS_SIZE),
        action=-jnp.arange(3 * ACTION_SIZE, dtype=jnp.float32).reshape(3, ACTION_SIZE),
        reward=jnp.array([0.5, -1.5, 2.0]),
        next_obs=100 + jnp.arange(3 * OBS_SIZE, dtype=jnp.float32).reshape(3, OBS_SIZE),
        terminated=jnp.array([1.0, 0.0, 0.0]),
        truncated=jnp.array([0.0, 1.0, 0.0]),
    )
    state = insert(init_replay(4, OBS_SIZE, ACTION_SIZE), batch)
    # One data array is what makes a gradient step's sample a single gather.
    assert [x.shape for x in jax.tree.leaves(state) if x.ndim] == [
        (4, 2 * OBS_SIZE + ACTION_SIZE + 3)
    ]
    for name in ("obs", "action", "reward", "next_obs", "terminated", "truncated"):
        np.testing.assert_array_equal(getattr(state.data, name)[:3], getattr(batch, name))
    # Sampling a full buffer of distinct rows returns whole rows, never mixed fields.
    drawn = sample(state, jax.random.PRNGKey(0), 64)
    rows = np.asarray(drawn.reward)
    for i, reward in enumerate([0.5, -1.5, 2.0, 0.0]):
        picked = rows == reward
        if picked.any():
            np.testing.assert_array_equal(
                np.asarray(drawn.obs)[picked][0], np.asarray(state.data.obs)[i]
            )
            np.testing.assert_array_equal(
                np.asarray(drawn.next_obs)[picked][0], np.asarray(state.data.next_obs)[i]
            )


def test_sample_rows_draws_whole_filled_rows_per_batch():
    state = insert(init_replay(8, OBS_SIZE, ACTION_SIZE), _transitions([1.0, 2.0, 3.0, 4.0, 5.0]))
    rows = sample_rows(state, jax.random.PRNGKey(3), 4, 300)
    assert rows.shape == (4, 300, 2 * OBS_SIZE + ACTION_SIZE + 3)
    batches = [unpack(rows[i], OBS_SIZE, ACTION_SIZE) for i in range(4)]
    for batch in batches:
        reward = np.asarray(batch.reward)
        # Only the five filled rows, each whole (every field carries its row's reward).
        assert set(np.unique(reward)) == {1.0, 2.0, 3.0, 4.0, 5.0}
        np.testing.assert_array_equal(
            np.asarray(batch.obs), np.broadcast_to(reward[:, None], batch.obs.shape)
        )
        np.testing.assert_array_equal(np.asarray(batch.next_obs), np.asarray(batch.obs))
    # Independent draws, not one batch repeated.
    assert not np.array_equal(np.asarray(batches[0].reward), np.asarray(batches[1].reward))


def test_replay_sizes_and_errors():
    state = init_replay(7, 11, 4)
    assert buffer_nbytes(7, 11, 4) == sum(x.nbytes for x in jax.tree.leaves(state.data))
    assert all(x.dtype == jnp.float32 for x in jax.tree.leaves(state.data))
    for capacity in (0, -3):
        with pytest.raises(ValueError, match="capacity"):
            init_replay(capacity, 11, 4)
    with pytest.raises(ValueError, match="capacity"):
        insert(init_replay(2, OBS_SIZE, ACTION_SIZE), _transitions([1.0, 2.0, 3.0]))


def test_check_fits():
    check_fits(2**30, 2**31, "replay buffer")
    with pytest.raises(ValueError, match=r"3\.00 GiB.*1\.50 GiB.*--buffer-capacity"):
        check_fits(3 * 2**30, 3 * 2**29, "replay buffer")
    free = device_free_bytes()
    assert isinstance(free, int) and free > 0


def test_normalizer_matches_numpy_over_all_batches():
    rng = np.random.default_rng(3)
    batches = [
        rng.normal(loc=3.0, scale=2.0, size=(17, 4)),
        rng.normal(loc=-1.0, scale=0.5, size=(64, 4)),
        rng.uniform(0.0, 10.0, size=(5, 4)),
    ]
    state = init_normalizer(4)
    np.testing.assert_allclose(normalize(state, jnp.arange(4.0)), np.arange(4.0), rtol=1e-6)
    for b in batches:
        state = update_normalizer(state, jnp.asarray(b, jnp.float32))
    data = np.concatenate(batches)
    np.testing.assert_allclose(state.mean, data.mean(0), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(state.var, data.var(0), rtol=1e-4)
    assert float(state.count) == len(data)
    z = np.asarray(normalize(state, jnp.asarray(data, jnp.float32)))
    np.testing.assert_allclose(z.mean(0), 0.0, atol=1e-4)
    np.testing.assert_allclose(z.std(0), 1.0, rtol=1e-4)
    assert np.all(np.asarray(normalize(state, jnp.full((4,), 1e6))) == 10.0)


def _bandit_score(action, obs):
    return float(jnp.mean(-jnp.sum(jnp.square(action - obs[:, :1]), axis=-1)))


def test_sac_learns_a_one_step_bandit():
    """Reward -(a - obs[0])^2, every step terminal: the policy must learn a = obs[0]."""
    obs_size, action_size, n, steps, batch_size = 2, 1, 4096, 300, 256
    nets = make_networks(obs_size, action_size, hidden=(64, 64))
    keys = jax.random.split(jax.random.PRNGKey(0), 6)
    actor_params, critic_params = jax.jit(init_params, static_argnums=(0, 2, 3))(
        nets, keys[0], obs_size, action_size
    )
    obs = jax.random.uniform(keys[1], (n, obs_size), minval=-1.0, maxval=1.0)
    action = jax.random.uniform(keys[2], (n, action_size), minval=-1.0, maxval=1.0)
    reward = -jnp.sum(jnp.square(action - obs[:, :1]), axis=-1)
    data = Transition(obs, action, reward, obs, jnp.ones(n), jnp.zeros(n))
    replay = insert(init_replay(n, obs_size, action_size), data)
    opt = optax.adam(3e-3)

    def update(params, opt_state, grads):
        updates, opt_state = opt.update(grads, opt_state)
        return optax.apply_updates(params, updates), opt_state

    def step(carry, key):
        actor_p, critic_p, target_p, log_alpha, opt_states = carry
        sample_key, critic_key, actor_key = jax.random.split(key, 3)
        batch = sample(replay, sample_key, batch_size)
        (c_loss, _), grads = jax.value_and_grad(critic_loss, has_aux=True)(
            critic_p, target_p, actor_p, log_alpha, batch, critic_key, nets, 0.99
        )
        critic_p, critic_opt = update(critic_p, opt_states[1], grads)
        (a_loss, aux), grads = jax.value_and_grad(actor_loss, has_aux=True)(
            actor_p, critic_p, log_alpha, batch.obs, actor_key, nets
        )
        actor_p, actor_opt = update(actor_p, opt_states[0], grads)
        t_loss, grad = jax.value_and_grad(alpha_loss)(log_alpha, aux["log_prob"], -action_size)
        log_alpha, alpha_opt = update(log_alpha, opt_states[2], grad)
        target_p = polyak_update(target_p, critic_p, 0.005)
        carry = (actor_p, critic_p, target_p, log_alpha, (actor_opt, critic_opt, alpha_opt))
        return carry, jnp.stack([c_loss, a_loss, t_loss, aux["entropy"]])

    @jax.jit
    def train(actor_p, critic_p, key):
        log_alpha = jnp.log(jnp.float32(0.1))
        opt_states = (opt.init(actor_p), opt.init(critic_p), opt.init(log_alpha))
        carry = (actor_p, critic_p, critic_p, log_alpha, opt_states)
        carry, logs = jax.lax.scan(step, carry, jax.random.split(key, steps))
        return carry[0], logs

    trained, logs = train(actor_params, critic_params, keys[3])
    assert np.all(np.isfinite(logs))

    eval_obs = jax.random.uniform(keys[4], (1024, obs_size), minval=-1.0, maxval=1.0)
    random_action = jax.random.uniform(keys[5], (1024, action_size), minval=-1.0, maxval=1.0)
    assert _bandit_score(random_action, eval_obs) < -0.33
    assert _bandit_score(deterministic_action(actor_params, nets.actor, eval_obs), eval_obs) < -0.2
    assert _bandit_score(deterministic_action(trained, nets.actor, eval_obs), eval_obs) > -0.05


def test_target_entropy_holds_then_moves_linearly_then_holds():
    from mjx_toolgym.config import make_train_config
    from mjx_toolgym.sac.update import target_entropy_at

    constant = make_train_config()
    assert [float(target_entropy_at(constant, n)) for n in (0, 10**7)] == [-4.0, -4.0]
    annealed = make_train_config(
        target_entropy_final_per_dim=-3.0,
        target_entropy_anneal_from=1000,
        target_entropy_anneal_steps=2000,
    )
    values = [float(target_entropy_at(annealed, n)) for n in (0, 1000, 2000, 3000, 10**6)]
    assert values == pytest.approx([-4.0, -4.0, -8.0, -12.0, -12.0])
    jump = make_train_config(target_entropy_final_per_dim=-2.0, target_entropy_anneal_from=500)
    assert [float(target_entropy_at(jump, n)) for n in (499, 500)] == [-4.0, -8.0]
    with pytest.raises(ValueError, match="target_entropy_anneal_steps=-1"):
        make_train_config(target_entropy_anneal_steps=-1)


@pytest.fixture(scope="module")
def gradient_steps(nets, params):
    """`{update_order: _one_gradient_step(...)}`, each order's step compiled once."""
    return {order: _one_gradient_step(nets, params, order) for order in UPDATE_ORDERS}


def _learner_state(params, optimizers, config):
    """A train state of the learner's fields alone (no envs, no replay) and a batch."""
    from mjx_toolgym.sac.trainer import TrainState
    from mjx_toolgym.sac.update import init_eval_actor

    actor_params, critic_params = params
    log_alpha = jnp.log(jnp.float32(0.1))
    state = TrainState(
        actor_params=actor_params,
        critic_params=critic_params,
        target_critic_params=critic_params,
        log_alpha=log_alpha,
        actor_opt=optimizers.actor.init(actor_params),
        critic_opt=optimizers.critic.init(critic_params),
        alpha_opt=optimizers.alpha.init(log_alpha),
        normalizer=init_normalizer(OBS_SIZE),
        replay=None,
        env_state=None,
        episode_return=jnp.zeros(()),
        key=jax.random.PRNGKey(0),
        env_steps=jnp.zeros((), jnp.int32),
        grad_steps=jnp.zeros((), jnp.int32),
        eval_actor_params=init_eval_actor(config, actor_params),
    )
    keys = jax.random.split(jax.random.PRNGKey(3), 3)
    batch = Transition(
        obs=jax.random.normal(keys[0], (64, OBS_SIZE)),
        action=jax.random.uniform(keys[1], (64, ACTION_SIZE), minval=-1, maxval=1),
        reward=jax.random.normal(keys[2], (64,)),
        next_obs=jax.random.normal(keys[0], (64, OBS_SIZE)) + 0.1,
        terminated=jnp.zeros(64),
        truncated=jnp.zeros(64),
    )
    return state, batch


def _one_gradient_step(nets, params, update_order):
    """One `sac_gradient_step` from the same state, batch and key, in the given order."""
    from mjx_toolgym.config import make_train_config
    from mjx_toolgym.sac.update import Optimizers, sac_gradient_step

    config = make_train_config(update_order=update_order)
    tx = optax.adam(1e-2)
    optimizers = Optimizers(actor=tx, critic=tx, alpha=tx)
    state, batch = _learner_state(params, optimizers, config)
    step = jax.jit(lambda s, b, k: sac_gradient_step(config, nets, optimizers, s, b, k))
    new_state, _ = step(state, batch, jax.random.PRNGKey(7))
    return state, new_state, batch, optimizers


def test_update_order_sets_only_which_critic_the_actor_climbs(nets, gradient_steps):
    start, sequential, batch, optimizers = gradient_steps["sequential"]
    _, simultaneous, _, _ = gradient_steps["simultaneous"]
    leaves = jax.tree_util.tree_leaves
    # The critics and the temperature update the same way in both orders (to float32
    # rounding: the two orders are two XLA programs, which may sum in different orders)...
    for a, b in zip(
        leaves(sequential.critic_params), leaves(simultaneous.critic_params), strict=True
    ):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(sequential.log_alpha, simultaneous.log_alpha, rtol=1e-6)
    # ...the actors differ, and the simultaneous one is Adam's step on the loss at the
    # starting critic, the sequential one on the loss at the updated critic.
    assert any(
        not np.array_equal(a, b)
        for a, b in zip(
            leaves(sequential.actor_params), leaves(simultaneous.actor_params), strict=True
        )
    )
    actor_key = jax.random.split(jax.random.PRNGKey(7))[1]

    @jax.jit  # one compile for both critics (op by op, it compiles every op of the nets)
    def adam_step_on(critic):
        grads = jax.grad(
            lambda p: actor_loss(p, critic, start.log_alpha, batch.obs, actor_key, nets)[0]
        )(start.actor_params)
        updates, _ = optimizers.actor.update(grads, start.actor_opt)
        return optax.apply_updates(start.actor_params, updates)

    for state, critic in (
        (simultaneous, start.critic_params),
        (sequential, sequential.critic_params),
    ):
        expected = adam_step_on(critic)
        for a, b in zip(leaves(state.actor_params), leaves(expected), strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)


def test_a_gradient_step_changes_exactly_the_learner_fields(gradient_steps):
    """`LEARNER_FIELDS` (what the select gate keeps) must list every field a step writes."""
    from mjx_toolgym.sac.trainer import TrainState
    from mjx_toolgym.sac.update import LEARNER_FIELDS

    start, after, _, _ = gradient_steps["sequential"]

    def changed(name):
        pairs = zip(
            jax.tree_util.tree_leaves(getattr(start, name)),
            jax.tree_util.tree_leaves(getattr(after, name)),
            strict=True,
        )
        return any(not np.array_equal(a, b) for a, b in pairs)

    names = [field.name for field in dataclasses.fields(TrainState)]
    # Without `eval_actor_tau` there is no averaged actor to change (it is None).
    assert start.eval_actor_params is None and after.eval_actor_params is None
    assert {name for name in names if changed(name)} == set(LEARNER_FIELDS) - {"eval_actor_params"}
    # The target critics move a step tau towards the updated critics (not the other way).
    from mjx_toolgym.config import make_train_config

    tau = make_train_config().tau
    for target, begun, critic in zip(
        jax.tree_util.tree_leaves(after.target_critic_params),
        jax.tree_util.tree_leaves(start.target_critic_params),
        jax.tree_util.tree_leaves(after.critic_params),
        strict=True,
    ):
        np.testing.assert_allclose(target, (1 - tau) * begun + tau * critic, rtol=1e-5, atol=1e-7)


def test_the_averaged_actor_is_the_moving_average_of_the_actors_steps(nets, params):
    """After k steps, `eval_actor_params` is the EMA of the actor's k+1 parameter sets."""
    from mjx_toolgym.config import make_train_config
    from mjx_toolgym.sac.update import eval_actor, make_optimizers, sac_gradient_step

    tau = 0.3
    config = make_train_config(eval_actor_tau=tau, lr_schedule="linear")
    optimizers = make_optimizers(config)
    state, batch = _learner_state(params, optimizers, config)
    step = jax.jit(lambda s, k: sac_gradient_step(config, nets, optimizers, s, batch, k)[0])
    leaves = jax.tree_util.tree_leaves
    actors = [leaves(state.actor_params)]
    for key in jax.random.split(jax.random.PRNGKey(7), 3):
        state = step(state, key)
        actors.append(leaves(state.actor_params))
    expected = [np.asarray(leaf) for leaf in actors[0]]  # the average starts at the actor
    for actor in actors[1:]:
        expected = [
            (1 - tau) * avg + tau * np.asarray(a) for avg, a in zip(expected, actor, strict=True)
        ]
    averaged = leaves(state.eval_actor_params)
    for got, want in zip(averaged, expected, strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)
    assert any(not np.allclose(a, b) for a, b in zip(averaged, actors[-1], strict=True))
    # What is evaluated and exported is the average, never the trained actor.
    assert eval_actor(state) is state.eval_actor_params
    assert eval_actor(state.replace(eval_actor_params=None)) is state.actor_params
    # The schedules' step count is in the optimiser state (what a resume carries on).
    counts = optax.tree_utils.tree_get_all_with_path(state.actor_opt, "count")
    assert len(counts) == 2 and all(int(count) == 3 for _, count in counts)


def test_update_order_rejects_unknown_values():
    from mjx_toolgym.config import make_train_config

    with pytest.raises(ValueError, match="update_order='parallel'.*sequential, simultaneous"):
        make_train_config(update_order="parallel")


def test_separate_critic_layout_is_the_same_function(nets, params):
    """Two MLPs of their own compute what the stacked ensemble's slices compute."""
    separate = make_networks(OBS_SIZE, ACTION_SIZE, hidden=(32, 32), critic_layout="separate")
    _, stacked_params = params
    (ensemble,) = stacked_params["params"].values()
    separate_params = {
        "params": {
            f"q{i}": jax.tree_util.tree_map(lambda leaf, i=i: leaf[i], ensemble) for i in range(2)
        }
    }
    key_obs, key_action = jax.random.split(jax.random.PRNGKey(11))
    obs = jax.random.normal(key_obs, (8, OBS_SIZE))
    action = jax.random.uniform(key_action, (8, ACTION_SIZE), minval=-1, maxval=1)
    q_stacked = jax.jit(nets.critic.apply)(stacked_params, obs, action)
    q_separate = jax.jit(separate.critic.apply)(separate_params, obs, action)
    assert q_separate.shape == (8, 2)
    assert not np.allclose(q_separate[:, 0], q_separate[:, 1])  # two different networks
    np.testing.assert_allclose(q_separate, q_stacked, rtol=1e-5, atol=1e-6)
    # Its own initialisation has the same shapes, split into q0 and q1.
    _, fresh = jax.eval_shape(  # shapes only: nothing to compute
        lambda key: init_params(separate, key, OBS_SIZE, ACTION_SIZE), jax.random.PRNGKey(0)
    )
    assert sorted(fresh["params"]) == ["q0", "q1"]
    assert jax.tree_util.tree_map(jnp.shape, fresh["params"]["q0"]) == jax.tree_util.tree_map(
        jnp.shape, separate_params["params"]["q0"]
    )
