"""Do the two trainers' compiled epochs loop alike? Read the loop structure of XLA's HLO.

    python docs/diagnostics/epoch_hlo.py [bench --train flags] --out FILE

Takes the bench's training settings (`python -m mjx_toolgym.bench --train ...` flags, parsed
by the bench itself), compiles the project's epoch as the bench builds it and runs brax's SAC
for one short epoch, with XLA dumping every module's optimised HLO, then reads from each
trainer's epoch module its tree of `while` loops and conditionals: per loop body, its trip
count where XLA knows it (`known_trip_count`), its op count, its library calls (Cholesky,
triangular solves, GEMMs on a GPU) and its nested control flow. On a GPU, a `while` whose
trip count XLA does not know reads its predicate on the host every iteration, and library
calls outside CUDA graphs are launched one by one: the loops and calls this tree lists are
where an epoch can wait on its host. Runs on any backend; a diagnostic for
docs/BENCHMARKS.md, not part of the product.

brax's epoch module is told apart from its prefill and evaluation modules (which step the
same physics) as the module, compiled during brax's run, that holds the physics' Cholesky
calls and a loop of `grad_steps_per_env_step` iterations with GEMMs and no Cholesky: the
gradient steps. JAX's persistent compilation cache is off here, so every module compiles
(and is dumped); the dump is deleted at the end unless `--keep-dump`.
"""

from __future__ import annotations

import os
import tempfile

# XLA reads its flags once, when the backend starts: set the dump before jax is imported.
_DUMP_DIR = tempfile.mkdtemp(prefix="epoch_hlo_")
os.environ["XLA_FLAGS"] = (
    os.environ.get("XLA_FLAGS", "") + f" --xla_dump_to={_DUMP_DIR} --xla_dump_hlo_as_text"
).strip()

import argparse  # noqa: E402
import collections  # noqa: E402
import json  # noqa: E402
import re  # noqa: E402
import shutil  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import jax  # noqa: E402

from mjx_toolgym import bench  # noqa: E402

_HEADER = re.compile(r"^(ENTRY )?%?([\w.\-]+) .*\{\s*$")
_OP = re.compile(r"= \S+ ([\w\-]+)\(")
_CHOLESKY = re.compile(r"potrf|cholesky", re.IGNORECASE)
_GEMM = re.compile(r"gemm|matmul", re.IGNORECASE)


def parse_computations(text: str) -> tuple[dict[str, list[str]], str]:
    """Splits an HLO module's text into its computations' instruction lines; names ENTRY."""
    computations: dict[str, list[str]] = {}
    current, entry = None, None
    for line in text.splitlines():
        header = _HEADER.match(line)
        if header and not line.startswith(" "):
            current = header.group(2)
            computations[current] = []
            if header.group(1):
                entry = current
        elif current is not None and line.strip() not in ("", "}"):
            computations[current].append(line)
    if entry is None:
        raise ValueError("no ENTRY computation in the HLO text")
    return computations, entry


def _op_name(line: str) -> str:
    # Tuple-typed results hold spaces in their type, which the first pattern cannot step
    # over; the fallback takes the first word that follows a ")" and opens a "(" (the op
    # after the tuple type's closing parenthesis).
    match = _OP.search(line)
    if match is None:
        match = re.search(r"\)\s+([\w\-]+)\(", line)
    return match.group(1) if match else "?"


def _called(line: str, attribute: str) -> list[str]:
    match = re.search(attribute + r"=\{([^}]*)\}", line)
    if match:
        return [name.strip().lstrip("%") for name in match.group(1).split(",")]
    match = re.search(attribute + r"=%?([\w.\-]+)", line)
    return [match.group(1)] if match else []


