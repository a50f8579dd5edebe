"""Reproduce the paper's experiment: SAC with and without anchor, 3 seeds, four tools.

    python train/reproduce_paper.py                 # the GPU sizes (train/gpu.toml)
    python train/reproduce_paper.py --quick         # a CPU-sized smoke run (in runs/paper_quick/)
    python train/reproduce_paper.py --moving-grasp  # also the moving-grasp grid (past the paper)

Every (tool, anchor, grasp) unit trains its seeds together under `vmap` (one compiled
program, each seed its own keys, buffer and networks), logs one metrics file per seed,
checkpoints the stacked state, and exports one policy per seed. The script is resumable: a
finished unit is skipped, an interrupted one continues from its last checkpoint. When the
training is done it evaluates every policy and the PC / PC+Prior baselines with the paper's
protocol (100 instances per policy, 300 per baseline) in classic MuJoCo and in MJX
(`python -m mjx_toolgym.evaluate --physics both`), and writes the tables and the figure
under `--out` (docs/RESULTS.md reads them).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import sys
import time
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp

from mjx_toolgym import config as run_config
from mjx_toolgym import training
from mjx_toolgym._cli import (
    UsageError,
    atomic_write,
    check_out_dir,
    enable_compile_cache,
    keep_earlier_files,
    one_line_parser,
    print_error,
)
from mjx_toolgym.evaluate import PHYSICS
from mjx_toolgym.policy import (
    BEST_POLICY_FILE,
    POLICY_FILE,
    export_policy,
    load_policy,
    pretrained_path,
)
from mjx_toolgym.runs import (
    CHECKPOINTS_DIR,
    CONFIG_FILE,
    config_record,
    first_changed_setting,
    read_saved_config,
)
from mjx_toolgym.sac import checkpoint, loop, trainer
from mjx_toolgym.sac.logger import MetricsLogger
from mjx_toolgym.sac.update import eval_actor
from mjx_toolgym.tasks import CONTACT_BEFORE_OPTION, TOOLS
from mjx_toolgym.train_args import load_config_file

PROG = "python train/reproduce_paper.py"
QUICK_DIR = "runs/paper_quick"
"""Where `--quick` trains and writes by default: not `results/paper`, the committed grid."""

QUICK = dict(
    num_envs=16,
    total_steps=16 * 50 * 4,
    batch_size=128,
    grad_steps_per_env_step=4,
    buffer_capacity=20_000,
    warmup_steps=800,
    learning_starts=800,
    steps_per_epoch=50,
    eval_every=2,
    eval_episodes=16,
    checkpoint_every=2,
    hidden=(64, 64),
)
"""CPU sizes: minutes per unit; checks the pipeline end to end, not the paper's numbers."""


GRIDS_DIR = Path(__file__).resolve().parent / "grids"
"""The presets (`--preset NAME` reads `grids/NAME.toml`): the training behind each table."""


def load_preset(name: str) -> dict[str, Any]:
    """The preset `name`: its `config`, `moving_grasp`, `seeds`, `settings` and `total_steps`.

    An optional `unit_settings` table holds settings of some units only, keyed like
    `total_steps` (`preset_unit_settings`).

    Raises:
      UsageError: no such preset (the message lists them), or a file without those keys.
    """
    file = GRIDS_DIR / f"{name}.toml"
    available = ", ".join(sorted(p.stem for p in GRIDS_DIR.glob("*.toml")))
    if not file.is_file():
        raise UsageError(f"--preset={name!r}: no such preset; choose one of: {available}")
    preset = tomllib.loads(file.read_text())
    missing = [k for k in ("config", "moving_grasp", "seeds", "total_steps") if k not in preset]
    if missing:
        raise UsageError(f"--preset={name!r}: {file} lacks {', '.join(missing)}; restore it")
    return preset


