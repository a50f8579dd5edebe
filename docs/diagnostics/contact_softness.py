"""Does a softer contact make classic MuJoCo and MJX agree on a hex tool's policy?

    JAX_COMPILATION_CACHE_DIR=.jax_cache python docs/diagnostics/contact_softness.py \
        [POLICY] [--tool TOOL] [--episodes N] [--expert-episodes N] [--setting LABEL ...] \
        [--out JSON]

`--tool` is one of the hex tools (normal_wrench, pipe_wrench, ratchet_wrench); without it the
tool is the one the policy file records (`NumpyPolicy.tool`), and without a policy the
normal wrench. Without POLICY, `results/paper/policies/<tool>_anchor_seed1.npz`. The tool
geoms are every geom with contype 1, the head `screw_head` (`head_geometry`);
"jaw over top" is the tool's lowest collision point (tooltip minus `jaw_half`, the jaws' half
height for the normal wrench, the socket rim for the ratchet) over the head's top face.

Background (docs/RESULTS.md, "The contact model"): in classic MuJoCo the jaw of a policy
trained on the stiff contact comes to rest on the hex head's top face about 0.3 um deep;
MJX's box/mesh collision drops contacts shallower than 1 um, so in MJX the jaw hops, walks
off the top face and engages (MJX 94/100, classic 74/100 for the stiff grid's normal-wrench
seed 1). A softer contact rests deeper. This is an evaluation-only counterfactual: the
policy runs unchanged under each setting ("shipped" is the MJCF's stiff contact).

For each contact setting of `SETTINGS` (the shipped solref (0.008, 1) / solimp
(0.99, 0.999, 0.001), softer solimp dmin/dmax with width, midpoint and power kept, and a
longer solref time constant), every geom's `geom_solref` / `geom_solimp` is set on the
`MjModel` as `assets.load_model` hands it out (`assets._load_xml` wrapped at run time; the
MJCF sets contact parameters only through the geom default, there are no `<pair>`s, so
contacts get exactly these values in both engines). `ClassicToolEnv` and the MJX env
(`evaluate._mjx_functions`, rebuilt per setting) both load through it; no file changes.
Per setting:

- the policy on the protocol's first `--episodes` instances (`eval_episodes`), in classic
  MuJoCo (`classic_rollout`, per control step contacts of its last substep) and, unless
  `--classic-only`, in MJX (the protocol's `run_mjx`, one batch): success in each, same
  outcome per instance;
- classic penetration: for classic failures with a contact on the head's top face (normal
  z < -0.9, tool -> head) at the final step, that contact's penetration (the deepest
  top-face one; median over those failures); the deepest penetration of any contact over
  every step of every episode (the tests' bound is 1 mm); the median and the deepest
  top-face penetration over all control steps that have a top-face contact;
- the median final tooltip error in each engine;
- the scripted expert (`expert.expert_policy`, anchor-trusting) in classic MuJoCo on the
  first `--expert-episodes` instances: is the task still solvable, and how deep it presses.

Each setting costs one MJX compile (about 35 s on 2 CPU cores; the contact parameters are
constants of the jitted step, so each setting has its own persistent-cache entry): about
2.7 minutes for all five with only the shipped setting cached, the classic rollouts taking
under a second a setting; `--classic-only` skips MJX (seconds in all, for a quick look and
the smoke test). Writes `results/diagnostics/contact_softness_<tool>.json`.
A diagnostic for docs/RESULTS.md, not part of the product.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import json
import re
import time
from pathlib import Path

import mujoco
import numpy as np

from mjx_toolgym import assets  # noqa: E402
from mjx_toolgym import obs as obs_lib  # noqa: E402
from mjx_toolgym._cli import enable_compile_cache  # noqa: E402
from mjx_toolgym.classic import make_classic_env  # noqa: E402
from mjx_toolgym.evaluation import protocol as evaluate  # noqa: E402
from mjx_toolgym.expert import expert_policy  # noqa: E402
from mjx_toolgym.policy import load_policy, policy_task  # noqa: E402

TOOL = "normal_wrench"
"""The default tool (when neither --tool nor a policy file says otherwise)."""
HEX_TOOLS = ("normal_wrench", "pipe_wrench", "ratchet_wrench")
DEFAULT_POLICY = "results/paper/policies/normal_wrench_anchor_seed1.npz"
DEFAULT_OUT = "results/diagnostics/contact_softness_normal_wrench.json"


def default_policy(tool: str) -> str:
    """The fixed-grasp grid's seed-1 anchor policy of `tool`."""
    return f"results/paper/policies/{tool}_anchor_seed1.npz"