def control_tree(computations: dict[str, list[str]], name: str) -> dict[str, Any]:
    """One computation's ops, library calls and nested loops/conditionals, recursively.

    Fusions are counted as one op each and not entered: control flow in XLA's optimised HLO
    sits only in `while`, `conditional` and (on a GPU, command buffers) `call` ops.
    """
    ops: collections.Counter[str] = collections.Counter()
    library_calls: collections.Counter[str] = collections.Counter()
    children: list[dict[str, Any]] = []
    gemms = 0
    for line in computations.get(name, []):
        op = _op_name(line)
        ops[op] += 1
        # A GEMM is a `dot` (CPU), a cuBLAS custom call, or a fusion XLA emits as a GEMM
        # kernel (Triton's, on a GPU with --xla_gpu_triton_gemm_any).
        gemms += op == "dot" or (op in ("custom-call", "fusion") and bool(_GEMM.search(line)))
        if op == "custom-call":
            target = re.search(r'custom_call_target="([^"]+)"', line)
            library_calls[target.group(1) if target else "?"] += 1
        elif op == "while":
            trip = re.search(r'"known_trip_count":\{"n":"(\d+)"', line)
            body = _called(line, "body")[0]
            children.append(
                {
                    "kind": "while",
                    "trip_count": int(trip.group(1)) if trip else None,
                    "body": control_tree(computations, body),
                }
            )
        elif op == "call":
            # On a GPU, XLA wraps each CUDA graph ("command buffer") in a call; loops inside
            # one run on the device (CUDA conditional nodes), not driven by the host.
            callee = _called(line, "to_apply")
            if callee:
                children.append(
                    {
                        "kind": "call",
                        "callee": callee[0],
                        "command_buffer": "command_buffer" in callee[0],
                        "body": control_tree(computations, callee[0]),
                    }
                )
        elif op == "conditional":
            branches = _called(line, "branch_computations") or (
                _called(line, "true_computation") + _called(line, "false_computation")
            )
            children.append(
                {
                    "kind": "conditional",
                    "branches": [control_tree(computations, b) for b in branches],
                }
            )
    return {
        "ops": sum(ops.values()),
        "gemms": gemms,
        "library_calls": dict(sorted(library_calls.items())),
        "control": children,
    }


def outline(tree: dict[str, Any], depth: int = 0) -> list[str]:
    """The tree as indented lines, one per loop body or branch."""
    calls = ", ".join(f"{k} x{v}" for k, v in tree["library_calls"].items())
    calls = f"; {calls}" if calls else ""
    lines = [f"{'  ' * depth}{tree['ops']} ops, {tree['gemms']} GEMMs{calls}"]
    for child in tree["control"]:
        if child["kind"] == "while":
            trip = child["trip_count"] if child["trip_count"] is not None else "unknown"
            lines.append(f"{'  ' * depth}- while, trip count {trip}:")
            lines += outline(child["body"], depth + 1)
        elif child["kind"] == "call" and child["command_buffer"]:
            lines.append(f"{'  ' * depth}- CUDA graph {child['callee']}:")
            lines += outline(child["body"], depth + 1)
        elif child["kind"] == "call":  # a plain call (e.g. the CPU's around a loop): inline
            lines += outline(child["body"], depth)[1:]
        else:
            lines.append(f"{'  ' * depth}- conditional, {len(child['branches'])} branches:")
            for branch in child["branches"]:
                lines += outline(branch, depth + 1)
    return lines


def host_driven_loops(tree: dict[str, Any]) -> int:
    """How many `while` ops with no known trip count lie outside CUDA graphs (on a GPU, each
    such loop reads its predicate on the host at every iteration)."""
    unknown = sum(c["kind"] == "while" and c["trip_count"] is None for c in tree["control"])
    return unknown + sum(
        host_driven_loops(child_body)
        for child in tree["control"]
        if not (child["kind"] == "call" and child["command_buffer"])
        for child_body in _child_bodies(child)
    )


def _optimised_modules() -> set[Path]:
    return set(Path(_DUMP_DIR).glob("*after_optimizations.txt"))


def _module_name(path: Path) -> str:
    return path.name.split(".", 1)[1].split(".")[0]


def _read_tree(path: Path) -> dict[str, Any]:
    return control_tree(*parse_computations(path.read_text()))


def _summary(path: Path, tree: dict[str, Any]) -> dict[str, Any]:
    return {
        "module": _module_name(path),
        "host_driven_loops": host_driven_loops(tree),
        "tree": tree,
        "outline": outline(tree),
    }


def project_epoch_module(tool: str, settings: dict[str, Any]) -> tuple[Path, dict[str, Any]]:
    """Compiles the project's epoch as the bench builds it; returns its HLO file and tree."""
    before = _optimised_modules()
    config, fns, epoch_fn = bench._project_build(tool, settings, None)
    state = jax.jit(fns.init)(jax.random.PRNGKey(config.seed))
    epoch_fn.lower(state).compile()
    epochs = [p for p in _optimised_modules() - before if _module_name(p) == "jit_epoch"]
    if len(epochs) != 1:
        raise RuntimeError(f"expected one jit_epoch module in {_DUMP_DIR}, found {epochs}")
    return epochs[0], _read_tree(epochs[0])


