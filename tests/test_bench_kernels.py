"""The kernel count (bench/kernels.py): what it counts in an HLO module, and the learners'."""

from __future__ import annotations

import json

from mjx_toolgym.bench import kernels

HLO = """HloModule example

%fused_add (p0: f32[4], p1: f32[4]) -> f32[4] {
  %p0 = f32[4]{0} parameter(0)
  %p1 = f32[4]{0} parameter(1)
  ROOT %add = f32[4]{0} add(%p0, %p1)
}

%body (arg: (s32[], f32[4])) -> (s32[], f32[4]) {
  %arg = (s32[], f32[4]{0}) parameter(0)
  %i = s32[] get-tuple-element(%arg), index=0
  %x = f32[4]{0} get-tuple-element(%arg), index=1
  %y = f32[4]{0} fusion(%x, %x), kind=kLoop, calls=%fused_add
  %z = f32[4]{0} custom-call(%y), custom_call_target="matmul"
  ROOT %t = (s32[], f32[4]{0}) tuple(%i, %z)
}

%cond (arg: (s32[], f32[4])) -> pred[] {
  %arg = (s32[], f32[4]{0}) parameter(0)
  %i = s32[] get-tuple-element(%arg), index=0
  %c = s32[] constant(3)
  ROOT %lt = pred[] compare(%i, %c), direction=LT
}

ENTRY %main (a: f32[4]) -> (s32[], f32[4]) {
  %a = f32[4]{0} parameter(0)
  %b = f32[2,2]{1,0} bitcast(%a)
  %c = f32[4]{0} copy(%a)
  %zero = s32[] constant(0)
  %init = (s32[], f32[4]{0}) tuple(%zero, %c)
  ROOT %w = (s32[], f32[4]{0}) while(%init), condition=%cond, body=%body
}
"""


def test_count_kernels_counts_what_launches_once_per_trip():
    counts = kernels.count_kernels(HLO)
    # The copy; the loop's test (its compare, and the while itself); the body's fusion and
    # custom-call once. The fusion's own add, parameters, constants, tuples, bitcasts: none.
    assert counts == {"copy": 1, "while": 1, "compare": 1, "fusion": 1, "custom-call": 1}


def test_the_fused_learner_launches_fewer_kernels_per_step(capsys):
    assert kernels.main(["--batch-size", "16", "--hidden", "32", "32", "--json"]) == 0
    out = capsys.readouterr().out
    assert "| learner | step |" in out
    counts = json.loads(out[out.index("{") :])
    plain, fused = counts["plain"], counts["fused"]
    assert plain["conversion"]["total"] == 0 < fused["conversion"]["total"]
    assert 0 < fused["step"]["total"] < plain["step"]["total"]
    assert plain["step"]["fusion"] > 0
