"""The settings of a training run: one frozen dataclass, validated once.

`TrainConfig` holds what defines a run: the task it trains on (tool, anchor, contact, noise,
grasp), the SAC's hyper-parameters and the host loop's cadence. `make_train_config` checks
every field once; the task's own fields are checked by `tasks.make_task_config`, the one
place that validates task options, so the CLI, the grid script and the benchmark pass them
through unchanged.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Sequence
from typing import Any

from mjx_toolgym import _compat
from mjx_toolgym.obs import FEATURES
from mjx_toolgym.sac.networks import CRITIC_LAYOUTS, MATMUL_DTYPES
from mjx_toolgym.sac.schedules import LR_SCHEDULES
from mjx_toolgym.sac.trainer import CUDA_GRAPHS, EVAL_SEED_BASE, LEARN_GATES
from mjx_toolgym.sac.update import LEARNERS, UPDATE_ORDERS
from mjx_toolgym.tasks import TOOLS, make_task_config, task_overrides


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a training run (docs/DESIGN.md gives the reasons).

    Attributes:
      tool: the task, one of `mjx_toolgym.TOOLS`.
      anchor: observe the true end-effector pose; False is the paper's "DRL w/o Anchor".
      num_envs: parallel MJX envs.
      total_steps: env transitions to collect, summed over envs.
      seed: drives every random key of the run.
      batch_size: transitions per gradient step.
      grad_steps_per_env_step: gradient steps after each step of all `num_envs` envs.
      buffer_capacity: replay transitions kept (a ring).
      warmup_steps: transitions collected with uniform random actions before the policy acts.
      learning_starts: transitions in the buffer before gradient steps begin.
      discount: the return's discount factor.
      tau: Polyak rate of the target critics.
      actor_lr: Adam learning rate of the actor (paper: 1e-3).
      critic_lr: Adam learning rate of the critics (paper: 1e-3).
      alpha_lr: Adam learning rate of the log-temperature.
      init_alpha: starting temperature.
      target_entropy_per_dim: target entropy per action dimension (total = this x 4).
      target_entropy_final_per_dim: where the target entropy per dimension ends up; equal to
        `target_entropy_per_dim` (the default) keeps it constant. A lower value makes the
        mean action carry the policy late in training, as the deterministic evaluation needs.
      target_entropy_anneal_from: env steps (per seed) at which the target starts to move.
      target_entropy_anneal_steps: env steps (per seed) it takes to move linearly from
        `target_entropy_per_dim` to `target_entropy_final_per_dim` (0: a jump).
      eval_actor_tau: 0 (the default): the held-out evaluation, the best-policy selection
        and the exported policy use the trained actor. In (0, 1]: they use an exponential
        moving average of it, updated after every gradient step as `avg <- (1 - tau) avg +
        tau actor` from the initial actor; the average is in the train state and its
        checkpoints, and never acts in training.
      lr_schedule: the actor's and the critics' learning rates over the run
        (`sac.schedules.LR_SCHEDULES`): "constant" (the default), or "linear" or "cosine"
        from `actor_lr` / `critic_lr` down to `lr_final_fraction` of them at the run's last
        gradient step (`sac.schedules.gradient_step_horizon`, from `total_steps`). The
        temperature's rate stays constant.
      lr_final_fraction: the learning rates at the end of a decaying `lr_schedule`, as a
        fraction of the starting ones (in [0, 1]).
      update_order: "sequential" (default): the actor's loss of a gradient step uses the
        critic this step has just updated. "simultaneous": every loss of a step reads the
        parameters the step started from, as brax's SAC does; XLA may then run the actor's
        and the critic's work side by side (`UPDATE_ORDERS`).
      learn_gate: how an env step skips its gradient steps while the buffer holds fewer than
        `learning_starts` transitions. "cond": a `lax.cond` runs them only once it is full
        enough. "select": they always run and their result is kept only then (what `vmap`
        over seeds turns the cond into anyway); the same training, with the warm-up's
        gradient work spent for nothing but no conditional in the step (`LEARN_GATES`).
      critic_layout: the twin critics' parameter layout, "stacked" (one `nn.vmap`-ed MLP)
        or "separate" (two MLPs, as brax's) (`CRITIC_LAYOUTS`); the same networks.
      learner: how a gradient step is built (`sac.update.LEARNERS`): "plain" (the default),
        or "fused" (`sac.fused`: the same maths in fewer GPU kernels: one actor forward
        over s and s', the online and target critics in one call, Adam and Polyak on flat
        parameter vectors).
      matmul_dtype: the dtype of the networks' matmul operands (`sac.networks.MATMUL_DTYPES`):
        "float32" (the default), or "bfloat16" with float32 parameters and products. The
        exported numpy policy computes in float32 either way.
      n_step: the critics learn from n-step returns (1, the default: one-step); a window
        stops at an episode's end: no bootstrap across a termination, a bootstrap from the
        true final observation at a truncation (`sac.nstep`).
      critic_layernorm: a LayerNorm after each hidden layer of the critics (not the actor).
      hidden: sizes of the hidden layers of actor and critics (paper: 256, 256).
      normalize_obs: normalise observations with running statistics.
      features: what the networks see of the observation (`obs.FEATURES`). "raw": the
        paper's 15 numbers. "relative": those and, derived from them, the screw's pose
        relative to the end-effector and to the observed tooltip, each in that frame (25
        inputs). The observation, the replay buffer and the env are the same either way.
      steps_per_epoch: vectorised env steps per jitted epoch (between logs).
      eval_every: evaluate every this many epochs (0: only at the end).
      eval_episodes: held-out evaluation episodes (fixed keys, deterministic policy).
      checkpoint_every: checkpoint every this many epochs (0: only at the end).
      checkpoint_buffer: include the replay buffer in checkpoints (exact resume).
      episode_length: control steps per episode (the task's truncation).
      noise_scale: multiplies the tool's observation-noise ranges.
      moving_grasp: train on the moving grasp (`tasks.MOVING_GRASP`: at every reset the tool
        shifts up to 3 mm and turns up to 3 deg in the hand), past the paper's fixed grasp.
      contact: the tool-screw contact, "soft" or "stiff" (`tasks.CONTACT_SOLIMP`).
      randomize: train on the physics randomisation's default set (`randomize.PRESETS`,
        docs/TASKS.md: friction, head size, servo gains and force limits, tool mass, an
        action delay of 0-2 steps, pose noise), drawn per env at every reset.
      wrist_ft: observe the wrist force/torque reading (`feedback`, docs/TASKS.md).
      prev_action: observe the previous action.
      pose_history: observe the end-effector's pose at the last this many observations
        (0: none; at most `tasks.MAX_POSE_HISTORY`).
      asymmetric_critic: the critics (not the actor, nor the exported policy) also see the
        moving grasp's true offset (`info["grasp"]`, scaled by its ranges), kept in the
        replay beside each transition; needs moving_grasp.
      time_limit_s: stop after the epoch that passes this wall time (0: no limit), then
        evaluate, checkpoint and export as at a normal end (CLI only).
      stop_at_success: stop after the first held-out evaluation whose success rate is at
        least this (0: off, else in (0, 1]; under a `vmap` over seeds, every seed's), then
        checkpoint and export as at a normal end (CLI and grid).
      devices: train data-parallel over this many local devices (0: all); num_envs,
        batch_size and buffer_capacity must divide by it (CLI; `train()` runs on one).
      cuda_graphs: which runs of the epoch's GPU kernels XLA records as CUDA graphs
        (`CUDA_GRAPHS`); the same computation, launched differently (docs/BENCHMARKS.md
        times each).
      xla_deterministic: ask XLA for deterministic GPU kernels (bit-identical GPU reruns;
        slower, see docs/RELIABILITY.md; the CPU is deterministic without it) (CLI only).
      impl: the physics the training envs run on (`TRAIN_IMPLS`): "classic" (C MuJoCo,
        stepped from the host, `classic_batch`: about ten times MJX's env steps per second
        on a CPU; the fixed grasp without randomisation or feedback, one device, and the
        held-out episodes in MJX), or the MJX implementation (`env.MJX_IMPLS`): "jax", or "warp"
        (MuJoCo Warp's kernels; needs warp-lang, trains on one device, not under a `vmap`
        over seeds). The networks and the replay are JAX either way. `make_train_config`
        resolves "auto" (train/cpu.toml's) to "classic" where those envs simulate the run's
        task on one device, else to "jax", so a config always names what it ran on.
    """

    tool: str = "normal_wrench"
    anchor: bool = True
    num_envs: int = 32
    total_steps: int = 48_000
    seed: int = 0
    batch_size: int = 256
    grad_steps_per_env_step: int = 8
    buffer_capacity: int = 200_000
    warmup_steps: int = 4_000
    learning_starts: int = 4_000
    discount: float = 0.99
    tau: float = 0.005
    actor_lr: float = 1e-3
    critic_lr: float = 1e-3
    alpha_lr: float = 3e-4
    init_alpha: float = 0.1
    target_entropy_per_dim: float = -1.0
    target_entropy_final_per_dim: float = -1.0
    target_entropy_anneal_from: int = 0
    target_entropy_anneal_steps: int = 0
    eval_actor_tau: float = 0.0
    lr_schedule: str = "constant"
    lr_final_fraction: float = 0.1
    update_order: str = "sequential"
    learn_gate: str = "cond"
    critic_layout: str = "stacked"
    learner: str = "plain"
    matmul_dtype: str = "float32"
    n_step: int = 1
    critic_layernorm: bool = False
    cuda_graphs: str = "xla"
    hidden: tuple[int, ...] = (256, 256)
    normalize_obs: bool = True
    features: str = "raw"
    steps_per_epoch: int = 50
    eval_every: int = 5
    eval_episodes: int = 64
    checkpoint_every: int = 5
    checkpoint_buffer: bool = False
    episode_length: int = 80
    noise_scale: float = 1.0
    moving_grasp: bool = False
    contact: str = "soft"
    randomize: bool = False
    wrist_ft: bool = False
    prev_action: bool = False
    pose_history: int = 0
    asymmetric_critic: bool = False
    time_limit_s: float = 0.0
    stop_at_success: float = 0.0
    devices: int = 0
    xla_deterministic: bool = False
    impl: str = "jax"

    @property
    def num_epochs(self) -> int:
        """Epochs needed to collect `total_steps` transitions (the last may overshoot)."""
        return math.ceil(self.total_steps / (self.num_envs * self.steps_per_epoch))

    @property
    def target_entropy(self) -> float:
        """The target entropy at the start (the whole run's, unless it is annealed)."""
        return self.target_entropy_per_dim * 4


