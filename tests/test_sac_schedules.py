"""The learning-rate schedules: their horizon, their rates at the start, middle and end, and
the optimisers that apply them (sac/schedules.py, update.make_optimizers)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from train_runs import TINY

from mjx_toolgym.config import make_train_config
from mjx_toolgym.sac.schedules import gradient_step_horizon, learning_rate
from mjx_toolgym.sac.update import make_optimizers


def test_the_horizon_counts_the_gradient_steps_as_the_trainer_takes_them():
    # TINY: 4 epochs of 5 steps of 4 envs; the buffer holds 20 transitions after step 5,
    # so steps 5..20 learn, one gradient step each (tests/test_train.py runs it).
    assert gradient_step_horizon(make_train_config(**TINY)) == 16
    # The defaults: 30 epochs of 50 steps of 32 envs; 4,000 transitions after step 125.
    assert gradient_step_horizon(make_train_config()) == 8 * (30 * 50 - 125 + 1)
    # batch_size above learning_starts: the batch of 16 sets the first learning step, 4.
    assert gradient_step_horizon(make_train_config(**{**TINY, "learning_starts": 0})) == 17
    # A run too short to learn takes none; its schedules still build (horizon 1).
    short = make_train_config(**{**TINY, "learning_starts": 100, "lr_schedule": "cosine"})
    assert gradient_step_horizon(short) == 0
    assert float(learning_rate(short, 1e-3)(0)) == pytest.approx(1e-3)


def test_constant_is_the_plain_rate_and_the_plain_adam():
    config = make_train_config()
    assert learning_rate(config, 1e-3) == 1e-3  # a float: Adam without a schedule
    params = {"w": jnp.zeros(3)}
    optimizers = make_optimizers(config)
    structure = jax.tree_util.tree_structure
    plain = structure(optax.adam(1e-3).init(params))
    assert structure(optimizers.actor.init(params)) == plain
    assert structure(optimizers.critic.init(params)) == plain
    # The temperature's Adam stays constant under every schedule.
    decaying = make_optimizers(make_train_config(lr_schedule="cosine"))
    assert structure(decaying.alpha.init(jnp.zeros(()))) == structure(optax.adam(3e-4).init(0.0))
    assert structure(decaying.actor.init(params)) != plain


def _cosine(t):
    return 0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * t))


@pytest.mark.parametrize(
    ("schedule", "fractions"),
    [("linear", (1 - 0.9 / 4, 1 - 0.9 / 2)), ("cosine", (_cosine(0.25), _cosine(0.5)))],
)
def test_a_decay_starts_at_the_rate_and_ends_at_its_fraction(schedule, fractions):
    config = make_train_config(**TINY, lr_schedule=schedule, lr_final_fraction=0.1)
    horizon = gradient_step_horizon(config)  # 16
    rate = learning_rate(config, 2e-3)
    steps = (0, horizon // 4, horizon // 2, horizon, horizon + 100)
    expected = [1.0, *fractions, 0.1, 0.1]
    got = [float(rate(step)) for step in steps]
    np.testing.assert_allclose(got, [2e-3 * f for f in expected], rtol=1e-6)


@pytest.mark.parametrize("schedule", ["linear", "cosine"])
def test_the_optimisers_apply_the_scheduled_rate_at_their_step_count(schedule):
    """An Adam step of the actor's (and the critics') optimiser at count c is the constant
    Adam's step at the schedule's rate of c, from the same moments."""
    config = make_train_config(**TINY, lr_schedule=schedule, critic_lr=5e-4)
    horizon = gradient_step_horizon(config)
    params = {"w": jnp.zeros(3)}
    grads = {"w": jnp.asarray([1.0, -2.0, 0.5])}
    optimizers = make_optimizers(config)
    for optimizer, base in ((optimizers.actor, 1e-3), (optimizers.critic, 5e-4)):
        for count in (0, horizon // 2, horizon):
            at = jnp.asarray(count, jnp.int32)
            state = optax.tree_utils.tree_set(optimizer.init(params), count=at)
            updates, _ = optimizer.update(grads, state)
            rate = float(learning_rate(config, base)(count))
            plain = optax.adam(rate)
            plain_state = optax.tree_utils.tree_set(plain.init(params), count=at)
            expected, _ = plain.update(grads, plain_state)
            np.testing.assert_allclose(updates["w"], expected["w"], rtol=1e-6)
    final = float(learning_rate(config, 1e-3)(horizon))
    assert final == pytest.approx(1e-3 * config.lr_final_fraction)
