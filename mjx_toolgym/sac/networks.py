"""SAC's networks: a tanh-Gaussian actor, twin Q critics and an observation normaliser.

The modules hold no state; parameters are plain pytrees passed alongside them, so every
function here is pure and can be jitted by the caller.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

LOG_STD_MIN = -5.0
LOG_STD_MAX = 2.0

Params = Any

MATMUL_DTYPES = ("float32", "bfloat16")
"""Values of `MLP.matmul_dtype` (`TrainConfig.matmul_dtype`)."""

# bfloat16 operands, float32 products: the accumulation and everything after a matmul (bias,
# activations, log-probabilities) stay float32.
_float32_products = functools.partial(jax.lax.dot_general, preferred_element_type=jnp.float32)


def _bfloat16_operands(inputs, kernel, bias, dtype=None):
    """Flax's `promote_dtype` for bfloat16 matmuls: inputs and kernel cast, the bias kept."""
    del dtype
    return inputs.astype(jnp.bfloat16), kernel.astype(jnp.bfloat16), bias


def _dense(width: int, matmul_dtype: str) -> nn.Dense:
    """A Dense layer whose matmul runs in `matmul_dtype`; its params are float32 either way."""
    if matmul_dtype == "float32":
        return nn.Dense(width)
    if matmul_dtype != "bfloat16":
        raise ValueError(f"matmul_dtype={matmul_dtype!r} is not one of {', '.join(MATMUL_DTYPES)}")
    return nn.Dense(
        width,
        dtype=jnp.bfloat16,
        promote_dtype=_bfloat16_operands,
        dot_general=_float32_products,
    )


class MLP(nn.Module):
    """A ReLU multilayer perceptron with a linear output layer.

    Attributes:
      hidden: widths of the hidden layers.
      out: width of the output.
      layernorm: a LayerNorm (float32) after each hidden layer's matmul, before its ReLU.
      matmul_dtype: the dtype of the layers' matmul operands (`MATMUL_DTYPES`); the
        parameters and the products are float32 either way.
    """

    hidden: Sequence[int]
    out: int
    layernorm: bool = False
    matmul_dtype: str = "float32"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for width in self.hidden:
            x = _dense(width, self.matmul_dtype)(x)
            if self.layernorm:
                x = nn.LayerNorm(dtype=jnp.float32)(x)
            x = nn.relu(x)
        return _dense(self.out, self.matmul_dtype)(x)