def _fail(field: str, value: Any, fix: str) -> None:
    raise ValueError(f"{field}={value!r}: {fix}")


def _check_choice(config: TrainConfig, field: str, choices: Sequence[str]) -> None:
    """Fails unless `config.<field>` is one of `choices`, naming them."""
    value = getattr(config, field)
    if value not in choices:
        _fail(field, value, f"choose one of {', '.join(choices)}")


TRAIN_IMPLS = (*_compat.MJX_IMPLS, "classic")
"""Values of `TrainConfig.impl`: the MJX implementations, and "classic" (C MuJoCo's envs).
`make_train_config` also takes "auto" and resolves it to one of them (`_auto_impl`)."""

# Env steps are counted in an int32 scalar (`TrainState.env_steps`), on the device.
MAX_TOTAL_STEPS = 2**31 - 1


def _typed(name: str, value: Any, kind: str) -> Any:
    """`value` as the type `TrainConfig` declares for `name` (`kind`), or a ValueError.

    Config files and saved runs come as TOML and JSON, where `1` may mean `1.0` and a quoted
    `"false"` is a string that Python would take for true: each value is checked against its
    field's type before it is used, and whole numbers are accepted for float fields.
    """
    if kind == "bool":
        if not isinstance(value, bool):
            _fail(name, value, "must be true or false")
        return value
    if kind == "str":
        if not isinstance(value, str):
            _fail(name, value, "must be a string")
        return value
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            _fail(name, value, "must be an integer")
        return int(value)
    if kind == "float":
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            _fail(name, value, "must be a number")
        if not math.isfinite(value):
            _fail(name, value, "must be a finite number")
        return float(value)
    # hidden: tuple[int, ...]
    if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)):
        _fail(name, value, "must be a list of layer sizes, e.g. [256, 256]")
    if any(isinstance(h, bool) or not isinstance(h, numbers.Integral) for h in value):
        _fail(name, value, "must be a list of integer layer sizes, e.g. [256, 256]")
    return tuple(int(h) for h in value)


