"""`python -m mjx_toolgym.evaluate --shift`: each shift's physics on the classic model, the
nominal column against the plain evaluation, the files, the clamps and the bad flags."""

import csv
import json

import mujoco
import numpy as np
import pytest
from policy_files import write_policy

from mjx_toolgym import evaluate, obs
from mjx_toolgym.classic import make_classic_env
from mjx_toolgym.evaluate import main
from mjx_toolgym.evaluation import shift
from mjx_toolgym.evaluation.protocol import RANDOMIZED_SUFFIX, eval_episodes
from mjx_toolgym.evaluation.shift import HEAD_FITS, SHIFTS, resolve_shift
from mjx_toolgym.evaluation.shift_report import SHIFT_FILES, success_grid
from mjx_toolgym.randomize import DRAW_FIELDS, LIMITS
from mjx_toolgym.tasks import TOOLS

TASK = {"contact": "soft"}
BY_NAME = {s.name: s for s in SHIFTS}


def _env_under(tool, name):
    """A classic env reset on instance 0 under shift `name`, as `run_shifts` builds it."""
    draw = resolve_shift(BY_NAME[name], tool)
    env = make_classic_env(tool, **shift.shifted_task(TASK, draw.ranges))
    (episode,) = shift.shifted_episodes(eval_episodes(tool, 1, **TASK), draw.ranges)
    env.reset(seed=0, options={"episode": episode})
    return env, draw


def _body_vertices(model, geom):
    """A mesh geom's vertices in its body's frame (MuJoCo turns a mesh to its inertia frame)."""
    mesh = model.geom_dataid[geom]
    start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
    rotation = np.zeros(9)
    mujoco.mju_quat2Mat(rotation, model.geom_quat[geom])
    return model.mesh_vert[start : start + count] @ rotation.reshape(3, 3).T + model.geom_pos[geom]


def _measured_clearance_mm(env):
    """The clearance a side, read off the model's geoms: jaws and hex, or blade and slot."""
    m = env.model
    if env.tool == "normal_wrench":
        jaw = m.geom("jaw_pos").id
        gap = 2.0 * (m.geom_pos[jaw][1] - m.geom_size[jaw][1])
        flats = 2.0 * np.abs(_body_vertices(m, m.geom("screw_head").id)[:, 1]).max()
        return 1000.0 * (gap - flats) / 2.0
    slot = (
        _body_vertices(m, m.geom("screw_half_pos").id)[:, 1].min()
        - _body_vertices(m, m.geom("screw_half_neg").id)[:, 1].max()
    )
    return 1000.0 * (slot - 2.0 * m.geom_size[m.geom("blade").id][1]) / 2.0


def test_each_shift_sets_its_physics_on_the_classic_model():
    nominal, _ = _env_under("normal_wrench", "nominal")
    assert not nominal.config.randomize.enabled
    contact = (nominal.model.geom_contype != 0) | (nominal.model.geom_conaffinity != 0)
    for name, scale in (("friction_x0.5", 0.5), ("friction_x2", 2.0)):
        env, _ = _env_under("normal_wrench", name)
        friction = nominal.model.geom_friction * np.where(contact, scale, 1.0)[:, None]
        np.testing.assert_array_equal(env.model.geom_friction, friction)
    env, _ = _env_under("normal_wrench", "servo_gain_x0.5")
    np.testing.assert_array_equal(
        env.model.actuator_gainprm[:, 0], 0.5 * nominal.model.actuator_gainprm[:, 0]
    )
    np.testing.assert_array_equal(
        env.model.actuator_biasprm[:, 1], 0.5 * nominal.model.actuator_biasprm[:, 1]
    )
    np.testing.assert_array_equal(env.model.geom_friction, nominal.model.geom_friction)
    # The head's clearance, measured on the geoms: the model's own at nominal, the asked
    # one where the limits allow it, the limit's where clamped.
    for tool, wanted in (("normal_wrench", (0.26, 1.0)), ("screwdriver", (0.375, 0.5375))):
        base, _ = _env_under(tool, "nominal")
        assert _measured_clearance_mm(base) == pytest.approx(0.5, abs=1e-6)
        for name, clearance in zip(("clearance_-0.25mm", "clearance_+0.5mm"), wanted, strict=True):
            env, draw = _env_under(tool, name)
            assert _measured_clearance_mm(env) == pytest.approx(clearance, abs=1e-6), name
            assert draw.clamped == (tool == "screwdriver" or clearance == 0.26)


def test_the_delay_shift_applies_each_action_a_step_late():
    delayed, _ = _env_under("normal_wrench", "action_delay_1")
    nominal, _ = _env_under("normal_wrench", "nominal")
    assert delayed.episode["action_delay"] == 1.0
    actions = np.random.default_rng(0).uniform(-1, 1, (4, obs.ACTION_SIZE))
    late = np.concatenate([np.zeros((1, obs.ACTION_SIZE)), actions[:-1]])
    for action, held in zip(actions, late, strict=True):
        delayed.step(action)
        nominal.step(held)
        np.testing.assert_array_equal(delayed.data.qpos, nominal.data.qpos)


def test_shifted_instances_are_the_protocols_with_the_shifts_draw():
    plain = eval_episodes("pipe_wrench", 25, **TASK)
    for s in SHIFTS[1:]:
        ranges = resolve_shift(s, "pipe_wrench").ranges
        drawn = eval_episodes("pipe_wrench", 25, **TASK, randomize=ranges)
        for ours, protocol, base in zip(
            shift.shifted_episodes(plain, ranges), drawn, plain, strict=True
        ):
            assert ours.keys() == protocol.keys() == {*base, *DRAW_FIELDS}
            assert all(np.array_equal(ours[k], protocol[k]) for k in protocol), s.name
    # An instance's earlier draw (a policy trained with the randomisation) gives way.
    randomized = eval_episodes("pipe_wrench", 3, **TASK, randomize="default")
    nominal = shift.shifted_episodes(randomized, resolve_shift(SHIFTS[0], "pipe_wrench").ranges)
    assert all(ep.keys() == plain[0].keys() for ep in nominal)