def preset_total_steps(preset: dict[str, Any], tool: str, anchor: bool) -> int:
    """A preset's env steps per seed for one unit: by tool and method, else by method."""
    method = "anchor" if anchor else "noanchor"
    lengths = preset["total_steps"]
    return int(lengths.get(f"{tool}_{method}", lengths[method]))


def preset_unit_settings(preset: dict[str, Any], tool: str, anchor: bool) -> dict[str, Any]:
    """A preset's settings of one unit: its method's table, then its tool and method's."""
    method = "anchor" if anchor else "noanchor"
    tables = preset.get("unit_settings", {})
    return {**tables.get(method, {}), **tables.get(f"{tool}_{method}", {})}


def unit_name(tool: str, anchor: bool, moving_grasp: bool, tag: str = "") -> str:
    """The folder name of one (tool, anchor, grasp) unit of the grid; `tag` marks a variant."""
    name = f"{tool}_{'anchor' if anchor else 'noanchor'}{'_grasp' if moving_grasp else ''}"
    return f"{name}_{tag}" if tag else name


def parse_settings(pairs: list[str]) -> dict[str, Any]:
    """`--set FIELD=VALUE` pairs as `TrainConfig` overrides; VALUE is read as TOML.

    Raises:
      UsageError: a pair without `=`, or a value that is not TOML.
    """
    settings = {}
    for pair in pairs:
        field, sep, value = pair.partition("=")
        if not sep or not field:
            raise UsageError(f"--set {pair!r}: write FIELD=VALUE, e.g. --set discount=0.98")
        try:
            settings[field.strip()] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError as err:
            raise UsageError(
                f"--set {pair!r}: {value!r} is not a TOML value ({err}); e.g. 0.98, true, "
                "[512, 512]"
            ) from err
    return settings


def _seed_slice(tree: Any, index: int) -> Any:
    return jax.tree_util.tree_map(lambda x: x[index], tree)


DONE_FILE = "done.json"
"""A unit's record, written when its training has finished."""


def finished_record(unit_dir: Path) -> dict[str, Any] | None:
    """The record `train_unit` wrote when `unit_dir` finished, or None if it has not.

    Raises:
      UsageError: the record is damaged (not JSON, or without the fields the grid reads).
    """
    done_file = unit_dir / DONE_FILE
    if not done_file.is_file():
        return None
    try:
        record = json.loads(done_file.read_text())
        for key in ("seeds", "env_steps_per_seed"):
            record[key]
        record.setdefault("unit", unit_dir.name)  # what `train_unit` writes there
    except (json.JSONDecodeError, KeyError, TypeError, AttributeError) as err:
        raise UsageError(
            f"{done_file} is damaged ({type(err).__name__}: {err}); move it aside, and the unit "
            "resumes from its last checkpoint and writes it again"
        ) from err
    return record


def check_unit_config(unit_dir: Path, config: run_config.TrainConfig, seeds: list[int]) -> None:
    """Refuses to resume, extend or skip a unit that was trained with other settings or seeds.

    Raises:
      UsageError: a defining setting differs from the one `unit_dir/config.json` records
        (`train.first_changed_setting` says how an older record is read), or the seeds do:
        a unit's state is one stack of its seeds, in their order.
    """
    saved_file = unit_dir / CONFIG_FILE
    if not saved_file.is_file():
        return
    saved = read_saved_config(saved_file, "move the unit away")
    saved_seeds = json.loads(saved_file.read_text()).get("seeds")
    if saved_seeds is not None and list(saved_seeds) != list(seeds):
        raise UsageError(
            f"{unit_dir.name}: --seeds {' '.join(map(str, seeds))} differ from the seeds "
            f"{' '.join(map(str, saved_seeds))} that unit was trained with ({saved_file}); "
            "pass those, or a new --tag or --runs-dir for other seeds"
        )
    changed = first_changed_setting(saved, config)
    if changed is not None:
        key, value, before = changed
        raise UsageError(
            f"{unit_dir.name}: {key}={value!r} differs from the {before!r} that unit was "
            f"trained with ({saved_file}); pass the same setting, or a new --tag or "
            "--runs-dir for the new one"
        )


