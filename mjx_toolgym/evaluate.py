"""`python -m mjx_toolgym.evaluate`: the paper's evaluation protocol, in classic MuJoCo or MJX.

    python -m mjx_toolgym.evaluate --baseline pc --baseline pc_prior --tool all
    python -m mjx_toolgym.evaluate --policy runs/a/policy.npz --policy runs/b/policy.npz
    python -m mjx_toolgym.evaluate --pretrained screwdriver --pretrained-seeds 0 1 2
    python -m mjx_toolgym.evaluate --pretrained normal_wrench --shift --out runs/shift

A learned policy, one exported file per training seed (`--policy`, or `--pretrained` for the
shipped ones), is tested on the protocol's 100 fixed instances per seed, a baseline on 300
(`mjx_toolgym.evaluation.protocol` says how they are drawn; `--episodes` sets how many of
the list are run). A policy is judged on the task its file records (noise scale, episode
length, contact, grasp); baselines beside policies of a tool run on that task too, and every
result row records its task.

The same episode dicts run in MJX with `--physics mjx` or `both` (`both` adds the sim-to-sim
gap: MJX's success beside classic MuJoCo's, and how many instances end alike). A run of
instances is one training seed for a policy, a block of 100 instances for a baseline (which
is deterministic; another `--episodes` is split into blocks of alike size, 150 as 75 + 75):
the success spread is the standard deviation over runs.

Writes `results.md`, `results.csv`, `results.json` and `success_bars.png` to `--out` (and
nothing else) and prints the Markdown table. An earlier evaluation's four files there are
kept, renamed by their time (`results.20250101T120000.md`, ...) just before the new ones are
written; other files there are left alone. `--shift` runs the same instances under shifted
physics instead (`mjx_toolgym.evaluation.shift`) and writes `shift.md`, `shift.csv`,
`shift.json` and `shift_heatmap.png`. Bad input gets
one line on stderr naming the option, the value and the fix, and exit code 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
from collections.abc import Mapping, Sequence
from typing import Any

from mjx_toolgym._cli import (
    UsageError,
    check_out_dir,
    check_task_options,
    enable_compile_cache,
    one_line_parser,
    print_error,
    program_name,
)
from mjx_toolgym.baselines import BASELINE_LABELS, BASELINES
from mjx_toolgym.evaluation import shift
from mjx_toolgym.evaluation.protocol import (
    BASELINE_INSTANCES,
    PHYSICS,
    POLICY_INSTANCES,
    Controller,
    Episode,
    SampledActions,
    baseline_runs,
    eval_episodes,
    evaluate_method,
    policy_label,
)
from mjx_toolgym.evaluation.report import RESULT_FILES, keep_earlier_results, write_results
from mjx_toolgym.policy import (
    PRETRAINED_SEEDS,
    PolicyFileError,
    load_policy,
    policy_task,
    pretrained_dir,
    pretrained_path,
    task_observation_size,
)
from mjx_toolgym.tasks import MOVING_GRASP, TOOLS

PROG = "python -m mjx_toolgym.evaluate"
PRETRAINED_METHODS = {"anchor": True, "noanchor": False}
"""`--pretrained-method`'s values and the anchor flag of the shipped policies they pick."""


@dataclasses.dataclass(frozen=True)
class Job:
    """One method on one tool, as the CLI will run it."""

    method: str
    tool: str
    anchor: bool
    runs: list[tuple[Controller, list[Episode]]]
    task_overrides: dict[str, Any] = dataclasses.field(default_factory=dict)


def _add_method_arguments(parser: argparse.ArgumentParser) -> None:
    """The options that say what to evaluate: policy files, shipped policies, baselines."""
    parser.add_argument(
        "--policy",
        action="append",
        default=[],
        metavar="PATH",
        help="an exported policy.npz, one per training seed (repeatable)",
    )
    parser.add_argument(
        "--pretrained",
        action="append",
        default=[],
        metavar="TOOL",
        help="the shipped policy of a tool, one the results table was computed from (seed 0 "
        "unless --pretrained-seeds says otherwise; repeatable, or 'all': every tool --tool "
        "selects)",
    )
    parser.add_argument(
        "--pretrained-seeds",
        nargs="+",
        type=int,
        metavar="N",
        help="the training seeds of the shipped policies to evaluate, one run each in one row "
        f"(default 0; shipped: {' '.join(map(str, PRETRAINED_SEEDS))})",
    )
    parser.add_argument(
        "--pretrained-method",
        metavar="{" + ",".join(PRETRAINED_METHODS) + "}",
        help="which shipped policies: trained with the anchor or without it (default anchor)",
    )
    parser.add_argument(
        "--baseline",
        action="append",
        default=[],
        metavar="{" + ",".join(BASELINES) + "}",
        help="a baseline controller (repeatable)",
    )


