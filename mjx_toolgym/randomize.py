"""Physics randomisation (past the paper): the ranges, one env's draw, and the draw applied.

`Randomization` holds the ranges; a task gets it as `TaskConfig.randomize` (a preset name of
`PRESETS`, a mapping of fields, or an instance; `resolve` checks it). At every reset each env
draws its own parameters (`sample`: from its JAX key in MJX, from its generator in classic
MuJoCo) into flat entries of the episode dict, so one draw runs in both physics:

- `friction`, `head_scale`, `servo_gain`, `force_limit`, `tool_mass`: scales of the
  tool-screw contact's friction, the screw head's width (x and y about its axis, so the
  clearance), the servos' kp, their force limits and the tool's mass and inertia;
- `action_delay`: 0 to `MAX_ACTION_DELAY` control steps; the env applies the action of that
  many steps ago (zeros, which hold the pose, before the episode has had as many).

The observation noise on the end-effector's and the screw's pose is drawn anew at every
observation. `physics_fields` and `delayed_action` are written over `xp` (numpy or
jax.numpy) and shared by both envs; the head is rebuilt per engine (`apply_mjx`,
`ClassicRandomizer`), as each keeps its meshes its own way. This module imports neither jax
nor mujoco at import time: `tasks` validates the option with it.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Mapping
from typing import Any

import numpy as np

MAX_ACTION_DELAY = 2
SCALE_FIELDS = ("friction", "head_scale", "servo_gain", "force_limit", "tool_mass")
DRAW_FIELDS = (*SCALE_FIELDS, "action_delay")
"""The entries one env's draw adds to its episode dict, in the order of their uniforms."""
NUM_UNIFORMS = len(DRAW_FIELDS)
NOISE_FIELDS = ("ee_pos_noise", "ee_yaw_noise", "screw_pos_noise", "screw_yaw_noise")
NUM_NOISE_UNIFORMS = 8
"""Uniforms of one observation's pose noise: end-effector (x, y, z, yaw), screw (same)."""
NOISE_KEY_FOLD = 181
"""`fold_in` index of the observation noise's key under an env's reset key: `split` uses the
blocks 0 and 1 of a key (2 and 3 without threefry's partitionable mode), so any other index
gives a stream of its own."""

LIMITS = {
    "friction": (0.1, 3.0),
    "head_scale": (0.9, 1.03),
    "servo_gain": (0.5, 2.0),
    "force_limit": (0.5, 2.0),
    "tool_mass": (0.5, 2.0),
    "action_delay": (0, MAX_ACTION_DELAY),
    "ee_pos_noise": (0.0, 0.01),
    "ee_yaw_noise": (0.0, math.radians(10.0)),
    "screw_pos_noise": (0.0, 0.01),
    "screw_yaw_noise": (0.0, math.radians(10.0)),
}
"""What each field allows; docs/TASKS.md gives the reasons. `head_scale` <= 1.03 keeps the
hex head (16 mm across flats) 0.26 mm a side inside the 17 mm jaws and socket; >= 0.9 keeps
the slot (2.5 mm) 0.375 mm a side wider than the 1.5 mm blade."""


@dataclasses.dataclass(frozen=True)
class Randomization:
    """The ranges of the physics randomisation; the defaults change nothing.

    Attributes:
      friction: (low, high) of the scale of every tool and screw geom's friction (so of
        their contact's, the larger of the two).
      head_scale: (low, high) of the screw head's width scale (x and y, about its axis;
        the height stays): the hex's 16 mm across flats, the slot's 10 mm head and 2.5 mm
        slot.
      servo_gain: (low, high) of the scale of the four servos' kp.
      force_limit: (low, high) of the scale of the four servos' force limits.
      tool_mass: (low, high) of the scale of the tool body's mass and inertia.
      action_delay: (low, high) control steps, integers in [0, MAX_ACTION_DELAY], drawn
        uniformly per episode.
      ee_pos_noise: half-width of the uniform noise on the observed end-effector position,
        per axis and observation, metres.
      ee_yaw_noise: the same for its yaw, radians.
      screw_pos_noise: half-width of the noise on the observed screw position, metres.
      screw_yaw_noise: the same for its yaw, radians.
    """

    friction: tuple[float, float] = (1.0, 1.0)
    head_scale: tuple[float, float] = (1.0, 1.0)
    servo_gain: tuple[float, float] = (1.0, 1.0)
    force_limit: tuple[float, float] = (1.0, 1.0)
    tool_mass: tuple[float, float] = (1.0, 1.0)
    action_delay: tuple[int, int] = (0, 0)
    ee_pos_noise: float = 0.0
    ee_yaw_noise: float = 0.0
    screw_pos_noise: float = 0.0
    screw_yaw_noise: float = 0.0

    def applies(self, name: str) -> bool:
        """Whether field `name` changes anything (its range is not the neutral value)."""
        return getattr(self, name) != getattr(_NONE, name)

    @property
    def enabled(self) -> bool:
        """Whether any field changes anything."""
        return any(self.applies(f.name) for f in dataclasses.fields(self))

    @property
    def noisy(self) -> bool:
        """Whether the observed poses get noise."""
        return any(self.applies(name) for name in NOISE_FIELDS)


