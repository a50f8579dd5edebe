"""Finds the MJCF models and loads a task's `mujoco.MjModel`.

In a wheel the top-level `models/` folder is installed as `mjx_toolgym/models/`; in a source
checkout it sits beside the package. Both layouts are looked up, the installed one first.
"""

from __future__ import annotations

import copy
import functools
from pathlib import Path

import numpy as np

from mjx_toolgym.feedback import WRIST_SITE, add_wrist_sensor
from mjx_toolgym.tasks import CONTACT_SOLIMP, TaskConfig, tool_spec

_PACKAGE_DIR = Path(__file__).resolve().parent


def models_dir() -> Path:
    """The folder holding the task MJCF files.

    Raises:
      FileNotFoundError: neither the installed nor the source-checkout folder exists.
    """
    for candidate in (_PACKAGE_DIR / "models", _PACKAGE_DIR.parent / "models"):
        if (candidate / "common.xml").is_file():
            return candidate
    raise FileNotFoundError(
        f"mjx_toolgym's MJCF models are missing: looked in {_PACKAGE_DIR / 'models'} and "
        f"{_PACKAGE_DIR.parent / 'models'}; reinstall the package (pip install .)"
    )


def model_path(tool: str) -> Path:
    """Path of `tool`'s MJCF file."""
    return models_dir() / tool_spec(tool).model_file


@functools.cache
def _load_xml(path: str, wrist_ft: bool = False):
    import mujoco

    try:
        if not wrist_ft:
            return mujoco.MjModel.from_xml_path(path)
        spec = mujoco.MjSpec.from_file(path)
        add_wrist_sensor(spec)
        model = spec.compile()
        # The moving grasp turns the site against its body: MuJoCo's shortcut for a site
        # compiled unturned (its body's frame) would ignore that.
        model.site_sameframe[model.site(WRIST_SITE).id] = mujoco.mjtSameFrame.mjSAMEFRAME_NONE
        return model
    except Exception as err:  # mujoco raises ValueError with the parser's message
        raise ValueError(
            f"model file {path} failed to load: {err}; restore it from the package "
            "(pip install --force-reinstall mjx_toolgym) or fix the XML"
        ) from err


def load_model(tool: str, config: TaskConfig | None = None, path: str | Path | None = None):
    """Loads `tool`'s model, with the contact and solver options of `config` applied.

    Args:
      tool: one of `TOOLS`.
      config: its `contact` sets every geom's solimp dmin/dmax (`CONTACT_SOLIMP`), its
        iterations / ls_iterations the solver's, its `wrist_ft` adds the wrist's force and
        torque sensors (`feedback.add_wrist_sensor`); None keeps the MJCF's (stiff) contact
        and options.
      path: another MJCF file to load instead of the packaged one.

    Returns:
      A fresh `mujoco.MjModel` (the caller may modify it).
    """
    wrist_ft = config is not None and config.wrist_ft
    source = _load_xml(str(Path(path) if path is not None else model_path(tool)), wrist_ft)
    model = copy.deepcopy(source)
    if config is not None:
        model.geom_solimp[:, 0:2] = CONTACT_SOLIMP[config.contact]
        if config.iterations is not None:
            model.opt.iterations = config.iterations
        if config.ls_iterations is not None:
            model.opt.ls_iterations = config.ls_iterations
    return model


def tooltip_offset(model) -> np.ndarray:
    """The tooltip site's position in the end-effector body's frame, metres (3,)."""
    import mujoco

    tool = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "tool")
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tooltip")
    if tool < 0 or site < 0:
        raise ValueError("model has no body 'tool' or site 'tooltip'; it is not a ToolGym task")
    if np.any(model.body_quat[tool] != np.array([1.0, 0.0, 0.0, 0.0])):
        raise ValueError("the tool body must not be rotated relative to the end-effector")
    return np.asarray(model.body_pos[tool] + model.site_pos[site], dtype=np.float64)
