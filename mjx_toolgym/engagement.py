"""Engagement and penetration as the physics sees them, written once for MJX and classic MuJoCo.

The paper's success (`obs.is_success`) is a pose criterion: the true tooltip within a
distance and a yaw of the target. Engagement asks what the geometry asks: is the head where
the tool holds it? It is judged from the true tool and screw poses, against numbers read
from the compiled model (`engagement_geometry`; docs/TASKS.md lists them per tool):

- depth: the tool's working surfaces (blade, socket walls, jaws) overlap the head's engaged
  feature (the slot, the hex's flats) along z by at least half the shorter of the two;
- lateral: the inner shape (the blade in the slot, the head in the socket or between the
  jaws), at its offset and yaw, inside every wall of the fit: its extent toward each wall
  within the wall's distance (the clearance, 0.5 mm toward a flat of the socket, more toward
  a corner; less as the shape turns);
- yaw: the yaw error (modulo the head's symmetry) within the fit limit, the largest yaw at
  which the tool still fits: the blade's corners inside the slot, the head's corners inside
  the socket or the jaws' mouth (for the pipe wrench the mouth is narrower than the pocket);
- along: the blade centre anywhere on the slot's length; the head's flats wholly between
  the jaws (not past their tips).

A soft contact lets a pressed tool sit a little way into a wall, so the walls and the fit
limit are widened by the step's deepest tool-into-head penetration, at most the tool's
`max_penetration`; without contact data (a hand-built pose) they are the rigid geometry's.
The envs pass the contacts MuJoCo found at the start of the control step's last physics
step: a tool that moved into a wall within that physics step shows the penetration a step
later, and until then is judged on the rigid walls.
Every function takes `xp` (`numpy` or `jax.numpy`), as `mjx_toolgym.obs` does.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from mjx_toolgym import obs as obs_lib
from mjx_toolgym.tasks import ToolSpec


@dataclasses.dataclass(frozen=True)
class EngagementGeometry:
    """What engagement needs of one tool and its screw, metres and radians, from the MJCF.

    Attributes:
      kind: "slot" (a blade in a slot), "socket" (a hex hole over the head) or "jaws"
        (open jaws slid around the head from the side).
      period: the head's yaw symmetry.
      tool_span: (low, high) of the tool's working surfaces along z in the tool frame.
      head_span: (low, high) of the head's engaged feature along z in the screw frame.
      min_depth: the least overlap of the two spans that counts: half the shorter span.
      walls: (angle, distance) of each wall of the fit: its inward face's normal, pointing
        out of the fit, and the face's distance from the frame's origin along it. The frame
        is the screw's for the slot (the blade is the inner shape) and the tool's otherwise
        (the head is).
      along: (low, high) of the offset along the free axis: along the slot, or the head's
        centre along the jaws (tool x); (-inf, inf) for the socket.
      fit: the yaw fit's numbers: for the slot (blade half width, blade half thickness,
        slot half width); for a hex (head corner radius, half width of the hole or mouth).
      max_penetration: the cap on the widening by penetration (`ToolSpec.max_penetration`).
    """

    kind: str
    period: float
    tool_span: tuple[float, float]
    head_span: tuple[float, float]
    min_depth: float
    walls: tuple[tuple[float, float], ...]
    along: tuple[float, float]
    fit: tuple[float, ...]
    max_penetration: float


def yaw_fit_limit(xp: Any, geometry: EngagementGeometry, widening: Any = 0.0) -> Any:
    """The largest yaw error at which the tool still fits, with the hole `widening` wider.

    Slot: the blade's corners, w sin a + t cos a, reach the slot's half width s. Hex: the
    head's corner, R cos(30 deg - a), reaches the hole's (or the mouth's) half width g.
    """
    if geometry.kind == "slot":
        w, t, s = geometry.fit
        reach = xp.minimum((s + widening) / math.hypot(w, t), 1.0)
        return xp.arcsin(reach) - math.atan2(t, w)
    corner, half_width = geometry.fit
    reach = xp.minimum((half_width + widening) / corner, 1.0)
    return math.pi / 6 - xp.arccos(reach)


def penetration(xp: Any, dist: Any) -> Any:
    """The deepest tool-into-head penetration (>= 0, metres) of contacts with distances `dist`.

    Only tool and screw geoms collide (docs/TASKS.md), so every contact is a tool-screw one;
    MJX keeps a slot per candidate pair, whose distance is positive while apart.
    """
    return 0.0 - xp.min(dist, axis=-1, initial=0.0)  # 0.0, not -0.0, when apart


def _support(xp: Any, geometry: EngagementGeometry, angle: float, turn: Any) -> Any:
    """How far the inner shape, turned by `turn`, reaches from its centre toward `angle`.

    The blade is a w x t rectangle; the head a regular hexagon of corner radius R with a
    corner on its x axis, whose reach is R cos of the angle to the nearest corner.
    """
    rel = angle - turn
    if geometry.kind == "slot":
        w, t, _ = geometry.fit
        return w * xp.abs(xp.cos(rel)) + t * xp.abs(xp.sin(rel))
    return geometry.fit[0] * xp.cos(obs_lib.wrap_angle(xp, rel, math.pi / 3))


def inside_walls(
    xp: Any, geometry: EngagementGeometry, offset: Any, turn: Any, widening: Any = 0.0
) -> Any:
    """True where the inner shape at `offset` (..., 2), turned by `turn`, clears every wall.

    `offset` and `turn` are in the walls' frame (`EngagementGeometry.walls`); the walls stand
    `widening` further out.
    """
    inside = xp.ones_like(turn, dtype=bool)
    for angle, distance in geometry.walls:
        toward = offset[..., 0] * math.cos(angle) + offset[..., 1] * math.sin(angle)
        reach = toward + _support(xp, geometry, angle, turn)
        inside = inside & (reach <= distance + widening)
    return inside


def lateral_range(geometry: EngagementGeometry) -> tuple[float, float]:
    """(low, high) of the offset across the fit (y of the walls' frame) that clears the walls,
    the shape aligned and on the axis otherwise: the clearance either way."""
    low, high = -math.inf, math.inf
    for angle, distance in geometry.walls:
        sin = math.sin(angle)
        if abs(sin) < 1e-12:
            continue
        bound = (distance - float(_support(np, geometry, angle, 0.0))) / sin
        low, high = (max(low, bound), high) if sin < 0 else (low, min(high, bound))
    return low, high


def is_engaged(
    xp: Any,
    tip_pos: Any,
    tip_yaw: Any,
    screw_pos: Any,
    screw_yaw: Any,
    geometry: EngagementGeometry,
    depth_in: Any = 0.0,
) -> Any:
    """True where the tool at (tip_pos, tip_yaw) holds the screw at (screw_pos, screw_yaw).

    Args:
      xp: numpy or jax.numpy.
      tip_pos, tip_yaw: the true tooltip (the tool frame's origin) (..., 3), (...).
      screw_pos, screw_yaw: the screw frame (..., 3), (...).
      geometry: the tool's `EngagementGeometry`.
      depth_in: the step's deepest tool-into-head penetration (`penetration`), which
        widens the clearance and the fit limit up to `geometry.max_penetration`.
    """
    widening = xp.minimum(depth_in, geometry.max_penetration)
    head_in_tool = obs_lib.rotate_z(xp, -tip_yaw, screw_pos - tip_pos)
    tip_in_screw = obs_lib.rotate_z(xp, -screw_yaw, tip_pos - screw_pos)
    dz = head_in_tool[..., 2]
    overlap = xp.minimum(geometry.tool_span[1], geometry.head_span[1] + dz) - xp.maximum(
        geometry.tool_span[0], geometry.head_span[0] + dz
    )
    if geometry.kind == "slot":
        offset, turn = tip_in_screw, tip_yaw - screw_yaw
    else:
        offset, turn = head_in_tool, screw_yaw - tip_yaw
    along = offset[..., 0] if geometry.kind != "socket" else xp.zeros_like(turn)
    yaw = obs_lib.yaw_error(xp, tip_yaw, screw_yaw, geometry.period)
    return (
        (overlap >= geometry.min_depth)
        & inside_walls(xp, geometry, offset, turn, widening)
        & (along >= geometry.along[0])
        & (along <= geometry.along[1])
        & (yaw <= yaw_fit_limit(xp, geometry, widening))
    )


def engagement(
    xp: Any,
    qpos: Any,
    tooltip_offset: Any,
    screw_pos: Any,
    screw_yaw: Any,
    geometry: EngagementGeometry,
    dist: Any,
    grasp: Any = None,
) -> tuple[Any, Any]:
    """(engaged, penetration in metres) of the state with joints `qpos` and contacts `dist`.

    Args:
      xp: numpy or jax.numpy.
      qpos: the end-effector joints (..., 4); the true tooltip follows (`obs.tooltip_pose`).
      tooltip_offset: the tool's nominal tooltip in the end-effector frame (3,).
      screw_pos, screw_yaw: the screw frame.
      geometry: the tool's `EngagementGeometry`.
      dist: the distances of the state's contacts (..., ncon); None when unknown, which
        counts as no penetration for the fit and reports a NaN penetration.
      grasp: the moving grasp's (dx, dy, dyaw), None for the fixed grasp.
    """
    tip_pos, tip_yaw = obs_lib.tooltip_pose(xp, qpos, tooltip_offset, grasp)
    if dist is None:
        depth = xp.zeros_like(tip_yaw)
        engaged = is_engaged(xp, tip_pos, tip_yaw, screw_pos, screw_yaw, geometry)
        return engaged, depth + xp.nan
    depth = penetration(xp, dist)
    engaged = is_engaged(xp, tip_pos, tip_yaw, screw_pos, screw_yaw, geometry, depth)
    return engaged, depth


# --------------------------------------------------------------------- from the model


def _rotation(quat: np.ndarray) -> np.ndarray:
    import mujoco

    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, np.float64))
    return mat.reshape(3, 3)


def _box_bounds(model, geom: int) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) corners of box `geom`'s axis-aligned bounds in its body's frame."""
    extent = np.abs(_rotation(model.geom_quat[geom])) @ model.geom_size[geom]
    return model.geom_pos[geom] - extent, model.geom_pos[geom] + extent


def _mesh_vertices(model, geom: int) -> np.ndarray:
    """Mesh `geom`'s vertices in its body's frame (MuJoCo stores them re-centred)."""
    mesh = model.geom_dataid[geom]
    start = model.mesh_vertadr[mesh]
    verts = model.mesh_vert[start : start + model.mesh_vertnum[mesh]]
    return verts @ _rotation(model.geom_quat[geom]).T + model.geom_pos[geom]


def _colliding_geoms(model, body: str, field: str) -> list[int]:
    """The geoms of `body` that collide (`field` is geom_contype or geom_conaffinity)."""
    body_id = model.body(body).id
    flags = getattr(model, field)
    return [g for g in range(model.ngeom) if model.geom_bodyid[g] == body_id and flags[g]]


def _hex_head(model) -> dict[str, float]:
    """The hex head's corner radius, its span along z and the half length of a flat."""
    (head,) = _colliding_geoms(model, "screw", "geom_conaffinity")
    verts = _mesh_vertices(model, head)
    apothem = float(np.max(verts[:, 1]))  # the flats face +-y in the screw frame
    on_flat = verts[verts[:, 1] > apothem - 1e-9]
    return {
        "corner": float(np.max(np.hypot(verts[:, 0], verts[:, 1]))),
        "span": (float(np.min(verts[:, 2])), float(np.max(verts[:, 2]))),
        "flat_half": float(np.max(np.abs(on_flat[:, 0]))),
    }


def _half_span(low: float, high: float, other: tuple[float, float]) -> float:
    return 0.5 * min(high - low, other[1] - other[0])


def _slot_geometry(model, spec: ToolSpec) -> EngagementGeometry:
    (blade,) = _colliding_geoms(model, "tool", "geom_contype")
    low, high = _box_bounds(model, blade)
    screw = _colliding_geoms(model, "screw", "geom_conaffinity")
    pieces = [_mesh_vertices(model, g) for g in screw]
    # The base spans the slot's width; the two halves beside the slot do not cross y = 0.
    base = [v for v in pieces if v[:, 1].min() < 0.0 < v[:, 1].max()]
    halves = [v for v in pieces if not (v[:, 1].min() < 0.0 < v[:, 1].max())]
    everything = np.concatenate(pieces)
    head_span = (float(max(v[:, 2].max() for v in base)), float(everything[:, 2].max()))
    walls = tuple(
        (math.copysign(math.pi / 2, v[:, 1].mean()), float(np.abs(v[:, 1]).min())) for v in halves
    )
    slot_half = min(distance for _, distance in walls)
    radius = float(np.max(np.hypot(everything[:, 0], everything[:, 1])))
    blade_w, blade_t = float(high[0]), float(high[1])
    tool_span = (float(low[2]), float(high[2]))
    return EngagementGeometry(
        kind="slot",
        period=spec.symmetry_period,
        tool_span=tool_span,
        head_span=head_span,
        min_depth=_half_span(*tool_span, head_span),
        walls=walls,
        along=(-radius, radius),
        fit=(blade_w, blade_t, slot_half),
        max_penetration=spec.max_penetration,
    )


def _socket_geometry(model, spec: ToolSpec) -> EngagementGeometry:
    head = _hex_head(model)
    walls, ceiling = [], math.inf
    for g in _colliding_geoms(model, "tool", "geom_contype"):
        low, high = _box_bounds(model, g)
        centre = model.geom_pos[g][:2]
        radius = float(np.hypot(*centre))
        if radius < 1e-9:  # the cap closes the hole from above
            ceiling = min(ceiling, float(low[2]))
            continue
        inward = np.abs(_rotation(model.geom_quat[g]).T @ np.append(centre / radius, 0.0))
        face = radius - float(inward @ model.geom_size[g])
        walls.append((math.atan2(centre[1], centre[0]), face, float(low[2])))
    half_width = min(w[1] for w in walls)
    tool_span = (min(w[2] for w in walls), ceiling)
    return EngagementGeometry(
        kind="socket",
        period=spec.symmetry_period,
        tool_span=tool_span,
        head_span=head["span"],
        min_depth=_half_span(*tool_span, head["span"]),
        walls=tuple((angle, face) for angle, face, _ in walls),
        along=(-math.inf, math.inf),
        fit=(head["corner"], half_width),
        max_penetration=spec.max_penetration,
    )


def _jaws_geometry(model, spec: ToolSpec) -> EngagementGeometry:
    head = _hex_head(model)
    below, above = [], []
    for g in _colliding_geoms(model, "tool", "geom_contype"):
        low, high = _box_bounds(model, g)
        if high[1] < 0.0:
            below.append((low, high))
        elif low[1] > 0.0:
            above.append((low, high))
        # What crosses y = 0 is the throat, which stops the head: past it is penetration.
    jaws = below + above
    lower = max(float(high[1]) for _, high in below)
    # The far face of the pocket, and the mouth's narrowest point (a pipe wrench's hook lip).
    pocket, mouth = (f(float(low[1]) for low, _ in above) for f in (max, min))
    tool_span = (min(float(low[2]) for low, _ in jaws), max(float(high[2]) for _, high in jaws))
    tips = max(float(high[0]) for _, high in jaws)
    return EngagementGeometry(
        kind="jaws",
        period=spec.symmetry_period,
        tool_span=tool_span,
        head_span=head["span"],
        min_depth=_half_span(*tool_span, head["span"]),
        walls=((-math.pi / 2, -lower), (math.pi / 2, pocket)),
        along=(-math.inf, tips - head["flat_half"]),
        fit=(head["corner"], 0.5 * (mouth - lower)),
        max_penetration=spec.max_penetration,
    )


def engagement_geometry(model, spec: ToolSpec) -> EngagementGeometry:
    """Reads a tool's `EngagementGeometry` from its compiled `mujoco.MjModel`.

    The tool's colliding geoms (body "tool") are boxes, the screw's (body "screw") convex
    meshes: the slot's three pieces, or the hex head (corners on the screw's x axis).
    """
    if spec.screw == "slot":
        return _slot_geometry(model, spec)
    if spec.approach == "top":
        return _socket_geometry(model, spec)
    return _jaws_geometry(model, spec)
