"""Shared test setup: JAX's persistent compilation cache, so a second run compiles nothing;
the `reproduce` fixture (train/reproduce_paper.py, a script, imported as a module); the
`mjx_env` fixture, jitted MJX envs that every test module of a run shares.

Compiling an MJX program (a reset or a step) is most of the suite's time on a CPU, so tests
that step an env take its functions from `mjx_env` and call them at the batch sizes below:
each (task, batch) pair then compiles once per run.
"""

import importlib.util
import os
from pathlib import Path
from typing import Any, NamedTuple

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
# Compiling XLA programs is most of the suite's time on a CPU, and the tests run each
# program a few times: XLA's backend optimisations cost more than they save here (the tiny
# training epoch compiles in about 40% of the time, and runs as fast), and its CPU fusion
# emitters take about twice as long to compile an MJX step as the loop emitters, which run
# it as fast (the same results). Set before jax starts, and inherited by the suite's
# subprocesses, so every run in a test compiles alike.
TEST_XLA_FLAGS = ("--xla_backend_optimization_level=0", "--xla_cpu_use_fusion_emitters=false")
for _flag in TEST_XLA_FLAGS:
    if _flag.split("=")[0] not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _flag).strip()

import jax  # noqa: E402

_CACHE = Path(os.environ.get("MJX_TOOLGYM_JAX_CACHE", Path(__file__).parent.parent / ".jax_cache"))
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


# The training tests' shared settings and runs (`tiny_train`, `reference_run`).
pytest_plugins = ("train_runs",)

REPRODUCE_SCRIPT = Path(__file__).resolve().parents[1] / "train" / "reproduce_paper.py"


@pytest.fixture(scope="session")
def reproduce():
    """train/reproduce_paper.py as a module."""
    spec = importlib.util.spec_from_file_location("reproduce_paper", REPRODUCE_SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


SMALL_BATCH = 4
"""The batch of envs for tests that need a few envs of a task (call `reset` with this many keys)."""

PARITY_BATCH = 112
"""The batch that tests/test_parity.py steps every tool at: 100 expert episodes and 12 more."""


class MjxEnv(NamedTuple):
    """A task's MJX env with its jitted, vmapped `reset(keys)` and `step(states, actions)`."""

    env: Any
    reset: Any
    step: Any


@pytest.fixture(scope="session")
def mjx_env():
    """`mjx_env(tool, **options)`: the `MjxEnv` of `make_env(tool, **options)`, built once a run.

    The same task asked for again (by any test module) gets the same jitted functions, so
    their programs compile once per batch size; use `SMALL_BATCH` (or `PARITY_BATCH` for the
    tools' bare envs) to share them.
    """
    import mjx_toolgym

    built: dict[tuple, MjxEnv] = {}

    def get(tool: str, **options: Any) -> MjxEnv:
        key = (tool, tuple(sorted(options.items())))
        if key not in built:
            env = mjx_toolgym.make_env(tool, **options)
            built[key] = MjxEnv(env, jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step)))
        return built[key]

    return get


GROUPS = {
    "training": ("test_train", "test_reliability", "test_export", "test_loop"),
    "bare_normal_wrench": ("test_parity", "test_env"),
}
"""Test files that one pytest-xdist worker runs together, in this order, because they share
compiled programs: the tiny run's (`tiny_train`, whose CLI runs load them from the
persistent cache only once that worker has compiled them), and the bare open-end wrench's
reset and step at `PARITY_BATCH` (`mjx_env`). Every other file is a group of its own."""

WARP_GROUP = "warp"
"""The slow tests on MuJoCo Warp, whatever their file: one worker runs them one after the
other, so Warp builds its CPU kernels (minutes) once, into its kernel cache, where two
workers would each build them."""


FIRST = (
    WARP_GROUP,
    "training",
    "test_reproduce_paper",
    "test_brax_peer",
    "test_notebook",
    "test_reliability::",
    "test_train::",
    "test_parallel",
    "bare_normal_wrench",
    "test_parity.",
    "test_bench",
    "test_evaluate",
    "test_moving_grasp",
)
"""The groups handed out first, the longest first (the main suite's and the slow tests'), so
that no worker is left with one of them while the other has finished. An entry ending in
`::` or `.` stands for every group it begins (`_group`'s groups of one slow test or tool)."""


SHARED_PROGRAMS = {"tiny_train", "reference_run", "mjx_env"}
"""The fixtures whose compiled programs a group's tests share."""


def _group(item: pytest.Item) -> str:
    slow = item.get_closest_marker("slow") is not None
    if "warp" in item.name and slow:
        return WARP_GROUP
    module = item.path.stem
    group = next((name for name, files in GROUPS.items() if module in files), module)
    if slow and group in GROUPS and not SHARED_PROGRAMS & set(item.fixturenames):
        # A slow test that builds its own programs shares nothing with its group: alone,
        # it can run on either worker.
        return f"{module}::{item.originalname}"
    if slow and module == "test_parity":
        # Each slow tool's parity compiles its own reset and step: a group per tool. (No
        # brackets in a group's name: xdist reads a nodeid ending in "]" as ungrouped.)
        params = getattr(item, "callspec", None)
        return f"{module}.{params.params.get('expert_rollout', '') if params else ''}"
    return group


def _covers(entry: str, group: str) -> bool:
    return entry.endswith(("::", ".")) and group.startswith(entry)


def pytest_collection_modifyitems(config, items):
    """Puts every test in its xdist group (`--dist loadgroup`), the longest groups first."""
    for item in items:
        name = _group(item)
        if "]" in name:
            raise pytest.UsageError(f"xdist group {name!r}: xdist ignores a name with ']'")
        item.add_marker(pytest.mark.xdist_group(name=name))

    def rank(item: pytest.Item) -> tuple[int, int]:
        group = _group(item)
        files = GROUPS.get(group, ())
        order = files.index(item.path.stem) if item.path.stem in files else 0
        first = [i for i, name in enumerate(FIRST) if group == name or _covers(name, group)]
        return (first[0] if first else len(FIRST), order)

    items.sort(key=rank)  # stable: a file's tests keep their order
