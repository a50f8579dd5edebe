"""The robustness evaluation: the protocol's instances under fixed shifts of the physics.

`python -m mjx_toolgym.evaluate --shift` runs each method on the same instances as the plain
evaluation once per shift of `SHIFTS`: nominal, friction x0.5 and x2, the head's clearance
-0.25 mm and +0.5 mm a side, servo gains x0.5 and an action delay of one step. A shift is a
degenerate draw of the physics randomisation (`randomize.Randomization` with low == high),
so it reaches the classic model through the randomisation's own path: the episode dicts
carry its draw and the env's `randomize.ClassicRandomizer` applies it at every reset.

A clearance becomes a head-size scale through the fit of each tool (`HEAD_FITS`); a change
that needs a scale outside `randomize.LIMITS["head_scale"]` is clamped to the limit and the
clearance it gives is reported with a note. Classic MuJoCo only.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from mjx_toolgym import randomize
from mjx_toolgym.evaluation.protocol import Episode, evaluate_method


@dataclasses.dataclass(frozen=True)
class HeadFit:
    """How a tool's working surface fits the screw head, across the head's axis, in mm.

    Attributes:
      tool: the tool's width there: the open-end wrench's jaws and the socket (17), the
        pipe wrench's mouth (17.5), the screwdriver's blade (1.5).
      head: the head's width the scale multiplies: the hex across flats (16), the slot (2.5).
      head_inside: whether the head sits inside the tool (a wrench), so a larger head leaves
        less clearance; False where the tool sits inside the head (the blade in the slot).
    """

    tool: float
    head: float
    head_inside: bool

    def clearance(self, scale: float) -> float:
        """The clearance a side, mm, on a head of width scale `scale`."""
        gap = self.tool - scale * self.head if self.head_inside else scale * self.head - self.tool
        return gap / 2.0

    def scale_for(self, clearance: float) -> float:
        """The head-width scale that leaves `clearance` mm a side."""
        if self.head_inside:
            return (self.tool - 2.0 * clearance) / self.head
        return (self.tool + 2.0 * clearance) / self.head


HEAD_FITS = {
    "normal_wrench": HeadFit(tool=17.0, head=16.0, head_inside=True),
    "pipe_wrench": HeadFit(tool=17.5, head=16.0, head_inside=True),
    "ratchet_wrench": HeadFit(tool=17.0, head=16.0, head_inside=True),
    "screwdriver": HeadFit(tool=1.5, head=2.5, head_inside=False),
}
"""Each tool's fit (models/*.xml; docs/TASKS.md's table of the clearance per scale)."""


@dataclasses.dataclass(frozen=True)
class Shift:
    """One shifted physics of the grid.

    Attributes:
      name: its key in the files (`friction_x0.5`).
      label: its column in the table and the figure.
      field: the `randomize.Randomization` field it sets, "clearance" for the head's
        clearance (set through `head_scale`), None for the nominal physics.
      value: the scale, the clearance change a side (mm) or the delay (control steps).
    """

    name: str
    label: str
    field: str | None
    value: float


SHIFTS = (
    Shift("nominal", "nominal", None, 0.0),
    Shift("friction_x0.5", "friction x0.5", "friction", 0.5),
    Shift("friction_x2", "friction x2", "friction", 2.0),
    Shift("clearance_-0.25mm", "clearance -0.25 mm", "clearance", -0.25),
    Shift("clearance_+0.5mm", "clearance +0.5 mm", "clearance", 0.5),
    Shift("servo_gain_x0.5", "servo gains x0.5", "servo_gain", 0.5),
    Shift("action_delay_1", "action delay 1 step", "action_delay", 1),
)
"""The grid, nominal first: every other shift's drop is taken against it."""


@dataclasses.dataclass(frozen=True)
class ShiftDraw:
    """A shift made concrete for one tool.

    Attributes:
      shift: the shift.
      tool: the tool.
      ranges: the degenerate randomisation that sets it (neutral for nominal).
      physics: what it sets, as text (`head_scale 1.0300 (clearance 0.26 mm a side)`).
      clamped: whether the asked shift lay outside the randomisation's limits and was
        clamped to them.
      note: the clamp's explanation, None when not clamped.
    """

    shift: Shift
    tool: str
    ranges: randomize.Randomization
    physics: str
    clamped: bool = False
    note: str | None = None