_NONE = Randomization()

PRESETS = {
    "none": _NONE,
    "default": Randomization(
        friction=(0.7, 1.3),
        head_scale=(0.98, 1.02),
        servo_gain=(0.8, 1.2),
        force_limit=(0.8, 1.2),
        tool_mass=(0.8, 1.2),
        action_delay=(0, 2),
        ee_pos_noise=0.0002,
        ee_yaw_noise=math.radians(0.1),
        screw_pos_noise=0.0005,
        screw_yaw_noise=math.radians(1.0),
    ),
}
"""The named sets: "none" (the default: nothing varies) and "default" (docs/TASKS.md; what
`--randomize` turns on)."""


def resolve(value: Any) -> Randomization:
    """The checked `Randomization` of a task's `randomize` option.

    Args:
      value: a preset name (`PRESETS`), a mapping of `Randomization` fields (the others
        stay neutral; lists are taken as pairs), or a `Randomization`.

    Raises:
      ValueError: an unknown preset or field, or a value out of its `LIMITS`; the message
        names the field, the value and what is allowed.
    """
    if isinstance(value, str):
        if value not in PRESETS:
            raise ValueError(
                f"randomize={value!r} is not a preset; choose one of: {', '.join(PRESETS)}, or "
                "give a mapping of ranges such as {'friction': (0.7, 1.3)}"
            )
        return PRESETS[value]
    if isinstance(value, Mapping):
        names = [f.name for f in dataclasses.fields(Randomization)]
        unknown = sorted(set(value) - set(names))
        if unknown:
            raise ValueError(
                f"randomize: unknown field {unknown[0]!r}; valid fields: {', '.join(names)}"
            )
        value = Randomization(
            **{k: tuple(v) if isinstance(v, list) else v for k, v in value.items()}
        )
    if not isinstance(value, Randomization):
        raise ValueError(
            f"randomize={value!r} must be a preset name ({', '.join(PRESETS)}), a mapping of "
            "ranges or a Randomization"
        )
    for name in (*DRAW_FIELDS, *NOISE_FIELDS):
        _check_field(name, getattr(value, name))
    return value


def _check_field(name: str, value: Any) -> None:
    low, high = LIMITS[name]
    if name in NOISE_FIELDS:
        ok = _is_number(value) and low <= value <= high
        if not ok:
            raise ValueError(
                f"randomize.{name}={value!r} is out of range: it must be a half-width in "
                f"[{low}, {high:.4g}]"
            )
        return
    kind = "integers" if name == "action_delay" else "numbers"
    pair = isinstance(value, tuple) and len(value) == 2
    typed = pair and all(_is_integer(v) if name == "action_delay" else _is_number(v) for v in value)
    if not (typed and low <= value[0] <= value[1] <= high):
        raise ValueError(
            f"randomize.{name}={value!r} is out of range: it must be a (low, high) pair of "
            f"{kind} with {low} <= low <= high <= {high}"
        )


