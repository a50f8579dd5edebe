"""`python -m mjx_toolgym.render`: parse, check, render, print. Bad input gets one line on
stderr and exit code 2, before any frame is rendered."""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mjx_toolgym._cli import (
    UsageError,
    check_out_dir,
    check_task_options,
    one_line_parser,
    print_error,
    program_name,
)
from mjx_toolgym.render.failures import (
    FAILURE_KINDS,
    FAILURE_TITLES,
    MAX_PER_KIND,
    failure_gallery,
)
from mjx_toolgym.render.methods import METHODS, Pretrained, add_pretrained_flags, make_method
from mjx_toolgym.render.scene import CAMERAS, FOLLOW
from mjx_toolgym.render.video import check_video_path, record_video
from mjx_toolgym.tasks import TOOLS

PROG = "python -m mjx_toolgym.render"

MODE_DEFAULTS = {
    "video": {"episodes": 2, "fps": 25.0, "stride": 1, "out": "episode.gif"},
    "gallery": {"per_kind": 3, "max_episodes": 100},
}
"""The options of each mode (video, or `--gallery`) and their defaults."""

FPS_RANGE = (0.01, 1000.0)
"""Frames per second a video may have: a GIF frame lasts at most 655.35 s."""


def _add_method_flags(parser: Any) -> None:
    """The policy to render: at most one of --policy, --pretrained, --baseline."""
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--policy", help="an exported policy.npz")
    source.add_argument(
        "--pretrained",
        metavar="TOOL",
        choices=TOOLS,
        help=f"the shipped policy of a tool ({', '.join(TOOLS)}), trained with the anchor",
    )
    source.add_argument(
        "--baseline",
        help=f"a scripted method: {', '.join(METHODS)} (expert if none of --policy, "
        "--pretrained, --baseline is given)",
    )
    add_pretrained_flags(parser)


def build_parser():
    """The argparse parser of `python -m mjx_toolgym.render`; its errors raise `UsageError`."""
    parser = one_line_parser(
        prog=program_name(PROG),
        description="Render episodes (or a gallery of failures) of a policy in classic MuJoCo.",
    )
    _add_method_flags(parser)
    parser.add_argument("--tool", help="the task (default: the policy's, else normal_wrench)")
    parser.add_argument(
        "--episodes",
        type=int,
        help="video: episodes in the video (2; --gallery uses --max-episodes)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the episodes drawn (0)")
    parser.add_argument(
        "--camera",
        default=FOLLOW,
        help=f"{', '.join(CAMERAS)} ({FOLLOW}: tracks the tooltip and the target)",
    )
    parser.add_argument("--width", type=int, default=320, help="frame width, pixels (320)")
    parser.add_argument("--height", type=int, default=240, help="frame height, pixels (240)")
    parser.add_argument("--fps", type=float, help="video: frames per second (25)")
    parser.add_argument(
        "--stride", type=int, help="video: render every n-th control step (1; 50 per s)"
    )
    parser.add_argument("--out", help="video: the file, .gif or .mp4 (episode.gif)")
    parser.add_argument("--gallery", metavar="DIR", help="failure gallery mode: write stills here")
    parser.add_argument("--per-kind", type=int, help="gallery: failures of each kind to find (3)")
    parser.add_argument("--max-episodes", type=int, help="gallery: episodes to run at most (100)")
    parser.add_argument(
        "--yaw-bias", type=float, default=0.0, help="expert only: a yaw error to add, degrees"
    )
    parser.add_argument(
        "--episode-length", type=int, help="control steps per episode (the task's or policy's)"
    )
    parser.add_argument(
        "--noise-scale", type=float, help="multiplies the observation noise (the task's: 1)"
    )
    return parser


def _fill_mode_defaults(args: Any) -> None:
    """Refuses the other mode's options (they would be ignored), then fills in defaults."""
    mode, other = ("gallery", "video") if args.gallery else ("video", "gallery")
    for name in MODE_DEFAULTS[other]:
        if getattr(args, name) is not None:
            flag = "--" + name.replace("_", "-")
            hint = "drop --gallery to record a video" if mode == "gallery" else "add --gallery DIR"
            raise UsageError(
                f"{flag} is a {other} option, unused in {mode} mode; drop it or {hint}"
            )
    for name, value in MODE_DEFAULTS[mode].items():
        if getattr(args, name) is None:
            setattr(args, name, value)


def _check_positive(name: str, value: float) -> None:
    """UsageError unless `--name`'s value is positive."""
    if not value > 0:
        raise UsageError(f"--{name}={value!r} must be positive")