def check_seeds(seeds: list[int]) -> None:
    """Refuses repeated seeds and seeds outside the training range (held-out keys above it).

    Raises:
      UsageError: naming the seed and the range.
    """
    if len(set(seeds)) != len(seeds):
        raise UsageError(f"--seeds {' '.join(map(str, seeds))}: give each seed once")
    for seed in seeds:
        try:
            run_config.make_train_config(seed=seed)  # TrainConfig's own range for a seed
        except ValueError as err:
            raise UsageError(f"--seeds: {seed} is out of range ({err})") from err


BEST_POLICY = BEST_POLICY_FILE
"""Beside each seed's final policy file: its actor at the held-out evaluation with the
highest success so far (MJX, `config.eval_episodes` instances from the held-out keys, which
are disjoint from the protocol's instances; a tie keeps the earlier one)."""


def best_score(path: Path) -> float:
    """The held-out success `path` (a `BEST_POLICY` file) was chosen with; -1 if none."""
    if not path.is_file():
        return -1.0
    return float((load_policy(path).metadata.get("selection") or {}).get("held_out_success", -1))


def keep_best(unit_dir, seeds, state, config, metrics, env_steps, best) -> None:
    """Exports each seed's actor whose held-out success beats that seed's best so far."""
    for i, seed in enumerate(seeds):
        success = float(metrics["eval_success"][i])
        if success > best[seed]:
            best[seed] = success
            selection = {
                "rule": "highest held-out success (MJX, held-out keys) at an evaluation",
                "held_out_success": success,
                "env_steps": int(env_steps[i]),
                "held_out_episodes": config.eval_episodes,
            }
            export_policy(
                unit_dir / f"seed{seed}" / BEST_POLICY,
                _seed_slice(eval_actor(state), i),
                _seed_slice(state.normalizer, i),
                dataclasses.replace(config, seed=seed),
                selection,
                env_steps=int(env_steps[i]),
            )


def _skip_or_extend(unit_dir: Path, config, manager) -> tuple[dict[str, Any] | None, float]:
    """A finished unit's record when there is nothing to train, else (None, its earlier wall s)."""
    done = finished_record(unit_dir)
    if done is None:
        return None, 0.0
    if done["env_steps_per_seed"] >= config.total_steps:
        print(
            f"{unit_dir.name}: done already ({done['env_steps_per_seed']:,} env steps per seed, "
            f"--total-steps {config.total_steps:,}), skipping",
            flush=True,
        )
        return done, 0.0
    if manager.latest_epoch() is None:
        print(
            f"{unit_dir.name}: finished at {done['env_steps_per_seed']:,} env steps per seed "
            f"and has no checkpoint to extend to {config.total_steps:,} from; skipping",
            flush=True,
        )
        return done, 0.0
    # A longer --total-steps continues a finished unit from its last checkpoint.
    print(
        f"{unit_dir.name}: extending from {done['env_steps_per_seed']:,} to "
        f"{config.total_steps:,} env steps per seed",
        flush=True,
    )
    return None, float(done.get("wall_s_total", 0.0))


