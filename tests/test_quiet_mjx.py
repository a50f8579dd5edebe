"""MJX's Warp probe stays off stdout: fresh processes, and the filter on a stand-in import."""

import importlib
import importlib.util
import subprocess
import sys

import pytest

from mjx_toolgym import _quiet_mjx

WARP_INSTALLED = importlib.util.find_spec("warp") is not None

# The probe's text when warp-lang is missing; checked inside the process, so that its own
# stdout must stay clean of it.
_MESSAGE_CHECK = (
    "from mjx_toolgym._quiet_mjx import WARP_PROBE_MESSAGE as m\n"
    "assert m.startswith(\"Failed to import warp: No module named 'warp'\"), m\n"
)


@pytest.mark.parametrize(
    "argv",
    [
        [
            "-c",
            "import mjx_toolgym\nmjx_toolgym.make_env('screwdriver')\n"
            + ("" if WARP_INSTALLED else _MESSAGE_CHECK),
        ],
        ["-m", "mjx_toolgym.bench", "--help"],
    ],
    ids=["make_env", "bench_help"],
)
def test_a_fresh_process_prints_no_warp_probe(argv):
    # A fresh interpreter: in this one, mujoco.mjx is imported already.
    done = subprocess.run([sys.executable, *argv], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "Failed to import" not in done.stdout + done.stderr


def _fake_mjx_import(monkeypatch, lines, error=None):
    """Makes `_quiet_mjx._import_mjx` see a `mujoco.mjx` not yet imported whose import prints
    `lines` (then raises `error`, if given)."""
    monkeypatch.delitem(sys.modules, "mujoco.mjx")
    real = importlib.import_module

    def import_module(name, *args):
        if name != "mujoco.mjx":
            return real(name, *args)
        for line in lines:
            print(line)
        if error is not None:
            raise error

    monkeypatch.setattr(importlib, "import_module", import_module)


def test_the_probe_lines_are_kept_and_the_rest_printed(monkeypatch, capsys):
    probe = ["Failed to import warp: No module named 'warp'", "Failed to import mujoco_warp: x"]
    _fake_mjx_import(monkeypatch, [probe[0], "something else", probe[1]])
    assert _quiet_mjx._import_mjx() == "; ".join(probe)
    assert capsys.readouterr().out == "something else\n"


def test_a_failed_import_still_prints_what_it_said(monkeypatch, capsys):
    _fake_mjx_import(
        monkeypatch, ["Failed to import warp: gone", "why it broke"], error=ImportError("no")
    )
    with pytest.raises(ImportError, match="no"):
        _quiet_mjx._import_mjx()
    assert capsys.readouterr().out == "why it broke\n"


def test_an_earlier_import_is_left_alone(capsys):
    # mujoco.mjx is in sys.modules (this module's import made sure): nothing is imported
    # or printed, and there is no probe text to keep.
    assert "mujoco.mjx" in sys.modules
    assert _quiet_mjx._import_mjx() == ""
    assert capsys.readouterr().out == ""