def default_out(tool: str) -> str:
    return f"results/diagnostics/contact_softness_{tool}.json"


EXPERT_EPISODES = 20
TOP_FACE_NZ = -0.9
"""A contact normal (tool -> head) with z below this is the head's top face pushing up."""
SETTINGS = (
    {"label": "shipped", "solref": (0.008, 1.0), "solimp": (0.99, 0.999)},
    {"label": "solimp 0.9/0.95", "solref": (0.008, 1.0), "solimp": (0.9, 0.95)},
    {"label": "solimp 0.8/0.9", "solref": (0.008, 1.0), "solimp": (0.8, 0.9)},
    {"label": "solimp 0.6/0.8", "solref": (0.008, 1.0), "solimp": (0.6, 0.8)},
    {"label": "solref 0.02", "solref": (0.02, 1.0), "solimp": (0.99, 0.999)},
)
"""solref (timeconst s, dampratio); solimp (dmin, dmax); width 0.001, midpoint, power kept."""


# ---------------------------------------------------------------------- geometry and rollouts


def tool_geom_names(model) -> dict[int, str]:
    """The tool's collision geoms (contype 1; the screw's have conaffinity 1), id -> name."""
    return {
        g: model.geom(g).name
        for g in range(model.ngeom)
        if model.geom_contype[g] == 1 and model.geom_conaffinity[g] == 0
    }


def tool_half_height(model, tool_geoms) -> float:
    """Tooltip height over the lowest point of the tool's collision boxes (m).

    For the normal wrench this is the jaws' half height (tooltip at the jaws' mid-height);
    for the socket, its walls' rim. Box geoms of the tool body, extent along the body's z of
    each box's rotated half sizes.
    """
    tip = model.site("tooltip")
    bottoms = []
    for g in tool_geoms:
        if model.geom_bodyid[g] != tip.bodyid[0] or model.geom_type[g] != mujoco.mjtGeom.mjGEOM_BOX:
            raise ValueError(f"tool geom {model.geom(g).name!r} is not a box of the tooltip body")
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, model.geom_quat[g])
        extent = float(np.abs(mat.reshape(3, 3)[2]) @ model.geom_size[g])
        bottoms.append(float(model.geom_pos[g][2]) - extent)
    return float(tip.pos[2]) - min(bottoms)


def head_geometry(env) -> dict:
    """The head's top above its centre and the tool's half height (m); geom ids and names.

    Tool-agnostic for the hex tools: the head is `screw_head`, the tool geoms every geom with
    contype 1 (`tool_geom_names`), `jaw_half` the tooltip's height over their lowest point
    (`tool_half_height`; the jaws' half height for the normal wrench).
    """
    m = env.model
    head = m.geom("screw_head").id
    mesh = m.geom_dataid[head]
    verts = m.mesh_vert[m.mesh_vertadr[mesh] : m.mesh_vertadr[mesh] + m.mesh_vertnum[mesh]]
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, m.geom_quat[head])
    top = float(((verts @ mat.reshape(3, 3).T)[:, 2] + m.geom_pos[head][2]).max())
    tool_geoms = tool_geom_names(m)
    friction = float(max(m.geom_friction[g][0] for g in [head, *tool_geoms]))
    return {
        "head": head,
        "head_top": top,
        "jaw_half": tool_half_height(m, tool_geoms),
        "tool_geoms": tool_geoms,
        "friction": friction,
    }


def jaw_clearance(tip_z, episode, geo) -> float:
    """Jaw (tool) underside minus the head's top face (m): > 0 above it, about 0 resting on it."""
    return float(tip_z - geo["jaw_half"] - (episode["screw_pos"][2] + geo["head_top"]))


def _oriented(geom_pair, normal, geo):
    """(tool geom name, normal from tool to head) of a tool/head contact."""
    if geom_pair[0] == geo["head"]:
        return geo["tool_geoms"].get(int(geom_pair[1]), str(geom_pair[1])), -normal
    return geo["tool_geoms"].get(int(geom_pair[0]), str(geom_pair[0])), normal