class _UnitProgress:
    """The host loop's callback for a unit: a metrics row per seed, the best actors, a line."""

    def __init__(self, unit_dir: Path, config, seeds: list[int], start_epoch: int):
        self.unit_dir, self.config, self.seeds = unit_dir, config, seeds
        self.loggers = [
            MetricsLogger(unit_dir / f"seed{seed}", start_epoch > 0, start_epoch) for seed in seeds
        ]
        self.best = {seed: best_score(unit_dir / f"seed{seed}" / BEST_POLICY) for seed in seeds}
        self.final_eval: dict[str, Any] = {}

    def __call__(self, report) -> None:
        env_steps = jax.device_get(report.state.env_steps)
        for i, logger in enumerate(self.loggers):
            row = {k: float(v[i]) for k, v in report.metrics.items()}
            logger.log(
                report.epoch, {**row, "env_steps": int(env_steps[i]), "wall_s": report.wall_s}
            )
        if not report.evaluated:
            return
        keep_best(
            self.unit_dir,
            self.seeds,
            report.state,
            self.config,
            report.metrics,
            env_steps,
            self.best,
        )
        self.final_eval = {
            k: [float(x) for x in v] for k, v in report.metrics.items() if k.startswith("eval_")
        }
        print(
            f"{self.unit_dir.name}: epoch {report.epoch}/{report.num_epochs}, "
            f"{int(env_steps[0]):,} steps per seed, held-out success "
            + ", ".join(f"{s:.0%}" for s in self.final_eval["eval_success"])
            + f" ({report.wall_s:.0f} s)",
            flush=True,
        )

    def close(self) -> None:
        for logger in self.loggers:
            logger.close()


def _build_unit(config, seeds: list[int], unit_dir: Path, manager) -> tuple[Any, Any, int]:
    """The unit's functions and its stacked state: fresh, or restored from its checkpoint."""
    fns = training.make_train_fns(config)
    keys = jnp.stack([jax.random.PRNGKey(seed) for seed in seeds])
    state = jax.jit(jax.vmap(fns.init))(keys)
    if manager.latest_epoch() is None:
        return fns, state, 0
    try:
        state, start_epoch, note = manager.restore_latest(state, config.checkpoint_buffer)
    except ValueError as err:
        raise UsageError(
            f"{unit_dir.name}: {err}; train the unit afresh in new folders with --tag, "
            f"or move {unit_dir} aside"
        ) from err
    print(f"{unit_dir.name}: {note}", flush=True)
    return fns, state, start_epoch


def _finish_unit(unit_dir: Path, config, seeds, state, progress, start: float, earlier_wall_s):
    """Exports each seed's final policy and writes the unit's record (`DONE_FILE`)."""
    device = jax.devices()[0]
    for i, seed in enumerate(seeds):
        export_policy(
            unit_dir / f"seed{seed}" / POLICY_FILE,
            _seed_slice(eval_actor(state), i),
            _seed_slice(state.normalizer, i),
            dataclasses.replace(config, seed=seed),
            env_steps=int(state.env_steps[i]),
        )
    wall_s = time.perf_counter() - start
    record = {
        "unit": unit_dir.name,
        "tool": config.tool,
        "anchor": config.anchor,
        "moving_grasp": config.moving_grasp,
        "contact": config.contact,
        "seeds": seeds,
        "env_steps_per_seed": int(jax.device_get(state.env_steps)[0]),
        "wall_s_last_run": wall_s,
        # An extended unit's earlier training counts too (an interrupted run's does not).
        "wall_s_total": wall_s + earlier_wall_s,
        "device": f"{device.platform} ({device.device_kind})",
        "final_eval": progress.final_eval,
        "finished": datetime.datetime.now().isoformat(timespec="seconds"),
    }
    atomic_write(unit_dir / DONE_FILE, json.dumps(record, indent=2))  # a kill leaves no half
    return record


