"""mjx_toolgym: the ToolGym tool-manipulation tasks in MJX, with a hand-written SAC.

Importing the package imports neither jax nor mujoco: the names below load their modules on
first use, so `mjx_toolgym.export` (a numpy-only policy) stays light.
"""

from __future__ import annotations

import importlib
from typing import Any

from mjx_toolgym.tasks import TOOLS, TaskConfig, ToolSpec, tool_spec

__version__ = "0.1.0"

_LAZY = {
    "make_env": "mjx_toolgym.env",
    "make_classic_env": "mjx_toolgym.classic",
    "expert_policy": "mjx_toolgym.expert",
    "load_policy": "mjx_toolgym.export",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'mjx_toolgym' has no attribute {name!r}")


__all__ = ["TOOLS", "TaskConfig", "ToolSpec", "tool_spec", "__version__", *_LAZY]
