"""The evaluation protocol: fixed instances, baseline blocks, summaries, shipped policies."""

import json
from pathlib import Path

import numpy as np
import pytest

from mjx_toolgym.evaluation import protocol
from mjx_toolgym.evaluation.protocol import eval_episodes
from mjx_toolgym.expert import expert_policy
from mjx_toolgym.policy import load_pretrained, policy_task
from mjx_toolgym.tasks import tool_spec

REPO = Path(__file__).resolve().parent.parent
COMMITTED = REPO / "results" / "paper" / "results.json"


def committed_row(tool, method="SAC", physics="mujoco"):
    """The committed paper row of (tool, method, physics); its runs are seeds 0, 1, 2."""
    rows = json.loads(COMMITTED.read_text())["results"]
    (row,) = [r for r in rows if (r["tool"], r["method"], r["physics"]) == (tool, method, physics)]
    return row


def test_instances_are_fixed_distinct_and_in_range():
    first = eval_episodes("pipe_wrench", 45)
    again = eval_episodes("pipe_wrench", 23)
    for a, b in zip(first, again, strict=False):
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])
    noise = np.array([ep["noise"] for ep in first])
    assert len(np.unique(noise[:, 2])) == 45  # every instance its own noise
    x_min, y_min, x_max, y_max = tool_spec("pipe_wrench").noise_box
    assert np.all((noise[:, 0] >= x_min) & (noise[:, 0] <= x_max))
    assert np.all((noise[:, 1] >= y_min) & (noise[:, 1] <= y_max))
    other = eval_episodes("normal_wrench", 1)[0]
    assert not np.allclose(other["screw_pos"], first[0]["screw_pos"])  # tools differ


def test_baseline_runs_are_blocks_of_alike_size_over_the_same_instances():
    for episodes, sizes in [(20, [20]), (100, [100]), (150, [75, 75]), (250, [83, 83, 84])]:
        runs = protocol.baseline_runs("pc", "normal_wrench", episodes)
        assert [len(block) for _, block in runs] == sizes, episodes
    runs = protocol.baseline_runs("pc", "normal_wrench", protocol.BASELINE_INSTANCES)
    assert [len(block) for _, block in runs] == [100, 100, 100]  # the protocol's three runs
    pooled = [episode for _, block in runs for episode in block]
    for ours, fixed in zip(pooled, eval_episodes("normal_wrench", 300), strict=True):
        assert all(np.array_equal(ours[key], fixed[key]) for key in fixed)


def outcomes(success, **values):
    """Per-instance outcomes of one run: `success` as the pose criterion, nothing too deep."""
    success = np.asarray(success, float)
    zeros = np.zeros_like(success)
    fixed = {"pos_error": zeros + 0.002, "yaw_error": zeros, "length": zeros + 45.0}
    rest = {"engaged": success, "penetration": zeros, "deepest_penetration": zeros}
    return {"success": success, "pose_success": success, **fixed, **rest, **values}


def test_summary_pools_instances_and_spreads_over_runs():
    runs = [outcomes(s, length=np.array([10.0, 80.0])) for s in ([1, 1], [0, 1], [0, 0])]
    row = protocol.summarize("PC", "normal_wrench", "mujoco", runs)
    assert row["success"] == pytest.approx(0.5)
    assert row["success_std"] == pytest.approx(0.5)  # std of 1, 0.5, 0 with ddof 1
    assert row["runs"] == 3 and row["instances"] == 6
    assert row["pos_error_mm"] == pytest.approx(2.0) and row["length"] == pytest.approx(45.0)
    assert row["engaged"] == pytest.approx(0.5) and row["penetration_removed"] == 0
    assert protocol.summarize("PC", "normal_wrench", "mujoco", runs[:1])["success_std"] == 0.0
    # Runs of unequal size: success pools the instances (4 of 5), not the runs' rates (0.5).
    uneven = [outcomes(np.ones(n) * s) for n, s in ((4, 1.0), (1, 0.0))]
    row = protocol.summarize("PC", "normal_wrench", "mujoco", uneven)
    assert row["success"] == pytest.approx(0.8) and row["run_success"] == [1.0, 0.0]


def test_a_tool_too_deep_in_the_head_is_no_success():
    bound = tool_spec("ratchet_wrench").max_penetration
    pose = np.array([1, 1, 1, 0, 1], bool)
    depth = np.array([0.0, bound, 1.2 * bound, 2 * bound, np.nan])
    counted = protocol.counted_success(pose, depth, bound)
    assert counted.tolist() == [True, True, False, False, True]  # NaN: not measured
    deepest = np.array([0.0, bound, 1.3 * bound, 2 * bound, 0.0])
    run = outcomes(counted, pose_success=pose.astype(float), penetration=depth)
    run["deepest_penetration"] = deepest
    row = protocol.summarize("SAC", "ratchet_wrench", "mujoco", [run])
    assert row["success"] == pytest.approx(0.6) and row["pose_success"] == pytest.approx(0.8)
    assert row["penetration_removed"] == 1
    assert row["deepest_penetration_mm"] == pytest.approx(2e3 * bound)
    assert row["instance_success"] == [1, 1, 0, 0, 1]


def test_runs_report_engagement_and_penetration():
    episodes = eval_episodes("screwdriver", 3, noise_scale=0.0)
    out = protocol.run_classic("screwdriver", expert_policy("screwdriver"), episodes)
    assert set(out) == set(protocol.OUTCOMES)
    assert out["success"].tolist() == out["pose_success"].tolist() == [1.0, 1.0, 1.0]
    assert out["engaged"].tolist() == [1.0, 1.0, 1.0]
    assert np.all(out["deepest_penetration"] >= out["penetration"])


def test_the_anchor_flag_decides_what_the_controller_sees():
    for anchor in (True, False):
        seen = []

        def spy(observation, seen=seen):
            seen.append(np.array(observation))
            return np.zeros(4)

        episodes = eval_episodes("normal_wrench", 2)
        protocol.run_classic("normal_wrench", spy, episodes, anchor, episode_length=3)
        ee_pose = np.array(seen)[:, 0:5]
        assert len(seen) == 6 and np.all(ee_pose == 0.0) != anchor


def test_a_shipped_policy_gives_the_committed_numbers_every_time():
    """The full protocol of one seed (100 instances) twice: the same numbers, the paper's."""
    policy = load_pretrained("normal_wrench", seed=0)
    task = policy_task(policy, {})
    runs = [(policy, eval_episodes("normal_wrench", protocol.POLICY_INSTANCES, **task))]
    first, again = (
        protocol.evaluate_method("SAC", "normal_wrench", runs, task_overrides=task, log=None)
        for _ in range(2)
    )
    assert first == again
    committed = committed_row("normal_wrench")
    assert first["mujoco"]["run_success"] == committed["run_success"][:1]
    assert first["mujoco"]["instance_success"] == committed["instance_success"][:100]
