"""`python -m mjx_toolgym.export_mjcf`: the written MJCF is the envs' model, field for field
and step for step, opens from any folder, and bad input gets one line and exit code 2.
Classic MuJoCo only (no JAX)."""

from __future__ import annotations

import itertools

import mujoco
import numpy as np
import pytest

from mjx_toolgym import TOOLS, export_mjcf
from mjx_toolgym.assets import load_model
from mjx_toolgym.classic import make_classic_env
from mjx_toolgym.expert import expert_policy
from mjx_toolgym.tasks import CONTACT_SOLIMP, make_task_config

CASES = list(itertools.product(TOOLS, sorted(CONTACT_SOLIMP)))


def _mjb(model) -> bytes:
    """The model as MuJoCo's binary file: equal bytes, equal models."""
    buffer = np.zeros(mujoco.mj_sizeModel(model), np.uint8)
    mujoco.mj_saveModel(model, None, buffer)
    return buffer.tobytes()


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """Every tool's file for both contacts, written through the CLI."""
    folder = tmp_path_factory.mktemp("mjcf")
    paths = {}
    for tool, contact in CASES:
        path = folder / contact / f"{tool}.xml"
        assert export_mjcf.main([tool, "--out", str(path), "--contact", contact]) == 0
        paths[tool, contact] = path
    return paths


