"""The no-feedback bound of the moving grasp: the best single aim the observation allows.

Under the moving grasp (`tasks.MOVING_GRASP`) the tool sits in the hand at an unknown offset
g = (dx, dy, dyaw). The observation at reset pins g only to the set of offsets it leaves
open: those inside the grasp's box whose implied tooltip noise lies inside the tool's noise
box (`grasp_posterior`). A controller that aims once, at one assumed offset c, and runs the
scripted approach to it, succeeds where its aim error g - c lets the approach engage.

The bound is measured in two steps:
  1. `aim_success_map`: on a grid of aim errors e, the protocol's success of the scripted
     expert (`mjx_toolgym.expert`) in classic MuJoCo when the tool is held at offset e while
     the expert assumes the nominal grasp, one protocol instance per grid point. Contact is
     in it: a jaw that meets the head off-centre can slide on or jam.
  2. `instance_bounds`: per protocol instance, the largest share of the offsets the
     observation leaves open that one aim c engages, `max_c mean_g s(g - c)`, with s the
     map interpolated and c taken among the open offsets.
The mean over instances is the success the best single aim expects. A policy that only aims
cannot pass it (up to the map's approximation that the approach's outcome depends on the aim
error alone); one that reacts to contact can, through the feedback options
(`mjx_toolgym.feedback`) or through the anchor, the end-effector's true pose, which contact
deflects.

    python -m mjx_toolgym.evaluation.aim_bound --tool all --out results/moving_grasp/aim_bound
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mjx_toolgym import obs as obs_lib
from mjx_toolgym.tasks import MOVING_GRASP, TOOLS, ToolSpec, tool_spec

PROG = "python -m mjx_toolgym.evaluation.aim_bound"


@dataclasses.dataclass(frozen=True)
class AimGrid:
    """The aim errors the success map is measured on.

    Attributes:
      pos_half_width: the x and y errors run over [-w, w], metres.
      pos_points: points per axis (odd, so the exact aim is on the grid).
      yaw_half_width: the yaw errors run over [-w, w], radians.
      yaw_points: yaw points (odd).
    """

    pos_half_width: float = 0.006
    pos_points: int = 25
    yaw_half_width: float = math.radians(6.0)
    yaw_points: int = 5

    def axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The grid's x, y and yaw values."""
        pos = np.linspace(-self.pos_half_width, self.pos_half_width, self.pos_points)
        yaw = np.linspace(-self.yaw_half_width, self.yaw_half_width, self.yaw_points)
        return pos, pos, yaw

    def points(self) -> np.ndarray:
        """Every grid point as rows (dx, dy, dyaw), x slowest, yaw fastest."""
        return np.stack(np.meshgrid(*self.axes(), indexing="ij"), axis=-1).reshape(-1, 3)


def _task_overrides(grid: AimGrid) -> dict[str, Any]:
    """A moving-grasp task whose grasp box covers the grid, so the env holds the tool there."""
    return {
        "grasp_pos_range": max(MOVING_GRASP["grasp_pos_range"], grid.pos_half_width),
        "grasp_yaw_range": max(MOVING_GRASP["grasp_yaw_range"], grid.yaw_half_width),
    }


def aim_success_map(tool: str, grid: AimGrid) -> np.ndarray:
    """The scripted approach's success against its aim error, on `grid`.

    Point j runs protocol instance j (its screw and start pose, noise irrelevant to the
    expert) with the tool held at the grid's offset j, the expert assuming the nominal grasp.

    Returns:
      Success (0 or 1) with the grid's shape (pos_points, pos_points, yaw_points).
    """
    from mjx_toolgym.assets import load_model, tooltip_offset
    from mjx_toolgym.evaluation import protocol
    from mjx_toolgym.expert import make_expert
    from mjx_toolgym.tasks import make_task_config

    overrides = _task_overrides(grid)
    errors = grid.points()
    episodes = protocol.eval_episodes(tool, len(errors), **overrides)
    for episode, error in zip(episodes, errors, strict=True):
        episode["grasp"] = error.astype(np.float64)
    config = make_task_config(**overrides)
    expert = make_expert(tool_spec(tool), config, tooltip_offset(load_model(tool)))
    out = protocol.run_classic(tool, expert, episodes, **overrides)
    shape = (grid.pos_points, grid.pos_points, grid.yaw_points)
    return out["success"].reshape(shape)


