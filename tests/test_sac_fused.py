"""The fused gradient step (sac/fused.py): the plain step's losses and parameters on a fixed
batch, in both update orders and with the options a step reads; its flat form; its scan in
the trainer; the setting's check."""

from __future__ import annotations

import jax
import numpy as np
import pytest
import toy_env

from mjx_toolgym.bench.kernels import learner_inputs
from mjx_toolgym.config import make_train_config
from mjx_toolgym.sac import fused, update

TINY_LEARNER = dict(batch_size=16, hidden=(32, 32))
STEPS = 3


def _both_learners(config):
    """`STEPS` plain and fused steps from the same state on the same batch and keys."""
    nets, optimizers, state, batch = learner_inputs(config, obs_size=3, action_size=2)

    @jax.jit
    def plain(state, key):
        return update.sac_gradient_step(config, nets, optimizers, state, batch, key)

    @jax.jit
    def fused_step(state, key):
        learner, unravel = fused.flatten(state)
        target_entropy = update.target_entropy_at(config, state.env_steps)
        learner, metrics = fused.gradient_step(
            config, nets, optimizers, unravel, learner, batch, key, target_entropy
        )
        return fused.unflatten(learner, unravel, state), metrics

    runs = []
    for step in (plain, fused_step):
        s, history = state, []
        for i in range(STEPS):
            s, metrics = step(s, jax.random.fold_in(jax.random.PRNGKey(7), i))
            history.append(metrics)
        runs.append((s, history))
    return state, runs


@pytest.mark.parametrize(
    "settings",
    [
        {"update_order": "sequential"},
        {"update_order": "simultaneous"},
        # Every option the step reads: the layout, LayerNorm, the averaged actor, a
        # schedule's count and (through the batch) n-step bootstrap factors.
        {
            "critic_layout": "separate",
            "critic_layernorm": True,
            "eval_actor_tau": 0.3,
            "lr_schedule": "linear",
            "n_step": 3,
        },
    ],
    ids=["sequential", "simultaneous", "options"],
)
def test_the_fused_step_computes_the_plain_steps_losses_and_parameters(settings):
    config = make_train_config(**TINY_LEARNER, learner="fused", **settings)
    start, ((plain, plain_metrics), (fused_state, fused_metrics)) = _both_learners(config)
    for a, b in zip(plain_metrics, fused_metrics, strict=True):
        for name in update.LEARN_METRICS:
            np.testing.assert_allclose(a[name], b[name], rtol=1e-5, atol=1e-6, err_msg=name)
    leaves = jax.tree_util.tree_leaves_with_path
    assert jax.tree_util.tree_structure(fused_state) == jax.tree_util.tree_structure(plain)
    for (path, a), b in zip(leaves(plain), jax.tree_util.tree_leaves(fused_state), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6, err_msg=jax.tree_util.keystr(path))
    # The steps did move every learner field (a step that changed nothing would pass).
    assert not np.allclose(plain.log_alpha, start.log_alpha)
    moved = zip(
        jax.tree_util.tree_leaves(start.target_critic_params),
        jax.tree_util.tree_leaves(fused_state.target_critic_params),
        strict=True,
    )
    assert all(not np.array_equal(a, b) for a, b in moved)
    assert int(fused_state.grad_steps) == STEPS


def test_flatten_and_unflatten_give_back_the_state_exactly():
    config = make_train_config(**TINY_LEARNER, eval_actor_tau=0.1, lr_schedule="cosine")
    _, _, state, _ = learner_inputs(config, obs_size=3, action_size=2)
    learner, unravel = fused.flatten(state)
    assert learner.actor.ndim == 1 and learner.critics.shape[0] == 2
    # Adam's moments are flat; the step counts stay scalars.
    assert all(leaf.ndim <= 1 for leaf in jax.tree_util.tree_leaves(learner.critic_opt))
    back = fused.unflatten(learner, unravel, state)
    assert jax.tree_util.tree_structure(back) == jax.tree_util.tree_structure(state)
    for a, b in zip(jax.tree_util.tree_leaves(back), jax.tree_util.tree_leaves(state), strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_fused_epoch_trains_as_the_plain_one_does():
    """The trainer's scan of gradient steps on the flat learner, on a toy env."""
    from mjx_toolgym.sac import trainer

    settings = dict(
        num_envs=2,
        total_steps=16,
        steps_per_epoch=8,
        batch_size=8,
        grad_steps_per_env_step=2,
        buffer_capacity=64,
        warmup_steps=8,
        learning_starts=8,
        hidden=(16,),
        eval_episodes=2,
    )
    env = toy_env.ToyEnv()
    states = {}
    for learner in update.LEARNERS:
        config = make_train_config(**settings, learner=learner)
        fns = trainer.make_train_fns(config, env, eval_env=env)
        states[learner] = jax.jit(fns.epoch)(fns.init(jax.random.PRNGKey(0)))
    (plain, plain_metrics), (fused_state, fused_metrics) = states["plain"], states["fused"]
    assert int(plain.grad_steps) == int(fused_state.grad_steps) == 2 * 5
    for name in update.LEARN_METRICS:
        np.testing.assert_allclose(plain_metrics[name], fused_metrics[name], rtol=1e-4, atol=1e-5)
    for a, b in zip(
        jax.tree_util.tree_leaves((plain.actor_params, plain.critic_params, plain.actor_opt)),
        jax.tree_util.tree_leaves(
            (fused_state.actor_params, fused_state.critic_params, fused_state.actor_opt)
        ),
        strict=True,
    ):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)


def test_learner_rejects_unknown_values_and_may_change_on_resume():
    from mjx_toolgym.runs import config_record, first_changed_setting

    with pytest.raises(ValueError, match=r"learner='fast': choose one of plain, fused"):
        make_train_config(learner="fast")
    assert make_train_config().learner == "plain"
    # The same maths: a resumed run may switch its learner.
    saved = config_record(make_train_config())
    assert first_changed_setting(saved, make_train_config(learner="fused")) is None
