"""Throughput of the MJX env against the bare MJX physics and classic MuJoCo, in one run.

    python -m mjx_toolgym.bench --num-envs 1,16,128 --steps 50 --classic-steps 2000

Measures, for each `--num-envs`: the jitted, vmapped env with auto-reset and uniform random
actions (`random_rollout` in a `lax.scan`), and the bare floor under it (`jax.vmap(mjx.step)`,
`substeps` times per control step, same model, envs and steps), so env/bare is the env's
overhead. Then the classic C MuJoCo env in one process, and optionally in several. Writes
`bench_<tool>_<impl>.json` and `.md` to `--out` and prints the Markdown table.
"""

from __future__ import annotations

import argparse
import datetime
import importlib
import json
import multiprocessing as mp
import os
import shlex
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any, NoReturn

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from mjx_toolgym import obs as obs_lib
from mjx_toolgym.classic import make_classic_env
from mjx_toolgym.env import make_env, random_rollout
from mjx_toolgym.tasks import TOOLS

PROG = "python -m mjx_toolgym.bench"
CACHE_DIR = Path.home() / ".cache" / "mjx_toolgym" / "jax"
IMPLS = tuple(impl.value for impl in mjx.Impl)


class _OneLineParser(argparse.ArgumentParser):
    """An argparse parser whose errors are one line on stderr (no usage dump), exit code 2."""

    def error(self, message: str):
        _fail(message)


def _fail(message: str) -> NoReturn:
    sys.stderr.write(f"{PROG}: error: {message}\n")
    raise SystemExit(2)


def _num_envs_list(text: str) -> list[int]:
    fix = "give a comma list of positive integers, e.g. --num-envs 1,16,128"
    try:
        values = [int(part) for part in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid value {text!r}: {fix}") from None
    if any(v < 1 for v in values):
        raise argparse.ArgumentTypeError(f"invalid value {text!r}: {fix}")
    return values


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"invalid value {text!r}: give a positive integer")
    return value