def interpolate(success_map: np.ndarray, grid: AimGrid, errors: np.ndarray) -> np.ndarray:
    """The map's value at aim errors (..., 3), trilinear inside the grid, 0 outside it."""
    values = np.zeros(errors.shape[:-1])
    inside = np.ones(errors.shape[:-1], bool)
    lows, weights = [], []
    for axis, (points, half) in enumerate(
        ((grid.pos_points, grid.pos_half_width),) * 2 + ((grid.yaw_points, grid.yaw_half_width),)
    ):
        scaled = (errors[..., axis] + half) / (2 * half) * (points - 1)
        inside &= (scaled >= 0) & (scaled <= points - 1)
        low = np.clip(np.floor(scaled).astype(int), 0, points - 2)
        lows.append(low)
        weights.append(np.clip(scaled - low, 0.0, 1.0))
    for corner in np.ndindex(2, 2, 2):
        weight = np.ones_like(values)
        for axis, bit in enumerate(corner):
            weight = weight * (weights[axis] if bit else 1.0 - weights[axis])
        index = tuple(low + bit for low, bit in zip(lows, corner, strict=True))
        values += weight * success_map[index]
    return np.where(inside, values, 0.0)


def grasp_posterior(
    episode: dict[str, np.ndarray], spec: ToolSpec, samples: int, rng: np.random.Generator
) -> np.ndarray:
    """Offsets from the grasp's prior that the instance's observation leaves open.

    With the anchor, the observed tooltip in the end-effector frame, less the nominal offset,
    is q = g_xy + R(g_yaw) n_xy and its yaw is g_yaw + n_yaw (`obs.build_observation`): an
    offset g' is open when the noise it implies, R(-g'_yaw)(q - g'_xy) and the yaw's rest,
    lies in the tool's noise box. The true offset always does.

    Returns:
      The open offsets among `samples` uniform draws from the grasp's box, rows (dx, dy,
      dyaw), with the true offset appended.
    """
    grasp, noise = episode["grasp"], episode["noise"]
    q = grasp[:2] + obs_lib.rotate_z(np, grasp[2], np.array([noise[0], noise[1], 0.0]))[:2]
    observed_yaw = grasp[2] + noise[2]
    r, ry = MOVING_GRASP["grasp_pos_range"], MOVING_GRASP["grasp_yaw_range"]
    draws = rng.uniform([-r, -r, -ry], [r, r, ry], size=(samples, 3))
    rel = np.concatenate([q - draws[:, :2], np.zeros((samples, 1))], axis=-1)
    implied = obs_lib.rotate_z(np, -draws[:, 2], rel)
    x_min, y_min, x_max, y_max = spec.noise_box
    open_ = (
        (implied[:, 0] >= x_min)
        & (implied[:, 0] <= x_max)
        & (implied[:, 1] >= y_min)
        & (implied[:, 1] <= y_max)
        & (np.abs(observed_yaw - draws[:, 2]) <= spec.yaw_noise)
    )
    return np.concatenate([draws[open_], grasp[None, :]], axis=0)


def instance_bounds(
    tool: str,
    success_map: np.ndarray,
    grid: AimGrid,
    instances: int,
    samples: int = 2000,
    aims: int = 256,
    seed: int = 0,
) -> np.ndarray:
    """Per protocol instance, the share of its open offsets that the best single aim engages.

    Args:
      tool: one of `TOOLS`.
      success_map, grid: from `aim_success_map`.
      instances: the protocol's first N moving-grasp instances.
      samples: prior draws per instance (`grasp_posterior`).
      aims: candidate aims per instance, drawn from its open offsets.
      seed: the draws' generator.
    """
    from mjx_toolgym.evaluation import protocol

    spec = tool_spec(tool)
    rng = np.random.default_rng(seed)
    bounds = np.zeros(instances)
    for i, episode in enumerate(protocol.eval_episodes(tool, instances, **MOVING_GRASP)):
        open_offsets = grasp_posterior(episode, spec, samples, rng)
        picks = rng.choice(len(open_offsets), size=min(aims, len(open_offsets)), replace=False)
        candidates = np.concatenate([open_offsets[picks], open_offsets.mean(0, keepdims=True)])
        errors = open_offsets[None, :, :] - candidates[:, None, :]
        bounds[i] = interpolate(success_map, grid, errors).mean(axis=1).max()
    return bounds


