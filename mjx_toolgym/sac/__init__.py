"""A hand-written soft actor-critic: networks, losses and a device-resident replay buffer.

Everything here is a pure function over pytrees, to be jitted (and scanned) by the trainer.
"""

from mjx_toolgym.sac.losses import (
    actor_loss,
    alpha_loss,
    bootstrap_mask,
    critic_loss,
    critic_target,
    polyak_update,
)
from mjx_toolgym.sac.networks import (
    MLP,
    Actor,
    Critic,
    NormalizerState,
    SACNetworks,
    deterministic_action,
    init_normalizer,
    init_params,
    make_networks,
    normalize,
    sample_action,
    tanh_gaussian_log_prob,
    update_normalizer,
)
from mjx_toolgym.sac.replay import (
    ReplayState,
    Transition,
    buffer_nbytes,
    check_fits,
    device_free_bytes,
    init_replay,
    insert,
    sample,
    sample_rows,
)

__all__ = [
    "Actor",
    "Critic",
    "MLP",
    "NormalizerState",
    "ReplayState",
    "SACNetworks",
    "Transition",
    "actor_loss",
    "alpha_loss",
    "bootstrap_mask",
    "buffer_nbytes",
    "check_fits",
    "critic_loss",
    "critic_target",
    "deterministic_action",
    "device_free_bytes",
    "init_normalizer",
    "init_params",
    "init_replay",
    "insert",
    "make_networks",
    "normalize",
    "polyak_update",
    "sample",
    "sample_action",
    "sample_rows",
    "tanh_gaussian_log_prob",
    "update_normalizer",
]
