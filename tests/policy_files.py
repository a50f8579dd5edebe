"""Exported policy files for tests that need one whose task, not its skill, matters."""

from __future__ import annotations

import types

import numpy as np

from mjx_toolgym.config import make_train_config
from mjx_toolgym.policy import export_policy


def actor_params(hidden=(16, 16), seed=0):
    """Freshly initialised (untrained) actor params of 15 inputs, drawn in numpy.

    They are in the actor's Flax layout (LeCun-normal kernels, zero biases), which is all
    `export_policy` reads; eager Flax init costs seconds per op here.
    """
    rng = np.random.default_rng(seed)
    sizes = [15, *hidden, 2 * 4]
    mlp = {
        f"Dense_{i}": {
            "kernel": rng.normal(0.0, fan_in**-0.5, (fan_in, fan_out)).astype(np.float32),
            "bias": np.zeros(fan_out, np.float32),
        }
        for i, (fan_in, fan_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True))
    }
    return {"params": {"MLP_0": mlp}}


EMPTY_NORMALIZER = types.SimpleNamespace(mean=np.zeros(15), var=np.ones(15))
"""The normaliser of no data (mean 0, variance 1) for the 15 raw inputs."""


def write_policy(path, tool, anchor=True, hidden=(16, 16), **train_overrides):
    """An exported policy from freshly initialised (untrained) actor params (`actor_params`),
    with the empty normaliser (`EMPTY_NORMALIZER`)."""
    config = make_train_config(tool=tool, anchor=anchor, hidden=hidden, **train_overrides)
    return export_policy(path, actor_params(config.hidden), EMPTY_NORMALIZER, config)
