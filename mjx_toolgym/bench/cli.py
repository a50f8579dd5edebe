"""The benchmark's command line: parse and check, run the parts, write and print the table.

    python -m mjx_toolgym.bench --num-envs 1,16,128 --steps 50 --classic-steps 2000

Writes `bench_<tool>_<impl>.json` and `.md` to `--out` after every measured part (`report`),
so a run stopped by a time limit keeps what it measured, and prints the Markdown table at
the end. Beside the classic twin, bare C MuJoCo on the task's model (`bare_c`: `mujoco.rollout`
with one thread per host core unless `--bare-c-threads`; `--bare-c-steps 0` skips it). With
`--train`, also the training throughput of the project's SAC and of brax's SAC on the same
env, side by side in this process (`training`, `comparison`); `--train-seed 80,129,390`
times both trainers afresh at each seed and pools their timed epochs.
"""

from __future__ import annotations

# isort: split
# Before brax and mujoco.mjx: it makes mujoco.mjx's first import, Warp's probe off stdout.
from mjx_toolgym._compat import quiet_mjx

# isort: split
import argparse
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from mjx_toolgym import _compat
from mjx_toolgym._cli import (
    UsageError,
    check_out_dir,
    enable_compile_cache,
    one_line_parser,
    print_error,
    program_name,
)
from mjx_toolgym.bench import _flag_types as types
from mjx_toolgym.bench import bare_c, comparison, env_throughput, report
from mjx_toolgym.config import TrainConfig
from mjx_toolgym.env import make_env
from mjx_toolgym.sac.update import UPDATE_ORDERS
from mjx_toolgym.tasks import TOOLS

PROG = "python -m mjx_toolgym.bench"
DESCRIPTION = (
    "Throughput of the MJX env against the bare MJX physics and classic MuJoCo, in one run."
)


def _thread_count(text: str) -> int:
    """`--bare-c-threads`: 0 (one per host core) or a positive thread count."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(
            f"invalid value {text!r}: give 0 (one thread per host core) or a thread count, "
            "e.g. --bare-c-threads 16"
        )
    return value


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """--help with each flag's default, except where the default is "not given": a switch's
    False and an empty list (off unless given), and None (the help says what it means)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        default = action.default
        if default is None or default is False or default == []:
            return action.help or ""
        return super()._get_help_string(action)


def _add_env_options(parser: argparse.ArgumentParser) -> None:
    """The env part's options and `--out`."""
    parser.add_argument("--tool", default="normal_wrench", choices=TOOLS, help="the task")
    parser.add_argument(
        "--impl",
        default="jax",
        choices=_compat.MJX_IMPLS,
        help="the env part's MJX implementation (warp needs warp-lang; --train stays on jax)",
    )
    parser.add_argument(
        "--num-envs",
        type=types.num_envs_list,
        default=types.comma([1, 16, 128]),
        metavar="N[,N...]",
        help="comma list: the env counts to time the MJX env and bare physics at",
    )
    parser.add_argument(
        "--steps", type=types.positive_int, default=50, help="control steps per scan"
    )
    parser.add_argument(
        "--repeats", type=types.positive_int, default=5, help="timed calls (median)"
    )
    parser.add_argument(
        "--classic-steps",
        type=types.positive_int,
        default=2000,
        help="classic env steps per process",
    )
    parser.add_argument(
        "--classic-procs",
        type=types.non_negative_int,
        default=0,
        help="0 skips the multi-process run",
    )
    parser.add_argument(
        "--bare-c-steps",
        type=types.non_negative_int,
        default=2000,
        help="bare C MuJoCo (mujoco.rollout) env steps per thread, in rollouts of at most an "
        "episode (rounded up to whole rollouts); 0 skips it",
    )
    parser.add_argument(
        "--bare-c-threads",
        type=_thread_count,
        default=0,
        help="bare C MuJoCo's threads, one MjData each; 0: one per host core (os.cpu_count())",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("bench_results"),
        help="folder for bench_<tool>_<impl>.json and .md",
    )


