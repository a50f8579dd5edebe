"""Plumbing the command lines share: the user-error type, a one-line argparse, atomic writes,
package versions and JAX's persistent compilation cache.

Imports neither jax nor numpy at module level, so `mjx_toolgym.export` (numpy only) can use it.
"""

from __future__ import annotations

import argparse
import os
import platform
from collections.abc import Iterable
from pathlib import Path
from typing import Any

DEFAULT_CACHE_DIR = Path.home() / ".cache" / "mjx_toolgym" / "jax"
"""Where the CLIs keep JAX's compilation cache when JAX_COMPILATION_CACHE_DIR is unset."""


class UsageError(ValueError):
    """A user error: printed as one line, exit code 2."""


def one_line_parser(hint: str = "", **kwargs: Any) -> argparse.ArgumentParser:
    """An argparse parser whose errors raise `UsageError` (one line, exit 2), not a usage dump.

    Args:
      hint: appended to every argparse error message (e.g. where to find `--help`).
      **kwargs: `argparse.ArgumentParser` arguments.
    """

    class OneLineParser(argparse.ArgumentParser):
        def error(self, message: str):
            raise UsageError(message + hint)

    return OneLineParser(**kwargs)


def atomic_write(path: str | Path, data: str | bytes) -> None:
    """Writes `data` to `path` through a temporary file and a rename: never half a file."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    if isinstance(data, str):
        tmp.write_text(data)
    else:
        tmp.write_bytes(data)
    os.replace(tmp, path)


def package_versions(names: Iterable[str], python: bool = True) -> dict[str, str]:
    """Installed versions of `names` ("not installed" where missing), plus Python's."""
    from importlib.metadata import PackageNotFoundError, version

    found = {"python": platform.python_version()} if python else {}
    for name in names:
        try:
            found[name] = version(name)
        except PackageNotFoundError:
            found[name] = "not installed"
    return found


def enable_compile_cache() -> str:
    """Turns on JAX's persistent compilation cache; returns its directory.

    A directory already configured in this process (e.g. by the test suite) is kept; else
    JAX_COMPILATION_CACHE_DIR, else `DEFAULT_CACHE_DIR`.
    """
    import jax

    if not jax.config.jax_compilation_cache_dir:
        cache = os.environ.get("JAX_COMPILATION_CACHE_DIR", str(DEFAULT_CACHE_DIR))
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return str(jax.config.jax_compilation_cache_dir)
