"""Shared test setup: JAX's persistent compilation cache, so a second run compiles nothing;
the `reproduce` fixture (train/reproduce_paper.py, a script, imported as a module)."""

import importlib.util
import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

import jax  # noqa: E402

_CACHE = Path(os.environ.get("MJX_TOOLGYM_JAX_CACHE", Path(__file__).parent.parent / ".jax_cache"))
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


REPRODUCE_SCRIPT = Path(__file__).resolve().parents[1] / "train" / "reproduce_paper.py"


@pytest.fixture(scope="session")
def reproduce():
    """train/reproduce_paper.py as a module."""
    spec = importlib.util.spec_from_file_location("reproduce_paper", REPRODUCE_SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
