"""`python -m mjx_toolgym.export_mjcf TOOL --out FILE.xml`: one task's model as a single MJCF
file, with the contact and solver options that the envs apply in code.

The MJCF files under models/ carry the stiff contact; the envs build their `mujoco.MjModel`
with `assets.load_model(tool, config)`, which sets every geom's solimp (dmin, dmax) from
`config.contact` and the solver's iterations from the config. This command writes the model
that call returns, so `python -m mujoco.viewer --mjcf FILE.xml` (or any other MuJoCo tool)
simulates the physics the envs simulate.

How the file is made: the tool's MJCF with its `<include>`s inlined, and every field that
`load_model` changes (found by comparing its model for the config with its model of the bare
MJCF) written in as attributes, in full precision. MuJoCo's own XML writer (`MjSpec.to_xml`,
`mj_saveLastXML`) is not used: it prints numbers with 6 significant digits and every
orientation as a quaternion, so its file compiles to a model that is not the envs' (the
ratchet socket's walls, turned by euler angles, come back 9e-8 off in their quaternions, the
cameras 5e-7); the source's own text compiles to the same numbers bit for bit, and the values
written in are printed so that they parse back to the same doubles. Before anything is
written the file is compiled and compared with the envs' model, every array and option: any
difference is an error.

The file stands alone: the packaged models have no file assets (their meshes are inline
vertex lists, the floor's texture is built in). Where a model given as `model_path` loads
mesh, height-field, skin or texture files, the written file names their folders by absolute
path (`<compiler meshdir texturedir>`), so it opens from any working directory.

Per-episode state is not in the file: the screw's pose (a mocap body), the start pose, the
tooltip noise and the moving grasp's shift of the tool are set by the envs at every reset;
the file holds the model's defaults (the tool at its nominal pose in the hand).
"""

from __future__ import annotations

import sys
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from mjx_toolgym import assets
from mjx_toolgym._cli import (
    UsageError,
    atomic_write,
    check_out_file,
    check_task_options,
    one_line_parser,
    print_error,
    program_name,
)
from mjx_toolgym.tasks import CONTACT_SOLIMP, TOOLS, TaskConfig, make_task_config, tool_spec

PROG = "python -m mjx_toolgym.export_mjcf"

GEOM_ATTRIBUTES = {
    "geom_solimp": "solimp",
    "geom_solref": "solref",
    "geom_solmix": "solmix",
    "geom_friction": "friction",
    "geom_margin": "margin",
    "geom_gap": "gap",
    "geom_condim": "condim",
    "geom_priority": "priority",
}
"""The per-geom model fields the export can write, and their `<geom>` attributes."""

OPTION_ATTRIBUTES = frozenset(
    "timestep impratio tolerance ls_tolerance noslip_tolerance ccd_tolerance sleep_tolerance "
    "gravity wind magnetic density viscosity o_margin o_solref o_solimp o_friction "
    "iterations ls_iterations noslip_iterations ccd_iterations sdf_iterations "
    "sdf_initpoints".split()
)
"""The numeric `mjOption` fields, each written as the `<option>` attribute of its name."""

UNCOMPARED = frozenset({"paths"})
"""Model fields that may differ between the file and the envs' model: `paths` holds the asset
file names as written, which the export makes absolute."""


def model_fields(model: Any) -> dict[str, Any]:
    """Every value of a `mujoco.MjModel` that compiling can set, by name.

    The model's arrays, counts, flags and byte strings (`geom_solimp`, `nq`, `names`, ...)
    under their own names, and the fields of its option, statistic and visual structs as
    `opt.timestep`, `stat.meanmass`, `vis.global_.fovy`, ...; `UNCOMPARED` left out.
    """
    found: dict[str, Any] = {}

    def walk(obj: Any, prefix: str) -> None:
        for name in dir(obj):
            if name.startswith("_") or f"{prefix}{name}" in UNCOMPARED:
                continue
            value = getattr(obj, name)
            if isinstance(value, (np.ndarray, bytes, bool, int, float)):
                found[prefix + name] = value
            elif type(value).__module__ == "mujoco._structs" and not callable(value):
                walk(value, f"{prefix}{name}.")

    walk(model, "")
    return found