def train_unit(config: run_config.TrainConfig, seeds: list[int], unit_dir: Path) -> dict[str, Any]:
    """Trains `config` for every seed together under vmap; resumes from `unit_dir`.

    Returns:
      The unit's record: env steps per seed, wall time, device, final held-out evaluation.
    """
    check_unit_config(unit_dir, config, seeds)
    manager = checkpoint.CheckpointManager(unit_dir / CHECKPOINTS_DIR)
    done, earlier_wall_s = _skip_or_extend(unit_dir, config, manager)
    if done is not None:
        return done
    fns, state, start_epoch = _build_unit(config, seeds, unit_dir, manager)
    epoch_fn = jax.jit(jax.vmap(fns.epoch), donate_argnums=0)
    evaluate_fn = jax.jit(jax.vmap(fns.evaluate, in_axes=(0, 0, None)))
    held_out = trainer.eval_keys(config.eval_episodes)
    unit_dir.mkdir(parents=True, exist_ok=True)
    atomic_write(
        unit_dir / CONFIG_FILE, json.dumps({"config": config_record(config), "seeds": seeds})
    )
    for seed in seeds:
        (unit_dir / f"seed{seed}").mkdir(parents=True, exist_ok=True)
    device = jax.devices()[0]
    print(
        f"{unit_dir.name}: {len(seeds)} seed{'s' if len(seeds) != 1 else ''} x "
        f"{config.num_envs} envs on {device.device_kind}, "
        f"{config.num_epochs} epochs (compiling...)",
        flush=True,
    )
    progress = _UnitProgress(unit_dir, config, seeds, start_epoch)
    start = time.perf_counter()
    try:
        result = loop.run_config_epochs(
            epoch_fn,
            state,
            config,
            evaluate=evaluate_fn,
            held_out=held_out,
            manager=manager,
            start_epoch=start_epoch,
            progress_fn=progress,
            start_time=start,
        )
    except loop.TrainingDiverged as err:
        raise RuntimeError(
            f"{unit_dir.name}: training diverged at epoch {err.epoch} (non-finite "
            f"{', '.join(err.names)}); the last good checkpoint {manager.latest_epoch()} is "
            "left untouched"
        ) from err
    finally:
        progress.close()
    return _finish_unit(unit_dir, config, seeds, result.state, progress, start, earlier_wall_s)


def evaluate_grid(
    units: list[dict[str, Any]],
    policy_path: Callable[[dict[str, Any], int], Path],
    out: Path,
    episodes: int | None,
    physics: str = "both",
    contact: str | None = None,
):
    """Evaluates every unit's policies and the baselines with `mjx_toolgym.evaluate`.

    `policy_path(unit, seed)` is the file to judge (a run's final policy, its best one, or a
    shipped one). `contact` (None: evaluate's defaults) judges the policies and the
    baselines on that contact; give the one the units trained on.
    """
    from mjx_toolgym import evaluate

    for moving in sorted({u["moving_grasp"] for u in units}):
        argv = []
        for unit in units:
            if unit["moving_grasp"] != moving:
                continue
            for seed in unit["seeds"]:
                argv += ["--policy", str(policy_path(unit, seed))]
        # Baselines on the policies' tools (evaluate's default), not all four: a grid of
        # some tools gets no rows of baselines without a policy beside them.
        argv += ["--baseline", "pc", "--baseline", "pc_prior"]
        argv += ["--physics", physics, "--out", str(out / ("moving_grasp" if moving else "paper"))]
        if moving:
            argv += ["--moving-grasp"]
        if contact is not None:
            argv += ["--contact", contact]
        if episodes is not None:
            argv += ["--episodes", str(episodes)]
        print("evaluating: python -m mjx_toolgym.evaluate " + " ".join(argv), flush=True)
        code = evaluate.main(argv)
        if code:
            raise SystemExit(code)


