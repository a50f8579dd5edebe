"""The shipped policies: found by name, the ones the results table was computed from."""

from __future__ import annotations

import itertools
import json
import shutil
from pathlib import Path

import pytest

import mjx_toolgym
from mjx_toolgym import policy as policy_lib
from mjx_toolgym.runs import RESUMABLE_SETTINGS
from mjx_toolgym.tasks import TOOLS

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("tool", TOOLS)
@pytest.mark.parametrize("anchor", [True, False])
def test_every_tool_and_method_has_its_three_shipped_policies(tool, anchor):
    for seed in policy_lib.PRETRAINED_SEEDS:
        policy = mjx_toolgym.load_pretrained(tool, anchor=anchor, seed=seed)
        assert (policy.tool, policy.anchor) == (tool, anchor)
        assert policy.metadata["task_overrides"]["contact"] == "soft"
        assert policy.metadata["train_config"]["seed"] == seed


def test_the_shipped_policies_are_the_grids_final_actors():
    """Each shipped file is its unit's final actor: trained for the unit's recorded budget."""
    units = json.loads((REPO / "results" / "paper" / "training.json").read_text())
    budgets = {u["unit"]: u["env_steps_per_seed"] for u in units}
    for tool, anchor, seed in itertools.product(TOOLS, (True, False), policy_lib.PRETRAINED_SEEDS):
        policy = mjx_toolgym.load_pretrained(tool, anchor=anchor, seed=seed)
        trained = policy.metadata["train_config"]
        unit = f"{tool}_{'anchor' if anchor else 'noanchor'}"
        assert trained["total_steps"] == budgets[unit], (unit, seed)
        assert (trained["tool"], trained["seed"], trained["contact"]) == (tool, seed, "soft")
        assert not policy.metadata.get("selection")  # the final actor, not a best one


def test_the_shipped_policies_were_trained_with_the_presets_settings(reproduce):
    """Each shipped file's run had the config `--preset paper` builds for its unit (the
    preset's config file, its shared settings, then the unit's own: the screwdriver's
    relative encoding, the no-anchor arm's actor)."""
    args = reproduce.build_parser().parse_args(["--preset", "paper"])
    preset = reproduce._check_args(args)
    base = reproduce._base_settings(args, preset)
    for tool, anchor, seed in itertools.product(TOOLS, (True, False), policy_lib.PRETRAINED_SEEDS):
        policy = mjx_toolgym.load_pretrained(tool, anchor=anchor, seed=seed)
        config = reproduce._unit_config(base, preset, args, tool, anchor, False)
        recorded = policy.metadata["train_config"]
        # The options a file records beside its train config (older files predate some).
        for key in (*policy_lib.OPTIONS_BEFORE_RECORD, "features"):
            assert getattr(policy, key) == getattr(config, key), (tool, anchor, seed, key)
        for key, value in recorded.items():
            if key in RESUMABLE_SETTINGS - {"total_steps"} or key == "seed":
                continue  # how a run is checkpointed and evaluated, and which seed it is
            expected = getattr(config, key)
            expected = list(expected) if isinstance(expected, tuple) else expected
            assert value == expected, (tool, anchor, seed, key)


def test_a_policy_that_is_not_shipped_is_named_with_the_command_that_trains_it(
    tmp_path, monkeypatch
):
    # An install that ships pipe_wrench's anchor policy of seed 0 alone.
    (tmp_path / "pretrained").mkdir()
    shutil.copy(policy_lib.pretrained_path("pipe_wrench"), tmp_path / "pretrained")
    monkeypatch.setattr(policy_lib, "_PACKAGE_DIR", tmp_path)
    assert policy_lib.shipped_policies() == ["pipe_wrench_anchor_seed0"]
    with pytest.raises(policy_lib.PolicyFileError, match="without the anchor, seed 0") as err:
        mjx_toolgym.load_pretrained("pipe_wrench", anchor=False)
    assert "reproduce_paper.py --preset paper --tools pipe_wrench --anchor without" in str(
        err.value
    )


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(tool="hammer"), "tool='hammer' has no shipped policy; choose one of: normal_wrench"),
        (dict(tool="screwdriver", seed=3), "seed=3 has no shipped policy; choose one of: 0, 1, 2"),
        (dict(tool="screwdriver", seed=True), "seed=True has no shipped policy"),
    ],
)
def test_bad_names_are_refused_with_the_valid_ones(kwargs, message):
    with pytest.raises(ValueError, match=message):
        mjx_toolgym.load_pretrained(**kwargs)


def test_shipped_policies_lists_the_files():
    names = policy_lib.shipped_policies()
    assert len(names) == 2 * len(TOOLS) * len(policy_lib.PRETRAINED_SEEDS)
    assert "screwdriver_anchor_seed2" in names