def _add_trainer_options(group: argparse._ArgumentGroup, d: TrainConfig) -> None:
    """The matched settings both trainers get (defaults: `TrainConfig`'s, `d`)."""
    positive = types.positive_int
    group.add_argument("--train-envs", type=positive, default=d.num_envs, help="envs")
    group.add_argument("--train-batch", type=positive, default=d.batch_size, help="batch")
    group.add_argument(
        "--train-utd",
        type=positive,
        default=d.grad_steps_per_env_step,
        help="gradient steps per env step",
    )
    group.add_argument(
        "--train-steps",
        type=positive,
        default=d.steps_per_epoch,
        help="vectorised env steps per epoch",
    )
    group.add_argument(
        "--train-epochs", type=positive, default=3, help="timed epochs after the first"
    )
    group.add_argument(
        "--train-hidden",
        type=types.hidden,
        default=types.comma(d.hidden),
        metavar="N[,N...]",
        help="comma list: hidden layer sizes of both trainers' networks",
    )
    group.add_argument(
        "--train-lr", type=types.positive_float, default=d.actor_lr, help="actor and critic lr"
    )
    group.add_argument("--train-discount", type=types.discount, default=d.discount, help="discount")


def _add_start_options(group: argparse._ArgumentGroup, d: TrainConfig) -> None:
    """How both trainers start: seeds, learning starts, the project's warm-up, eval episodes."""
    group.add_argument(
        "--train-seed",
        type=types.seeds,
        default=str(d.seed),
        metavar="SEED[,SEED...]",
        help="both trainers' seed (the initial policy, and so the physics' load: BENCHMARKS); "
        "a comma list times both afresh at each seed and reports the comparison over them",
    )
    group.add_argument(
        "--train-learning-starts",
        type=types.non_negative_int,
        default=None,
        help="transitions before gradient steps (brax: min_replay_size) (default: --train-batch)",
    )
    group.add_argument(
        "--train-warmup",
        choices=comparison.WARMUPS,
        default="uniform",
        help="the project's actions until --train-learning-starts: uniform random (its own "
        "warm-up) or its policy (as brax prefills)",
    )
    group.add_argument(
        "--train-eval-envs", type=types.positive_int, default=d.eval_episodes, help="eval episodes"
    )


def _add_threshold_options(group: argparse._ArgumentGroup) -> None:
    """The time-to-threshold run's options."""
    group.add_argument(
        "--train-success-threshold",
        type=types.fraction,
        default=None,
        help="time-to-threshold: held-out success to reach, with --train-seconds (default: "
        "none: no time-to-threshold run)",
    )
    group.add_argument(
        "--train-seconds",
        type=types.positive_float,
        default=None,
        help="time-to-threshold: wall-time limit per trainer, with "
        "--train-success-threshold (default: none)",
    )


def _add_build_options(group: argparse._ArgumentGroup, d: TrainConfig) -> None:
    """Which builds of the project's SAC to time, and whether to time throughput at all."""
    group.add_argument(
        "--train-update-order",
        choices=(*UPDATE_ORDERS, "both"),
        default=d.update_order,
        help="the project's update order (TrainConfig.update_order); both: time each",
    )
    group.add_argument(
        "--train-variant",
        type=types.variant,
        action="append",
        default=[],
        metavar="FIELD=VALUE[,FIELD=VALUE]",
        help="comma list: also time the project's SAC with these TrainConfig fields changed "
        f"(repeatable; fields: {', '.join(comparison.VARIANT_FIELDS)}) (default: none: the "
        "default build only)",
    )
    group.add_argument(
        "--train-skip-throughput",
        action="store_true",
        help="time-to-threshold only: skip the matched throughput epochs of both trainers",
    )


def build_parser() -> argparse.ArgumentParser:
    """The benchmark's argument parser (one error line, each flag's default in --help)."""
    parser = one_line_parser(
        prog=program_name(PROG),
        description=DESCRIPTION,
        formatter_class=_HelpFormatter,
    )
    _add_env_options(parser)
    # Defaults are the project's training defaults (`TrainConfig`), so a bare --train times
    # what `mjx_toolgym.train` would run.
    d = TrainConfig()
    train = parser.add_argument_group("training throughput (off unless --train)")
    train.add_argument(
        "--train", action="store_true", help="also time the project's SAC and brax's SAC"
    )
    _add_trainer_options(train, d)
    _add_start_options(train, d)
    _add_threshold_options(train)
    _add_build_options(train, d)
    return parser