class Actor(nn.Module):
    """The policy head: the mean and log-std of a Gaussian that `tanh` squashes into [-1, 1].

    Attributes:
      action_size: dimension of the action.
      hidden: widths of the hidden layers.
      matmul_dtype: the dtype of the matmuls' operands (`MATMUL_DTYPES`).
    """

    action_size: int
    hidden: Sequence[int] = (256, 256)
    matmul_dtype: str = "float32"

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Returns `(mean, log_std)`, each of shape `(..., action_size)`, float32."""
        mlp = MLP(self.hidden, 2 * self.action_size, matmul_dtype=self.matmul_dtype)
        mean, raw = jnp.split(mlp(obs), 2, axis=-1)
        # A tanh rescale rather than a clip keeps a gradient at the bounds.
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (jnp.tanh(raw) + 1.0)
        return mean, log_std


CRITIC_LAYOUTS = ("stacked", "separate")
"""Values of `Critic.layout`."""


class Critic(nn.Module):
    """`n_critics` independent Q networks.

    Attributes:
      hidden: widths of each Q network's hidden layers.
      n_critics: how many Q networks (2 for clipped double-Q).
      layout: "stacked": one param tree with a leading axis of `n_critics`, applied with
        `nn.vmap` (batched matmuls); "separate": `n_critics` MLPs of their own (`q0`, `q1`,
        ...) whose outputs are concatenated, as brax builds them. The same functions either
        way; the layout only changes the kernels XLA gets (docs/BENCHMARKS.md measures it).
      layernorm: a LayerNorm after each hidden layer's matmul (`MLP.layernorm`).
      matmul_dtype: the dtype of the matmuls' operands (`MATMUL_DTYPES`).
    """

    hidden: Sequence[int] = (256, 256)
    n_critics: int = 2
    layout: str = "stacked"
    layernorm: bool = False
    matmul_dtype: str = "float32"

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        """Returns the Q values, of shape `(..., n_critics)`."""
        x = jnp.concatenate([obs, action], axis=-1)
        mlp = functools.partial(
            MLP, self.hidden, 1, layernorm=self.layernorm, matmul_dtype=self.matmul_dtype
        )
        if self.layout == "separate":
            q = [mlp(name=f"q{i}")(x) for i in range(self.n_critics)]
            return jnp.concatenate(q, axis=-1)
        if self.layout != "stacked":
            raise ValueError(
                f"Critic.layout={self.layout!r} is not one of {', '.join(CRITIC_LAYOUTS)}"
            )
        ensemble = nn.vmap(
            MLP,
            variable_axes={"params": 0},
            split_rngs={"params": True},
            in_axes=None,
            out_axes=-1,
            axis_size=self.n_critics,
        )
        q = ensemble(self.hidden, 1, layernorm=self.layernorm, matmul_dtype=self.matmul_dtype)(x)
        return jnp.squeeze(q, axis=-2)


@struct.dataclass
class SACNetworks:
    """The two modules of SAC; static, so it may be closed over or passed through `jit`.

    Attributes:
      actor: the policy.
      critic: the twin Q networks.
    """

    actor: Actor = struct.field(pytree_node=False)
    critic: Critic = struct.field(pytree_node=False)


def make_networks(
    obs_size: int,
    action_size: int,
    hidden: Sequence[int] = (256, 256),
    critic_layout: str = "stacked",
    critic_layernorm: bool = False,
    matmul_dtype: str = "float32",
) -> SACNetworks:
    """Builds the actor and critic modules.

    Args:
      obs_size: dimension of the observation (kept for symmetry with `init_params`; the
        modules infer it from their input).
      action_size: dimension of the action.
      hidden: widths of the hidden layers of both networks.
      critic_layout: how the twin critics' parameters are laid out (`CRITIC_LAYOUTS`).
      critic_layernorm: LayerNorm in the critics' hidden layers (the actor has none).
      matmul_dtype: the dtype of both networks' matmul operands (`MATMUL_DTYPES`).

    Returns:
      The `SACNetworks`.
    """
    del obs_size
    hidden = tuple(hidden)
    return SACNetworks(
        actor=Actor(action_size, hidden, matmul_dtype=matmul_dtype),
        critic=Critic(
            hidden, layout=critic_layout, layernorm=critic_layernorm, matmul_dtype=matmul_dtype
        ),
    )


def init_params(
    networks: SACNetworks,
    key: jax.Array,
    obs_size: int,
    action_size: int,
    critic_extra_size: int = 0,
) -> tuple[Params, Params]:
    """Initialises the actor's and the critic's parameters.

    Args:
      networks: from `make_networks`.
      key: PRNG key.
      obs_size: dimension of the observation.
      action_size: dimension of the action.
      critic_extra_size: inputs the critics see beside the observation (an asymmetric
        critic, `losses.critic_view`); the actor never sees them.

    Returns:
      `(actor_params, critic_params)`: the variable dicts (`{"params": ...}`) that the
      modules' `apply` takes. In the "stacked" layout every critic leaf has a leading axis
      of `n_critics`.
    """
    actor_key, critic_key = jax.random.split(key)
    obs = jnp.zeros((1, obs_size), jnp.float32)
    critic_obs = obs
    if critic_extra_size:
        critic_obs = jnp.zeros((1, obs_size + critic_extra_size), jnp.float32)
    action = jnp.zeros((1, action_size), jnp.float32)
    return networks.actor.init(actor_key, obs), networks.critic.init(critic_key, critic_obs, action)


def tanh_gaussian_log_prob(mean: jax.Array, log_std: jax.Array, u: jax.Array) -> jax.Array:
    """Log-density of `tanh(u)` where `u ~ N(mean, exp(log_std))`, summed over the last axis.

    Args:
      mean: the Gaussian's mean, `(..., action_size)`.
      log_std: the Gaussian's log standard deviation, same shape.
      u: the pre-squash sample, same shape.

    Returns:
      The log-probability of the action `tanh(u)`, shape `(...)`.
    """
    z = (u - mean) * jnp.exp(-log_std)
    gaussian = -0.5 * jnp.square(z) - log_std - 0.5 * math.log(2.0 * math.pi)
    # log(1 - tanh(u)^2) in a form that stays finite where tanh(u) rounds to +-1.
    log_det = 2.0 * (math.log(2.0) - u - jax.nn.softplus(-2.0 * u))
    return jnp.sum(gaussian - log_det, axis=-1)


def sample_action(
    actor_params: Params, actor: Actor, obs: jax.Array, key: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Draws an action from the tanh-Gaussian policy (reparameterised, so differentiable).

    Args:
      actor_params: the actor's variables.
      actor: the actor module.
      obs: observations, `(..., obs_size)`.
      key: PRNG key.

    Returns:
      `(action, log_prob)`: the action in [-1, 1], `(..., action_size)`, and its
      log-probability, `(...)`.
    """
    mean, log_std = actor.apply(actor_params, obs)
    u = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype)
    return jnp.tanh(u), tanh_gaussian_log_prob(mean, log_std, u)


