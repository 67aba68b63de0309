"""Loading the cell's own robot description: URDF or xacro, package:// meshes, the chain from the file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import SAMPLE_DATA
from robot_files import PACKAGE, add_meshes, edit_joint, make_package, renamed_cell

from app.cli import main
from gta_core.errors import RobotDescriptionError, SchemaError
from gta_core.robot.chain import rename_links
from gta_core.robot.description import ARM_JOINT_NAMES, FINGER_JOINT_NAMES, TCP_OFFSET, generate_urdf
from gta_core.robot.model import load_robot, load_robot_spec
from gta_core.robot.source import RobotSpec, spec_from_task_file

TASK = SAMPLE_DATA / "tasks" / "scraping.yaml"


def _load(path: Path, dof: int = 0, **kw) -> object:
    return load_robot_spec(RobotSpec(urdf=path, **kw), dof=dof)


def _write(tmp_path: Path, xml: str, name: str = "robot.urdf") -> Path:
    p = tmp_path / name
    p.write_text(xml)
    return p


def test_bundled_defaults_come_from_the_file():
    robot = load_robot()
    assert robot.joint_names == ARM_JOINT_NAMES
    assert robot.finger_names == FINGER_JOINT_NAMES  # found as the prismatic joints below the wrist
    assert (robot.tcp_frame, robot.base_frame, robot.camera_frame) == ("tcp", "world", "camera_color_optical_frame")
    assert robot.warnings == ()
    np.testing.assert_allclose(robot.v_max[-1], np.deg2rad(1000))
    np.testing.assert_allclose(robot.q_min[2], np.deg2rad(-65))
    q = robot.q_home
    np.testing.assert_array_equal(robot.camera_pose(q), robot.frame_pose(q, "camera_color_optical_frame"))


def test_renamed_links_and_package_meshes_match_the_bundled_kinematics(tmp_path):
    urdf, ws = renamed_cell(tmp_path)
    robot = _load(urdf, dof=6, package_paths=(ws,), tcp_link="my_tcp")
    ref = load_robot()
    assert robot.tcp_frame == "my_tcp" and robot.joint_names == ref.joint_names
    assert robot.warnings == ()
    rng = np.random.default_rng(3)
    for _ in range(10):
        q = ref.random_q(rng)
        np.testing.assert_allclose(robot.fk(q), ref.fk(q), atol=1e-12)
        np.testing.assert_allclose(robot.jacobian(q), ref.jacobian(q), atol=1e-12)
    for arr in ("q_min", "q_max", "v_max", "q_home"):
        np.testing.assert_array_equal(getattr(robot, arr), getattr(ref, arr))
    # every package:// mesh was rewritten to the package's file, and the display loads it
    stl = (ws / "src" / PACKAGE / "meshes" / "link.stl").resolve()
    assert robot.xml.count(str(stl)) == 3 and "package://" not in robot.xml
    display = robot.display_urdf()
    assert any(len(g.vertices) == 8 for g in display.scene.geometry.values())
    assert display is robot.display_urdf()  # loaded once, shared


def test_default_tcp_link_is_tcp_then_tool0(tmp_path):
    only_tool0 = _write(tmp_path, rename_links(generate_urdf(), {"tcp": "my_tcp"}))
    robot = _load(only_tool0)
    assert robot.tcp_frame == "tool0"
    q = robot.q_home
    np.testing.assert_allclose(
        robot.fk(q)[:3, 3] + TCP_OFFSET * robot.fk(q)[:3, 2], robot.frame_pose(q, "my_tcp")[:3, 3]
    )
    neither, _ = renamed_cell(tmp_path)
    with pytest.raises(RobotDescriptionError, match="no link named 'tcp' or 'tool0'.*--tcp-link"):
        _load(neither)


def test_ros_package_path_and_relative_and_file_uris(tmp_path, monkeypatch):
    urdf, ws = renamed_cell(tmp_path)
    monkeypatch.setenv("ROS_PACKAGE_PATH", str(ws / "src"))
    assert _load(urdf, tcp_link="my_tcp").warnings == ()
    stl = make_package(tmp_path / "other") / "meshes" / "link.stl"
    rel = Path("..") / "other" / "src" / PACKAGE / "meshes" / "link.stl"  # relative to the URDF's folder
    for uri in (rel.as_posix(), f"file://{stl}"):
        p = _write(urdf.parent, add_meshes(urdf.read_text(), uri, ("link_4_r",)), "m.urdf")
        robot = _load(p, tcp_link="my_tcp")
        assert robot.warnings == () and robot.xml.count(str(stl.resolve())) == 1


def test_missing_mesh_is_a_warning_and_kinematics_still_run(tmp_path):
    urdf, _ = renamed_cell(tmp_path)  # no --package-path: the package is not found
    robot = _load(urdf, tcp_link="my_tcp")
    assert len(robot.warnings) == 3
    assert all("not found" in w and PACKAGE in w and "kinematics still run" in w for w in robot.warnings)
    np.testing.assert_allclose(robot.fk(robot.q_home), load_robot().fk(robot.q_home), atol=1e-12)


def _xacro(tmp_path: Path) -> tuple[Path, Path]:
    pkg = make_package(tmp_path / "ws")
    (pkg / "urdf").mkdir()
    (pkg / "urdf" / "props.xacro").write_text(
        '<?xml version="1.0"?>\n<robot xmlns:xacro="http://www.ros.org/wiki/xacro">\n'
        f'  <xacro:property name="cell_mesh" value="package://{PACKAGE}/meshes/link.stl"/>\n</robot>\n'
    )
    text = generate_urdf().replace(
        '<robot name="gp4_hande">',
        '<robot name="gp4_hande" xmlns:xacro="http://www.ros.org/wiki/xacro">\n'
        '  <xacro:arg name="tcp_offset" default="0.157"/>\n'
        f'  <xacro:include filename="$(find {PACKAGE})/urdf/props.xacro"/>',
    )
    tcp_joint = '<child link="tcp"/><origin xyz="0 0 0.157" rpy="0 0 0"/>'
    assert tcp_joint in text
    text = text.replace(tcp_joint, '<child link="tcp"/><origin xyz="0 0 $(arg tcp_offset)" rpy="0 0 0"/>')
    text = add_meshes(text, "${cell_mesh}", ("link_1_s",))
    return _write(tmp_path, text, "cell.urdf.xacro"), tmp_path / "ws"


def test_xacro_with_an_argument_and_find(tmp_path):
    path, ws = _xacro(tmp_path)
    default = _load(path, package_paths=(ws,))
    longer = _load(path, package_paths=(ws,), xacro_args=(("tcp_offset", "0.2"),))
    q = default.q_home
    assert default.warnings == () and "package://" not in default.xml
    d = longer.fk(q)[:3, 3] - default.fk(q)[:3, 3]
    np.testing.assert_allclose(d, 0.043 * default.fk(q)[:3, 2], atol=1e-12)
    with pytest.raises(RobotDescriptionError, match=rf"\$\(find {PACKAGE}\): package not found"):
        _load(path)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda x: x[:-20], "malformed URDF, not valid XML"),
        (lambda x: x.replace("<robot", "<robo", 1).replace("</robot>", "</robo>"), "expected <robot>"),
        (lambda x: x.replace('<child link="link_3_u"/>', '<child link="nowhere"/>'), "child link 'nowhere'"),
        (lambda x: x.replace('<child link="hande_coupler"/>', '<child link="link_2_l"/>'), "kinematic loop"),
        (lambda x: edit_joint(x, "joint_4_r", limit_velocity=None), "'joint_4_r' has no velocity limit"),
        (lambda x: edit_joint(x, "joint_2_l", type="screw"), "type 'screw' is not one of"),
    ],
    ids=["truncated", "not-robot", "unknown-link", "loop", "no-velocity", "bad-type"],
)
def test_malformed_descriptions_raise_one_typed_error(tmp_path, edit, match):
    with pytest.raises(RobotDescriptionError, match=match):
        _load(_write(tmp_path, edit(generate_urdf())))


def test_malformed_xacro(tmp_path):
    bad = '<robot name="r" xmlns:xacro="http://www.ros.org/wiki/xacro"><xacro:no_such_macro/></robot>'
    with pytest.raises(RobotDescriptionError, match="malformed xacro.*no_such_macro"):
        _load(_write(tmp_path, bad, "bad.xacro"))
    with pytest.raises(RobotDescriptionError, match="malformed xacro"):
        _load(_write(tmp_path, '<robot name="r"><link name="a"/>', "cut.xacro"))


def test_chain_checks(tmp_path):
    with pytest.raises(RobotDescriptionError, match="5 actuated joints.*needs 6"):
        load_robot_spec(RobotSpec(tcp_link="link_5_b"), dof=6)
    assert load_robot_spec(RobotSpec(tcp_link="link_5_b"), dof=3).nq == 5
    with pytest.raises(RobotDescriptionError, match="--tcp-link 'no_such_link': no such link in gp4.urdf"):
        load_robot_spec(RobotSpec(tcp_link="no_such_link"))
    with pytest.raises(RobotDescriptionError, match="--camera-link 'nope'"):
        load_robot_spec(RobotSpec(camera_link="nope"))
    with pytest.raises(RobotDescriptionError, match="--finger-joints: no joint 'grip'"):
        load_robot_spec(RobotSpec(finger_joints=("grip",)))
    with pytest.raises(RobotDescriptionError, match="not below base link 'hande_body'"):
        load_robot_spec(RobotSpec(base_link="hande_body"))
    # a base link below the root: the joints above it are locked (none here), the chain starts there
    assert load_robot_spec(RobotSpec(base_link="base_link")).joint_names == ARM_JOINT_NAMES


def test_continuous_joint_gets_a_bounded_range(tmp_path):
    robot = _load(_write(tmp_path, edit_joint(generate_urdf(), "joint_6_t", type="continuous")))
    assert robot.nq == 6 and robot.q_max[5] == pytest.approx(2 * np.pi)
    assert any("continuous" in w for w in robot.warnings)


def _task_with_robot(tmp_path: Path, robot: dict) -> Path:
    doc = yaml.safe_load(TASK.read_text())
    for obj in doc["objects"].values():
        obj["reference"] = {k: str((TASK.parent / v).resolve()) for k, v in obj["reference"].items()}
        obj["target"] = str((TASK.parent / obj["target"]).resolve())
    doc["robot"] = robot
    p = tmp_path / "task.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


def test_task_yaml_robot_entry(tmp_path):
    from app.robot_args import robot_spec
    from gta_core.skills.tasks import load_task

    urdf, ws = renamed_cell(tmp_path)
    task = _task_with_robot(tmp_path, {"urdf": "cell/my_cell.urdf", "package_path": "ws", "tcp_link": "my_tcp"})
    assert load_task(task).name == "scraping"  # the task loader accepts the entry
    spec = spec_from_task_file(task)
    assert spec is not None and spec.urdf == tmp_path / "cell" / "my_cell.urdf" and spec.package_paths == (ws,)
    assert load_robot_spec(spec, dof=6).warnings == ()
    # the flags override the entry field by field
    from app.cli import build_parser

    args = build_parser().parse_args(["preview", "--task", str(task), "--out", "x", "--tcp-link", "my_tool0"])
    assert robot_spec(args, task).tcp_link == "my_tool0"
    bad = _task_with_robot(tmp_path, {"urdf": "x.urdf", "tcp": "a"})
    with pytest.raises(SchemaError, match="robot.tcp: unknown field"):
        spec_from_task_file(bad)


def test_preview_cli_runs_every_step_on_the_loaded_description(tmp_path, capsys):
    urdf, ws = renamed_cell(tmp_path)
    out = tmp_path / "out"
    argv = ["preview", "--task", str(TASK), "--backbone", "geometry", "--urdf", str(urdf), "--package-path", str(ws)]
    rc = main([*argv, "--tcp-link", "my_tcp", "--out", str(out)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "my_tcp" in captured.out and "WARNING" not in captured.err
    traj = json.loads((out / "trajectory.json").read_text())
    assert traj["success"] and traj["joint_names"] == list(ARM_JOINT_NAMES)
    assert [s["name"] for s in traj["steps"]] == [s["name"] for s in yaml.safe_load(TASK.read_text())["steps"]]

    rc = main([*argv, "--tcp-link", "no_such_link", "--out", str(tmp_path / "bad")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("error: --tcp-link 'no_such_link': no such link")
    assert not (tmp_path / "bad").exists()


@pytest.mark.parametrize(
    ("extra", "match"),
    [
        (["--tcp-link", "link_5_b"], "5 actuated joints"),
        (["--xacro-arg", "novalue"], "expected name:=value"),
        (["--urdf", "missing.urdf"], "file not found"),
    ],
)
def test_preview_cli_bad_robot_is_one_error_line(tmp_path, capsys, extra, match):
    rc = main(["preview", "--task", str(TASK), "--backbone", "geometry", *extra, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("error:") and match in err[0]


def test_app_loads_the_robot_once_and_rollouts_use_it(tmp_path, capsys):
    from app import cmd_app
    from app.cli import build_parser
    from gta_core.robot.model import set_default_robot

    urdf, ws = renamed_cell(tmp_path)
    args = build_parser().parse_args(["app", "--urdf", str(urdf), "--package-path", str(ws), "--tcp-link", "my_tcp"])
    try:
        cmd_app._load_robot(args)
        robot = load_robot()
        assert robot.tcp_frame == "my_tcp" and robot.urdf_path == urdf.resolve()
        assert load_robot() is robot
    finally:
        set_default_robot(None)
    assert load_robot().tcp_frame == "tcp"
    # a bad description stops `gta app` before any server starts
    assert main(["app", "--urdf", str(urdf), "--tcp-link", "no_such_link"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: --tcp-link 'no_such_link'")


def test_cli_prints_one_warning_line_per_missing_mesh(tmp_path, capsys):
    from app.cli import build_parser
    from app.robot_args import load_task_robot
    from gta_core.skills.tasks import load_task

    urdf, _ = renamed_cell(tmp_path)
    args = build_parser().parse_args(["preview", "--task", str(TASK), "--out", "o", "--urdf", str(urdf),
                                      "--tcp-link", "my_tcp"])  # fmt: skip
    robot = load_task_robot(args, TASK, load_task(TASK))
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(e.startswith("WARNING: my_cell.urdf: link 'link_") for e in err)
    assert robot.nq == 6


def test_joints_off_the_arm_are_locked_at_their_default(tmp_path):
    extra = (
        '<link name="box"/><joint name="free" type="floating"><parent link="world"/><child link="box"/></joint>'
        '<link name="flag"/><joint name="spinner" type="revolute"><parent link="table"/><child link="flag"/>'
        '<axis xyz="0 0 1"/><limit lower="-1" upper="-0.5" velocity="1" effort="1"/></joint>'
        '<link name="flag_tip"/><joint name="tip" type="fixed"><parent link="flag"/><child link="flag_tip"/>'
        '<origin xyz="1 0 0"/></joint></robot>'
    )
    robot = _load(_write(tmp_path, generate_urdf().replace("</robot>", extra)))
    assert robot.joint_names == ARM_JOINT_NAMES and robot.locked["spinner"] == -0.5
    tip = robot.frame_pose(robot.q_home, "flag_tip")[:3, 3]
    np.testing.assert_allclose(tip, [np.cos(-0.5), np.sin(-0.5), 0.0], atol=1e-12)
    assert robot.full_configuration(robot.q_home)["spinner"] == -0.5