def measure(tool: str, grid: AimGrid, instances: int, seed: int = 0) -> dict[str, Any]:
    """The map and the bound of one tool, as a JSON-ready record."""
    start = time.perf_counter()
    success_map = aim_success_map(tool, grid)
    bounds = instance_bounds(tool, success_map, grid, instances, seed=seed)
    pos, _, yaw = grid.axes()
    centre = success_map[:, :, grid.yaw_points // 2]
    return {
        "tool": tool,
        "bound": float(bounds.mean()),
        "instances": instances,
        "instance_bounds": bounds.tolist(),
        "map_success": float(success_map.mean()),
        "map_edge_max": float(
            max(centre[0].max(), centre[-1].max(), centre[:, 0].max(), centre[:, -1].max())
        ),
        "grid": dataclasses.asdict(grid),
        "pos_axis_m": pos.tolist(),
        "yaw_axis_rad": yaw.tolist(),
        "success_map": success_map.tolist(),
        "wall_s": time.perf_counter() - start,
    }


def write_report(out: Path, records: Sequence[dict[str, Any]], command: str) -> str:
    """Writes `aim_bound.json` and `aim_bound.md` into `out`; returns the markdown table."""
    from mjx_toolgym._cli import atomic_write

    lines = [
        "| tool | best single aim (no-feedback bound) % | instances | map points that succeed % |",
        "|---|---:|---:|---:|",
    ]
    for r in records:
        lines.append(
            f"| {r['tool']} | {100 * r['bound']:.1f} | {r['instances']} | "
            f"{100 * r['map_success']:.1f} |"
        )
    table = "\n".join(lines)
    atomic_write(out / "aim_bound.md", f"# No-feedback bound\n\n`{command}`\n\n{table}\n")
    atomic_write(out / "aim_bound.json", json.dumps({"command": command, "tools": records}))
    return table


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point; returns the exit code."""
    import shlex

    from mjx_toolgym._cli import UsageError, check_out_dir, one_line_parser, print_error

    argv = sys.argv[1:] if argv is None else list(argv)
    parser = one_line_parser(f"; see {PROG} --help", prog=PROG, description=__doc__.split("\n")[0])
    parser.add_argument("--tool", default="all", help="a tool, or all (default)")
    parser.add_argument("--instances", type=int, default=100, help="protocol instances per tool")
    parser.add_argument("--pos-points", type=int, default=AimGrid.pos_points)
    parser.add_argument("--yaw-points", type=int, default=AimGrid.yaw_points)
    parser.add_argument("--out", required=True, help="folder for aim_bound.{json,md}")
    try:
        args = parser.parse_args(argv)
        if args.tool != "all" and args.tool not in TOOLS:
            raise UsageError(f"--tool={args.tool!r}: choose one of: all, {', '.join(TOOLS)}")
        for flag, value in (("--pos-points", args.pos_points), ("--yaw-points", args.yaw_points)):
            if value < 3 or value % 2 == 0:
                raise UsageError(f"{flag}={value}: give an odd number, at least 3")
        if args.instances < 1:
            raise UsageError(f"--instances={args.instances}: give a positive count")
        out = check_out_dir("--out", args.out)
    except UsageError as err:
        print_error(PROG, err)
        return 2
    grid = AimGrid(pos_points=args.pos_points, yaw_points=args.yaw_points)
    tools = TOOLS if args.tool == "all" else (args.tool,)
    records = []
    for tool in tools:
        records.append(measure(tool, grid, args.instances))
        print(f"{tool}: best single aim {100 * records[-1]['bound']:.1f}%", flush=True)
    out.mkdir(parents=True, exist_ok=True)
    table = write_report(out, records, " ".join([PROG, *map(shlex.quote, argv)]))
    print(f"\n{table}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
