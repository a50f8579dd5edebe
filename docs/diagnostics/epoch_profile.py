"""Where does a training epoch's device time go? Profile the project's SAC and brax's SAC.

    python docs/diagnostics/epoch_profile.py [bench --train flags] --out DIR
    python docs/diagnostics/epoch_profile.py --out DIR --reread TRACE [TRACE ...]

Takes the bench's training settings (`python -m mjx_toolgym.bench --train ...` flags, parsed
by the bench itself so the builds are the ones it times; each `--train-variant` adds one
more build of the project's SAC), runs each trainer past its compile and its buffer warm-up,
then records one steady training epoch under `jax.profiler` with a Perfetto trace, and sums
the trace's device events per XLA module: kernel count, summed kernel time, and the span
from the module's first kernel to its last. The span less the time some kernel was running
is time the device sat idle inside the epoch (launch gaps, host round trips). The kernel
time splits into named groups (GEMMs, fusions, copies, ...), and the idle time by the op
whose kernels ended each idle stretch; the host thread's events inside each module
(while iterations, CUDA graph launches, thunks) are summed by name too. `--reread`
summarizes saved traces again (each trainer's trace is copied to DIR/NAME_trace.json.gz). A
diagnostic for docs/BENCHMARKS.md, not part of the product.

brax's epoch is caught from its progress callback: the trace starts at the eval after
training epoch 1 and stops at the one after epoch 2, so it holds one epoch and one eval,
which are told apart by their module names.
"""

from __future__ import annotations

import argparse
import collections
import functools
import gzip
import json
import sys
import time
from pathlib import Path
from typing import Any

import jax

from mjx_toolgym import bench


def _trace_file(log_dir: Path) -> Path:
    found = sorted(log_dir.rglob("*.trace.json.gz")) or sorted(log_dir.rglob("*.json.gz"))
    if not found:
        raise FileNotFoundError(f"no Perfetto trace under {log_dir}")
    return found[-1]


def _kernel_group(name: str) -> str:
    lowered = name.lower()
    for key, group in (
        ("gemm", "gemm"),
        ("cutlass", "gemm"),
        ("cublas", "gemm"),
        ("triton", "triton fusion"),
        ("memcpy", "memcpy"),
        ("memset", "memset"),
        ("copy", "copy"),
        ("scatter", "scatter"),
        ("gather", "gather"),
        ("sort", "sort"),
        ("reduce", "reduction"),
        ("fusion", "loop fusion"),
    ):
        if key in lowered:
            return group
    return "other"


def _module_row(module_events: list[dict[str, Any]]) -> dict[str, Any]:
    """One module's device events, in time order, summed in a single walk.

    A stretch with no kernel running is charged to the op (`hlo_op`) of the kernel that
    ends it, so `gap_before_ops_ms` says which ops the device waited for. Kernels can
    overlap, so the idle is the span less the union of kernel intervals (the sum of the
    gaps), not the span less the summed kernel time.
    """
    kernel_us: collections.Counter = collections.Counter()
    op_counts: collections.Counter = collections.Counter()
    gap_us: collections.Counter = collections.Counter()
    groups_us: collections.Counter = collections.Counter()
    group_counts: collections.Counter = collections.Counter()
    start_us = busy_until = float(module_events[0]["ts"])
    for e in module_events:
        op = e.get("args", {}).get("hlo_op") or e.get("name", "?")
        begin, dur = float(e["ts"]), float(e.get("dur", 0.0))
        kernel_us[op] += dur
        op_counts[op] += 1
        if begin > busy_until:
            gap_us[op] += begin - busy_until
        busy_until = max(busy_until, begin + dur)
        group = _kernel_group(e.get("name", ""))
        groups_us[group] += dur
        group_counts[group] += 1
    span_ms = (busy_until - start_us) / 1e3
    idle_ms = sum(gap_us.values()) / 1e3
    top_ops = kernel_us.most_common(25)
    return {
        "events": len(module_events),
        "kernel_ms": sum(kernel_us.values()) / 1e3,
        "span_ms": span_ms,
        "idle_ms": idle_ms,
        "busy_ms": span_ms - idle_ms,
        "groups_ms": {k: v / 1e3 for k, v in groups_us.most_common()},
        "group_counts": dict(group_counts.most_common()),
        "top_ops_ms": {k: v / 1e3 for k, v in top_ops},
        "top_ops_events": {k: op_counts[k] for k, _ in top_ops},
        "gap_before_ops_ms": {op: us / 1e3 for op, us in gap_us.most_common(25)},
    }