def _add_task_arguments(parser: argparse.ArgumentParser) -> None:
    """The options that say on which tools, instances and task settings."""
    parser.add_argument(
        "--tool",
        help="a tool name or 'all' (default: each policy's own tool, and the baselines on "
        "the policies' tools, or on all tools when no policy is given)",
    )
    parser.add_argument(
        "--episodes",
        type=int,
        help=f"instances per policy and per baseline (default {POLICY_INSTANCES} per policy, "
        f"{BASELINE_INSTANCES} per baseline)",
    )
    parser.add_argument(
        "--moving-grasp",
        action="store_true",
        help="evaluate on the moving grasp (the tool shifts up to 3 mm and turns up to 3 deg "
        "in the hand at every instance); policies trained on it get it anyway",
    )
    parser.add_argument(
        "--noise-scale",
        type=float,
        help="multiply the tools' observation noise (default 1, the paper's; policies are "
        "judged at this scale too when given)",
    )
    parser.add_argument(
        "--sampled-actions",
        action="store_true",
        help="run the policies on actions sampled from their tanh-Gaussian (seeded per "
        "seed's run) instead of the mean action; not the paper's protocol, a diagnostic",
    )
    parser.add_argument(
        "--contact",
        help="the tool-screw contact, soft or stiff (default: each policy's own, the one it "
        "was trained on, stiff for files that record none; soft for baselines)",
    )
    parser.add_argument(
        "--randomize",
        action="store_true",
        help="evaluate on the physics randomisation's default set (docs/TASKS.md), drawn per "
        "instance; policies trained on it get it anyway",
    )


def build_parser() -> argparse.ArgumentParser:
    """The CLI's argument parser."""
    parser = one_line_parser(
        prog=program_name(PROG),
        description="Evaluate exported SAC policies and the PC / PC+Prior baselines with the "
        "paper's protocol (100 instances per policy seed, 300 per baseline).",
    )
    _add_method_arguments(parser)
    _add_task_arguments(parser)
    parser.add_argument(
        "--out",
        default="runs/eval",
        help="folder for the result files (default runs/eval; an earlier evaluation's files "
        "there are kept, renamed by their time)",
    )
    parser.add_argument(
        "--physics",
        default="mujoco",
        help="mujoco (classic, the reference), mjx, or both (adds the sim-to-sim gap); "
        "default mujoco",
    )
    shift.add_arguments(parser)
    return parser


def _physics_of(value: str) -> tuple[str, ...]:
    if value == "both":
        return PHYSICS
    if value not in PHYSICS:
        raise UsageError(f"--physics={value!r} is not an engine; choose mujoco, mjx or both")
    return (value,)


def _load_policies(paths: Sequence[str], tool: str | None) -> list[Any]:
    policies = []
    for path in paths:
        try:
            policy = load_policy(path)
            expected = task_observation_size(policy)
            if policy.observation_size != expected:
                raise PolicyFileError(
                    f"{path} takes observations of size {policy.observation_size}; the task "
                    f"it records gives {expected}"
                )
        except PolicyFileError as err:
            raise UsageError(f"--policy={path!r}: {err}") from err
        if tool is not None and policy.tool != tool:
            raise UsageError(
                f"--policy={path!r} is a policy for tool {policy.tool!r}, not --tool={tool!r}; "
                f"pass --tool {policy.tool} (or leave --tool out) or a {tool} policy"
            )
        policies.append(policy)
    return policies


def _pretrained_tools(names: Sequence[str], tool: str | None) -> list[str]:
    """The tools of `--pretrained`, in order and once each; 'all' is every tool `--tool` picks."""
    tools = []
    for name in names:
        if name == "all":
            tools += TOOLS if tool is None else [tool]
        elif name not in TOOLS:
            raise UsageError(
                f"--pretrained={name!r} is not a ToolGym task; choose one of: "
                f"{', '.join(TOOLS)}, all"
            )
        elif tool is not None and name != tool:
            raise UsageError(
                f"--pretrained={name!r} is not --tool={tool!r}; pass --pretrained {tool} "
                "(or leave --tool out)"
            )
        else:
            tools.append(name)
    return list(dict.fromkeys(tools))


def _pretrained_seeds(seeds: Sequence[int] | None) -> list[int]:
    """`--pretrained-seeds`, checked against the shipped ones (default: seed 0)."""
    seeds = [0] if seeds is None else list(seeds)
    given = " ".join(map(str, seeds))
    shipped = ", ".join(map(str, PRETRAINED_SEEDS))
    for seed in seeds:
        if seed not in PRETRAINED_SEEDS:
            raise UsageError(
                f"--pretrained-seeds={given}: no policy of seed {seed} is shipped; choose "
                f"among {shipped}"
            )
    if len(set(seeds)) < len(seeds):
        raise UsageError(f"--pretrained-seeds={given}: give each seed once")
    return seeds