def build_parser() -> argparse.ArgumentParser:
    """The command line; its errors are one line (exit 2), not argparse's usage dump."""
    parser = one_line_parser(
        hint=f" (see {PROG} --help)",
        prog=PROG,
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help=f"CPU sizes (a smoke run); its --runs-dir and --out default to {QUICK_DIR}/ and "
        f"{QUICK_DIR}/results, away from the committed results",
    )
    parser.add_argument(
        "--preset",
        help="the exact grid behind a table of docs/RESULTS.md (train/grids/NAME.toml): paper "
        "(the fixed grasp) or moving_grasp; sets --config, the grasp, the seeds and each "
        "unit's env steps",
    )
    parser.add_argument(
        "--pretrained",
        action="store_true",
        help="with --eval-only: evaluate the shipped policies (mjx_toolgym.load_pretrained, "
        "results/paper/policies) instead of --runs-dir's; with --preset paper it reproduces "
        "the fixed-grasp table",
    )
    parser.add_argument("--config", default="gpu", help="TOML config for the GPU sizes")
    parser.add_argument("--tools", nargs="+", default=list(TOOLS), choices=TOOLS)
    parser.add_argument("--seeds", nargs="+", type=int, help="the seeds (default 0 1 2)")
    parser.add_argument("--total-steps", type=int, help="env steps per seed (overrides)")
    parser.add_argument("--eval-every", type=int, help="held-out evaluation every N epochs")
    parser.add_argument(
        "--checkpoint-every", type=int, help="checkpoint every N epochs (resume loses less)"
    )
    parser.add_argument(
        "--checkpoint-buffer",
        action="store_true",
        help="keep the replay buffers in the checkpoints (GBs per unit at the GPU sizes): a "
        "resumed or extended unit continues exactly, not from an empty buffer",
    )
    parser.add_argument(
        "--anchor",
        default="both",
        choices=("both", "with", "without"),
        help="which arm of the ablation to run (default both; two GPU jobs may split them)",
    )
    parser.add_argument(
        "--contact",
        help="the tool-screw contact, soft or stiff (default: the config's, else soft); "
        "the baselines are evaluated on it too",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override one TrainConfig setting (VALUE in TOML syntax; repeatable); give "
        "--tag too, so the variant trains in its own folders",
    )
    parser.add_argument(
        "--tag", default="", help="suffix of the unit folders (a variant of the grid's settings)"
    )
    _add_evaluation_options(parser)
    return parser


def _add_evaluation_options(parser: argparse.ArgumentParser) -> None:
    """Which policies to judge, where the tables go, and how the evaluation runs."""
    parser.add_argument(
        "--select",
        default="final",
        choices=("final", "best"),
        help="which actor of each seed to evaluate: the last (policy.npz, default) or the one "
        f"with the best held-out success during training ({BEST_POLICY})",
    )
    parser.add_argument("--moving-grasp", action="store_true", help="add the moving-grasp grid")
    parser.add_argument("--only-moving-grasp", action="store_true", help="only that grid")
    parser.add_argument("--runs-dir", help="where runs are saved (default runs/paper)")
    parser.add_argument(
        "--out",
        help="where results are written (default results/paper); an earlier training.json "
        "there is kept, renamed by its time",
    )
    parser.add_argument("--eval-episodes", type=int, help="cut the protocol's instance counts")
    parser.add_argument(
        "--eval-physics",
        default="both",
        choices=(*PHYSICS, "both"),
        help="engines to evaluate on (default both: classic MuJoCo and the MJX gap)",
    )
    parser.add_argument("--skip-eval", action="store_true", help="train only")
    parser.add_argument(
        "--eval-only",
        action="store_true",
        help="train nothing: evaluate the finished units found in --runs-dir (e.g. trained on "
        "a GPU and copied here), and list the unfinished ones",
    )


def main(argv: list[str] | None = None) -> int:
    """Runs the grid (or evaluates it); returns the exit code, 2 for a user error."""
    try:
        return run(build_parser().parse_args(argv))
    except UsageError as err:
        print_error(PROG, err)
        return 2


PRETRAINED_OUT = "runs/paper_pretrained"
"""Where `--eval-only --pretrained` writes by default: beside, not over, the committed table."""