def make_train_config(**overrides: Any) -> TrainConfig:
    """Builds a validated `TrainConfig` from overrides of its defaults.

    Raises:
      ValueError: an unknown field, an out-of-range or inconsistent value; the message names
        the field, the value and the fix.
    """
    fields = {f.name: f for f in dataclasses.fields(TrainConfig)}
    for name in overrides:
        if name not in fields:
            _fail(name, overrides[name], f"unknown setting; valid: {', '.join(sorted(fields))}")
    overrides = {name: _typed(name, v, fields[name].type) for name, v in overrides.items()}
    config = TrainConfig(**overrides)
    _check_choice(config, "tool", TOOLS)
    _check_counts(config)
    _check_learner(config)
    _check_late_learning(config)
    _check_lean_learner(config)
    _check_sizes(config)
    # The task's options are the task config's to check (tasks.make_task_config).
    task = make_task_config(**task_overrides(config))
    if config.impl == "auto":
        config = dataclasses.replace(config, impl=_auto_impl(config, task))
    _check_choices(config)
    if config.impl == "classic":
        _check_classic(config, task)
    return config


def _auto_impl(config: TrainConfig, task: Any) -> str:
    """impl "auto": "classic" where the classic-MuJoCo envs simulate the run, else "jax"."""
    from mjx_toolgym.classic_batch import unsupported_options

    return "classic" if not unsupported_options(task) and config.devices <= 1 else "jax"