def model_differences(a: Any, b: Any) -> list[str]:
    """The names (as `model_fields` gives them) of the values that differ between two models.

    Arrays count as equal when they have the same shape and the same numbers, NaN where NaN.
    """
    fields_a, fields_b = model_fields(a), model_fields(b)
    differ = sorted(set(fields_a) ^ set(fields_b))
    for name in sorted(set(fields_a) & set(fields_b)):
        x, y = fields_a[name], fields_b[name]
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            x, y = np.asarray(x), np.asarray(y)
            same = x.shape == y.shape and np.array_equal(
                x, y, equal_nan=x.dtype.kind in "fc" and y.dtype.kind in "fc"
            )
        else:
            same = x == y
        if not same:
            differ.append(name)
    return differ


def _number_text(value: Any) -> str:
    """`value` (a number or an array) as MJCF text that parses back to the same doubles."""
    numbers = np.asarray(value).ravel().tolist()
    return " ".join(repr(v).removesuffix(".0") for v in numbers)


def _tidy_numbers(root: ET.Element) -> None:
    """One space between the numbers of a list attribute (the parser turns a value's line
    breaks into runs of spaces)."""
    for element in root.iter():
        for key, value in list(element.attrib.items()):
            tokens = value.split()
            try:
                [float(token) for token in tokens]
            except ValueError:
                continue
            element.set(key, " ".join(tokens))


def _read_inlined(path: Path) -> ET.Element:
    """The MJCF at `path` as one element tree, each `<include>` replaced by the children of
    its file's top element (MuJoCo's rule; paths relative to the main file's folder)."""
    folder = path.parent
    included: set[Path] = set()

    def expand(element: ET.Element) -> None:
        index = 0
        while index < len(element):
            child = element[index]
            if child.tag != "include":
                expand(child)
                index += 1
                continue
            file = (folder / child.get("file", "")).resolve()
            if file in included:
                raise ValueError(f"{path}: {file} is included twice; MuJoCo allows it once")
            included.add(file)
            top = ET.parse(file).getroot()
            expand(top)
            element[index : index + 1] = list(top)
            index += len(top)

    root = ET.parse(path).getroot()
    expand(root)
    _tidy_numbers(root)
    return root


def _pin_asset_folders(root: ET.Element, folder: Path) -> None:
    """Where the model loads files (meshes, textures, ...), names their folders by absolute
    path, so the file opens from anywhere; a model without file assets is left as it is."""
    if not any(key.startswith("file") for element in root.iter() for key in element.attrib):
        return
    compilers = root.findall("compiler")
    settings: dict[str, str] = {}
    for compiler in compilers:  # later elements override earlier ones, as MuJoCo reads them
        for key in ("assetdir", "meshdir", "texturedir"):
            if key in compiler.attrib:
                settings[key] = compiler.attrib.pop(key)
    if not compilers:
        compilers = [ET.Element("compiler")]
        root.insert(0, compilers[0])
    for key in ("meshdir", "texturedir"):
        relative = settings.get(key, settings.get("assetdir", ""))
        compilers[0].set(key, str((folder / relative).resolve()))


def _body_geoms(element: ET.Element) -> Iterator[ET.Element]:
    """The `<geom>`s of one body, in document order (a `<frame>`'s belong to its body)."""
    for child in element:
        if child.tag == "geom":
            yield child
        elif child.tag == "frame":
            yield from _body_geoms(child)