HOST_MODULE_SUFFIX = ":XLA GPU module"
"""The host event that spans one execution of an XLA module (named `MODULE:XLA GPU module`)."""


def _host_rows(events: list[dict[str, Any]], host_pids: set[int]) -> dict[str, dict[str, Any]]:
    """Per XLA module: the host thread's events inside its executions, summed by name.

    The host side shows how the module ran: each `while` and its `[iter=N]`, each CUDA graph
    launch (`cuGraphLaunch`), each thunk launched on its own. Durations are inclusive (a
    nested event counts in its parents too), so they say where the host waited or worked,
    not a partition of its time.
    """
    by_thread: dict[tuple, list[dict[str, Any]]] = collections.defaultdict(list)
    for e in events:
        if e.get("ph") == "X" and e.get("pid") in host_pids:
            by_thread[(e["pid"], e.get("tid"))].append(e)
    executions: collections.Counter = collections.Counter()
    host_ms: collections.Counter = collections.Counter()
    inner_us: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    inner_n: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    for thread_events in by_thread.values():
        thread_events.sort(key=lambda e: (float(e["ts"]), -float(e.get("dur", 0.0))))
        for i, outer in enumerate(thread_events):
            if not outer.get("name", "").endswith(HOST_MODULE_SUFFIX):
                continue
            module = outer["name"][: -len(HOST_MODULE_SUFFIX)]
            end = float(outer["ts"]) + float(outer.get("dur", 0.0))
            executions[module] += 1
            host_ms[module] += float(outer.get("dur", 0.0)) / 1e3
            for inner in thread_events[i + 1 :]:
                if float(inner["ts"]) > end:
                    break
                inner_us[module][inner.get("name", "")] += float(inner.get("dur", 0.0))
                inner_n[module][inner.get("name", "")] += 1
    rows: dict[str, dict[str, Any]] = {}
    for module, count in executions.items():
        top = inner_us[module].most_common(30)
        rows[module] = {
            "executions": count,
            "host_ms": host_ms[module],
            "top_host_events_ms": {name: us / 1e3 for name, us in top},
            "top_host_events_count": {name: inner_n[module][name] for name, _ in top},
        }
    return rows


def summarize_trace(path: Path) -> dict[str, Any]:
    """Per XLA module: device events, kernel time, span, idle time and where it lies.

    Args:
      path: a Perfetto (Chrome trace event) JSON, gzipped, as `jax.profiler` writes it.

    Returns:
      {"device_pids": [...], "modules": {module: {...}}, "host": {module: {...}},
      "sample_device_events": [...]}, modules sorted by kernel time; "host" sums the host
      thread's events inside each module's executions (`_host_rows`).
    """
    with gzip.open(path, "rt") as f:
        trace = json.load(f)
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    names = {
        e["pid"]: e.get("args", {}).get("name", "")
        for e in events
        if e.get("ph") == "M" and e.get("name") == "process_name"
    }
    host_pids = {pid for pid, name in names.items() if "host" in name.lower()}
    device_pids = {pid for pid, name in names.items() if "device:" in name.lower()} - host_pids
    device_events = [e for e in events if e.get("ph") == "X" and e.get("pid") in device_pids]
    by_module: dict[str, list[dict[str, Any]]] = collections.defaultdict(list)
    for e in sorted(device_events, key=lambda e: float(e["ts"])):
        args = e.get("args", {})
        by_module[args.get("hlo_module") or args.get("XlaModule") or "?"].append(e)
    rows = {module: _module_row(module_events) for module, module_events in by_module.items()}
    return {
        "device_pids": sorted(names[p] for p in device_pids),
        "modules": dict(sorted(rows.items(), key=lambda kv: -kv[1]["kernel_ms"])),
        "host": _host_rows(events, host_pids),
        # The first device events as written, so that a trace whose args name modules
        # otherwise can still be read (the field names differ between profiler versions).
        "sample_device_events": device_events[:30],
    }


