"""`python -m mjx_toolgym.play`: episodes live in MuJoCo's interactive viewer, classic MuJoCo,
at real-time speed.

    python -m mjx_toolgym.play --pretrained pipe_wrench
    python -m mjx_toolgym.play --tool screwdriver --expert --episodes 3
    python -m mjx_toolgym.play --tool normal_wrench --baseline pc_prior
    python -m mjx_toolgym.play --policy runs/normal_wrench_anchor_s0/policy.npz
    python -m mjx_toolgym.play --tool ratchet_wrench --keyboard

The viewer draws the true tooltip (green), the observed noisy tooltip (red) and the target
(blue), and shows the step, success and the true errors as text. Its keys reset, pause, step,
and turn the noise and the moving grasp on and off (`keys`). Without a display the command
says so in one line (exit 2); `python -m mjx_toolgym.render` records videos headless.

Modules: `keys` (the key codes and their meaning), `controllers` (policy, expert, baseline or
keyboard: `observation -> action`), `markers` (the markers and the text overlay of a classic
env's state), `channels` (key presses in, overlay texts out of the viewer's thread), `runner`
(`run_episodes`, the loop given a viewer), `cli` (the command line).
"""

from mjx_toolgym.play.channels import KeyQueue
from mjx_toolgym.play.cli import main
from mjx_toolgym.play.controllers import (
    Controller,
    KeyboardController,
    PolicyController,
    Setup,
    make_setup,
)
from mjx_toolgym.play.markers import Status, draw_markers, overlay_texts
from mjx_toolgym.play.runner import EpisodeSummary, run_episodes

__all__ = [
    "Controller",
    "EpisodeSummary",
    "KeyQueue",
    "KeyboardController",
    "PolicyController",
    "Setup",
    "Status",
    "draw_markers",
    "main",
    "make_setup",
    "overlay_texts",
    "run_episodes",
]