def _check_counts(config: TrainConfig) -> None:
    """Counts of envs, steps and episodes; the seed."""
    positive = (
        "num_envs",
        "total_steps",
        "batch_size",
        "buffer_capacity",
        "steps_per_epoch",
        "eval_episodes",
        "episode_length",
    )
    # (Types are `_typed`'s: every int field is an int here.)
    for name in positive:
        value = getattr(config, name)
        if value <= 0:
            _fail(name, value, "must be a positive integer")
    for name in (
        "grad_steps_per_env_step",
        "warmup_steps",
        "learning_starts",
        "eval_every",
        "checkpoint_every",
        "seed",
        "devices",
    ):
        value = getattr(config, name)
        if value < 0:
            _fail(name, value, "must be a non-negative integer")
    epoch_steps = config.num_envs * config.steps_per_epoch
    if config.total_steps > MAX_TOTAL_STEPS - epoch_steps:
        _fail(
            "total_steps",
            config.total_steps,
            f"must be at most {MAX_TOTAL_STEPS - epoch_steps:,} (env steps are counted in "
            "int32, and the last epoch may pass total_steps by one epoch); train in shorter runs",
        )
    if config.seed >= EVAL_SEED_BASE:
        _fail("seed", config.seed, f"must be below {EVAL_SEED_BASE} (held-out eval seeds)")


def _check_learner(config: TrainConfig) -> None:
    """The SAC's rates, horizon, entropy schedule and network sizes."""
    if not 0.0 < config.discount < 1.0:
        _fail("discount", config.discount, "must be in (0, 1)")
    if not 0.0 < config.tau <= 1.0:
        _fail("tau", config.tau, "must be in (0, 1]")
    for name in ("target_entropy_anneal_from", "target_entropy_anneal_steps"):
        value = getattr(config, name)
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            _fail(name, value, "must be a non-negative number of env steps per seed")
    for name in ("actor_lr", "critic_lr", "alpha_lr", "init_alpha"):
        if not getattr(config, name) > 0:
            _fail(name, getattr(config, name), "must be > 0")
    if not config.hidden or any(h <= 0 for h in config.hidden):
        _fail("hidden", config.hidden, "must be a non-empty list of positive layer sizes")


