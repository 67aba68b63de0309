"""The robot-description flags shared by `gta preview` and `gta app`.

``--urdf FILE`` (a ``.urdf`` or ``.xacro``), ``--xacro-arg name:=value`` (repeatable),
``--package-path DIR`` (repeatable; searched before ``ROS_PACKAGE_PATH``), ``--base-link``,
``--tcp-link``, ``--camera-link``, ``--finger-joints a,b``. They override the task file's
``robot:`` entry field by field (package paths: the flags' first). Without any of them the
bundled GP4 description is used.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from gta_core.robot.source import RobotSpec, parse_xacro_arg, spec_from_task_file


def add_robot_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("robot description (default: the bundled GP4 + Hand-E + D405)")
    g.add_argument("--urdf", type=Path, default=None, help="the cell's robot description: a .urdf or .xacro file")
    g.add_argument(
        "--xacro-arg", action="append", default=[], metavar="NAME:=VALUE", help="a xacro argument (repeatable)"
    )
    g.add_argument(
        "--package-path",
        action="append",
        type=Path,
        default=[],
        metavar="DIR",
        help="where package:// meshes and $(find pkg) live (repeatable; then ROS_PACKAGE_PATH)",
    )
    g.add_argument("--base-link", default=None, help="the arm chain's first link (default: the root link)")
    g.add_argument("--tcp-link", default=None, help="the TCP link (default: a link named tcp, else tool0)")
    g.add_argument(
        "--camera-link", default=None, help="the wrist camera's optical frame (default: camera_color_optical_frame)"
    )
    g.add_argument(
        "--finger-joints", default=None, metavar="A,B", help="finger joints (default: prismatic joints below the wrist)"
    )


def robot_spec(args: argparse.Namespace, task_path: Path | None = None) -> RobotSpec:
    """The description to load: the task file's ``robot:`` entry (if any), overridden by the flags."""
    base = spec_from_task_file(task_path) if task_path is not None else None
    spec = base or RobotSpec()
    changes: dict[str, Any] = {}
    if args.urdf is not None:
        changes["urdf"] = args.urdf
        if base is not None:  # another file: the task's xacro arguments were for its own file
            changes["xacro_args"] = ()
    if args.xacro_arg:
        changes["xacro_args"] = tuple(parse_xacro_arg(a) for a in args.xacro_arg)
    if args.package_path:
        changes["package_paths"] = (*args.package_path, *spec.package_paths)
    for key in ("base_link", "tcp_link", "camera_link"):
        if getattr(args, key) is not None:
            changes[key] = getattr(args, key)
    if args.finger_joints is not None:
        changes["finger_joints"] = tuple(s.strip() for s in args.finger_joints.split(",") if s.strip())
    return replace(spec, **changes)


def print_robot_warnings(robot: Any) -> None:
    """One ``WARNING:`` line per problem that did not stop the kinematics (a mesh not found)."""
    for w in robot.warnings:
        sys.stderr.write(f"WARNING: {w}\n")


def load_task_robot(args: argparse.Namespace, task_path: Path | None, lifted: Any = None) -> Any:
    """Load the robot for a task (flags over its ``robot:`` entry), check its DOF, print its warnings.

    Returns a :class:`gta_core.robot.model.RobotModel`; raises RobotDescriptionError (exit 2 in the CLI).
    """
    from gta_core.robot.chain import dof_needed
    from gta_core.robot.model import load_robot_spec

    types = [c.type for s in getattr(lifted, "steps", []) for c in s.controllers]
    spec = robot_spec(args, task_path)
    robot = load_robot_spec(spec, dof=dof_needed(types) if lifted is not None else 0)
    print_robot_warnings(robot)
    if spec.urdf is not None:
        print(
            f"robot: {robot.urdf_path} ({len(robot.joint_names)} arm joints {robot.base_frame} -> {robot.tcp_frame}, "
            f"fingers {', '.join(robot.finger_names) or 'none'}, camera {robot.camera_frame or 'none'})"
        )
    return robot