@pytest.mark.parametrize(("tool", "contact"), CASES)
def test_the_file_is_the_envs_model(tool, contact, exported, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # nothing resolves against the file's folder or the package
    written = mujoco.MjModel.from_xml_path(str(exported[tool, contact]))
    envs = make_classic_env(tool, contact=contact).model
    assert (written.nq, written.nv, written.nu, written.ngeom, written.nbody) == (
        envs.nq,
        envs.nv,
        envs.nu,
        envs.ngeom,
        envs.nbody,
    )
    for field in (
        "geom_solimp",
        "geom_solref",
        "geom_friction",
        "geom_pos",
        "geom_quat",
        "geom_size",
        "body_mass",
        "body_inertia",
        "actuator_gainprm",
        "actuator_biasprm",
        "actuator_forcerange",
        "dof_damping",
        "mesh_vert",
    ):
        np.testing.assert_array_equal(getattr(written, field), getattr(envs, field), field)
    for option in ("timestep", "iterations", "ls_iterations", "integrator", "solver", "cone"):
        assert getattr(written.opt, option) == getattr(envs.opt, option), option
    np.testing.assert_array_equal(
        written.geom_solimp[:, 0:2], np.tile(CONTACT_SOLIMP[contact], (written.ngeom, 1))
    )
    # The whole model, byte for byte, and the module's own field-by-field comparison.
    assert _mjb(written) == _mjb(envs)
    assert export_mjcf.model_differences(written, envs) == []


@pytest.mark.parametrize(("tool", "contact"), CASES)
def test_stepping_the_file_repeats_the_envs_physics(tool, contact, exported):
    """The expert's episode (400 physics steps, the tool on the screw) replayed on the file's
    model: the same qpos and qvel at every control step."""
    env = make_classic_env(tool, contact=contact, success_terminates=False)
    policy = expert_policy(tool)
    model = mujoco.MjModel.from_xml_path(str(exported[tool, contact]))
    data = mujoco.MjData(model)
    observation, _ = env.reset(seed=3)
    data.qpos[:], data.ctrl[:] = env.data.qpos, env.data.ctrl
    data.mocap_pos[:], data.mocap_quat[:] = env.data.mocap_pos, env.data.mocap_quat
    mujoco.mj_forward(model, data)
    in_contact = 0
    for _ in range(env.config.episode_length):
        observation, *_ = env.step(policy(observation))
        data.ctrl[:] = env.data.ctrl
        for _ in range(env.config.substeps):
            mujoco.mj_step(model, data)
            in_contact += data.ncon > 0
        np.testing.assert_array_equal(data.qpos, env.data.qpos)
        np.testing.assert_array_equal(data.qvel, env.data.qvel)
    assert in_contact >= 10  # physics steps on the screw: the contact's softness was used


def test_soft_and_stiff_files_differ_where_the_contact_does(exported):
    for tool in TOOLS:
        soft = mujoco.MjModel.from_xml_path(str(exported[tool, "soft"]))
        stiff = mujoco.MjModel.from_xml_path(str(exported[tool, "stiff"]))
        assert export_mjcf.model_differences(soft, stiff) == ["geom_solimp"]
        assert exported[tool, "soft"].read_text() != exported[tool, "stiff"].read_text()
    # The stiff contact is the MJCF's own: its file compiles to the bare MJCF's model.
    assert _mjb(mujoco.MjModel.from_xml_path(str(exported["pipe_wrench", "stiff"]))) == _mjb(
        load_model("pipe_wrench")
    )


def test_solver_options_are_written(tmp_path):
    path = export_mjcf.export_mjcf(
        "screwdriver", tmp_path / "s.xml", contact="stiff", iterations=3, ls_iterations=5
    )
    model = mujoco.MjModel.from_xml_path(str(path))
    assert (model.opt.iterations, model.opt.ls_iterations) == (3, 5)
    config = make_task_config(contact="stiff", iterations=3, ls_iterations=5)
    assert _mjb(model) == _mjb(load_model("screwdriver", config))
    # Options that are per episode, not model fields, change nothing in the file.
    assert export_mjcf.task_mjcf("screwdriver", noise_scale=0.0, grasp_pos_range=0.003) == (
        export_mjcf.task_mjcf("screwdriver")
    )


def test_a_model_with_mesh_files_opens_from_another_folder(tmp_path, monkeypatch):
    source = tmp_path / "source"
    (source / "meshes").mkdir(parents=True)
    (source / "meshes" / "tet.obj").write_text(
        "v 0 0 0\nv 0.02 0 0\nv 0 0.02 0\nv 0 0 0.02\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
    )
    (source / "parts.xml").write_text(
        '<mujoco><asset><mesh name="tet" file="tet.obj"/></asset></mujoco>'
    )
    (source / "model.xml").write_text(
        '<mujoco model="tet"><compiler meshdir="meshes"/><include file="parts.xml"/>'
        '<worldbody><body name="b"><freejoint/><geom type="mesh" mesh="tet"/>'
        '<geom name="ball" size="0.01" pos="0 0 0.05"/></body></worldbody></mujoco>'
    )
    out = export_mjcf.export_mjcf(
        "normal_wrench", tmp_path / "elsewhere" / "tet.xml", model_path=source / "model.xml"
    )
    monkeypatch.chdir(tmp_path)
    written = mujoco.MjModel.from_xml_path(str(out))
    envs = load_model("normal_wrench", make_task_config(), source / "model.xml")
    np.testing.assert_array_equal(written.mesh_vert, envs.mesh_vert)
    assert export_mjcf.model_differences(written, envs) == []
    assert str((source / "meshes").resolve()) in out.read_text()
    assert "<include" not in out.read_text()


def test_the_packaged_files_need_no_folder(exported):
    text = exported["ratchet_wrench", "soft"].read_text()
    assert "<include" not in text and "meshdir" not in text and 'file="' not in text
    assert 'euler="0 0 30"' in text  # the source's own orientation text, not a rounded quat
    assert "--" not in text.split("-->")[0].removeprefix("<!--")  # a well-formed comment


def test_a_model_change_it_cannot_write_is_an_error(monkeypatch):
    real = export_mjcf.assets.load_model

    def heavier_tool(tool, config=None, path=None):
        model = real(tool, config, path)
        if config is not None:
            model.body_mass[-1] *= 2
        return model

    monkeypatch.setattr(export_mjcf.assets, "load_model", heavier_tool)
    with pytest.raises(RuntimeError, match="body_mass"):
        export_mjcf.task_mjcf("normal_wrench")


def test_a_file_unlike_the_envs_model_is_not_written(monkeypatch, tmp_path):
    # MuJoCo's own 6-digit printing of the soft solimp's numbers, were it used.
    monkeypatch.setattr(export_mjcf, "_number_text", lambda v: " ".join("0.8" for _ in v))
    out = tmp_path / "x.xml"
    with pytest.raises(RuntimeError, match="unlike the envs'.*geom_solimp"):
        export_mjcf.export_mjcf("normal_wrench", out)
    assert not out.exists()


def test_a_file_there_is_replaced_and_said_so(tmp_path, capsys):
    out = tmp_path / "nw.xml"
    out.write_text("old")
    assert export_mjcf.main(["normal_wrench", "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert "replaced" in said and "python -m mujoco.viewer --mjcf" in said
    assert out.read_text().startswith("<!--") and not list(tmp_path.glob(".*.tmp"))


@pytest.mark.parametrize(
    ("argv", "flag"),
    [
        (["hammer", "--out", "{out}"], "TOOL='hammer'"),
        (["normal_wrench", "--out", "{out}", "--contact", "hard"], "--contact='hard'"),
        (["normal_wrench", "--out", "{out}", "--iterations", "0"], "--iterations=0"),
        (["normal_wrench", "--out", "{out}", "--ls-iterations", "x"], "--ls-iterations"),
        (["normal_wrench", "--out", "{folder}"], "--out="),
        (["normal_wrench", "--out", "{txt}"], "--out="),
        (["normal_wrench"], "--out"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, flag, tmp_path, capsys):
    out = tmp_path / "kept.xml"
    out.write_text("a user's file")
    paths = {"out": str(out), "folder": str(tmp_path), "txt": str(tmp_path / "m.txt")}
    assert export_mjcf.main([a.format(**paths) for a in argv]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.count("\n") == 1, captured.err
    assert captured.err.startswith("python -m mjx_toolgym.export_mjcf: error: ")
    assert flag in captured.err
    assert out.read_text() == "a user's file" and not (tmp_path / "m.txt").exists()


def test_errors_name_the_console_script_when_run_through_it(monkeypatch, capsys):
    monkeypatch.setattr("sys.argv", ["/venv/bin/mjx-toolgym-export-mjcf"])
    assert export_mjcf.main(["hammer", "--out", "x.xml"]) == 2
    assert capsys.readouterr().err.startswith("mjx-toolgym-export-mjcf: error: TOOL='hammer'")