def _shipped_summary(tool: str) -> str:
    """What the package ships for `tool`, e.g. "anchor seeds 0, 1, 2", or "nothing"."""
    try:
        folder = pretrained_dir()
    except FileNotFoundError:
        return "nothing"
    found = []
    for method, anchor in PRETRAINED_METHODS.items():
        seeds = [s for s in PRETRAINED_SEEDS if pretrained_path(tool, anchor, s).is_file()]
        if seeds:
            found.append(f"{method} seeds {', '.join(map(str, seeds))}")
    return f"{'; '.join(found) or 'nothing'} (in {folder})"


def _load_pretrained(args: argparse.Namespace, tool: str | None) -> list[Any]:
    """The shipped policies that `--pretrained`, `--pretrained-seeds` and `-method` name."""
    if not args.pretrained:
        for flag, value in (("seeds", args.pretrained_seeds), ("method", args.pretrained_method)):
            if value is not None:
                given = " ".join(map(str, value)) if isinstance(value, list) else value
                raise UsageError(
                    f"--pretrained-{flag}={given}: needs --pretrained TOOL (or all) to say "
                    "which shipped policies"
                )
        return []
    method = args.pretrained_method or "anchor"
    if method not in PRETRAINED_METHODS:
        raise UsageError(
            f"--pretrained-method={method!r} is not a method; choose anchor or noanchor"
        )
    seeds = _pretrained_seeds(args.pretrained_seeds)
    policies = []
    for name in _pretrained_tools(args.pretrained, tool):
        for seed in seeds:
            try:
                path = pretrained_path(name, PRETRAINED_METHODS[method], seed)
                if not path.is_file():
                    raise FileNotFoundError(f"the shipped policy {path} is missing")
                policies.append(load_policy(path, tool=name))
            except (FileNotFoundError, PolicyFileError) as err:
                raise UsageError(
                    f"--pretrained={name!r} (--pretrained-method {method}, seed {seed}): {err}; "
                    f"shipped for {name}: {_shipped_summary(name)}"
                ) from err
    return policies


def _check_options(args: argparse.Namespace) -> None:
    """Refuses options that no job could run with."""
    if not args.policy and not args.pretrained and not args.baseline:
        raise UsageError(
            "nothing to evaluate: give --policy PATH (an exported policy.npz), --pretrained "
            f"TOOL (a shipped policy) and/or --baseline with one of {', '.join(BASELINES)}"
        )
    if args.tool is not None and args.tool != "all" and args.tool not in TOOLS:
        raise UsageError(
            f"--tool={args.tool!r} is not a ToolGym task; choose one of: {', '.join(TOOLS)}, all"
        )
    if args.episodes is not None and args.episodes <= 0:
        raise UsageError(
            f"--episodes={args.episodes}: must be a positive number of instances (default "
            f"{POLICY_INSTANCES} per policy, {BASELINE_INSTANCES} per baseline)"
        )
    for name in args.baseline:
        if name not in BASELINES:
            raise UsageError(
                f"--baseline={name!r} is not a baseline; choose one of: {', '.join(BASELINES)}"
            )


def _task_options(args: argparse.Namespace) -> dict[str, Any]:
    """The task overrides of the command line (`--moving-grasp`, `--noise-scale`, `--contact`,
    `--randomize`)."""
    grasp = dict(MOVING_GRASP) if args.moving_grasp else {}
    if args.randomize:
        grasp["randomize"] = "default"
    check_task_options(noise_scale=args.noise_scale, contact=args.contact)
    if args.noise_scale is not None:
        grasp["noise_scale"] = args.noise_scale
    if args.contact is not None:
        grasp["contact"] = args.contact
    return grasp


def _policy_groups(
    tool: str, policies: Sequence[Any], sampled: bool, grasp: Mapping[str, Any]
) -> dict[tuple[str, bool, tuple], list[Any]]:
    """The policies of `tool` by (label, anchor, task): one group is one result row."""
    groups: dict[tuple[str, bool, tuple], list[Any]] = {}
    for index, policy in enumerate(policies):
        if policy.tool == tool:
            if sampled:
                policy = SampledActions(policy, seed=index)
            overrides = policy_task(policy, grasp)
            key = (policy_label(policy), policy.anchor, tuple(sorted(overrides.items())))
            groups.setdefault(key, []).append(policy)
    _check_one_task_per_label(tool, groups)
    return groups


