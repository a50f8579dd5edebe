"""The keys of `python -m mjx_toolgym.play`, as the GLFW key codes the viewer's key callback
receives, and what each one does.

They are keys MuJoCo's passive viewer leaves alone: it binds every letter and the digits 0-5
to its rendering options, F1-F7 to its panels, Tab and Escape to its UI and camera; Space,
Enter, Backspace, the arrows, Page Up/Down, Home/End, F8 and F9 do nothing in a passive
viewer (Page Up selects a selected body's parent, which only matters after a double-click).
"""

from __future__ import annotations

SPACE = 32
ENTER = 257
BACKSPACE = 259
RIGHT = 262
LEFT = 263
DOWN = 264
UP = 265
PAGE_UP = 266
PAGE_DOWN = 267
HOME = 268
END = 269
F8 = 297
F9 = 298
KP_ENTER = 335

RESET = "reset"
PAUSE = "pause"
STEP = "step"
NOISE = "noise"
GRASP = "grasp"
COMMAND_KEYS = {
    BACKSPACE: RESET,
    SPACE: PAUSE,
    ENTER: STEP,
    KP_ENTER: STEP,
    F8: NOISE,
    F9: GRASP,
}
"""The viewer's commands, whatever drives the tool."""

TELEOP_KEYS = {
    RIGHT: (0, 1.0),
    LEFT: (0, -1.0),
    UP: (1, 1.0),
    DOWN: (1, -1.0),
    PAGE_UP: (2, 1.0),
    PAGE_DOWN: (2, -1.0),
    HOME: (3, 1.0),
    END: (3, -1.0),
}
"""`--keyboard`: the (action component, sign) of each key: x, y, z in the world frame, yaw."""

COMMAND_HELP = (
    ("Backspace", "new episode"),
    ("Space", "pause / resume"),
    ("Enter", "one step (paused)"),
    ("F8", "noise on / off"),
    ("F9", "moving grasp on / off"),
)
TELEOP_HELP = (
    ("Left / Right", "x - / +"),
    ("Down / Up", "y - / +"),
    ("Page Down / Up", "z - / +"),
    ("End / Home", "yaw - / +"),
)