def classic_contacts(data, geo) -> list[dict]:
    """The classic contacts of the last collision pass."""
    out = []
    for k in range(data.ncon):
        c = data.contact[k]
        name, normal = _oriented(c.geom, np.array(c.frame[:3]), geo)
        out.append({"geom": name, "dist": float(c.dist), "normal": normal, "pos": np.array(c.pos)})
    return out


def classic_rollout(env, policy, episode, geo) -> dict:
    """One classic episode: per control step the tooltip and the contacts of its last substep."""
    observation, info = env.reset(options={"episode": episode})
    record: dict = {"tip": [], "contacts": []}
    _record_classic(record, env, geo)
    done = False
    while not done:
        observation, _, terminated, truncated, info = env.step(np.asarray(policy(observation)))
        _record_classic(record, env, geo)
        done = terminated or truncated
    record.update(success=bool(info["success"]), pos_error=info["pos_error"])
    record["tip"] = np.asarray(record["tip"])
    return record


def _record_classic(record, env, geo) -> None:
    tip, _ = obs_lib.tooltip_pose(np, env.data.qpos.copy(), env.tooltip_offset)
    record["tip"].append(tip)
    record["contacts"].append(classic_contacts(env.data, geo))


# ------------------------------------------------------------------------------ the patch


def apply_setting(model, setting: dict) -> None:
    """Sets every geom's solref and solimp dmin/dmax of `model` in place."""
    model.geom_solref[:] = setting["solref"]
    model.geom_solimp[:, 0:2] = setting["solimp"]


@contextlib.contextmanager
def contact_setting(setting: dict):
    """Within the block every model `assets.load_model` returns carries `setting`.

    `load_model` deep-copies what `assets._load_xml` (cached) returns; the wrapper hands it a
    modified copy instead, so the classic env, the MJX env (`mjx.put_model` of the same
    `MjModel`) and the expert's tooltip offset all see it. The protocol's cached MJX
    functions are rebuilt on both sides of the block.
    """
    original, presets = assets._load_xml, assets.CONTACT_SOLIMP

    def load(path: str, wrist_ft: bool = False):
        model = copy.deepcopy(original(path, wrist_ft))
        apply_setting(model, setting)
        return model

    evaluate._mjx_functions.cache_clear()
    assets._load_xml = load
    # `load_model` sets solimp dmin/dmax from the task's `contact` preset after the copy
    # ; inside the block every preset names this setting's instead.
    assets.CONTACT_SOLIMP = {name: tuple(setting["solimp"]) for name in presets}
    try:
        yield
    finally:
        assets._load_xml = original
        assets.CONTACT_SOLIMP = presets
        evaluate._mjx_functions.cache_clear()


def applied(model) -> dict:
    """The contact parameters a built model really carries (all geoms alike?)."""
    solref, solimp = np.asarray(model.geom_solref), np.asarray(model.geom_solimp)
    return {
        "solref": [round(float(v), 6) for v in solref[0]],
        "solimp": [round(float(v), 6) for v in solimp[0]],
        "uniform": bool((solref == solref[0]).all() and (solimp == solimp[0]).all()),
    }


# ------------------------------------------------------------------------------ per episode


def _top_face(contacts: list[dict]) -> list[dict]:
    """The contacts on the head's top face (it pushes the tool up)."""
    return [c for c in contacts if c["normal"][2] < TOP_FACE_NZ]


def _depth_um(contacts: list[dict]) -> float | None:
    return 1e6 * max(-c["dist"] for c in contacts) if contacts else None


def classic_row(record: dict, episode: dict, geo: dict) -> dict:
    """One classic rollout's outcome and penetrations (um)."""
    final = record["contacts"][-1]
    depths = [-c["dist"] for step in record["contacts"] for c in step]
    return {
        "success": bool(record["success"]),
        "pos_error_mm": 1e3 * float(record["pos_error"]),
        "final_top_face_um": _depth_um(_top_face(final)),
        "final_jaw_over_top_mm": 1e3 * jaw_clearance(record["tip"][-1][2], episode, geo),
        "max_penetration_um": 1e6 * max(depths, default=0.0),
        "top_face_step_depths_um": [
            d for d in (_depth_um(_top_face(s)) for s in record["contacts"]) if d is not None
        ],
    }


def classic_rows(env, controller, episodes, geo) -> list[dict]:
    return [classic_row(classic_rollout(env, controller, ep, geo), ep, geo) for ep in episodes]


# ------------------------------------------------------------------------------ per setting