def _check_late_learning(config: TrainConfig) -> None:
    """The averaged evaluation actor and the learning-rate schedule."""
    if not (config.eval_actor_tau == 0.0 or 0.0 < config.eval_actor_tau <= 1.0):
        _fail(
            "eval_actor_tau",
            config.eval_actor_tau,
            "must be 0 (evaluate the trained actor) or in (0, 1] (the averaging rate, e.g. 0.005)",
        )
    _check_choice(config, "lr_schedule", LR_SCHEDULES)
    if not 0.0 <= config.lr_final_fraction <= 1.0:
        _fail(
            "lr_final_fraction",
            config.lr_final_fraction,
            "must be in [0, 1] (the final learning rate as a fraction of the starting one)",
        )


def _check_lean_learner(config: TrainConfig) -> None:
    """The gradient step's build, the matmul dtype, n-step returns, the critics' LayerNorm."""
    _check_choice(config, "learner", LEARNERS)
    _check_choice(config, "matmul_dtype", MATMUL_DTYPES)
    if not 1 <= config.n_step <= config.episode_length:
        _fail(
            "n_step",
            config.n_step,
            f"must be in [1, episode_length={config.episode_length}] (1: one-step returns)",
        )


def _check_sizes(config: TrainConfig) -> None:
    """What must fit in the replay buffer; when to stop early."""
    if config.batch_size > config.buffer_capacity:
        _fail(
            "batch_size",
            config.batch_size,
            f"is larger than buffer_capacity={config.buffer_capacity}; lower it or raise "
            "buffer_capacity",
        )
    if config.num_envs > config.buffer_capacity:
        _fail(
            "num_envs",
            config.num_envs,
            f"exceeds buffer_capacity={config.buffer_capacity}; raise buffer_capacity",
        )
    if config.learning_starts > config.buffer_capacity:
        _fail(
            "learning_starts",
            config.learning_starts,
            f"exceeds buffer_capacity={config.buffer_capacity}; lower it",
        )
    if config.time_limit_s < 0:
        _fail("time_limit_s", config.time_limit_s, "must be >= 0 (0: no limit)")
    if config.stop_at_success != 0.0 and not 0.0 < config.stop_at_success <= 1.0:
        _fail(
            "stop_at_success",
            config.stop_at_success,
            "must be a held-out success rate in (0, 1], e.g. 0.9, or 0 to train to the end",
        )


def _check_choices(config: TrainConfig) -> None:
    """The settings that name one of a few builds; the MJX implementation."""
    _check_choice(config, "update_order", UPDATE_ORDERS)
    _check_choice(config, "learn_gate", LEARN_GATES)
    _check_choice(config, "critic_layout", CRITIC_LAYOUTS)
    _check_choice(config, "features", FEATURES)
    _check_choice(config, "cuda_graphs", CUDA_GRAPHS)
    _check_choice(config, "impl", TRAIN_IMPLS)
    if config.asymmetric_critic and not config.moving_grasp:
        _fail(
            "asymmetric_critic",
            config.asymmetric_critic,
            "the critics' extra input is the moving grasp's offset, and moving_grasp is off; "
            "set moving_grasp=True (--moving-grasp) or drop asymmetric_critic",
        )
    if config.impl == "warp":
        if config.devices > 1:
            _fail("devices", config.devices, "impl 'warp' trains on one device; set devices=1")
        if config.randomize:
            _fail(
                "randomize",
                config.randomize,
                "the physics randomisation runs on impl 'jax' only; drop it or use impl 'jax'",
            )
        problem = _compat.check_warp_importable()
        if problem:
            _fail("impl", config.impl, f"{problem}; or impl 'jax'")


def _check_classic(config: TrainConfig, task: Any) -> None:
    """What the classic-MuJoCo training envs (`classic_batch`) do not simulate (in `task`, the
    run's `TaskConfig`) or run on."""
    from mjx_toolgym.classic_batch import unsupported_options

    problems = unsupported_options(task)
    if problems:
        _fail(
            "impl",
            config.impl,
            f"the classic-MuJoCo training envs do not simulate {', '.join(problems)}; "
            "drop them or use impl 'jax'",
        )
    if config.devices > 1:
        _fail("devices", config.devices, "impl 'classic' trains on one device; set devices=1")