def plan_jobs(args: argparse.Namespace) -> list[Job]:
    """Checks the parsed options and builds every (method, tool) job; raises `UsageError`."""
    _check_options(args)
    only = None if args.tool in (None, "all") else args.tool
    policies = _load_policies(args.policy, only) + _load_pretrained(args, only)
    if args.tool is None and policies:
        # Beside policies the baselines are their comparison: run them on the same tools.
        tools = tuple(t for t in TOOLS if any(p.tool == t for p in policies))
    else:
        tools = TOOLS if only is None else (only,)
    grasp = _task_options(args)
    jobs = []
    for tool in tools:
        groups = _policy_groups(tool, policies, args.sampled_actions, grasp)
        for (label, anchor, overrides), group in groups.items():
            episodes = eval_episodes(tool, args.episodes or POLICY_INSTANCES, **dict(overrides))
            jobs.append(Job(label, tool, anchor, [(p, episodes) for p in group], dict(overrides)))
        baseline_task = _baseline_task(tool, groups, grasp) if args.baseline else grasp
        for name in dict.fromkeys(args.baseline):
            runs = baseline_runs(name, tool, args.episodes or BASELINE_INSTANCES, **baseline_task)
            jobs.append(Job(BASELINE_LABELS[name], tool, True, runs, baseline_task))
    return jobs


def _baseline_task(
    tool: str, groups: Mapping[tuple[str, bool, tuple], Any], grasp: Mapping[str, Any]
) -> dict[str, Any]:
    """The task the baselines run on: their policies' task, when policies of `tool` are given.

    Beside policies a baseline is their comparison, so it meets the same instances on the
    same task (noise scale, episode length, contact, grasp); without policies it runs on the
    defaults and the command line's overrides (`grasp`). Policies of one tool trained on
    different tasks leave no one task for the baselines' single row, so they are refused.
    """
    tasks = list(dict.fromkeys(overrides for _, _, overrides in groups))
    if not tasks:
        return dict(grasp)
    if len(tasks) > 1:
        raise UsageError(
            f"--baseline beside --policy: the {tool} policies were trained on different tasks "
            f"({_first_difference(dict(tasks[0]), dict(tasks[1]))}), and a baseline runs on its "
            "policies' task; evaluate each task's policies with the baselines in separate runs"
        )
    return dict(tasks[0])


def _first_difference(first: Mapping[str, Any], other: Mapping[str, Any]) -> str | None:
    """`"key: a and b"` for the first task setting (by name) where two tasks differ; None."""
    for key in sorted({*first, *other}):
        if first.get(key) != other.get(key):
            return f"{key}: {first.get(key)!r} and {other.get(key)!r}"
    return None


def _check_one_task_per_label(tool: str, groups: Mapping[tuple[str, bool, tuple], Any]) -> None:
    """Refuses policies of one label (one table row) that are judged on different tasks.

    The results are one row per (tool, method label, physics): two such groups would give
    the tool twice in the means and one of them only in the engines' gaps.
    """
    seen: dict[str, dict[str, Any]] = {}
    for label, _, overrides in groups:
        if label not in seen:
            seen[label] = dict(overrides)
            continue
        what = _first_difference(seen[label], dict(overrides)) or "anchor"
        raise UsageError(
            f"--policy: the {label!r} policies for {tool} were trained on different tasks "
            f"({what}); evaluate them in separate runs, so each row holds one task"
        )


def run_jobs(jobs: Sequence[Job], physics: Sequence[str]) -> list[dict[str, Any]]:
    """Every job in every engine of `physics`; the result rows, in order."""
    rows = []
    for job in jobs:
        results = evaluate_method(
            job.method,
            job.tool,
            job.runs,
            anchor=job.anchor,
            physics=physics,
            task_overrides=job.task_overrides,
        )
        rows.extend(results.values())
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point; returns the exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = build_parser().parse_args(argv)
        physics = _physics_of(args.physics)
        shift.check_options(args)
        # Before any episode runs: a folder that cannot be written fails now, not after them.
        out = check_out_dir("--out", args.out)
        jobs = plan_jobs(args)
    except (UsageError, ValueError) as err:
        print_error(PROG, err)
        return 2
    command = " ".join([program_name(PROG), *map(shlex.quote, argv)])
    if args.shift:
        return shift.run_command(jobs, out, command)
    if "mjx" in physics:
        enable_compile_cache()
    rows = run_jobs(jobs, physics)
    # Only now, so a run that fails or is stopped midway leaves the earlier files in place.
    kept = keep_earlier_results(out)
    if kept:
        print(
            f"the earlier evaluation's files in {out} are kept as {', '.join(k.name for k in kept)}"
        )
    table = write_results(out, rows, command)
    print(f"\n{table}\n\nwrote {', '.join(str(out / f) for f in RESULT_FILES)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