def _median(values, digits: int = 3) -> float | None:
    values = [v for v in values if v is not None]
    return round(float(np.median(values)), digits) if values else None


def agreement(classic_ok: np.ndarray, mjx_ok: np.ndarray) -> dict:
    return {
        "same_outcome": int((classic_ok == mjx_ok).sum()),
        "both_succeed": int((classic_ok & mjx_ok).sum()),
        "both_fail": int((~classic_ok & ~mjx_ok).sum()),
        "classic_fail_mjx_success": int((~classic_ok & mjx_ok).sum()),
        "classic_success_mjx_fail": int((classic_ok & ~mjx_ok).sum()),
    }


def summarize_setting(setting, rows, mjx_out, expert_rows, checks) -> dict:
    classic_ok = np.array([r["success"] for r in rows])
    mjx_ok = None if mjx_out is None else np.asarray(mjx_out["success"]) > 0
    resting = [r for r in rows if not r["success"] and r["final_top_face_um"] is not None]
    top_steps = [d for r in rows for d in r["top_face_step_depths_um"]]
    resting_depths = [r["final_top_face_um"] for r in resting]
    return {
        "label": setting["label"],
        "solref": list(setting["solref"]),
        "solimp_dmin_dmax": list(setting["solimp"]),
        "applied": checks,
        "classic_success": int(classic_ok.sum()),
        "mjx_success": None if mjx_ok is None else int(mjx_ok.sum()),
        **({} if mjx_ok is None else agreement(classic_ok, mjx_ok)),
        "classic_fail_resting_on_top_face": len(resting),
        "resting_penetration_um": {
            "median": _median(resting_depths),
            "min": _median([min(resting_depths)]) if resting_depths else None,
            "max": _median([max(resting_depths)]) if resting_depths else None,
            "jaw_over_top_mm_median": _median([r["final_jaw_over_top_mm"] for r in resting], 4),
        },
        "top_face_contact_steps": len(top_steps),
        "top_face_penetration_um_median_all_steps": _median(top_steps),
        "top_face_penetration_um_max_all_steps": _median([max(top_steps, default=0.0)]),
        "max_penetration_mm": round(max(r["max_penetration_um"] for r in rows) / 1e3, 4),
        "median_final_pos_error_mm": {
            "classic": _median([r["pos_error_mm"] for r in rows]),
            "mjx": None if mjx_out is None else _median(1e3 * np.asarray(mjx_out["pos_error"])),
        },
        "expert": {
            "episodes": len(expert_rows),
            "success": int(sum(r["success"] for r in expert_rows)),
            "max_penetration_mm": round(
                max((r["max_penetration_um"] for r in expert_rows), default=0.0) / 1e3, 4
            ),
            "top_face_penetration_um_median_all_steps": _median(
                [d for r in expert_rows for d in r["top_face_step_depths_um"]]
            ),
        },
        "outcomes": {
            "classic": "".join(str(int(v)) for v in classic_ok),
            "mjx": None if mjx_ok is None else "".join(str(int(v)) for v in mjx_ok),
        },
    }


def run_setting(
    setting, policy, overrides, episodes, expert_count, tool: str = TOOL, mjx: bool = True
) -> dict:
    """The policy in both engines (classic only without `mjx`) and the expert in classic."""
    start = time.time()
    with contact_setting(setting):
        env = make_classic_env(tool, anchor=policy.anchor, **overrides)
        geo = head_geometry(env)
        rows = classic_rows(env, policy, episodes, geo)
        classic_s = time.time() - start
        mjx_out, mjx_env = None, None
        if mjx:
            mjx_out = evaluate.run_mjx(tool, policy, episodes, policy.anchor, **overrides)
            key = tuple(sorted(overrides.items()))
            mjx_env = evaluate._mjx_functions(tool, policy.anchor, key)[0]
        mjx_s = time.time() - start - classic_s
        expert_env = env if policy.anchor else make_classic_env(tool, anchor=True, **overrides)
        expert = expert_policy(tool, **overrides)
        expert_rows = classic_rows(expert_env, expert, episodes[:expert_count], geo)
        checks = {"classic": applied(env.model)}
        if mjx_env is not None:
            checks["mjx"] = applied(mjx_env.mjx_model)
    summary = summarize_setting(setting, rows, mjx_out, expert_rows, checks)
    summary["runtime_s"] = {
        "classic": round(classic_s, 1),
        "mjx_incl_compile": round(mjx_s, 1),
        "total": round(time.time() - start, 1),
    }
    return summary


