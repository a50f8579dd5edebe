"""`python -m mjx_toolgym.play`: parse, check, open the viewer, run, print. Bad input, or no
display to open the viewer on, gets one line on stderr and exit code 2; Ctrl-C exits 130."""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from typing import Any

from mjx_toolgym._cli import (
    UsageError,
    check_task_options,
    one_line_parser,
    print_error,
    program_name,
)
from mjx_toolgym.baselines import BASELINES
from mjx_toolgym.render.methods import add_pretrained_flags
from mjx_toolgym.tasks import TOOLS

PROG = "python -m mjx_toolgym.play"
HEADLESS_HINT = (
    "without a display, record the episodes headless with python -m mjx_toolgym.render "
    "(--pretrained, --policy or --baseline; a GIF or MP4)"
)


def _add_source_flags(parser: Any) -> None:
    """What drives the tool: at most one of the five (the expert if none is given)."""
    source = parser.add_mutually_exclusive_group()
    source.add_argument(
        "--pretrained",
        metavar="TOOL",
        choices=TOOLS,
        help=f"the shipped policy of a tool ({', '.join(TOOLS)}), trained with the anchor",
    )
    source.add_argument("--policy", metavar="FILE", help="an exported policy.npz")
    source.add_argument("--expert", action="store_true", help="the scripted expert (default)")
    source.add_argument("--baseline", choices=BASELINES, help="a baseline: pc or pc_prior")
    source.add_argument(
        "--keyboard",
        action="store_true",
        help="teleoperate the end-effector: arrows (x, y), Page Up/Down (z), Home/End (yaw)",
    )
    add_pretrained_flags(parser)


def build_parser():
    """The argparse parser of `python -m mjx_toolgym.play`; its errors raise `UsageError`."""
    parser = one_line_parser(
        prog=program_name(PROG),
        description="Watch episodes live in MuJoCo's viewer (classic MuJoCo, real-time).",
    )
    _add_source_flags(parser)
    parser.add_argument("--tool", help="the task (default: the policy's, else normal_wrench)")
    parser.add_argument(
        "--episodes", type=int, help="stop after this many episodes (default: when closed)"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the episodes drawn (0)")
    parser.add_argument(
        "--episode-length",
        type=int,
        help="control steps per episode (the task's or policy's; --keyboard: 3000)",
    )
    parser.add_argument(
        "--noise-scale", type=float, help="multiplies the observation noise (the task's: 1)"
    )
    parser.add_argument(
        "--randomize",
        action="store_true",
        help="the physics randomisation's default set (docs/TASKS.md), drawn per episode "
        "(a policy trained on it gets it anyway)",
    )
    return parser


def check_args(args: Any) -> None:
    """Checks the parsed flags; UsageError names a bad one."""
    if args.episodes is not None and args.episodes <= 0:
        raise UsageError(f"--episodes={args.episodes}: must be a positive number of episodes")
    if args.episode_length is not None and args.episode_length <= 0:
        raise UsageError(
            f"--episode-length={args.episode_length}: must be a positive number of steps"
        )
    if args.seed < 0:
        raise UsageError(f"--seed={args.seed}: must be a non-negative integer")
    check_task_options(noise_scale=args.noise_scale)
    if args.pretrained is None:
        for flag, given in (
            ("--pretrained-seed", args.pretrained_seed is not None),
            ("--no-anchor", args.no_anchor),
        ):
            if given:
                raise UsageError(f"{flag} applies to --pretrained only; add --pretrained TOOL")


def _setup(args: Any):
    """The controller and task the flags ask for."""
    from mjx_toolgym.play.controllers import make_setup
    from mjx_toolgym.render.methods import Pretrained

    overrides = {}
    if args.episode_length is not None:
        overrides["episode_length"] = args.episode_length
    if args.noise_scale is not None:
        overrides["noise_scale"] = args.noise_scale
    if args.randomize:
        overrides["randomize"] = "default"
    pretrained = None
    if args.pretrained is not None:
        pretrained = Pretrained(args.pretrained, not args.no_anchor, args.pretrained_seed or 0)
    return make_setup(
        tool=args.tool,
        policy=args.policy,
        pretrained=pretrained,
        baseline="expert" if args.expert else args.baseline,
        keyboard=args.keyboard,
        overrides=overrides,
    )


def _play(args: Any, setup: Any) -> list:
    """Opens the viewer on the task's env and runs the episodes; closes both at the end."""
    from mjx_toolgym.classic import close_viewer, launch_viewer, make_classic_env
    from mjx_toolgym.play.channels import KeyQueue
    from mjx_toolgym.play.runner import run_episodes

    env = make_classic_env(setup.tool, **setup.env_overrides)
    keys = KeyQueue()
    try:
        env.reset(seed=args.seed)  # a state to open the viewer on
        viewer = launch_viewer(env.model, env.data, key_callback=keys)
        try:
            return run_episodes(
                env, setup.controller, viewer, args.episodes, keys=keys, seed=args.seed
            )
        finally:
            close_viewer(viewer)
    finally:
        env.close()


def _print_summary(results: list) -> None:
    """One line per ended episode."""
    for r in results:
        outcome = "success" if r.success else "no success"
        print(
            f"episode {r.index}: {r.steps} steps, {outcome} (pos {r.pos_error * 1000:.1f} mm, "
            f"yaw {math.degrees(r.yaw_error):.1f} deg)"
        )


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point; returns the exit code."""
    from mjx_toolgym.classic import ViewerUnavailable

    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = build_parser().parse_args(argv)
        check_args(args)
        setup = _setup(args)
        results = _play(args, setup)
    except UsageError as err:
        print_error(PROG, err)
        return 2
    except ViewerUnavailable as err:
        print_error(PROG, f"{err}; {HEADLESS_HINT}")
        return 2
    except KeyboardInterrupt:  # Ctrl-C in the terminal: the viewer is closed by then
        return 130
    _print_summary(results)
    return 0