def _clearance_draw(shift: Shift, tool: str) -> ShiftDraw:
    fit = HEAD_FITS[tool]
    nominal = fit.clearance(1.0)
    wanted = fit.scale_for(nominal + shift.value)
    low, high = randomize.LIMITS["head_scale"]
    scale = min(max(wanted, low), high)
    got = fit.clearance(scale)
    ranges = randomize.Randomization(head_scale=(scale, scale))
    physics = f"head_scale {scale:.4f} (clearance {got:.3f} mm a side, nominal {nominal:.3f})"
    if scale == wanted:
        return ShiftDraw(shift, tool, ranges, physics)
    note = (
        f"{tool}, {shift.label}: needs head_scale {wanted:.4f}, outside the allowed "
        f"[{low}, {high}] (randomize.LIMITS); clamped to {scale}, a clearance change of "
        f"{got - nominal:+.3f} mm a side"
    )
    return ShiftDraw(shift, tool, ranges, physics, clamped=True, note=note)


def resolve_shift(shift: Shift, tool: str) -> ShiftDraw:
    """The degenerate randomisation that applies `shift` on `tool`.

    Raises:
      ValueError: a scale or delay out of `randomize.LIMITS` (the clearance is clamped
        instead, with a note).
    """
    if shift.field is None:
        return ShiftDraw(shift, tool, randomize.Randomization(), "nominal")
    if shift.field == "clearance":
        return _clearance_draw(shift, tool)
    value = int(shift.value) if shift.field == "action_delay" else float(shift.value)
    ranges = randomize.resolve({shift.field: (value, value)})
    if shift.field == "action_delay":
        physics = f"action_delay {value} control step{'s' if value != 1 else ''}"
    else:
        physics = f"{shift.field} x{value:g}"
    return ShiftDraw(shift, tool, ranges, physics)


def shift_draw(ranges: randomize.Randomization) -> dict[str, np.ndarray]:
    """The draw a degenerate `ranges` gives every instance (the protocol's mapping of
    uniforms, whose value does not matter when low == high); empty when neutral."""
    if not ranges.enabled:
        return {}
    draw = randomize.draw_from_uniforms(np, np.zeros(randomize.NUM_UNIFORMS), ranges)
    return {name: np.asarray(value, np.float64) for name, value in draw.items()}


def shifted_episodes(episodes: Sequence[Episode], ranges: randomize.Randomization) -> list:
    """The same instances carrying the shift's draw in place of any draw they had."""
    draw = shift_draw(ranges)
    return [
        {**{k: v for k, v in ep.items() if k not in randomize.DRAW_FIELDS}, **draw}
        for ep in episodes
    ]


def base_task(task_overrides: Mapping[str, Any]) -> dict[str, Any]:
    """A job's task without its randomisation, which every shift replaces."""
    return {k: v for k, v in task_overrides.items() if k != "randomize"}


def shifted_task(
    task_overrides: Mapping[str, Any], ranges: randomize.Randomization
) -> dict[str, Any]:
    """The job's task with the shift's randomisation (none at all for nominal)."""
    task = base_task(task_overrides)
    return {**task, "randomize": ranges} if ranges.enabled else task


def plan_draws(jobs: Sequence[Any]) -> dict[str, list[ShiftDraw]]:
    """Every shift resolved on every tool the jobs run, by tool."""
    tools = dict.fromkeys(job.tool for job in jobs)
    return {tool: [resolve_shift(shift, tool) for shift in SHIFTS] for tool in tools}


def _shift_row(row: Mapping[str, Any], draw: ShiftDraw, task: Mapping[str, Any]) -> dict:
    return {
        **row,
        "task": dict(task),
        "shift": draw.shift.name,
        "shift_label": draw.shift.label,
        "shift_physics": draw.physics,
        "shift_ranges": dataclasses.asdict(draw.ranges),
        "clamped": draw.clamped,
        "note": draw.note,
    }