# ------------------------------------------------------------------------------ main


def to_json(summary: dict) -> str:
    """Indented JSON with flat lists inline."""
    text = json.dumps(summary, indent=1)
    return re.sub(r"\[\s+([^\[\]{}]*?)\s+\]", lambda m: "[" + " ".join(m[1].split()) + "]", text)


def print_table(summary: dict) -> None:
    n, k = summary["instances"], summary["expert_episodes"]
    print(
        f"\n{'setting':17s} {'classic':>7s} {'MJX':>5s} {'same':>5s} {'rest_n':>6s} "
        f"{'rest_um':>8s} {'top_um':>7s} {'max_mm':>7s} {'err_c':>6s} {'err_m':>6s} "
        f"{'expert':>6s} {'exp_mm':>6s}"
    )
    for s in summary["settings"]:
        e = s["median_final_pos_error_mm"]
        print(
            f"{s['label']:17s} {s['classic_success']:4d}/{n} {s['mjx_success']!s:>2}/{n} "
            f"{s.get('same_outcome', '-')!s:>5} {s['classic_fail_resting_on_top_face']:6d} "
            f"{s['resting_penetration_um']['median']!s:>8} "
            f"{s['top_face_penetration_um_median_all_steps']!s:>7} "
            f"{s['max_penetration_mm']:7.4f} {e['classic']!s:>6} {e['mjx']!s:>6} "
            f"{s['expert']['success']:3d}/{k} {s['expert']['max_penetration_mm']:6.4f}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "policy", nargs="?", help="policy.npz (default: " + default_policy("<tool>") + ")"
    )
    parser.add_argument(
        "--tool",
        choices=HEX_TOOLS,
        help=f"the hex tool (default: the policy file's; without a policy {TOOL})",
    )
    parser.add_argument("--episodes", type=int, default=evaluate.POLICY_INSTANCES)
    parser.add_argument("--expert-episodes", type=int, default=EXPERT_EPISODES)
    parser.add_argument(
        "--setting",
        action="append",
        choices=[s["label"] for s in SETTINGS],
        help="run only these settings (repeatable; default: all)",
    )
    parser.add_argument(
        "--classic-only", action="store_true", help="skip MJX (no compile; seconds in all)"
    )
    parser.add_argument("--out", help="output JSON (default: " + default_out("<tool>") + ")")
    args = parser.parse_args()
    if args.policy is None:
        args.policy = default_policy(args.tool or TOOL)
    start = time.time()
    enable_compile_cache()
    policy = load_policy(args.policy, tool=args.tool, observation_size=obs_lib.OBSERVATION_SIZE)
    tool = policy.tool
    if tool not in HEX_TOOLS:
        parser.error(f"{args.policy} is a policy for {tool!r}; this diagnostic takes {HEX_TOOLS}")
    args.out = args.out or default_out(tool)
    overrides = policy_task(policy, {})
    episodes = evaluate.eval_episodes(tool, args.episodes, **overrides)
    results = []
    for setting in SETTINGS:
        if args.setting and setting["label"] not in args.setting:
            continue
        results.append(
            run_setting(
                setting,
                policy,
                overrides,
                episodes,
                args.expert_episodes,
                tool,
                mjx=not args.classic_only,
            )
        )
        print(f"{setting['label']}: done ({time.time() - start:.0f} s)", flush=True)
    summary = {
        "policy": args.policy,
        "tool": tool,
        "instances": len(episodes),
        "expert_episodes": min(args.expert_episodes, len(episodes)),
        "conventions": (
            "penetrations are classic MuJoCo's (float64), contacts of the last substep of each "
            "control step; top-face contact: normal (tool -> head) z < -0.9; "
            "resting_penetration_um: classic failures with a top-face contact at the final "
            "step, the deepest top-face penetration there; solimp width 0.001, midpoint 0.5, power "
            "2 kept; same_outcome: instances with the same success in both engines; outcomes: "
            "per-instance success strings in instance order"
        ),
        "settings": results,
        "runtime_s": round(time.time() - start, 1),
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(to_json(summary) + "\n")
    print_table(summary)
    print(f"runtime {summary['runtime_s']:.0f} s; wrote {out}")


if __name__ == "__main__":
    main()