def _has_cholesky(tree: dict[str, Any]) -> bool:
    return any(_CHOLESKY.search(call) for call in tree["library_calls"]) or any(
        _has_cholesky(body) for body in _bodies(tree)
    )


def _child_bodies(child: dict[str, Any]) -> list[dict[str, Any]]:
    return child["branches"] if child["kind"] == "conditional" else [child["body"]]


def _bodies(tree: dict[str, Any]) -> list[dict[str, Any]]:
    return [body for child in tree["control"] for body in _child_bodies(child)]


def _has_gradient_loop(tree: dict[str, Any], trip_count: int) -> bool:
    """Whether some loop of `trip_count` iterations has GEMMs and no physics under it."""
    for child in tree["control"]:
        if (
            child["kind"] == "while"
            and child["trip_count"] == trip_count
            and _subtree_gemms(child["body"]) > 0
            and not _has_cholesky(child["body"])
        ):
            return True
    return any(_has_gradient_loop(body, trip_count) for body in _bodies(tree))


def _subtree_gemms(tree: dict[str, Any]) -> int:
    return tree["gemms"] + sum(_subtree_gemms(body) for body in _bodies(tree))


def brax_epoch_module(tool: str, settings: dict[str, Any]) -> tuple[Path, dict[str, Any]]:
    """Runs brax's SAC for one short epoch; returns its training epoch's HLO file and tree."""
    from mjx_toolgym import _brax_peer

    before = _optimised_modules()
    _brax_peer.run_brax_sac(
        **bench._brax_kwargs(tool, settings),
        num_timesteps=bench._brax_timesteps(settings, 1),
        num_evals=2,
    )
    physics = {}
    for path in sorted(_optimised_modules() - before):
        tree = _read_tree(path)
        if _has_cholesky(tree):
            physics[path] = tree
    epochs = [
        path
        for path, tree in physics.items()
        if _has_gradient_loop(tree, settings["grad_steps_per_env_step"])
    ]
    if len(epochs) == 1:
        return epochs[0], physics[epochs[0]]
    if not physics:
        raise RuntimeError(f"no module with the physics' Cholesky among brax's in {_DUMP_DIR}")
    # XLA may unroll the gradient-step loop; the epoch is then the physics module with the
    # most GEMMs (the only one that differentiates the networks).
    fallback = max(physics, key=lambda path: _subtree_gemms(physics[path]))
    print(f"brax's epoch: no single gradient-step loop found; took {fallback.name} (most GEMMs)")
    return fallback, physics[fallback]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="JSON file to write")
    parser.add_argument("--keep-dump", action="store_true", help="keep XLA's dump folder")
    own, rest = parser.parse_known_args(argv)
    jax.config.update("jax_enable_compilation_cache", False)
    try:
        args = bench.parse_args(["--train", *rest])
    except bench.UsageError as err:  # bench's own flags, checked as bench checks them
        parser.error(str(err))
    settings = bench.train_settings(args)
    device = jax.devices()[0]
    record: dict[str, Any] = {
        "device": {"platform": device.platform, "device_kind": device.device_kind},
        "settings": settings,
        "command": " ".join(["python docs/diagnostics/epoch_hlo.py", *sys.argv[1:]]),
    }
    own.out.parent.mkdir(parents=True, exist_ok=True)
    # Each trainer's tree is written as soon as it is read, so a run cut off keeps the first.
    for trainer, module in (("project", project_epoch_module), ("brax", brax_epoch_module)):
        record[trainer] = _summary(*module(args.tool, settings))
        own.out.write_text(json.dumps(record, indent=2) + "\n")
    for trainer in ("project", "brax"):
        row = record[trainer]
        print(f"{trainer} ({row['module']}): {row['host_driven_loops']} host-driven loops")
        print("\n".join(row["outline"]))
    if own.keep_dump:
        print(f"XLA's dump: {_DUMP_DIR}")
    else:
        shutil.rmtree(_DUMP_DIR, ignore_errors=True)


if __name__ == "__main__":
    main()
