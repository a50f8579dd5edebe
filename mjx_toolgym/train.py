"""`python -m mjx_toolgym.train`: train SAC on a ToolGym task, with logs, checkpoints, resume.

With no arguments it trains the normal wrench on the CPU (`train/cpu.toml`: envs in C
MuJoCo, minutes), prints progress, and ends with the held-out success rate and where the
run was saved. Settings come from `TrainConfig`'s defaults, then a TOML file (`--config
gpu`, a path or a packaged name; `train_args.DEFAULT_CONFIG` when none is given), then flags.
Bad input gets one line on stderr naming the setting, the value and the fix, and exit code 2;
nothing already saved is touched. `--precompile` builds and compiles a run's programs into
JAX's persistent compilation cache and exits, so that the run itself starts training at once.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mjx_toolgym import runs
from mjx_toolgym._cli import (
    UsageError,
    enable_compile_cache,
    print_error,
)
from mjx_toolgym.config import TrainConfig
from mjx_toolgym.policy import export_policy
from mjx_toolgym.train_args import PROG, parse_args
from mjx_toolgym.train_progress import Progress, compile_note, format_duration, stop_record


def env_batch_nbytes(env_state_shape: Any) -> int:
    """Bytes of a vectorised env state (physics data, observations, info).

    Args:
      env_state_shape: the batch's shapes and dtypes (the train state's `env_state` of
        `jax.eval_shape`: no allocation). The epoch's scan keeps the state it carries plus
        the step's temporaries, so the training step needs a small multiple of this;
        `check_memory` counts it twice.
    """
    import jax

    leaves = jax.tree_util.tree_leaves(env_state_shape)
    return sum(leaf.size * leaf.dtype.itemsize for leaf in leaves)


def check_memory(
    config: TrainConfig, fns: Any, device: Any, num_devices: int, env_state_shape: Any
) -> tuple[int, int]:
    """Prints the replay buffer's and the env batch's device memory; refuses what cannot fit.

    Both are split evenly over `num_devices` (data parallel), so each device holds 1/N.
    `env_state_shape` is the train state's `env_state` under `jax.eval_shape`.

    Returns:
      (replay buffer bytes, env batch bytes).

    Raises:
      UsageError: together they exceed the device's free memory; the message gives both
        numbers and what to lower.
    """
    from mjx_toolgym import training
    from mjx_toolgym.sac import replay

    obs_size, action_size = fns.env.observation_size, fns.env.action_size
    extra_size = training.GRASP_SIZE if config.asymmetric_critic else 0
    buffer_bytes = replay.buffer_nbytes(
        config.buffer_capacity,
        obs_size,
        action_size,
        discounted=config.n_step > 1,
        extra_size=extra_size,
    )
    env_bytes = env_batch_nbytes(env_state_shape)
    print(
        f"devices: {num_devices} x {device.platform} ({device.device_kind}); replay buffer "
        f"{config.buffer_capacity:,} transitions = {buffer_bytes / 2**20:.1f} MiB; env batch "
        f"{config.num_envs:,} envs = {env_bytes / 2**20:.1f} MiB (x2 while stepping)",
        flush=True,
    )
    if config.checkpoint_buffer:
        print(
            f"--checkpoint-buffer: every checkpoint also holds the replay buffer "
            f"({buffer_bytes / 2**20:.1f} MiB), so a resumed run continues bit-exactly",
            flush=True,
        )
    free = replay.device_free_bytes(device) * num_devices
    try:
        replay.check_fits(buffer_bytes, free, "the replay buffer")
        replay.check_fits(
            buffer_bytes + 2 * env_bytes,
            free,
            f"the replay buffer ({buffer_bytes / 2**30:.2f} GiB) with the env batch "
            f"({2 * env_bytes / 2**30:.2f} GiB)",
            "lower --buffer-capacity or --num-envs",
        )
    except ValueError as err:
        raise UsageError(
            f"buffer_capacity={config.buffer_capacity}, num_envs={config.num_envs}: {err}"
        ) from err
    return buffer_bytes, env_bytes


def no_learning_warning(config: TrainConfig, buffered: int, epochs_left: int) -> str:
    """A warning when the run will take no gradient step ("" when it will take some).

    Gradient steps start once the buffer holds `max(learning_starts, batch_size)`
    transitions; a run that collects fewer (a short run, or a resume whose buffer was not
    checkpointed and starts empty) only acts.
    """
    needed = max(config.learning_starts, config.batch_size)
    collected = min(
        config.buffer_capacity, buffered + epochs_left * config.num_envs * config.steps_per_epoch
    )
    if config.grad_steps_per_env_step == 0 or collected >= needed:
        return ""
    return (
        f"warning: gradient steps start once the replay buffer holds {needed:,} transitions "
        f"(--learning-starts, --batch-size), but it will hold only {collected:,} by the end: "
        "this run will not learn; raise --total-steps or lower --learning-starts"
    )


def _start_jax(config: TrainConfig) -> Any:
    """The compile cache and the mesh of `config` (distributed JAX first)."""
    from mjx_toolgym.sac import parallel

    enable_compile_cache()
    parallel.maybe_initialize_distributed()
    try:
        mesh = parallel.make_mesh(config.devices)
        parallel.check_mesh_fits(config, mesh.size)
    except ValueError as err:
        raise UsageError(str(err)) from err
    return mesh


def precompile(config: TrainConfig) -> dict[str, float]:
    """Compiles the programs of a run of `config` into JAX's persistent compilation cache.

    The same programs as `run` compiles (`training.lowerings`: init, epoch, held-out
    evaluation), side by side; nothing is run and no run folder is written.

    Returns:
      Each program's seconds (lowering and compile, or the cache's load).
    """
    import jax

    from mjx_toolgym import training
    from mjx_toolgym.sac.trainer import eval_keys

    _request_deterministic_ops(config)
    mesh = _start_jax(config)
    cache = enable_compile_cache()
    print(f"compiling the run's programs with XLA into {cache}...", flush=True)
    tick = time.perf_counter()
    programs = training.jit_train_fns(config, mesh)
    lower_fns = training.lowerings(
        programs, jax.random.PRNGKey(config.seed), eval_keys(config.eval_episodes)
    )
    _, compile_s = training.compiled_programs(training.compile_ahead(lower_fns))
    print(
        f"compiled in {time.perf_counter() - tick:.1f} s ({compile_note(compile_s)}, side by "
        "side); a run of these settings loads them from the cache",
        flush=True,
    )
    return compile_s


def run(config: TrainConfig, run_dir: Path, resume: bool, extra: dict[str, Any]) -> dict[str, Any]:
    """Trains `config` into `run_dir`; returns the final held-out evaluation."""
    _request_deterministic_ops(config)
    import jax

    from mjx_toolgym import training
    from mjx_toolgym.sac import checkpoint, loop
    from mjx_toolgym.sac.logger import MetricsLogger
    from mjx_toolgym.sac.trainer import eval_keys

    runs.check_run_dir(run_dir, config, resume)
    # On --resume, before any build: the train step's compile would take minutes for nothing.
    resumed_manager = runs.check_resumable(run_dir, config) if resume else None
    mesh = _start_jax(config)
    device = jax.devices()[0]
    device_name = f"{device.platform} ({device.device_kind})"
    programs = training.jit_train_fns(config, mesh)
    check_memory(config, programs.fns, device, mesh.size, programs.state_shape.env_state)
    held_out = eval_keys(config.eval_episodes)
    # A new run's folder is made only once every check before the build has passed.
    manager = resumed_manager or checkpoint.CheckpointManager(runs.checkpoints_dir(run_dir))

    print(
        "compiling the training epoch and the held-out evaluation with XLA, side by side "
        "(a minute or two on a CPU)...",
        flush=True,
    )
    start_time = time.perf_counter()
    key = jax.random.PRNGKey(config.seed)
    # The programs compile side by side, the epoch and the evaluation on while init runs, so
    # neither the first epoch nor the first evaluation waits for a compile of its own.
    compiling = training.compile_ahead(training.lowerings(programs, key, held_out))
    state = compiling["init"].result()[0](key)
    start_epoch = 0
    if resume:
        state, start_epoch, note = runs.restore_run(manager, state, config, programs.shardings)
        print(note, flush=True)
        runs.record_resume(run_dir, config, start_epoch, device_name)
    else:
        runs.write_new_record(run_dir, config, extra.get("config_file"), device_name)
    logger = MetricsLogger(run_dir, resume=resume, start_epoch=start_epoch)
    warning = no_learning_warning(config, int(state.replay.size), config.num_epochs - start_epoch)
    if warning:
        print(warning, file=sys.stderr, flush=True)
    compiled, compile_s = training.compiled_programs(compiling)
    progress = Progress(config, logger, start_time, compile_s)
    try:
        result = loop.run_config_epochs(
            compiled.get("epoch", programs.epoch),
            state,
            config,
            evaluate=compiled["evaluate"],
            held_out=held_out,
            manager=manager,
            start_epoch=start_epoch,
            progress_fn=progress,
            start_time=start_time,
            time_limit_s=config.time_limit_s,
        )
    except loop.TrainingDiverged as err:
        latest = manager.latest_epoch()
        raise RuntimeError(
            f"training diverged at epoch {err.epoch} (env steps up to "
            f"{int(err.state.env_steps):,}, gradient steps up to {int(err.state.grad_steps):,}): "
            f"non-finite {', '.join(err.names)}; the last good checkpoint is "
            f"{manager.directory / str(latest) if latest is not None else 'none'} "
            "(left untouched)"
        ) from err
    finally:
        logger.close()
    if result.stopped == loop.STOP_TIME:
        print(f"time limit of {config.time_limit_s:.0f} s reached; stopping", flush=True)
    if result.stopped == loop.STOP_THRESHOLD:
        print(
            f"held-out success {float(result.reached.eval_success):.1%} reached "
            f"--stop-at-success {config.stop_at_success:g} after epoch {result.epoch}, "
            f"{int(result.reached.env_steps):,} env steps, "
            f"{format_duration(result.reached.wall_s)}; stopping",
            flush=True,
        )
    return _finish(config, run_dir, result, start_time, compile_s)


def _finish(
    config: TrainConfig,
    run_dir: Path,
    result: Any,
    start_time: float,
    compile_s: dict[str, float],
) -> dict[str, Any]:
    """Exports the final policy, writes `final_eval.json` and prints the summary line.

    The summary holds the final evaluation, the env steps and wall seconds, why the run
    stopped and when it reached `stop_at_success` (`train_progress.stop_record`), and each
    ahead-of-time program's compile seconds (`compile_s`).
    """
    from mjx_toolgym.sac.loop import host_floats
    from mjx_toolgym.sac.update import eval_actor

    state = result.state
    eval_metrics = host_floats(result.eval_metrics)
    policy_path = export_policy(
        run_dir / runs.POLICY_FILE,
        eval_actor(state),
        state.normalizer,
        config,
        env_steps=int(state.env_steps),
    )
    summary = {
        **eval_metrics,
        "env_steps": int(state.env_steps),
        "wall_s": time.perf_counter() - start_time,
        **stop_record(config, result),
        "compile_s": compile_s,
    }
    runs.write_final_eval(run_dir, summary)
    print(
        f"done: held-out success {eval_metrics.get('eval_success', float('nan')):.1%} on "
        f"{config.eval_episodes} episodes (pos error "
        f"{eval_metrics.get('eval_pos_error', 0) * 1000:.1f} mm, yaw error "
        f"{eval_metrics.get('eval_yaw_error', 0) * 57.2958:.1f} deg) after "
        f"{int(state.env_steps):,} env steps ({int(state.grad_steps):,} gradient steps) in "
        f"{format_duration(summary['wall_s'])}; "
        f"run saved in {run_dir}, policy in {policy_path}",
        flush=True,
    )
    # Every run ends on the shipped policy, trained on a GPU for millions of env steps, and how
    # to judge this one beside it with the paper's protocol in classic MuJoCo.
    print(
        f"evaluate this policy with the paper's protocol: python -m mjx_toolgym.evaluate "
        f"--policy {policy_path}\n"
        f"a policy trained on a GPU for this task ships with the package: python -m "
        f"mjx_toolgym.evaluate --pretrained {config.tool}",
        flush=True,
    )
    return summary


def _request_deterministic_ops(config: TrainConfig) -> None:
    """With `xla_deterministic`, asks XLA for deterministic GPU kernels (the CPU is already).

    XLA reads XLA_FLAGS when the backend starts, so this must run before jax's first use in
    the process; if the backend is already up, a warning says the flag could not apply.
    """
    if not config.xla_deterministic:
        return
    flag = "--xla_gpu_deterministic_ops=true"
    if flag not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + flag).strip()
    jax_module = sys.modules.get("jax")
    if jax_module is not None and jax_module._src.xla_bridge.backends_are_initialized():
        print(
            "warning: xla_deterministic requested after JAX started; it applies to new "
            "processes only",
            file=sys.stderr,
        )


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point; returns the exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        config, run_dir, resume, extra = parse_args(argv)
        if extra["precompile"]:
            precompile(config)
        else:
            run(config, run_dir, resume, extra)
    except UsageError as err:
        print_error(PROG, err)
        return 2
    except RuntimeError as err:
        print_error(PROG, err)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
