"""The networks' options (sac/networks.py): the critics' LayerNorm, bfloat16 matmuls."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_toolgym.config import make_train_config
from mjx_toolgym.sac import init_params, make_networks

OBS_SIZE, ACTION_SIZE = 3, 2


def _init(nets):
    return jax.jit(init_params, static_argnums=(0, 2, 3))(
        nets, jax.random.PRNGKey(0), OBS_SIZE, ACTION_SIZE
    )


def _inputs(n=64):
    obs_key, action_key = jax.random.split(jax.random.PRNGKey(1))
    obs = jax.random.normal(obs_key, (n, OBS_SIZE))
    action = jax.random.uniform(action_key, (n, ACTION_SIZE), minval=-1, maxval=1)
    return obs, action


@pytest.mark.parametrize("layout", ["stacked", "separate"])
def test_the_layernorm_critic_normalises_each_hidden_layer_and_the_actor_none(layout):
    nets = make_networks(
        OBS_SIZE, ACTION_SIZE, hidden=(16, 16), critic_layout=layout, critic_layernorm=True
    )
    actor_params, critic_params = _init(nets)
    leaves = jax.tree_util.tree_leaves_with_path
    norms = [p for p, _ in leaves(critic_params) if "LayerNorm" in jax.tree_util.keystr(p)]
    trees = 1 if layout == "stacked" else 2  # the stacked twins share one tree
    assert len(norms) == trees * 2 * 2  # a scale and a bias per hidden layer
    assert not any("LayerNorm" in jax.tree_util.keystr(p) for p, _ in leaves(actor_params))
    if layout == "stacked":
        assert all(leaf.shape == (2, 16) for p, leaf in leaves(critic_params) if p in norms)
    obs, action = _inputs()
    q = jax.jit(nets.critic.apply)(critic_params, obs, action)
    assert q.shape == (64, 2) and np.all(np.isfinite(q))

    def drop_norms(tree):
        if isinstance(tree, dict):
            return {k: drop_norms(v) for k, v in tree.items() if not k.startswith("LayerNorm")}
        return tree

    # The same Dense weights without the norms compute another function.
    plain = make_networks(OBS_SIZE, ACTION_SIZE, hidden=(16, 16), critic_layout=layout)
    assert not np.allclose(jax.jit(plain.critic.apply)(drop_norms(critic_params), obs, action), q)
    assert make_train_config().critic_layernorm is False


def test_bfloat16_matmuls_keep_float32_params_and_outputs_close_to_float32():
    full = make_networks(OBS_SIZE, ACTION_SIZE, hidden=(32, 32))
    half = make_networks(OBS_SIZE, ACTION_SIZE, hidden=(32, 32), matmul_dtype="bfloat16")
    params = _init(full)
    half_params = _init(half)
    # The same parameters, float32 in both: the dtype is the matmuls' operands only.
    assert jax.tree_util.tree_structure(half_params) == jax.tree_util.tree_structure(params)
    leaves = jax.tree_util.tree_leaves
    for a, b in zip(leaves(params), leaves(half_params), strict=True):
        assert b.dtype == jnp.float32
        np.testing.assert_array_equal(a, b)
    obs, action = _inputs()
    actor_params, critic_params = params
    mean, log_std = jax.jit(full.actor.apply)(actor_params, obs)
    half_mean, half_log_std = jax.jit(half.actor.apply)(actor_params, obs)
    q = jax.jit(full.critic.apply)(critic_params, obs, action)
    half_q = jax.jit(half.critic.apply)(critic_params, obs, action)
    for got, want in ((half_mean, mean), (half_log_std, log_std), (half_q, q)):
        assert got.dtype == jnp.float32
        # bfloat16 keeps 8 bits of mantissa: about 1% of each product's scale.
        np.testing.assert_allclose(got, want, rtol=0.05, atol=0.03)
        assert not np.array_equal(got, want)
    # The gradients reach the float32 parameters as float32.
    grads = jax.jit(jax.grad(lambda p: jnp.sum(half.critic.apply(p, obs, action))))(critic_params)
    assert all(g.dtype == jnp.float32 for g in jax.tree_util.tree_leaves(grads))


def test_matmul_dtype_rejects_unknown_values():
    with pytest.raises(
        ValueError, match=r"matmul_dtype='float16': choose one of float32, bfloat16"
    ):
        make_train_config(matmul_dtype="float16")
    with pytest.raises(ValueError, match="matmul_dtype='int8'"):
        make_networks(OBS_SIZE, ACTION_SIZE, hidden=(4,), matmul_dtype="int8").actor.init(
            jax.random.PRNGKey(0), jnp.zeros((1, OBS_SIZE))
        )