def _is_number(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


def _is_integer(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def draw_from_uniforms(xp: Any, u: Any, ranges: Randomization) -> dict[str, Any]:
    """Maps `NUM_UNIFORMS` uniforms in [0, 1) to one env's draw (`DRAW_FIELDS`, floats)."""
    draw = {}
    for i, name in enumerate(SCALE_FIELDS):
        low, high = getattr(ranges, name)
        draw[name] = low + (high - low) * u[i]
    low, high = ranges.action_delay
    steps = xp.floor(low + (high - low + 1) * u[len(SCALE_FIELDS)])
    draw["action_delay"] = xp.minimum(steps, high)
    return draw


def sample(source: Any, ranges: Randomization) -> dict[str, Any]:
    """Draws one env's parameters from `source`: a `np.random.Generator` or a JAX key.

    Returns:
      `DRAW_FIELDS` as numpy float64 (from a generator) or jax float32 scalars (from a key).
    """
    if isinstance(source, np.random.Generator):
        return draw_from_uniforms(np, source.random(NUM_UNIFORMS), ranges)
    import jax
    import jax.numpy as jnp

    return draw_from_uniforms(jnp, jax.random.uniform(source, (NUM_UNIFORMS,)), ranges)


def neutral_draw() -> dict[str, float]:
    """The draw that changes nothing."""
    return {name: 1.0 for name in SCALE_FIELDS} | {"action_delay": 0.0}


def draw_of(episode: Mapping[str, Any]) -> dict[str, Any]:
    """The draw an episode dict carries; the neutral value for an entry it lacks."""
    return {name: episode.get(name, value) for name, value in neutral_draw().items()}


def pose_noise(xp: Any, u: Any, ranges: Randomization) -> Any:
    """Maps `NUM_NOISE_UNIFORMS` uniforms to one observation's pose noise (8,).

    The order is `obs.build_observation`'s `pose_noise`: end-effector (dx, dy, dz, dyaw),
    then the screw's.
    """
    p, y = ranges.ee_pos_noise, ranges.ee_yaw_noise
    sp, sy = ranges.screw_pos_noise, ranges.screw_yaw_noise
    half = xp.asarray([p, p, p, y, sp, sp, sp, sy], dtype=u.dtype)
    return half * (2.0 * u - 1.0)


def delayed_action(xp: Any, action: Any, queue: Any, delay: Any) -> tuple[Any, Any]:
    """The action to apply now, `delay` steps old, and the queue after this step.

    Args:
      xp: numpy or jax.numpy.
      action: the action given now (4,).
      queue: the last actions given, newest first (D, 4), D >= the largest delay.
      delay: control steps (a float or int scalar, 0 to D).
    """
    history = xp.concatenate([action[None], queue], axis=0)
    index = delay.astype(xp.int32) if hasattr(delay, "astype") else int(delay)
    return history[index], history[:-1]


def mjx_state(
    draw: Mapping[str, Any], key: Any, ranges: Randomization, action_size: int
) -> dict[str, Any]:
    """One MJX env's randomisation state at a reset, kept in `info["randomize"]`.

    Args:
      draw: the episode's draw (`draw_of`).
      key: the env's reset key; the observation noise's stream is folded from it.
      ranges: the task's ranges.
      action_size: the length of an action.

    Returns:
      The draw (float32 scalars); with a delay, `actions`, the last actions given, newest
      first (zeros, which hold the pose); with observation noise, its `key` and the
      `pose_noise` of the observation being made.
    """
    import jax
    import jax.numpy as jnp

    state = {name: jnp.asarray(draw[name], jnp.float32) for name in DRAW_FIELDS}
    if ranges.applies("action_delay"):
        state["actions"] = jnp.zeros((ranges.action_delay[1], action_size), jnp.float32)
    if ranges.noisy:
        state["key"] = jax.random.fold_in(key, NOISE_KEY_FOLD)
        state = _next_pose_noise(state, ranges)
    return state


def _next_pose_noise(state: dict[str, Any], ranges: Randomization) -> dict[str, Any]:
    import jax
    import jax.numpy as jnp

    noise_key, key = jax.random.split(state["key"])
    u = jax.random.uniform(noise_key, (NUM_NOISE_UNIFORMS,))
    return {**state, "key": key, "pose_noise": pose_noise(jnp, u, ranges)}


def mjx_advance(
    state: dict[str, Any], action: Any, ranges: Randomization
) -> tuple[Any, dict[str, Any]]:
    """(the action to apply, the state after this step) of one MJX env's step.

    The delay's queue takes `action`; the next observation's pose noise is drawn.
    """
    import jax.numpy as jnp

    if ranges.applies("action_delay"):
        action, queue = delayed_action(jnp, action, state["actions"], state["action_delay"])
        state = {**state, "actions": queue}
    if ranges.noisy:
        state = _next_pose_noise(state, ranges)
    return action, state


@dataclasses.dataclass(frozen=True, eq=False)
class Targets:
    """Where a task's model takes the draw (ids resolved once, from its `MjModel`).

    Attributes:
      contact_geoms: (ngeom,) bool: the geoms that collide (the tool's and the screw's).
      tool_body: (nbody,) bool: the tool body.
      head_geoms: (ngeom,) bool: the screw's collision meshes.
      head_meshes: their mesh ids, in the order of `head_planes`.
      head_planes: per head mesh, the projection on the screw's x-y plane in the mesh's
        frame (3, 3): the head scaled by s is the mesh under I + (s - 1) P.
    """

    contact_geoms: np.ndarray
    tool_body: np.ndarray
    head_geoms: np.ndarray
    head_meshes: tuple[int, ...]
    head_planes: np.ndarray


def targets(model: Any) -> Targets:
    """The `Targets` of a task's `mujoco.MjModel`."""
    import mujoco

    tool = model.body("tool").id
    screw = model.body("screw").id
    colliding = (model.geom_contype != 0) | (model.geom_conaffinity != 0)
    head = (
        (model.geom_bodyid == screw) & colliding & (model.geom_type == mujoco.mjtGeom.mjGEOM_MESH)
    )
    planes = []
    for geom in np.flatnonzero(head):
        rotation = np.zeros(9)
        mujoco.mju_quat2Mat(rotation, model.geom_quat[geom])
        rotation = rotation.reshape(3, 3)  # mesh frame -> screw frame
        planes.append(rotation.T @ np.diag([1.0, 1.0, 0.0]) @ rotation)
    return Targets(
        contact_geoms=colliding,
        tool_body=np.arange(model.nbody) == tool,
        head_geoms=head,
        head_meshes=tuple(int(model.geom_dataid[g]) for g in np.flatnonzero(head)),
        head_planes=np.asarray(planes).reshape(-1, 3, 3),
    )


PHYSICS_FIELDS = {
    "friction": ("geom_friction",),
    "servo_gain": ("actuator_gainprm", "actuator_biasprm"),
    "force_limit": ("actuator_forcerange",),
    "tool_mass": ("body_mass", "body_inertia"),
}
"""The model fields each scale other than the head's changes."""


def varied_fields(ranges: Randomization) -> list[str]:
    """The `PHYSICS_FIELDS` model fields that `ranges` change."""
    return [n for key, group in PHYSICS_FIELDS.items() if ranges.applies(key) for n in group]


def physics_fields(
    xp: Any,
    fields: Mapping[str, Any],
    draw: Mapping[str, Any],
    where: Targets,
    ranges: Randomization,
) -> dict[str, Any]:
    """The model fields of `PHYSICS_FIELDS` under `draw`, for the fields that `ranges` vary.

    Args:
      xp: numpy or jax.numpy.
      fields: the nominal arrays, by model field name.
      draw: one env's draw.
      where: the model's `Targets`.
      ranges: the task's ranges; a field whose range is neutral is left out.
    """
    out = {}
    if ranges.applies("friction"):
        scale = xp.where(where.contact_geoms[:, None], draw["friction"], 1.0)
        out["geom_friction"] = fields["geom_friction"] * scale
    if ranges.applies("servo_gain"):
        # A position servo: force = kp (ctrl - q), gain kp and bias -kp, both scaled.
        gain, bias = fields["actuator_gainprm"], fields["actuator_biasprm"]
        column = np.arange(gain.shape[1])
        out["actuator_gainprm"] = gain * xp.where(column == 0, draw["servo_gain"], 1.0)
        out["actuator_biasprm"] = bias * xp.where(column == 1, draw["servo_gain"], 1.0)
    if ranges.applies("force_limit"):
        out["actuator_forcerange"] = fields["actuator_forcerange"] * draw["force_limit"]
    if ranges.applies("tool_mass"):
        scale = xp.where(where.tool_body, draw["tool_mass"], 1.0)
        out["body_mass"] = fields["body_mass"] * scale
        out["body_inertia"] = fields["body_inertia"] * scale[:, None]
    return out


def _scaled_convex(convex: Any, plane: np.ndarray, scale: Any) -> Any:
    """An MJX convex mesh under the linear map I + (s - 1) P (symmetric, so also its own
    transpose); face normals map by the inverse, I + (1/s - 1) P."""
    import jax.numpy as jnp

    eye = jnp.eye(3)
    forward = eye + (scale - 1.0) * plane
    inverse = eye + (1.0 / scale - 1.0) * plane
    normal = convex.face_normal @ inverse
    normal = normal / jnp.linalg.norm(normal, axis=-1, keepdims=True)
    return convex.replace(
        vert=convex.vert @ forward, face=convex.face @ forward, face_normal=normal
    )


def apply_mjx(model: Any, draw: Mapping[str, Any], where: Targets, ranges: Randomization) -> Any:
    """`model` (an `mjx.Model`, JAX implementation) with one env's draw.

    Called inside the vmapped reset and step, as the moving grasp's fields are: the replaced
    fields become per-env under `vmap`, every other field stays shared.
    """
    import jax.numpy as jnp

    nominal = {n: getattr(model, n) for n in varied_fields(ranges)}
    fields = physics_fields(jnp, nominal, draw, where, ranges)
    if ranges.applies("head_scale"):
        scale = draw["head_scale"]
        stretch = jnp.where(where.head_geoms[:, None], jnp.stack([scale, scale, 1.0]), 1.0)
        fields["geom_pos"] = model.geom_pos * stretch
        convex = list(model._impl.mesh_convex)
        for mesh, plane in zip(where.head_meshes, where.head_planes, strict=True):
            convex[mesh] = _scaled_convex(convex[mesh], plane, scale)
        model = model.replace(_impl=model._impl.replace(mesh_convex=tuple(convex)))
    return model.replace(**fields)


class ClassicRandomizer:
    """Applies draws to a classic env's own `mujoco.MjModel`, in place, from nominal values.

    The head is recompiled: MuJoCo derives much from a mesh (its hull, the extreme vertices
    its collision starts from, polygons, bounding boxes), so the scaled head is the task's
    MJCF compiled with its head meshes scaled by (s, s, 1), and the fields that scaling
    changes are copied into the env's model (a compile takes a few milliseconds).
    """

    def __init__(self, model: Any, ranges: Randomization, model_file: str):
        self.ranges = ranges
        self.where = targets(model)
        names = set(varied_fields(ranges))
        self._spec, self.head_fields = None, ()
        if ranges.applies("head_scale"):
            import mujoco

            self._spec = mujoco.MjSpec.from_file(str(model_file))
            self._head_meshes = [
                self._spec.mesh(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_MESH, m))
                for m in self.where.head_meshes
            ]
            self.head_fields = self._changed_by_scaling(LIMITS["head_scale"])
            names |= set(self.head_fields)
        self.nominal = {n: np.array(getattr(model, n)) for n in sorted(names)}

    def _compiled(self, scale: float) -> Any:
        for mesh in self._head_meshes:
            mesh.scale = [scale, scale, 1.0]
        return self._spec.compile()

    def _changed_by_scaling(self, scales: tuple[float, ...]) -> tuple[str, ...]:
        """The model fields that scaling the head changes (over `scales`)."""
        nominal = self._compiled(1.0)
        changed = set()
        for scale in scales:
            scaled = self._compiled(scale)
            for name in dir(nominal):
                value = getattr(nominal, name)
                if not name.startswith("_") and isinstance(value, np.ndarray):
                    if not np.array_equal(value, getattr(scaled, name)):
                        changed.add(name)
        return tuple(sorted(changed))

    def apply(self, model: Any, draw: Mapping[str, Any]) -> None:
        """Sets `model`'s randomised fields to the nominal values under `draw`."""
        for name, value in self.nominal.items():
            getattr(model, name)[...] = value
        if self._spec is not None:
            scaled = self._compiled(float(draw["head_scale"]))
            for name in self.head_fields:
                getattr(model, name)[...] = getattr(scaled, name)
        current = {n: np.array(getattr(model, n)) for n in varied_fields(self.ranges)}
        for name, value in physics_fields(np, current, draw, self.where, self.ranges).items():
            getattr(model, name)[...] = value