def with_drops(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The rows with the change against their (tool, method)'s nominal row.

    `success_drop` is nominal minus shifted success (a fraction; positive is worse), the
    error changes are shifted minus nominal.
    """
    nominal = {(r["tool"], r["method"]): r for r in rows if r["shift"] == SHIFTS[0].name}
    out = []
    for row in rows:
        base = nominal[(row["tool"], row["method"])]
        out.append(
            {
                **row,
                "success_drop": base["success"] - row["success"],
                "pos_error_change_mm": row["pos_error_mm"] - base["pos_error_mm"],
                "yaw_error_change_deg": row["yaw_error_deg"] - base["yaw_error_deg"],
            }
        )
    return out


def run_shifts(
    jobs: Sequence[Any],
    draws: Mapping[str, Sequence[ShiftDraw]],
    log: Callable[[str], None] | None = print,
) -> list[dict[str, Any]]:
    """Every job (evaluate's `Job`: method, tool, anchor, runs, task_overrides) under every
    shift in classic MuJoCo, on the job's own instances.

    Returns:
      One row per (job, shift) (`protocol.summarize`'s, with the shift and its drop against
      nominal), in the order of the jobs, then of `SHIFTS`.
    """
    rows = []
    for job in jobs:
        for draw in draws[job.tool]:
            runs = [
                (controller, shifted_episodes(episodes, draw.ranges))
                for controller, episodes in job.runs
            ]
            task = shifted_task(job.task_overrides, draw.ranges)
            label = draw.shift.label
            result = evaluate_method(
                job.method,
                job.tool,
                runs,
                anchor=job.anchor,
                physics=("mujoco",),
                task_overrides=task,
                log=None if log is None else (lambda line, label=label: log(f"{label}: {line}")),
            )
            rows.append(_shift_row(result["mujoco"], draw, base_task(job.task_overrides)))
    return with_drops(rows)


def add_arguments(parser: Any) -> None:
    """`--shift`, on evaluate's parser."""
    parser.add_argument(
        "--shift",
        action="store_true",
        help="the robustness evaluation: run the same instances under each shift of the "
        f"physics ({', '.join(s.label for s in SHIFTS)}; the clearance a side, clamped to the "
        "head's limits with a note) in classic MuJoCo, and write shift.md, .csv, .json and "
        "shift_heatmap.png to --out instead of the plain results; --episodes sets the "
        "instances per shift",
    )


def check_options(args: Any) -> None:
    """Refuses evaluate's options that `--shift` cannot run with; raises `UsageError`."""
    from mjx_toolgym._cli import UsageError

    if not args.shift:
        return
    if args.physics != "mujoco":
        raise UsageError(
            f"--physics={args.physics!r}: --shift runs in classic MuJoCo only; leave --physics "
            "out (or pass --physics mujoco)"
        )
    if args.randomize:
        raise UsageError(
            "--randomize=True: --shift applies each shift as a fixed draw in place of the "
            "randomisation's; drop --randomize (a policy trained with it is still judged on "
            "the shifts)"
        )


def run_command(jobs: Sequence[Any], out: Any, command: str) -> int:
    """`evaluate --shift`: runs, keeps an earlier run's files, writes and prints; exit code."""
    from mjx_toolgym.evaluation.shift_report import (
        SHIFT_FILES,
        keep_earlier_shift_results,
        write_shift_results,
    )

    draws = plan_draws(jobs)
    for note in dict.fromkeys(d.note for tool in draws.values() for d in tool if d.note):
        print(f"note: {note}")
    rows = run_shifts(jobs, draws)
    kept = keep_earlier_shift_results(out)
    if kept:
        names = ", ".join(k.name for k in kept)
        print(f"the earlier robustness evaluation's files in {out} are kept as {names}")
    table = write_shift_results(out, rows, command)
    print(f"\n{table}\n\nwrote {', '.join(str(out / f) for f in SHIFT_FILES)}")
    return 0