def _check_mode_values(args: Any) -> None:
    """The counts and rates of the mode in use."""
    mode = "gallery" if args.gallery else "video"
    for name in ("episodes", "fps", "stride", "per_kind", "max_episodes"):
        if name in MODE_DEFAULTS[mode]:
            _check_positive(name.replace("_", "-"), getattr(args, name))
    if mode == "video" and not (
        math.isfinite(args.fps) and FPS_RANGE[0] <= args.fps <= FPS_RANGE[1]
    ):
        raise UsageError(
            f"--fps={args.fps!r}: must be in [{FPS_RANGE[0]}, {FPS_RANGE[1]:.0f}] frames per second"
        )
    if mode == "gallery" and args.per_kind > MAX_PER_KIND:
        raise UsageError(
            f"--per-kind={args.per_kind}: at most {MAX_PER_KIND} stills of a kind (the contact "
            "sheet holds one row per kind); lower it"
        )


def _check_episode_values(args: Any) -> None:
    """The episodes' seed, length, noise and the expert's bias."""
    if args.episode_length is not None and args.episode_length <= 0:
        raise UsageError(
            f"--episode-length={args.episode_length}: must be a positive number of steps"
        )
    if args.seed < 0:
        raise UsageError(f"--seed={args.seed}: must be a non-negative integer")
    if not (math.isfinite(args.yaw_bias) and abs(args.yaw_bias) <= 180.0):
        raise UsageError(
            f"--yaw-bias={args.yaw_bias!r}: must be a number of degrees in [-180, 180]"
        )
    check_task_options(noise_scale=args.noise_scale)


def _check_pretrained_flags(args: Any) -> None:
    """--pretrained-seed and --no-anchor choose among shipped policies only."""
    if args.pretrained is None:
        for flag, given in (
            ("--pretrained-seed", args.pretrained_seed is not None),
            ("--no-anchor", args.no_anchor),
        ):
            if given:
                raise UsageError(f"{flag} applies to --pretrained only; add --pretrained TOOL")
    elif args.pretrained_seed is None:
        args.pretrained_seed = 0


def _check_frames(args: Any) -> None:
    """The camera and a frame size the offscreen framebuffer holds."""
    if args.camera not in CAMERAS:
        raise UsageError(f"--camera={args.camera!r}: choose one of {', '.join(CAMERAS)}")
    from mjx_toolgym.assets import load_model

    visual = load_model("normal_wrench").vis.global_
    for name, value, limit in (
        ("width", args.width, visual.offwidth),
        ("height", args.height, visual.offheight),
    ):
        if not 16 <= value <= limit:
            raise UsageError(
                f"--{name}={value}: must be in [16, {limit}] (the offscreen framebuffer)"
            )


def check_args(args: Any) -> None:
    """Checks the parsed flags and fills in the mode's defaults; UsageError names a bad one."""
    _fill_mode_defaults(args)
    _check_mode_values(args)
    _check_episode_values(args)
    _check_pretrained_flags(args)
    if args.gallery:
        check_out_dir("--gallery", args.gallery)
    _check_frames(args)


def _method(args: Any):
    """The method the flags ask for."""
    overrides = {}
    if args.episode_length is not None:
        overrides["episode_length"] = args.episode_length
    if args.noise_scale is not None:
        overrides["noise_scale"] = args.noise_scale
    pretrained = None
    if args.pretrained is not None:
        pretrained = Pretrained(args.pretrained, not args.no_anchor, args.pretrained_seed)
    return make_method(
        args.baseline, args.policy, args.tool, args.yaw_bias, overrides, pretrained=pretrained
    )


def _run_gallery(args: Any, method: Any) -> None:
    """Gallery mode: find the failures, print how many of each kind."""
    record = failure_gallery(
        method,
        Path(args.gallery),
        args.per_kind,
        args.max_episodes,
        args.seed,
        args.camera,
        args.width,
        args.height,
    )
    for kind in FAILURE_KINDS:
        count = record["found"][kind]
        note = "" if count else f" (none in {record['episodes']} episodes)"
        print(f"{FAILURE_TITLES[kind]}: {count}{note}")
    print(f"wrote {Path(args.gallery) / 'failures.png'} and its stills")


def _run_video(args: Any, method: Any, out: Path) -> None:
    """Video mode: record the episodes, print each one's outcome."""
    path, results, count = record_video(
        method,
        out,
        args.episodes,
        args.seed,
        args.camera,
        args.width,
        args.height,
        args.fps,
        args.stride,
    )
    for r in results:
        outcome = "success" if r.success else FAILURE_TITLES[r.kind]
        print(
            f"episode {r.index}: {r.steps} steps, {outcome} (pos {r.pos_error * 1000:.1f}"
            f" mm, yaw {math.degrees(r.yaw_error):.1f} deg)"
        )
    print(f"wrote {path} ({count} frames, {path.stat().st_size / 1024:.0f} KiB)")


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point; returns the exit code."""
    if sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
        # Headless Linux: no window system for GLFW, so render through EGL.
        os.environ.setdefault("MUJOCO_GL", "egl")
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = build_parser().parse_args(argv)
        check_args(args)
        out = None if args.gallery else check_video_path(args.out)
        method = _method(args)
        if args.gallery:
            _run_gallery(args, method)
        else:
            _run_video(args, method, out)
    except UsageError as err:
        print_error(PROG, err)
        return 2
    return 0