def _check_train_options(args: argparse.Namespace) -> None:
    """UsageError for `--train-*` options that do not go together; fills learning starts."""
    if args.train_skip_throughput and args.train_seconds is None:
        raise UsageError(
            "--train-skip-throughput leaves nothing to run without time-to-threshold: add "
            "--train-success-threshold and --train-seconds, or drop it"
        )
    if (args.train_success_threshold is None) != (args.train_seconds is None):
        raise UsageError(
            "--train-success-threshold and --train-seconds go together: give both or neither"
        )
    if args.train_seconds is not None and not args.train:
        raise UsageError("--train-success-threshold/--train-seconds need --train")
    if args.train_learning_starts is None:
        args.train_learning_starts = args.train_batch
    elif args.train_learning_starts < args.train_batch:
        raise UsageError(
            f"--train-learning-starts {args.train_learning_starts} is below --train-batch "
            f"{args.train_batch}: raise it, or leave it out (= the batch)"
        )


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Parses and checks the command line, the `--out` folder included, before any work.

    Args:
      argv: the arguments without the program name; None reads `sys.argv[1:]`.

    Returns:
      The options, with `num_envs`, `train_seed` as lists and `train_hidden` as a tuple of ints.

    Raises:
      UsageError: one line naming the flag, the value and the fix (`main` prints it, exit 2).
    """
    args = build_parser().parse_args(argv)
    _check_train_options(args)
    check_out_dir("--out", args.out)  # before minutes of compiling, not after
    return args


def check_impl(impl: str) -> None:
    """UsageError if `impl` is warp and MJX cannot run MuJoCo Warp here.

    Checked before anything is built, so a missing warp is one clear line, not a traceback.
    """
    if impl != "warp":
        return
    problem = _compat.check_warp_importable()
    if not problem and quiet_mjx.WARP_PROBE_MESSAGE:
        # warp imports but MJX could not load MuJoCo Warp with it; the probe said why, on a
        # stdout that `quiet_mjx` kept it off.
        problem = f"MJX could not load MuJoCo Warp ({quiet_mjx.WARP_PROBE_MESSAGE})"
    if problem:
        raise UsageError(f"--impl warp: {problem}, or --impl jax")


def measure(args: argparse.Namespace, argv: Sequence[str], cache_dir: str) -> Iterator[dict]:
    """Runs every part the options ask for; yields the whole result after each.

    The last result yielded has `"complete": True`; those before it are what a run stopped
    there would have measured.
    """
    env = make_env(args.tool)
    result: dict[str, Any] = {
        **report.environment_info(argv, cache_dir, PROG),
        "tool": args.tool,
        "impl": args.impl,
        "substeps": env.unwrapped.config.substeps,
        "steps": args.steps,
        "repeats": args.repeats,
        "complete": False,
        "mjx": [],
        "classic": [],
    }
    for parts in env_throughput.bench_env_parts(
        env,
        args.impl,
        args.num_envs,
        args.steps,
        args.repeats,
        args.classic_steps,
        args.classic_procs,
    ):
        result = {**result, **parts}
        yield result
    if args.bare_c_steps:
        row = bare_c.bench_bare_c(args.tool, args.bare_c_steps, args.bare_c_threads, args.repeats)
        result = {**result, "bare_c": row}
        result = {**result, "mjx_over_bare_c": report.mjx_over_bare_c(result)}
        yield result
    if args.train:
        for section in comparison.bench_train(args.tool, args):
            result = {**result, "train": section}
            yield result
    yield {**result, "complete": True}


def main(argv: Sequence[str] | None = None) -> int:
    """Runs the whole benchmark, writes the JSON and Markdown, prints the table.

    Args:
      argv: the arguments without the program name; None reads `sys.argv[1:]`.

    Returns:
      0; 2 after one line on stderr for bad input, before anything is built or written.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = parse_args(argv)
        check_impl(args.impl)
    except UsageError as err:
        print_error(PROG, err)
        return 2
    cache_dir = enable_compile_cache()
    for kept in report.keep_earlier_results(args.out, args.tool, args.impl):
        print(f"an earlier run's {kept.suffix} file is kept as {kept}", flush=True)
    for result in measure(args, argv, cache_dir):
        report.write_results(result, args.out)
    print(report.markdown_table(result), end="")
    return 0
