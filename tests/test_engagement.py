"""Engagement and penetration: the geometry read from the MJCF, hand-built poses at each
limit, numpy against jax, the classic env's info, and the penetration sweep of the expert
with a yaw bias (classic MuJoCo; MJX against classic is in tests/test_parity.py)."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import mjx_toolgym
from mjx_toolgym import engagement as eng
from mjx_toolgym import obs as obs_lib
from mjx_toolgym.assets import load_model
from mjx_toolgym.expert import expert_policy
from mjx_toolgym.tasks import CONTACT_SOLIMP, TOOLS, tool_spec

SCREW_POS = np.array([0.012, -0.021, 0.006])
SCREW_YAW = 0.4
EPS = 1e-5  # m, past a limit
EPS_YAW = 1e-4  # rad


def geometry(tool):
    return eng.engagement_geometry(load_model(tool), tool_spec(tool))


# (kind, tool span, head span, min depth, lateral, along's high end, yaw fit limit): mm, deg.
DOCUMENTED = {
    "normal_wrench": ("jaws", (-3.0, 3.0), (-3.2, 3.2), 3.0, (-0.5, 0.5), 6.181, 6.94),
    "pipe_wrench": ("jaws", (-3.5, 3.5), (-3.2, 3.2), 3.2, (-0.75, 3.25), 16.143, 11.29),
    "ratchet_wrench": ("socket", (-4.8, 3.2), (-3.2, 3.2), 3.2, (-0.5, 0.5), math.inf, 6.94),
    "screwdriver": ("slot", (0.0, 4.0), (0.0, 2.0), 1.0, (-0.5, 0.5), 5.0, 9.81),
}


@pytest.mark.parametrize("tool", TOOLS)
def test_geometry_from_the_mjcf_is_the_documented(tool):
    g = geometry(tool)
    kind, tool_span, head_span, min_depth, lateral, along, fit = DOCUMENTED[tool]
    assert g.kind == kind and g.period == tool_spec(tool).symmetry_period
    np.testing.assert_allclose(np.multiply(g.tool_span, 1e3), tool_span, atol=1e-3)
    np.testing.assert_allclose(np.multiply(g.head_span, 1e3), head_span, atol=1e-3)
    assert g.min_depth * 1e3 == pytest.approx(min_depth, abs=1e-3)
    np.testing.assert_allclose(np.multiply(eng.lateral_range(g), 1e3), lateral, atol=1e-3)
    assert g.along[1] * 1e3 == pytest.approx(along, abs=1e-3)
    assert math.degrees(eng.yaw_fit_limit(np, g)) == pytest.approx(fit, abs=0.01)
    assert g.max_penetration == tool_spec(tool).max_penetration


def place(g, lift=0.0, lateral=0.0, along=0.0, turn=0.0, direction=math.pi / 2):
    """The tooltip pose (pos, yaw) that puts the screw at SCREW_POS where the offsets say.

    `lateral` and `along` are in the frame the tool's kind measures them in: the screw's
    (slot: the blade across and along the slot) or the tool's (jaws: the head's centre
    across and along the jaws; socket: the head's centre toward `direction`, by default a
    flat's normal, as across the others). `lift` raises the tool; `turn` is
    its yaw relative to the screw. Arrays give a batch of poses.
    """
    lift, lateral, along, turn, direction = np.broadcast_arrays(
        *(np.asarray(v, np.float64) for v in (lift, lateral, along, turn, direction))
    )
    tip_yaw = SCREW_YAW + turn
    zero = np.zeros_like(lift)
    if g.kind == "slot":
        offset = obs_lib.rotate_z(np, SCREW_YAW, np.stack([along, lateral, zero], -1))
    elif g.kind == "socket":
        radial = np.stack([lateral * np.cos(direction), lateral * np.sin(direction), zero], -1)
        offset = -obs_lib.rotate_z(np, tip_yaw, radial)
    else:
        offset = -obs_lib.rotate_z(np, tip_yaw, np.stack([along, lateral, zero], -1))
    return SCREW_POS + offset + np.stack([zero, zero, lift], -1), tip_yaw


def engaged(g, depth_in=0.0, **offsets):
    tip, yaw = place(g, **offsets)
    return bool(eng.is_engaged(np, tip, yaw, SCREW_POS, SCREW_YAW, g, depth_in))


def lift_for_overlap(g, overlap):
    """How far to raise the tool from seated for its spans to overlap by `overlap`."""
    return g.head_span[1] - g.tool_span[0] - overlap


@pytest.mark.parametrize("tool", TOOLS)
def test_seated_is_engaged_and_every_limit_is_a_limit(tool):
    g = geometry(tool)
    assert engaged(g) and engaged(g, turn=g.period)  # the head's symmetry
    # Depth: half the shorter span counts, 0.5 mm does not.
    assert engaged(g, lift=lift_for_overlap(g, g.min_depth + EPS))
    assert not engaged(g, lift=lift_for_overlap(g, g.min_depth - EPS))
    assert not engaged(g, lift=lift_for_overlap(g, 0.0005))
    # Lateral: inside the clearance on both sides, not past it.
    low, high = eng.lateral_range(g)
    assert engaged(g, lateral=high - EPS) and not engaged(g, lateral=high + EPS)
    assert engaged(g, lateral=low + EPS) and not engaged(g, lateral=low - EPS)
    # Yaw: either way up to the fit limit.
    limit = eng.yaw_fit_limit(np, g)
    for sign in (1.0, -1.0):
        assert engaged(g, turn=sign * (limit - EPS_YAW))
        assert not engaged(g, turn=sign * (limit + EPS_YAW))


def test_the_clearance_is_the_shapes_reach_toward_each_wall():
    # The socket: 0.5 toward a flat, 0.5 / cos 30 deg toward a corner of the hole.
    socket = geometry("ratchet_wrench")
    flat = eng.lateral_range(socket)[1]
    corner = flat / math.cos(math.pi / 6)
    for toward_corner in (0.0, math.pi / 3, -2 * math.pi / 3):
        assert engaged(socket, lateral=corner - EPS, direction=toward_corner)
        assert not engaged(socket, lateral=corner + EPS, direction=toward_corner)
    assert not engaged(socket, lateral=flat + EPS, direction=math.pi / 6)
    # Turned 5 degrees (inside every fit limit), the head or the blade reaches further across.
    turn = math.radians(5.0)
    for tool in TOOLS:
        g = geometry(tool)
        high = eng.lateral_range(g)[1]
        assert engaged(g, turn=turn) and not engaged(g, turn=turn, lateral=high - EPS)
    blade = geometry("screwdriver")
    w, t, s = blade.fit
    room = s - (w * math.sin(turn) + t * math.cos(turn))
    assert engaged(blade, turn=turn, lateral=room - EPS)
    assert not engaged(blade, turn=turn, lateral=room + EPS)


def test_the_blade_may_sit_anywhere_along_the_slot():
    g = geometry("screwdriver")
    radius = g.along[1]
    for along in (-0.9 * radius, -2e-3, 1e-3, 0.9 * radius):
        assert engaged(g, along=along)
        assert engaged(g, along=along, lateral=0.4e-3, lift=lift_for_overlap(g, 1.2e-3))
    assert not engaged(g, along=radius + EPS)


def test_the_head_must_lie_between_the_jaws():
    for tool in ("normal_wrench", "pipe_wrench"):
        g = geometry(tool)
        tip_limit = g.along[1]
        assert engaged(g, along=tip_limit - EPS) and not engaged(g, along=tip_limit + EPS)
        # The throat stops the head: a pose past it is penetration, which is measured apart.
        assert engaged(g, along=-2e-3)


@pytest.mark.parametrize("tool", TOOLS)
def test_penetration_widens_the_fit_up_to_the_bound(tool):
    g = geometry(tool)
    high = eng.lateral_range(g)[1]
    assert not engaged(g, lateral=high + 1e-4)
    assert engaged(g, lateral=high + 1e-4, depth_in=1.5e-4)
    assert engaged(g, lateral=high + g.max_penetration - EPS, depth_in=1.0)
    assert not engaged(g, lateral=high + g.max_penetration + EPS, depth_in=1.0)
    widened = eng.yaw_fit_limit(np, g, 1e-4)
    assert widened > eng.yaw_fit_limit(np, g)
    assert engaged(g, turn=widened - EPS_YAW, depth_in=1e-4)
    assert not engaged(g, turn=widened + EPS_YAW, depth_in=1e-4)


@pytest.mark.parametrize("tool", TOOLS)
def test_numpy_and_jax_agree(tool):
    g = geometry(tool)
    rng = np.random.default_rng(TOOLS.index(tool))
    count = 4000

    def around(limit):
        return rng.uniform(-1.5, 1.5, count) * limit

    tip, yaw = place(
        g,
        lift=rng.uniform(0.0, 1.5, count) * lift_for_overlap(g, g.min_depth),
        lateral=around(max(np.abs(eng.lateral_range(g)))),
        along=around(min(g.along[1], 6e-3)),
        turn=around(eng.yaw_fit_limit(np, g)),
        direction=rng.uniform(0.0, 2 * math.pi, count),
    )
    depth_in = rng.uniform(0.0, 3e-4, count)
    ours = eng.is_engaged(np, tip, yaw, SCREW_POS, SCREW_YAW, g, depth_in)
    theirs = eng.is_engaged(
        jnp,
        jnp.asarray(tip, jnp.float32),
        jnp.asarray(yaw, jnp.float32),
        jnp.asarray(SCREW_POS, jnp.float32),
        jnp.float32(SCREW_YAW),
        g,
        jnp.asarray(depth_in, jnp.float32),
    )
    assert 0.05 < ours.mean() < 0.95  # both sides of the limits are sampled
    np.testing.assert_array_equal(ours, np.asarray(theirs))


def test_penetration_is_the_deepest_contact_or_zero():
    for xp in (np, jnp):
        dist = xp.asarray([[0.01, -0.002, -0.0005, 1.0], [0.0, 0.003, 1.0, 1.0]])
        np.testing.assert_allclose(np.asarray(eng.penetration(xp, dist)), [0.002, 0.0])
    assert eng.penetration(np, np.zeros(0)) == 0.0
    assert not np.signbit(eng.penetration(np, np.ones(2)))


def test_the_classic_env_reports_the_episodes_deepest_penetration():
    # The screwdriver jammed 15 degrees off: it presses on the head, then rests there.
    env = mjx_toolgym.make_classic_env("screwdriver")
    policy = expert_policy("screwdriver", yaw_bias=math.radians(15.0))
    observation, info = env.reset(seed=1000)
    assert (info["engaged"], info["penetration"], info["deepest_penetration"]) == (False, 0, 0)
    steps, deepest = [], 0.0
    for _ in range(env.config.episode_length):
        observation, _, _, _, info = env.step(policy(observation))
        deepest = max(deepest, info["penetration"])
        assert info["deepest_penetration"] == deepest
        steps.append(info)
    assert deepest > 0.0 and not any(s["engaged"] for s in steps)
    _, info = env.reset(seed=1001)
    assert info["deepest_penetration"] == 0.0


# --------------------------------------------------------------- the penetration sweep

YAW_BIASES = (0, 5, 9, 15)
"""Degrees of yaw error the expert is given: aligned, inside, near and past the fit limits."""
SWEEP_SEEDS = range(1000, 1004)
FULL_SEEDS = range(1000, 1020)
KNOWN_EXCEEDANCE = {("ratchet_wrench", "stiff", 9): (1018, 1.20e-3)}
"""(tool, contact, yaw bias) -> (seed, measured deepest penetration, m) past the bound: the
stiff socket at 9 degrees (past its 6.9 degree fit limit), 1 mm off centre, comes down with
a wall cutting 1.2 mm into a corner of the head for one control step."""


def expert_sweep(tool, contact, bias_deg, seeds):
    """The biased expert in classic MuJoCo: (deepest penetration, successes, engaged ends)."""
    env = mjx_toolgym.make_classic_env(tool, contact=contact)
    policy = expert_policy(tool, yaw_bias=math.radians(bias_deg))
    deepest, successes, engaged_ends = 0.0, 0, 0
    for seed in seeds:
        observation, info = env.reset(seed=seed)
        done = False
        while not done:
            observation, _, terminated, truncated, info = env.step(policy(observation))
            done = terminated or truncated
        deepest = max(deepest, info["deepest_penetration"])
        successes += info["success"]
        engaged_ends += info["engaged"]
    return deepest, successes, engaged_ends


@pytest.mark.parametrize("contact", sorted(CONTACT_SOLIMP))
@pytest.mark.parametrize("tool", TOOLS)
def test_penetration_stays_within_the_bound_over_yaw_biases(tool, contact):
    bound = tool_spec(tool).max_penetration
    for bias in YAW_BIASES:
        deepest, successes, engaged_ends = expert_sweep(tool, contact, bias, SWEEP_SEEDS)
        assert deepest <= bound, f"{tool} {contact} {bias} deg: {deepest * 1e3:.3f} mm"
        if bias == 0:  # the expert's final poses are engaged
            assert successes == engaged_ends == len(SWEEP_SEEDS)


@pytest.mark.xfail(
    strict=True, reason="known: the stiff socket at 9 degrees reaches 1.20 mm (seed 1018)"
)
def test_stiff_socket_at_9_degrees_stays_within_the_bound():
    ((tool, contact, bias), (seed, _)) = next(iter(KNOWN_EXCEEDANCE.items()))
    deepest, _, _ = expert_sweep(tool, contact, bias, [seed])
    assert deepest <= tool_spec(tool).max_penetration, f"{deepest * 1e3:.3f} mm"


def _full_sweep_params():
    for tool in TOOLS:
        for contact in sorted(CONTACT_SOLIMP):
            for bias in YAW_BIASES:
                known = KNOWN_EXCEEDANCE.get((tool, contact, bias))
                marks = [pytest.mark.slow]
                if known:
                    reason = f"known: {known[1] * 1e3:.2f} mm at seed {known[0]}"
                    marks.append(pytest.mark.xfail(strict=True, reason=reason))
                yield pytest.param(tool, contact, bias, marks=marks)


@pytest.mark.parametrize("tool,contact,bias", list(_full_sweep_params()))
def test_penetration_over_20_episodes_per_yaw_bias(tool, contact, bias):
    deepest, _, _ = expert_sweep(tool, contact, bias, FULL_SEEDS)
    assert deepest <= tool_spec(tool).max_penetration, f"{deepest * 1e3:.3f} mm"