def test_clearances_become_head_scales_within_the_limits_or_say_so():
    low, high = LIMITS["head_scale"]
    # docs/TASKS.md's table of the clearance a side per scale.
    expected = {
        "normal_wrench": (1.30, 0.26),
        "pipe_wrench": (1.55, 0.51),
        "screwdriver": (0.375, 0.5375),
    }
    for tool, (at_low, at_high) in expected.items():
        fit = HEAD_FITS[tool]
        assert (fit.clearance(low), fit.clearance(high)) == pytest.approx((at_low, at_high))
        assert fit.scale_for(fit.clearance(0.97)) == pytest.approx(0.97)
    assert HEAD_FITS["ratchet_wrench"] == HEAD_FITS["normal_wrench"]
    tight, loose = BY_NAME["clearance_-0.25mm"], BY_NAME["clearance_+0.5mm"]
    for tool in TOOLS:
        draw = resolve_shift(tight, tool)
        assert draw.clamped and draw.ranges.head_scale[0] == draw.ranges.head_scale[1]
        assert "outside the allowed [0.9, 1.03]" in draw.note and tool in draw.note
    assert resolve_shift(loose, "normal_wrench").ranges.head_scale == (0.9375, 0.9375)
    assert not resolve_shift(loose, "pipe_wrench").clamped
    slot = resolve_shift(loose, "screwdriver")
    assert slot.ranges.head_scale == (high, high)
    assert "needs head_scale 1.4000" in slot.note and "change of +0.038 mm" in slot.note


def test_nominal_is_the_plain_evaluation_and_every_file_is_written(tmp_path, capsys):
    argv = ["--pretrained", "normal_wrench", "--baseline", "pc", "--episodes", "3"]
    assert main([*argv, "--out", str(tmp_path / "plain")]) == 0
    assert main([*argv, "--shift", "--out", str(tmp_path / "shift")]) == 0
    printed = capsys.readouterr().out
    assert "note: normal_wrench, clearance -0.25 mm: needs head_scale 1.0312" in printed
    assert "| normal_wrench | SAC | 100.0 |" in printed
    out = tmp_path / "shift"
    assert sorted(p.name for p in out.iterdir()) == sorted(SHIFT_FILES)
    plain = json.loads((tmp_path / "plain" / "results.json").read_text())["results"]
    record = json.loads((out / "shift.json").read_text())
    rows = record["results"]
    assert [(r["method"], r["shift"]) for r in rows] == [
        (m, s.name) for m in ("SAC", "PC") for s in SHIFTS
    ]
    for base in plain:
        (nominal,) = [r for r in rows if r["method"] == base["method"] and r["shift"] == "nominal"]
        for key in ("instance_success", "success", "pos_error_mm", "yaw_error_deg", "length"):
            assert nominal[key] == base[key], key
        assert nominal["task"] == base["task"] and nominal["success_drop"] == 0.0
    assert all(r["instances"] == 3 and "randomize" not in r["task"] for r in rows)
    assert record["notes"] == [r["note"] for r in rows if r["note"]][:1]
    with open(out / "shift.csv") as f:
        lines = list(csv.DictReader(f))
    assert [(line["method"], line["shift"]) for line in lines] == [
        (r["method"], r["shift"]) for r in rows
    ]
    assert float(lines[1]["success_drop"]) == rows[1]["success_drop"]
    values, clamped = success_grid(rows)
    assert values.shape == (2, len(SHIFTS)) and values[0, 0] == 100 * rows[0]["success"]
    assert clamped[:, 3].all() and clamped.sum() == 2
    assert (out / "shift_heatmap.png").read_bytes()[:4] == b"\x89PNG"
    text = (out / "shift.md").read_text()
    assert (
        "# Robustness evaluation" in text and "| normal_wrench | PC | clearance -0.25 mm* |" in text
    )


def test_a_policy_trained_randomized_is_a_row_of_its_own(tmp_path):
    paths = [
        write_policy(tmp_path / "plain.npz", "normal_wrench"),
        write_policy(tmp_path / "randomized.npz", "normal_wrench", randomize=True),
    ]
    argv = [f for p in paths for f in ("--policy", str(p))] + ["--episodes", "1", "--shift"]
    plain, randomized = evaluate.plan_jobs(evaluate.build_parser().parse_args(argv))
    assert (plain.method, randomized.method) == ("SAC", "SAC" + RANDOMIZED_SUFFIX)
    assert randomized.task_overrides["randomize"] == "default"
    assert shift.base_task(randomized.task_overrides) == plain.task_overrides
    ranges = resolve_shift(BY_NAME["friction_x2"], "normal_wrench").ranges
    assert shift.shifted_task(randomized.task_overrides, ranges)["randomize"] == ranges


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--physics", "mjx"], "--physics='mjx': --shift runs in classic MuJoCo only"),
        (["--physics", "both"], "--physics='both': --shift runs in classic MuJoCo only"),
        (["--randomize"], "--randomize=True: --shift applies each shift as a fixed draw"),
        (["--episodes", "0"], "--episodes=0: must be a positive number"),
    ],
)
def test_bad_flags_exit_2_with_one_line(tmp_path, capsys, argv, needle):
    out = tmp_path / "out"
    assert main(["--baseline", "pc", "--shift", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1, err
    assert not out.exists()
