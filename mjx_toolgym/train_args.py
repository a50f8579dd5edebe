"""The train command's settings: `TrainConfig`'s defaults, then a TOML file, then flags.

`parse_args` turns a command line into the run's validated `TrainConfig`, its folder and
whether it resumes; `load_config_file` reads a `--config` TOML (a path or a packaged name in
`train/`). Every bad setting is one `UsageError` naming the flag, the value and the fix.
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mjx_toolgym import runs
from mjx_toolgym._cli import UsageError, one_line_parser, program_name
from mjx_toolgym.config import TrainConfig, make_train_config

PROG = "python -m mjx_toolgym.train"
CLI_ONLY = ("run_dir", "resume", "config", "precompile")


DEFAULT_CONFIG = "cpu"
"""The packaged config a new run without `--config` starts from (`train/cpu.toml`)."""


def configs_dir() -> Path:
    """The folder of the packaged experiment configs (`train/` in a source checkout)."""
    here = Path(__file__).resolve().parent
    for candidate in (here / "configs", here.parent / "train"):
        if candidate.is_dir():
            return candidate
    return here.parent / "train"


def load_config_file(path: str) -> dict[str, Any]:
    """Reads a TOML config; a bare name (`paper`) is looked up among the packaged configs."""
    file = Path(path)
    if not file.is_file():
        packaged = configs_dir() / (path if path.endswith(".toml") else f"{path}.toml")
        if not packaged.is_file():
            available = sorted(p.stem for p in configs_dir().glob("*.toml"))
            raise UsageError(
                f"--config={path!r}: no such file; give a TOML path or one of: "
                f"{', '.join(available)}"
            )
        file = packaged
    try:
        values = tomllib.loads(file.read_text())
    except tomllib.TOMLDecodeError as err:
        raise UsageError(f"--config={str(file)!r}: not valid TOML ({err}); fix the file") from err
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    for key in values:
        if key not in known:
            raise UsageError(
                f"--config={str(file)!r}: unknown key {key!r}; "
                f"valid keys: {', '.join(sorted(known))}"
            )
    return values


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def build_parser(defaults: TrainConfig):
    """argparse parser with one flag per `TrainConfig` field (help from its docstring)."""
    import argparse

    docs = _field_docs()
    prog = program_name(PROG)
    parser = one_line_parser(
        hint=f"; see {prog} --help",
        prog=prog,
        description="Train SAC on a ToolGym task: MJX envs, or C MuJoCo's on a CPU (--impl).",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument(
        "--config",
        help=f"TOML file (or packaged name: {DEFAULT_CONFIG}, paper, gpu) of settings; a new "
        f"run without it uses {DEFAULT_CONFIG!r} (the CPU default), a resumed one its own",
    )
    parser.add_argument("--run-dir", help="where to save the run (default runs/<tool>_..._s<seed>)")
    parser.add_argument("--resume", action="store_true", help="continue the run in --run-dir")
    parser.add_argument(
        "--precompile",
        action="store_true",
        help="compile the run's programs into JAX's persistent compilation cache "
        "(JAX_COMPILATION_CACHE_DIR, default ~/.cache/mjx_toolgym/jax), print the compile "
        "times and exit, writing no run folder; the run then loads them from the cache",
    )
    for field in dataclasses.fields(TrainConfig):
        value = getattr(defaults, field.name)
        help_text = docs.get(field.name, "")
        if field.type == "bool":
            parser.add_argument(
                _flag(field.name),
                dest=field.name,
                action=argparse.BooleanOptionalAction,
                default=value,
                help=help_text,
            )
        elif field.type.startswith("tuple"):
            parser.add_argument(
                _flag(field.name),
                dest=field.name,
                type=int,
                nargs="+",
                default=list(value),
                help=help_text,
            )
        else:
            # The field's declared type, not the default's: a config file's `init_alpha = 1`
            # must not make --init-alpha refuse 0.5.
            kind = {"int": int, "float": float, "str": str}[field.type]
            parser.add_argument(
                _flag(field.name), dest=field.name, type=kind, default=value, help=help_text
            )
    return parser


def _field_docs() -> dict[str, str]:
    docs, current = {}, None
    lines = (TrainConfig.__doc__ or "").splitlines()
    for line in lines:
        stripped = line.strip()
        if (
            ":" in stripped
            and stripped.split(":")[0].isidentifier()
            and line.startswith(" " * 6)
            and not line.startswith(" " * 8)
        ):
            current, text = stripped.split(":", 1)
            docs[current] = text.strip()
        elif current and stripped and line.startswith(" " * 8):
            docs[current] += " " + stripped
    return docs


def parse_args(argv: Sequence[str]) -> tuple[TrainConfig, Path, bool, dict[str, Any]]:
    """Resolves defaults < config file < flags into a validated config and the run options."""
    import argparse

    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--config")
    pre.add_argument("--resume", action="store_true")
    known, _ = pre.parse_known_args(argv)
    # A resumed run's own settings stand in for the default file's (below).
    config_name = known.config or (None if known.resume else DEFAULT_CONFIG)
    file_values = load_config_file(config_name) if config_name else {}
    try:
        defaults = make_train_config(**file_values)
    except ValueError as err:
        raise UsageError(f"--config={config_name!r}: {err}") from err
    if file_values.get("impl") == "auto":
        # Resolved with the flags (a --moving-grasp run of the default file trains on MJX).
        defaults = dataclasses.replace(defaults, impl="auto")
    config, args = _config_from_flags(defaults, argv)
    run_dir = Path(args.run_dir) if args.run_dir else runs.default_run_dir(config)
    saved = runs.saved_settings(run_dir) if args.resume else None
    if saved is not None:
        # A resumed run keeps its own settings: the saved ones are the defaults, so a bare
        # `--resume` continues any run, and a flag given differs only where it is given.
        try:
            resumed_defaults = make_train_config(**{**saved, **file_values})
        except ValueError:
            pass  # a record this version refuses: check_run_dir names the differing setting
        else:
            config, args = _config_from_flags(resumed_defaults, argv)
    extra = {"config_file": config_name, "precompile": args.precompile}
    return config, run_dir, args.resume, extra


def _config_from_flags(defaults: TrainConfig, argv: Sequence[str]) -> tuple[TrainConfig, Any]:
    """The validated config of `argv` over `defaults`, and the parsed arguments."""
    args = build_parser(defaults).parse_args(argv)
    values = {k: v for k, v in vars(args).items() if k not in CLI_ONLY}
    try:
        return make_train_config(**values), args
    except ValueError as err:
        raise UsageError(_name_the_flag(str(err))) from err


def _name_the_flag(message: str) -> str:
    """`num_envs=-4: ...` (the config's words) as `--num-envs=-4: ...` (the user's)."""
    name, sep, rest = message.partition("=")
    if sep and name in {f.name for f in dataclasses.fields(TrainConfig)}:
        return _flag(name) + sep + rest
    return message
