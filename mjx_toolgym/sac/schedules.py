"""The learning rates of the actor's and the critics' Adam over a run (`TrainConfig.lr_schedule`).

"constant" hands Adam a plain float: no schedule's count in the optimiser's state, and the
same program as an Adam without schedules. "linear" and "cosine" decay from the
configured rate to `lr_final_fraction` of it over the run's gradient steps
(`gradient_step_horizon`). A schedule reads the count that optax keeps in the optimiser's
state, so a resumed run, whose checkpoint holds that state, continues where it stopped.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import optax

if TYPE_CHECKING:  # the settings' dataclass sits above the algorithm (mjx_toolgym.config)
    from mjx_toolgym.config import TrainConfig

LR_SCHEDULES = ("constant", "linear", "cosine")
"""Values of `TrainConfig.lr_schedule`."""


def gradient_step_horizon(config: TrainConfig) -> int:
    """The gradient steps a run of `config` takes, counted as the trainer takes them.

    The trainer runs `num_epochs * steps_per_epoch` steps of all `num_envs` envs (the last
    epoch may pass `total_steps`). After the env step that brings the buffer to
    `max(learning_starts, batch_size)` transitions, the first at step
    `ceil(max(learning_starts, batch_size) / num_envs) + n_step - 1` (1-based: n-step
    transitions enter the buffer `n_step - 1` env steps late, `sac.nstep`), every env step
    takes `grad_steps_per_env_step` gradient steps:

        horizon = grad_steps_per_env_step
                  * max(0, num_epochs * steps_per_epoch
                           - ceil(max(learning_starts, batch_size) / num_envs) - n_step + 2)

    (Transitions of rolled-back non-finite physics steps never enter the buffer; a run with
    any starts learning later and ends a little short of the horizon.)
    """
    env_steps = config.num_epochs * config.steps_per_epoch
    first = max(1, math.ceil(max(config.learning_starts, config.batch_size) / config.num_envs))
    first += config.n_step - 1
    return config.grad_steps_per_env_step * max(0, env_steps - first + 1)


def learning_rate(config: TrainConfig, base: float) -> float | optax.Schedule:
    """The learning rate of an Adam whose configured rate is `base`, under `config`'s schedule.

    Returns:
      `base` itself for "constant"; otherwise an optax schedule of the gradient-step count
      that starts at `base` and reaches `lr_final_fraction * base` at the horizon
      (`gradient_step_horizon`), constant after it.
    """
    if config.lr_schedule == "constant":
        return base
    final = base * config.lr_final_fraction
    # A run without gradient steps still builds its optimisers; a horizon of 1 keeps the
    # schedules defined (cosine refuses 0 decay steps).
    horizon = max(1, gradient_step_horizon(config))
    if config.lr_schedule == "linear":
        return optax.linear_schedule(base, final, horizon)
    return optax.cosine_decay_schedule(base, horizon, alpha=config.lr_final_fraction)