def _non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"invalid value {text!r}: give 0 (skip) or more")
    return value


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Parses the command line; bad input exits with code 2 and one line on stderr.

    Args:
      argv: the arguments without the program name; None reads `sys.argv[1:]`.

    Returns:
      The options, with `num_envs` as a list of ints.
    """
    parser = _OneLineParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("--tool", default="normal_wrench", choices=TOOLS)
    parser.add_argument("--impl", default="jax", choices=IMPLS, help="mjx.put_model's impl")
    parser.add_argument("--num-envs", type=_num_envs_list, default=[1, 16, 128])
    parser.add_argument("--steps", type=_positive_int, default=50, help="control steps per scan")
    parser.add_argument("--repeats", type=_positive_int, default=5, help="timed calls (median)")
    parser.add_argument("--classic-steps", type=_positive_int, default=2000)
    parser.add_argument(
        "--classic-procs", type=_non_negative_int, default=0, help="0 skips the multi-process run"
    )
    parser.add_argument("--out", type=Path, default=Path("bench_results"))
    return parser.parse_args(argv)


def _check_impl(impl: str) -> None:
    # Checked before anything is built, so a missing warp is one clear line, not a traceback.
    if impl == "warp":
        try:
            importlib.import_module("warp")
        except ImportError as e:
            _fail(
                f"--impl warp: warp is not importable ({e}); pip install warp-lang, or --impl jax"
            )


def _enable_compilation_cache() -> str:
    # JAX reads JAX_COMPILATION_CACHE_DIR itself; only without it do we pick the directory.
    if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
        jax.config.update("jax_compilation_cache_dir", str(CACHE_DIR))
    return str(jax.config.jax_compilation_cache_dir)


def compile_and_warm(fn: Callable[[jax.Array], jax.Array]) -> tuple[Callable, float]:
    """Compiles `fn(key)` and runs it once, so later calls time only the execution.

    Args:
      fn: a jittable function of one PRNG key.

    Returns:
      (the compiled function, seconds to trace, lower and compile it).
    """
    key = jax.random.PRNGKey(0)
    start = time.perf_counter()
    compiled = jax.jit(fn).lower(key).compile()
    compile_s = time.perf_counter() - start
    jax.block_until_ready(compiled(key))
    return compiled, compile_s


def time_call(compiled: Callable[[jax.Array], jax.Array]) -> float:
    """Seconds of one call of a compiled function of a key, until its result is ready."""
    key = jax.random.PRNGKey(0)
    start = time.perf_counter()
    jax.block_until_ready(compiled(key))
    return time.perf_counter() - start


def env_rollout_fn(env, num_envs: int, steps: int) -> Callable[[jax.Array], jax.Array]:
    """The env's random rollout as a function of a key, returning only the rewards.

    Returning the small reward history, not the stacked states, lets XLA drop the per-step
    copies of the physics state, which would otherwise be timed as memory traffic.
    """

    def run(key):
        _, history = random_rollout(env, key, num_envs, steps)
        return history.reward

    return run


def bare_physics_fn(env, num_envs: int, steps: int) -> Callable[[jax.Array], jax.Array]:
    """The bare physics floor under `env_rollout_fn`: `vmap(mjx.step)` and nothing else.

    It starts from the env's own reset states (the same reset cost, and the same contacts as
    the env's episodes) and sets each control step's ctrl from random actions through the
    env's servo rule, so the solver sees motions of the env's size: only the observation,
    reward, guard and auto-reset work is missing.
    """
    model = env.unwrapped.mjx_model
    config = env.unwrapped.config
    physics_step = jax.vmap(mjx.step, in_axes=(None, 0))

    def run(key):
        reset_key, ctrl_key = jax.random.split(key)
        data = jax.vmap(env.reset)(jax.random.split(reset_key, num_envs)).pipeline_state

        def control_step(data, key):
            action = jax.random.uniform(key, (num_envs, env.action_size), minval=-1.0, maxval=1.0)
            data = data.replace(ctrl=obs_lib.next_ctrl(jnp, data.qpos, action, config))
            data = jax.lax.fori_loop(0, config.substeps, lambda _, d: physics_step(model, d), data)
            return data, None

        data, _ = jax.lax.scan(control_step, data, jax.random.split(ctrl_key, steps))
        return data.qpos

    return run


def _rates(steps: int, seconds: float, substeps: int) -> dict[str, float]:
    return {
        "seconds": seconds,
        "env_steps_per_s": steps / seconds,
        "physics_steps_per_s": steps * substeps / seconds,
    }


def bench_mjx(env, num_envs: int, steps: int, repeats: int) -> dict[str, Any]:
    """Times the env and its bare physics floor at one `num_envs`.

    The env and bare calls alternate, so a load that drifts (another job on the CPU) skews
    both alike and their ratio stays meaningful; each part reports its median call.

    Returns:
      `num_envs`, `env` and `bare` (each `compile_s`, `seconds`, `env_steps_per_s`,
      `physics_steps_per_s`) and `env_over_bare`, the ratio of their env steps/s.
    """
    substeps = env.unwrapped.config.substeps
    makers = {"env": env_rollout_fn, "bare": bare_physics_fn}
    compiled = {name: compile_and_warm(make(env, num_envs, steps)) for name, make in makers.items()}
    times = {name: [] for name in makers}
    for _ in range(repeats):
        for name, (fn, _) in compiled.items():
            times[name].append(time_call(fn))
    parts = {
        name: {
            "compile_s": compile_s,
            **_rates(num_envs * steps, statistics.median(times[name]), substeps),
        }
        for name, (_, compile_s) in compiled.items()
    }
    ratio = parts["env"]["env_steps_per_s"] / parts["bare"]["env_steps_per_s"]
    return {"num_envs": num_envs, **parts, "env_over_bare": ratio}


def classic_run(tool: str, steps: int, seed: int) -> tuple[float, float]:
    """Steps the classic env `steps` times with random actions, resetting when episodes end.

    Returns:
      (start, end) wall-clock times (`time.time()`, comparable across processes).
    """
    env = make_classic_env(tool)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    start = time.time()
    for _ in range(steps):
        action = rng.uniform(-1.0, 1.0, env.action_space.shape).astype(np.float32)
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return start, time.time()


def _classic_worker(tool: str, steps: int, seed: int, barrier, results) -> None:
    # Imports are done by now (spawn re-imports this module); start stepping together.
    barrier.wait()
    results.put(classic_run(tool, steps, seed))


def bench_classic(tool: str, steps: int, procs: int, substeps: int) -> dict[str, Any]:
    """Total classic env steps/s of `procs` processes, each doing `steps` steps.

    Processes are spawned, not forked (forking a process that runs JAX threads can deadlock),
    and start stepping together at a barrier; the time is from the first start to the last end.
    """
    if procs == 1:
        start, end = classic_run(tool, steps, seed=0)
    else:
        ctx = mp.get_context("spawn")
        barrier, results = ctx.Barrier(procs), ctx.Queue()
        workers = [
            ctx.Process(target=_classic_worker, args=(tool, steps, seed, barrier, results))
            for seed in range(procs)
        ]
        for worker in workers:
            worker.start()
        spans = [results.get() for _ in workers]
        for worker in workers:
            worker.join()
        start, end = min(s for s, _ in spans), max(e for _, e in spans)
    return {"procs": procs, "steps": procs * steps, **_rates(procs * steps, end - start, substeps)}


def environment_info(argv: Sequence[str], cache_dir: str) -> dict[str, Any]:
    """Date, command line, package versions, device and CPU count, for the JSON record."""
    device = jax.devices()[0]
    return {
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "command": f"{PROG} {shlex.join(argv)}".strip(),
        "versions": {
            pkg: metadata.version(pkg) for pkg in ("jax", "jaxlib", "mujoco", "mujoco-mjx")
        },
        "device": {"platform": device.platform, "device_kind": device.device_kind},
        "cpu_count": os.cpu_count(),
        "compilation_cache_dir": cache_dir,
    }


def _fmt(value: float) -> str:
    return f"{value:,.0f}"


def markdown_table(result: dict[str, Any]) -> str:
    """The results as a Markdown table, with a heading line naming the setup."""
    dev = result["device"]
    lines = [
        f"**{result['tool']}**, impl {result['impl']}, {dev['platform']} ({dev['device_kind']}), "
        f"{result['cpu_count']} CPUs, {result['steps']} control steps x {result['substeps']} "
        f"substeps, {result['date']}",
        "",
        "| part | num_envs | compile_s | env steps/s | physics steps/s | env / bare |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for row in result["mjx"]:
        env, bare = row["env"], row["bare"]
        lines.append(
            f"| MJX env (auto-reset) | {row['num_envs']} | {env['compile_s']:.1f} | "
            f"{_fmt(env['env_steps_per_s'])} | {_fmt(env['physics_steps_per_s'])} | "
            f"{row['env_over_bare']:.2f} |"
        )
        lines.append(
            f"| MJX bare vmap(mjx.step) | {row['num_envs']} | {bare['compile_s']:.1f} | "
            f"{_fmt(bare['env_steps_per_s'])} | {_fmt(bare['physics_steps_per_s'])} | |"
        )
    for run in result["classic"]:
        lines.append(
            f"| classic MuJoCo, {run['procs']} proc | {run['procs']} | | "
            f"{_fmt(run['env_steps_per_s'])} | {_fmt(run['physics_steps_per_s'])} | |"
        )
    return "\n".join(lines) + "\n"


def write_results(result: dict[str, Any], out: Path) -> tuple[Path, Path]:
    """Writes `bench_<tool>_<impl>.json` and `.md` to `out`; returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    stem = out / f"bench_{result['tool']}_{result['impl']}"
    json_path, md_path = stem.with_suffix(".json"), stem.with_suffix(".md")
    json_path.write_text(json.dumps(result, indent=2) + "\n")
    md_path.write_text(markdown_table(result))
    return json_path, md_path


def main(argv: Sequence[str] | None = None) -> int:
    """Runs the whole benchmark, writes the JSON and Markdown, prints the table.

    Args:
      argv: the arguments without the program name; None reads `sys.argv[1:]`.

    Returns:
      0; bad input raises `SystemExit(2)` after one line on stderr.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    _check_impl(args.impl)
    cache_dir = _enable_compilation_cache()
    env = make_env(args.tool)
    if args.impl != "jax":
        env.unwrapped.mjx_model = mjx.put_model(env.mj_model, impl=args.impl)
    substeps = env.unwrapped.config.substeps
    result = {
        **environment_info(argv, cache_dir),
        "tool": args.tool,
        "impl": args.impl,
        "substeps": substeps,
        "steps": args.steps,
        "repeats": args.repeats,
        "mjx": [bench_mjx(env, n, args.steps, args.repeats) for n in args.num_envs],
        "classic": [bench_classic(args.tool, args.classic_steps, 1, substeps)],
    }
    if args.classic_procs:
        result["classic"].append(
            bench_classic(args.tool, args.classic_steps, args.classic_procs, substeps)
        )
    write_results(result, args.out)
    print(markdown_table(result), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