def profile_project(
    tool: str, settings: dict[str, Any], log_dir: Path, overrides: dict[str, str] | None = None
) -> dict[str, Any]:
    """One steady epoch of one build of the project's SAC, as the bench builds it, profiled."""
    warm = bench.warm_project_sac(tool, settings, overrides)
    # One more untimed epoch, so the profiled one follows a steady one.
    state, _ = jax.block_until_ready(warm.epoch_fn(warm.state))
    jax.profiler.start_trace(str(log_dir), create_perfetto_trace=True)
    start = time.perf_counter()
    state, _ = jax.block_until_ready(warm.epoch_fn(state))
    wall_s = time.perf_counter() - start
    jax.profiler.stop_trace()
    return {"epoch_wall_s": wall_s, "warm_epochs": warm.fill_epochs + 2}


def profile_brax(tool: str, settings: dict[str, Any], log_dir: Path) -> dict[str, Any]:
    """brax's epoch 2 (and the eval after it) under the profiler, from its progress callback."""
    from mjx_toolgym import _brax_peer

    calls = {"n": 0, "t": 0.0}

    def on_progress(step: int, metrics: dict[str, Any]) -> None:
        calls["n"] += 1
        if calls["n"] == 2:  # the eval after training epoch 1: compile is behind
            jax.profiler.start_trace(str(log_dir), create_perfetto_trace=True)
            calls["t"] = time.perf_counter()
        elif calls["n"] == 3:
            calls["t"] = time.perf_counter() - calls["t"]
            jax.profiler.stop_trace()

    epochs = 3
    _brax_peer.run_brax_sac(
        **bench._brax_kwargs(tool, settings),
        num_timesteps=bench._brax_timesteps(settings, epochs),
        num_evals=epochs + 1,
        progress_fn=on_progress,
    )
    return {"epoch_and_eval_wall_s": calls["t"]}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="folder for traces and JSON")
    parser.add_argument("--only", choices=("project", "brax"), default=None)
    parser.add_argument(
        "--reread",
        type=Path,
        nargs="+",
        metavar="TRACE",
        help="only summarize these saved traces (*.trace.json.gz) into --out/reread.json",
    )
    own, rest = parser.parse_known_args(argv)
    if own.reread:
        own.out.mkdir(parents=True, exist_ok=True)
        summary = {str(path): summarize_trace(path) for path in own.reread}
        for row in summary.values():
            row.pop("sample_device_events")
        (own.out / "reread.json").write_text(json.dumps(summary, indent=2) + "\n")
        return
    try:
        args = bench.parse_args(["--train", *rest])
    except bench.UsageError as err:  # bench's own flags, checked as bench checks them
        parser.error(str(err))
    settings = bench.train_settings(args)
    own.out.mkdir(parents=True, exist_ok=True)
    device = jax.devices()[0]
    record: dict[str, Any] = {
        "device": {"platform": device.platform, "device_kind": device.device_kind},
        "settings": settings,
        "command": " ".join(["python docs/diagnostics/epoch_profile.py", *sys.argv[1:]]),
    }
    runs = [
        (
            bench.project_key(overrides),
            "project",
            functools.partial(profile_project, overrides=overrides),
        )
        for overrides in settings["variants"]
    ]
    runs.append(("brax", "brax", profile_brax))
    for name, trainer, fn in runs:
        if own.only not in (None, trainer):
            continue
        log_dir = own.out / f"trace_{name}"
        timing = fn(args.tool, settings, log_dir)
        trace = _trace_file(log_dir)
        (own.out / f"{name}_trace.json.gz").write_bytes(trace.read_bytes())
        record[name] = {**timing, **summarize_trace(trace)}
        (own.out / "epoch_profile.json").write_text(json.dumps(record, indent=2) + "\n")
        mods = record[name]["modules"]
        print(name, timing, flush=True)
        for module, row in list(mods.items())[:4]:
            print(
                f"  {module}: {row['events']} events, kernels {row['kernel_ms']:.1f} ms, "
                f"span {row['span_ms']:.1f} ms, idle {row['idle_ms']:.1f} ms",
                flush=True,
            )
            print("   ", {k: round(v, 1) for k, v in row["groups_ms"].items()}, flush=True)


if __name__ == "__main__":
    main()