def _geom_elements(root: ET.Element, model: Any) -> list[ET.Element]:
    """The `<geom>` elements in the model's geom order: the world's, then each body's in
    depth-first order. Raises RuntimeError where they do not line up with `model`."""
    worldbodies = root.findall("worldbody")
    geoms = [g for world in worldbodies for g in _body_geoms(world)]
    for world in worldbodies:
        for body in world.iter("body"):
            geoms.extend(_body_geoms(body))
    names = [model.geom(i).name for i in range(model.ngeom)]
    if len(geoms) != model.ngeom or any(
        g.get("name") not in (None, name) for g, name in zip(geoms, names, strict=False)
    ):
        raise RuntimeError(
            f"the MJCF's {len(geoms)} <geom> elements do not line up with the model's "
            f"{model.ngeom} geoms; export_mjcf cannot write per-geom values into it"
        )
    return geoms


def _write_geom_field(root: ET.Element, model: Any, field: str) -> None:
    attribute = GEOM_ATTRIBUTES[field]
    values = getattr(model, field)
    for element, value in zip(_geom_elements(root, model), values, strict=True):
        element.set(attribute, _number_text(value))
    # One value for every geom: the defaults that set it say so too (every geom has it
    # written, so this changes no geom; the file then reads as one setting).
    if len(values) and np.all(values == values[0]):
        for default in root.iter("default"):
            for element in default.findall("geom"):
                if attribute in element.attrib:
                    element.set(attribute, _number_text(values[0]))


def _write_option_field(root: ET.Element, model: Any, name: str) -> None:
    options = root.findall("option")
    if not options:
        options = [ET.Element("option")]
        root.insert(1 if root.find("compiler") is not None else 0, options[0])
    for option in options:
        option.set(name, _number_text(getattr(model.opt, name)))


def _header(tool: str, config: TaskConfig, model: Any) -> str:
    dmin, dmax = CONTACT_SOLIMP[config.contact]
    # No double hyphen: XML comments cannot hold one.
    return (
        f"<!-- The {tool} task's model as mjx_toolgym's envs build it (assets.load_model): "
        f"contact {config.contact!r} (every geom's solimp dmin, dmax = {dmin}, {dmax}), solver "
        f"iterations {model.opt.iterations}, line-search iterations "
        f"{model.opt.ls_iterations}. The screw's pose, the start pose, the tooltip noise and "
        "the moving grasp are set per episode by the envs and are not in this file. Written "
        "by python -m mjx_toolgym.export_mjcf. -->\n"
    )


def task_mjcf(tool: str, *, model_path: str | Path | None = None, **task_options: Any) -> str:
    """The MJCF text of `tool`'s task model, as `make_env(tool, **task_options)` builds it.

    Args:
      tool: one of `TOOLS`.
      model_path: another MJCF file to start from, as `make_env`'s `model_path`.
      **task_options: `TaskConfig` fields (e.g. `contact="stiff"`, `iterations=4`); those
        that change no model field (noise, grasp, episode length, ...) are checked and
        otherwise have no effect on the file.

    Returns:
      The text: it compiles to a model equal, in every field `model_differences` compares,
      to the envs' `mj_model`.

    Raises:
      ValueError: an unknown tool or option, or an out-of-range value.
      RuntimeError: the task changes a model field that the export cannot write, or the text
        does not compile to the envs' model; the message names the fields.
    """
    import mujoco

    name = tool_spec(tool).name
    config = make_task_config(**task_options)
    source = Path(model_path) if model_path is not None else assets.model_path(name)
    task_model = assets.load_model(name, config, source)
    root = _read_inlined(source)
    _pin_asset_folders(root, source.resolve().parent)
    changed = model_differences(assets.load_model(name, None, source), task_model)
    for field in changed:
        option = field.removeprefix("opt.")
        if field in GEOM_ATTRIBUTES:
            _write_geom_field(root, task_model, field)
        elif option != field and option in OPTION_ATTRIBUTES:
            _write_option_field(root, task_model, option)
        else:
            raise RuntimeError(
                f"the task config changes the model's {field}, which export_mjcf cannot write "
                "into the MJCF; teach it (GEOM_ATTRIBUTES, OPTION_ATTRIBUTES)"
            )
    ET.indent(root, space="  ")
    text = _header(name, config, task_model) + ET.tostring(root, encoding="unicode") + "\n"
    written = mujoco.MjModel.from_xml_string(text)
    differ = model_differences(task_model, written)
    if differ:
        raise RuntimeError(
            f"the MJCF written for {name} compiles to a model unlike the envs' in "
            f"{', '.join(differ[:8])}{' ...' if len(differ) > 8 else ''}"
        )
    return text