def run(args: argparse.Namespace) -> int:
    """Trains the grid's units that `args` names, then evaluates them (or only evaluates)."""
    preset = _check_args(args)
    enable_compile_cache()
    base = _base_settings(args, preset)
    # Before any training: the summary and the tables go there once the units are done.
    check_out_dir("--out", args.out)
    if args.pretrained:
        units, policy_path = _shipped_units(args), _shipped_policy_path
    else:
        units = _train_units(args, base, preset)
        policy_file = BEST_POLICY if args.select == "best" else POLICY_FILE
        runs_dir = Path(args.runs_dir)

        def policy_path(unit: dict[str, Any], seed: int) -> Path:
            return runs_dir / unit["unit"] / f"seed{seed}" / policy_file

    if not units:
        raise UsageError(f"--runs-dir={args.runs_dir!r} holds no finished unit: train first")
    contacts = {unit.get("contact", CONTACT_BEFORE_OPTION) for unit in units}
    if len(contacts) > 1 and not args.skip_eval:
        raise UsageError(
            f"the units in --runs-dir={args.runs_dir!r} were trained on different contacts "
            f"({', '.join(sorted(contacts))}); evaluate them with separate --tools or "
            "--runs-dir so each table has one contact"
        )
    if not args.skip_eval:
        _check_policies_exist(units, policy_path, args.select)
    _write_summary(Path(args.out) / "training.json", units)
    if not args.skip_eval:
        evaluate_grid(
            units,
            policy_path,
            Path(args.out),
            args.eval_episodes,
            args.eval_physics,
            contacts.pop(),
        )
    return 0


def _check_args(args: argparse.Namespace) -> dict[str, Any] | None:
    """Checks the options that need no build, fills the defaults; returns the preset."""
    if args.eval_only and args.skip_eval:
        raise UsageError("--eval-only and --skip-eval exclude each other: drop one")
    if args.pretrained and not args.eval_only:
        raise UsageError("--pretrained evaluates the shipped policies: add --eval-only")
    if args.preset is not None and args.quick:
        raise UsageError("--preset and --quick exclude each other: drop one")
    preset = load_preset(args.preset) if args.preset is not None else None
    if preset is not None:
        args.config = preset["config"]
        args.seeds = list(preset["seeds"]) if args.seeds is None else args.seeds
        args.moving_grasp = args.moving_grasp or bool(preset["moving_grasp"])
        args.only_moving_grasp = args.only_moving_grasp or bool(preset["moving_grasp"])
    args.seeds = [0, 1, 2] if args.seeds is None else args.seeds
    if args.pretrained and (args.moving_grasp or args.only_moving_grasp):
        raise UsageError(
            "--pretrained: the shipped policies are the fixed grasp's; drop the moving grasp"
        )
    if args.runs_dir is None:
        args.runs_dir = QUICK_DIR if args.quick else "runs/paper"
    if args.out is None:
        quick_out = f"{QUICK_DIR}/results" if args.quick else "results/paper"
        args.out = PRETRAINED_OUT if args.pretrained else quick_out
    if args.tag and (not args.tag.replace("_", "").isalnum() or not args.tag.isascii()):
        raise UsageError(f"--tag={args.tag!r}: use letters, digits and _ only (a folder suffix)")
    check_seeds(args.seeds)
    if args.eval_episodes is not None and args.eval_episodes <= 0:
        raise UsageError(
            f"--eval-episodes={args.eval_episodes}: must be a positive number of instances "
            "(leave it out for the protocol's counts)"
        )
    return preset


def _base_settings(args: argparse.Namespace, preset: dict[str, Any] | None) -> dict[str, Any]:
    """The `TrainConfig` overrides every unit shares: config file, then preset (the command
    line's go over them per unit, `_unit_config`)."""
    base = dict(QUICK) if args.quick else load_config_file(args.config)
    if preset is not None:
        base.update(preset.get("settings", {}))
    return base


def _explicit_settings(args: argparse.Namespace) -> dict[str, Any]:
    """The settings the command line names: its flags, then every --set."""
    flags = {
        "total_steps": args.total_steps,
        "eval_every": args.eval_every,
        "checkpoint_every": args.checkpoint_every,
        "checkpoint_buffer": True if args.checkpoint_buffer else None,
        "contact": args.contact,
    }
    return {**{k: v for k, v in flags.items() if v is not None}, **parse_settings(args.set)}