def deterministic_action(actor_params: Params, actor: Actor, obs: jax.Array) -> jax.Array:
    """The policy's mode-like action `tanh(mean)`, used for evaluation.

    Args:
      actor_params: the actor's variables.
      actor: the actor module.
      obs: observations, `(..., obs_size)`.

    Returns:
      The action in [-1, 1], `(..., action_size)`.
    """
    mean, _ = actor.apply(actor_params, obs)
    return jnp.tanh(mean)


@struct.dataclass
class NormalizerState:
    """Running statistics of the observations.

    Attributes:
      mean: per-feature mean, `(size,)`.
      var: per-feature population variance, `(size,)`.
      count: how many observations the statistics cover (float32 scalar).
    """

    mean: jax.Array
    var: jax.Array
    count: jax.Array


def init_normalizer(size: int) -> NormalizerState:
    """Statistics of no data; `normalize` is then the identity (mean 0, variance 1)."""
    return NormalizerState(
        mean=jnp.zeros((size,), jnp.float32),
        var=jnp.ones((size,), jnp.float32),
        count=jnp.zeros((), jnp.float32),
    )


def update_normalizer(state: NormalizerState, batch: jax.Array) -> NormalizerState:
    """Merges a batch into the statistics (Chan et al.'s parallel algorithm).

    Args:
      state: the statistics so far.
      batch: new observations, `(N, size)` with `N >= 1`.

    Returns:
      The statistics of all observations seen, as if computed in one pass.
    """
    n = jnp.asarray(batch.shape[0], jnp.float32)
    batch_mean = jnp.mean(batch, axis=0)
    batch_var = jnp.var(batch, axis=0)
    total = state.count + n
    delta = batch_mean - state.mean
    mean = state.mean + delta * (n / total)
    # Summed squared deviations; the prior's var is ignored when count is 0, as it must be.
    m2 = state.var * state.count + batch_var * n + jnp.square(delta) * (state.count * n / total)
    return NormalizerState(mean=mean, var=m2 / total, count=total)


def normalize(state: NormalizerState, obs: jax.Array) -> jax.Array:
    """Standardises `obs` by the statistics, clipped to [-10, 10] against outliers."""
    return jnp.clip((obs - state.mean) / jnp.sqrt(state.var + 1e-8), -10.0, 10.0)
