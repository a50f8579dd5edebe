"""The no-feedback bound: the open grasp offsets, the map's interpolation, the bound's value."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mjx_toolgym import obs as obs_lib
from mjx_toolgym.evaluation import aim_bound, protocol
from mjx_toolgym.tasks import MOVING_GRASP, tool_spec

TINY = aim_bound.AimGrid(pos_points=3, yaw_points=3)


@pytest.mark.parametrize("tool", ["normal_wrench", "screwdriver"])
def test_the_open_offsets_hold_the_true_one_and_only_offsets_the_noise_box_allows(tool):
    spec = tool_spec(tool)
    rng = np.random.default_rng(0)
    for episode in protocol.eval_episodes(tool, 5, **MOVING_GRASP):
        offsets = aim_bound.grasp_posterior(episode, spec, 4000, rng)
        assert np.array_equal(offsets[-1], episode["grasp"])
        # Each open offset, with the noise it implies, reproduces the observed tooltip.
        grasp, noise = episode["grasp"], episode["noise"]
        observed = grasp[:2] + obs_lib.rotate_z(np, grasp[2], np.r_[noise[:2], 0.0])[:2]
        rel = np.c_[observed - offsets[:, :2], np.zeros(len(offsets))]
        implied = obs_lib.rotate_z(np, -offsets[:, 2], rel)
        x_min, y_min, x_max, y_max = spec.noise_box
        assert np.all((implied[:, 0] >= x_min - 1e-12) & (implied[:, 0] <= x_max + 1e-12))
        assert np.all((implied[:, 1] >= y_min - 1e-12) & (implied[:, 1] <= y_max + 1e-12))
        if tool == "screwdriver":
            # Its noise box is 1.5 mm across y: the observation pins the offset's y that far
            # (up to the yaw's small turn), out of the grasp's 6 mm.
            assert np.ptp(offsets[:, 1]) < 0.0018
            assert len(offsets) < 0.5 * 4000


def test_the_map_is_interpolated_between_its_points_and_zero_outside():
    pos, _, yaw = TINY.axes()
    success_map = np.zeros((3, 3, 3))
    success_map[1, 1, 1] = 1.0
    at = np.array([[0.0, 0.0, 0.0], [pos[2] / 2, 0.0, 0.0], [pos[2] / 2, pos[2] / 2, yaw[2] / 2]])
    np.testing.assert_allclose(aim_bound.interpolate(success_map, TINY, at), [1.0, 0.5, 0.125])
    outside = np.array([[pos[2] * 1.01, 0.0, 0.0], [0.0, 0.0, -yaw[2] * 1.01]])
    np.testing.assert_array_equal(aim_bound.interpolate(success_map, TINY, outside), 0.0)
    full = np.ones((3, 3, 3))
    bounds = aim_bound.instance_bounds("normal_wrench", full, TINY, 3, samples=200, aims=16)
    np.testing.assert_allclose(bounds, 1.0)  # a map that forgives every error allows all


def test_the_exact_aim_engages_and_a_6_mm_6_degree_miss_does_not():
    """The map is the scripted approach in classic MuJoCo, contact included."""
    success_map = aim_bound.aim_success_map("ratchet_wrench", TINY)
    assert success_map[1, 1, 1] == 1.0
    assert success_map[0, 0, 0] == success_map[2, 2, 2] == 0.0
    bounds = aim_bound.instance_bounds("ratchet_wrench", success_map, TINY, 4, samples=300)
    assert np.all((0.0 < bounds) & (bounds < 1.0))


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--tool", "hammer"], "--tool='hammer': choose one of: all, normal_wrench"),
        (["--pos-points", "4"], "--pos-points=4: give an odd number, at least 3"),
        (["--instances", "0"], "--instances=0: give a positive count"),
        (["--out", "/proc/x"], "--out='/proc/x'"),
    ],
)
def test_bad_options_exit_2_with_one_line(argv, message, tmp_path, capsys):
    argv = [*argv, "--out", str(tmp_path)] if "--out" not in argv else argv
    assert aim_bound.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err
    assert not list(tmp_path.iterdir())


def test_the_grid_is_symmetric_and_holds_the_exact_aim():
    points = aim_bound.AimGrid().points()
    assert len(points) == 25 * 25 * 5
    assert np.any(np.all(points == 0.0, axis=1))
    assert math.isclose(points[:, 2].max(), math.radians(6.0))