def _unit_config(base: dict[str, Any], preset, args, tool: str, anchor: bool, moving: bool):
    """The validated config of one unit (the preset's length unless --total-steps is given).

    A preset's settings for the unit override the shared ones; the command line's override both.
    """
    overrides = dict(base)
    if preset is not None:
        overrides["total_steps"] = preset_total_steps(preset, tool, anchor)
        overrides.update(preset_unit_settings(preset, tool, anchor))
    overrides.update(_explicit_settings(args))
    overrides.update(tool=tool, anchor=anchor, moving_grasp=moving)
    try:
        config = run_config.make_train_config(**overrides)
    except ValueError as err:
        raise UsageError(str(err)) from err
    if config.impl != "jax":
        # Warp sizes one contact list for a vmapped call, and a unit vmaps its seeds over the
        # envs; the grid trains on the JAX implementation.
        raise UsageError(
            f"impl={config.impl!r}: the grid trains its seeds together under vmap, on impl "
            "'jax' only; drop the setting (train one seed on Warp with python -m "
            "mjx_toolgym.train --impl warp)"
        )
    return config


def _train_units(args: argparse.Namespace, base: dict[str, Any], preset) -> list[dict]:
    """Trains (or, with --eval-only, collects) every unit that `args` names."""
    anchors = {"both": (True, False), "with": (True,), "without": (False,)}[args.anchor]
    grasps = [True] if args.only_moving_grasp else [False, True] if args.moving_grasp else [False]
    runs_dir = Path(args.runs_dir)
    units = []
    for moving in grasps:
        for tool in args.tools:
            for anchor in anchors:
                config = _unit_config(base, preset, args, tool, anchor, moving)
                unit_dir = runs_dir / unit_name(tool, anchor, moving, args.tag)
                if not args.eval_only:
                    units.append(train_unit(config, args.seeds, unit_dir))
                    continue
                done = finished_record(unit_dir)
                if done is None:
                    print(f"{unit_dir.name}: not trained yet (no {unit_dir / DONE_FILE}), left out")
                else:
                    units.append(done)
    return units


def _shipped_units(args: argparse.Namespace) -> list[dict[str, Any]]:
    """Unit records of the shipped policies of `args.tools` (the fixed grasp), per method.

    A method whose policies are not shipped is listed and left out.
    """
    anchors = {"both": (True, False), "with": (True,), "without": (False,)}[args.anchor]
    units = []
    for tool in args.tools:
        for anchor in anchors:
            name = unit_name(tool, anchor, False)
            missing = [s for s in args.seeds if not pretrained_path(tool, anchor, s).is_file()]
            if missing:
                print(f"{name}: no shipped policy for seeds {missing}, left out", flush=True)
                continue
            policy = load_policy(pretrained_path(tool, anchor, args.seeds[0]))
            contact = policy.metadata.get("task_overrides", {}).get("contact")
            units.append(
                {
                    "unit": name,
                    "tool": tool,
                    "anchor": anchor,
                    "moving_grasp": False,
                    "contact": contact or CONTACT_BEFORE_OPTION,
                    "seeds": list(args.seeds),
                    "shipped": True,
                }
            )
    return units


def _shipped_policy_path(unit: dict[str, Any], seed: int) -> Path:
    return pretrained_path(unit["tool"], unit["anchor"], seed)


def _check_policies_exist(units, policy_path, select: str) -> None:
    for unit in units:
        for seed in unit["seeds"]:
            path = policy_path(unit, seed)
            if not path.is_file():
                raise UsageError(
                    f"--select {select}: {path} is missing (units trained before "
                    f"{BEST_POLICY} existed have none); evaluate them with --select final"
                )


def _write_summary(summary: Path, units: list[dict[str, Any]]) -> None:
    """Writes the units' records; an earlier call's file is kept under its time."""
    summary.parent.mkdir(parents=True, exist_ok=True)
    for kept in keep_earlier_files([summary]):
        print(f"the earlier {summary.name} is kept as {kept}", flush=True)
    atomic_write(summary, json.dumps(units, indent=2))


if __name__ == "__main__":
    sys.exit(main())