def export_mjcf(
    tool: str, out: str | Path, *, model_path: str | Path | None = None, **task_options: Any
) -> Path:
    """Writes `task_mjcf(tool, ...)` to `out` (atomically; its folder is made, a file there
    replaced) and returns the path.

    Raises:
      ValueError, RuntimeError: as `task_mjcf`, before anything is written.
    """
    text = task_mjcf(tool, model_path=model_path, **task_options)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(out, text)
    return out


def build_parser():
    """The CLI's argument parser (errors are one line, exit 2)."""
    parser = one_line_parser(
        prog=program_name(PROG),
        description="Write one task's model as a single MJCF file, with the contact and "
        "solver options the envs apply in code (python -m mujoco.viewer --mjcf FILE opens "
        "it).",
    )
    parser.add_argument("tool", metavar="TOOL", help=f"the task: {', '.join(TOOLS)}")
    parser.add_argument(
        "--out",
        required=True,
        metavar="FILE.xml",
        help="the file to write (its folder is made; a file there is replaced)",
    )
    parser.add_argument(
        "--contact",
        default=TaskConfig.contact,
        metavar="|".join(CONTACT_SOLIMP),
        help=f"the tool-screw contact, {' or '.join(CONTACT_SOLIMP)} ({TaskConfig.contact}, "
        "the envs' default)",
    )
    parser.add_argument(
        "--iterations",
        type=int,
        metavar="N",
        help="constraint solver iterations (default: the MJCF's)",
    )
    parser.add_argument(
        "--ls-iterations",
        type=int,
        metavar="N",
        help="solver line-search iterations (default: the MJCF's)",
    )
    return parser


def _check_args(args) -> Path:
    """UsageError naming the flag of a bad value; returns the output path."""
    if args.tool not in TOOLS:
        raise UsageError(
            f"TOOL={args.tool!r} is not a ToolGym task; choose one of: {', '.join(TOOLS)}"
        )
    check_task_options(
        contact=args.contact, iterations=args.iterations, ls_iterations=args.ls_iterations
    )
    out = check_out_file("--out", args.out)
    if out.suffix.lower() != ".xml":
        raise UsageError(
            f"--out={args.out!r}: an MJCF file ends in .xml; give a name such as {args.tool}.xml"
        )
    return out


def main(argv: list[str] | None = None) -> int:
    """`python -m mjx_toolgym.export_mjcf TOOL --out FILE.xml [...]`; returns the exit code."""
    argv = sys.argv[1:] if argv is None else argv
    try:
        args = build_parser().parse_args(argv)
        out = _check_args(args)
        replaced = out.exists()
        options = {"contact": args.contact}
        for name in ("iterations", "ls_iterations"):
            if getattr(args, name) is not None:
                options[name] = getattr(args, name)
        path = export_mjcf(args.tool, out, **options)
    except (UsageError, ValueError) as err:
        print_error(PROG, err)
        return 2
    except OSError as err:
        print_error(PROG, f"--out={args.out!r}: cannot write it ({err}); choose another place")
        return 2
    dmin, dmax = CONTACT_SOLIMP[args.contact]
    print(
        f"wrote {path}{' (replaced the file there)' if replaced else ''}: {args.tool}, "
        f"contact {args.contact} (solimp {dmin} {dmax}); view it with "
        f"python -m mujoco.viewer --mjcf {path}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
