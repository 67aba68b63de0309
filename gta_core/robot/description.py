"""The GP4 + Robotiq Hand-E + D405 robot description, generated from the design facts.

The URDF is authored here, from the kinematic numbers in ``DESIGN.md`` ("Robot
facts"), and written to ``sample_data/robot/gp4.urdf`` by
``python -m gta_core.robot.description``. Every visual is a URDF primitive
(box / cylinder / sphere), so no mesh files are needed and both yourdfpy (the
viser display) and Pinocchio (kinematics) load the same single file.

Kinematic tree::

    world ─ table (fixed; table top is the plane z = 0)
          └ base_link (fixed at the origin, standing on the table)
             └ joint_1_s … joint_6_t ─ link_6_t
                └ flange (0.072 m along link_6_t x)
                   └ tool0 (rpy 180°, -90°, 0: tool0 z = approach axis)
                      ├ hande_coupler (11 mm) ─ hande_body (99 mm, r 37.5 mm)
                      │   ├ hande_left_finger  (prismatic +y, 0…0.025 m)
                      │   └ hande_right_finger (prismatic -y, 0…0.025 m)
                      ├ tcp (0.157 m along tool0 z, same orientation as tool0)
                      └ camera_link ─ camera_color_optical_frame (D405)

Finger joints: ``q = 0`` is closed (the pads touch on the approach axis), ``q =
0.025`` fully open; the opening between the pads is ``q_left + q_right``.

D405 mount (documented pose, in tool0): the camera sits on a bracket on the
Hand-E body's -x side, its optical centre at ``(-0.065, 0, 0.060)`` m from
tool0; the optical frame follows OpenCV (z forward, x right, y down) with
``z`` = the approach axis tilted 15° about tool0 y towards the fingers, ``x`` =
tool0 y. The optical axis therefore crosses the approach axis about 0.30 m from
the flange, just beyond the fingertips (TCP at 0.157 m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROBOT_NAME = "gp4_hande"
FLANGE_OFFSET = 0.072  # m, link_6_t -> flange along x
COUPLER_HEIGHT = 0.011  # m
HANDE_BODY_HEIGHT = 0.099  # m
HANDE_RADIUS = 0.0375  # m
FINGER_STROKE = 0.025  # m per finger
FINGER_SPEED = 0.15  # m/s
FINGER_EFFORT = 130.0  # N
FINGER_LENGTH = 0.055  # m, from the body face to the fingertip
TCP_OFFSET = 0.157  # m, flange -> TCP along the approach axis
CAMERA_XYZ = (-0.065, 0.0, 0.060)  # m, in tool0
CAMERA_TILT_DEG = 15.0
TABLE_SIZE = (1.0, 1.2, 0.04)  # m (x, y, thickness)
TABLE_CENTER_XY = (0.25, 0.0)

BLUE = (0.09, 0.33, 0.64, 1.0)
LIGHT = (0.85, 0.86, 0.88, 1.0)
DARK = (0.15, 0.15, 0.17, 1.0)
GREY = (0.55, 0.56, 0.58, 1.0)
WOOD = (0.76, 0.64, 0.48, 1.0)

DEG = math.pi / 180.0


@dataclass(frozen=True)
class JointFact:
    """One GP4 joint from the design table (angles in degrees)."""

    name: str
    parent: str
    child: str
    xyz: tuple[float, float, float]
    axis: tuple[float, float, float]
    lower_deg: float
    upper_deg: float
    vel_deg: float


GP4_JOINTS: tuple[JointFact, ...] = (
    JointFact("joint_1_s", "base_link", "link_1_s", (0, 0, 0.330), (0, 0, 1), -170, 170, 465),
    JointFact("joint_2_l", "link_1_s", "link_2_l", (0, 0, 0), (0, 1, 0), -110, 130, 465),
    JointFact("joint_3_u", "link_2_l", "link_3_u", (0, 0, 0.260), (0, -1, 0), -65, 200, 525),
    JointFact("joint_4_r", "link_3_u", "link_4_r", (0.290, 0, 0.015), (-1, 0, 0), -200, 200, 565),
    JointFact("joint_5_b", "link_4_r", "link_5_b", (0, 0, 0), (0, -1, 0), -123, 123, 565),
    JointFact("joint_6_t", "link_5_b", "link_6_t", (0, 0, 0), (-1, 0, 0), -455, 455, 1000),
)

ARM_JOINT_NAMES: tuple[str, ...] = tuple(j.name for j in GP4_JOINTS)
FINGER_JOINT_NAMES: tuple[str, ...] = ("hande_left_finger_joint", "hande_right_finger_joint")


def _f(x: float) -> str:
    s = f"{x:.15g}"
    return "0" if s in ("-0", "0") else s


def _v(v: tuple[float, ...] | np.ndarray) -> str:
    return " ".join(_f(float(x)) for x in v)


def rpy_from_matrix(R: np.ndarray) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw (rad) of a rotation ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    R = np.asarray(R, dtype=float)
    pitch = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    if abs(math.cos(pitch)) < 1e-9:  # gimbal lock: put everything in roll
        roll = math.atan2(-R[1, 2], R[1, 1])
        yaw = 0.0
    else:
        roll = math.atan2(R[2, 1], R[2, 2])
        yaw = math.atan2(R[1, 0], R[0, 0])
    return roll, pitch, yaw


def camera_mount_rotation() -> np.ndarray:
    """(3, 3) rotation tool0 <- camera optical frame (columns: x, y, z of the camera)."""
    a = CAMERA_TILT_DEG * DEG
    z = np.array([math.sin(a), 0.0, math.cos(a)])
    x = np.array([0.0, 1.0, 0.0])
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def _origin(xyz: tuple[float, ...] = (0, 0, 0), rpy: tuple[float, ...] = (0, 0, 0)) -> str:
    return f'<origin xyz="{_v(xyz)}" rpy="{_v(rpy)}"/>'


_ALONG = {"x": (0.0, math.pi / 2, 0.0), "y": (math.pi / 2, 0.0, 0.0), "z": (0.0, 0.0, 0.0)}


def _cyl(r: float, length: float, xyz: tuple[float, ...], along: str, material: str) -> str:
    return (
        f"    <visual>{_origin(xyz, _ALONG[along])}<geometry>"
        f'<cylinder radius="{_f(r)}" length="{_f(length)}"/></geometry>'
        f'<material name="{material}"/></visual>'
    )


def _box(size: tuple[float, ...], xyz: tuple[float, ...], material: str) -> str:
    return (
        f'    <visual>{_origin(xyz)}<geometry><box size="{_v(size)}"/></geometry><material name="{material}"/></visual>'
    )


def _link(name: str, visuals: list[str], mass: float = 0.0) -> str:
    inertial = ""
    if mass > 0:
        i = 1e-3 * mass
        inertial = (
            f'    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="{_f(mass)}"/>'
            f'<inertia ixx="{_f(i)}" ixy="0" ixz="0" iyy="{_f(i)}" iyz="0" izz="{_f(i)}"/></inertial>\n'
        )
    body = "\n".join(visuals)
    return (
        f'  <link name="{name}">\n{inertial}{body}\n  </link>'
        if visuals
        else f'  <link name="{name}">\n{inertial}  </link>'
    )


def _fixed(name: str, parent: str, child: str, xyz=(0, 0, 0), rpy=(0, 0, 0)) -> str:
    return f'  <joint name="{name}" type="fixed"><parent link="{parent}"/><child link="{child}"/>{_origin(xyz, rpy)}</joint>'


def _moving(kind: str, name: str, parent: str, child: str, xyz, axis, lower, upper, vel, effort) -> str:
    return (
        f'  <joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
        f'{_origin(xyz)}<axis xyz="{_v(axis)}"/>'
        f'<limit lower="{_f(lower)}" upper="{_f(upper)}" velocity="{_f(vel)}" effort="{_f(effort)}"/></joint>'
    )


_ARM_VISUALS: dict[str, list[str]] = {
    "base_link": [_cyl(0.08, 0.20, (0, 0, 0.10), "z", "blue"), _cyl(0.10, 0.02, (0, 0, 0.01), "z", "dark")],
    "link_1_s": [_box((0.13, 0.12, 0.11), (0, 0, -0.07), "blue"), _cyl(0.06, 0.15, (0, 0, 0), "y", "blue")],
    "link_2_l": [_box((0.06, 0.09, 0.26), (0, 0, 0.13), "blue"), _cyl(0.05, 0.13, (0, 0, 0.26), "y", "blue")],
    "link_3_u": [_cyl(0.05, 0.16, (0.05, 0, 0.015), "x", "blue")],
    "link_4_r": [_cyl(0.04, 0.16, (-0.10, 0, 0), "x", "light")],
    "link_5_b": [_cyl(0.035, 0.08, (0, 0, 0), "y", "blue"), _cyl(0.03, 0.06, (0.03, 0, 0), "x", "blue")],
    "link_6_t": [_cyl(0.03, 0.012, (FLANGE_OFFSET - 0.006, 0, 0), "x", "dark")],
}
_ARM_MASS = {
    "base_link": 6.0,
    "link_1_s": 4.0,
    "link_2_l": 3.0,
    "link_3_u": 2.5,
    "link_4_r": 1.5,
    "link_5_b": 0.8,
    "link_6_t": 0.2,
}


def generate_urdf() -> str:
    """The complete URDF text (deterministic, so the committed file can be checked)."""
    parts: list[str] = [
        '<?xml version="1.0"?>',
        "<!-- Generated by gta_core/robot/description.py from DESIGN.md robot facts; do not edit by hand. -->",
        f'<robot name="{ROBOT_NAME}">',
    ]
    for name, rgba in (("blue", BLUE), ("light", LIGHT), ("dark", DARK), ("grey", GREY), ("wood", WOOD)):
        parts.append(f'  <material name="{name}"><color rgba="{_v(rgba)}"/></material>')
    parts.append(_link("world", []))
    tx, ty, tz = TABLE_SIZE
    cx, cy = TABLE_CENTER_XY
    legs = [
        _box((0.04, 0.04, 0.70), (cx + sx * (tx / 2 - 0.05), cy + sy * (ty / 2 - 0.05), -tz - 0.35), "grey")
        for sx in (-1, 1)
        for sy in (-1, 1)
    ]
    parts.append(_link("table", [_box(TABLE_SIZE, (cx, cy, -tz / 2), "wood"), *legs]))
    parts.append(_fixed("world_table", "world", "table"))
    parts.append(_link("base_link", _ARM_VISUALS["base_link"], _ARM_MASS["base_link"]))
    parts.append(_fixed("table_base", "table", "base_link"))
    for j in GP4_JOINTS:
        parts.append(_link(j.child, _ARM_VISUALS[j.child], _ARM_MASS[j.child]))
        parts.append(
            _moving("revolute", j.name, j.parent, j.child, j.xyz, j.axis, j.lower_deg * DEG, j.upper_deg * DEG,
                    j.vel_deg * DEG, 100.0)
        )  # fmt: skip
    parts.append(_link("flange", []))
    parts.append(_fixed("joint_6_t-flange", "link_6_t", "flange", (FLANGE_OFFSET, 0, 0)))
    parts.append(_link("tool0", []))
    parts.append(_fixed("flange-tool0", "flange", "tool0", rpy=(math.pi, -math.pi / 2, 0.0)))
    # Robotiq Hand-E, in tool0 (z = approach).
    parts.append(
        _link("hande_coupler", [_cyl(HANDE_RADIUS, COUPLER_HEIGHT, (0, 0, COUPLER_HEIGHT / 2), "z", "dark")], 0.1)
    )
    parts.append(_fixed("tool0-hande_coupler", "tool0", "hande_coupler"))
    body = [
        _cyl(HANDE_RADIUS, HANDE_BODY_HEIGHT, (0, 0, HANDE_BODY_HEIGHT / 2), "z", "grey"),
        _box((0.05, 0.075, 0.01), (0, 0, HANDE_BODY_HEIGHT - 0.005), "dark"),
    ]
    parts.append(_link("hande_body", body, 0.9))
    parts.append(_fixed("hande_coupler-body", "hande_coupler", "hande_body", (0, 0, COUPLER_HEIGHT)))
    face = (0, 0, HANDE_BODY_HEIGHT)
    for side, sign in (("left", 1.0), ("right", -1.0)):
        finger = [_box((0.02, 0.008, FINGER_LENGTH), (0, sign * 0.004, FINGER_LENGTH / 2), "dark")]
        parts.append(_link(f"hande_{side}_finger", finger, 0.05))
        parts.append(
            _moving("prismatic", f"hande_{side}_finger_joint", "hande_body", f"hande_{side}_finger", face,
                    (0, sign, 0), 0.0, FINGER_STROKE, FINGER_SPEED, FINGER_EFFORT)
        )  # fmt: skip
    parts.append(_link("tcp", []))
    parts.append(_fixed("tool0-tcp", "tool0", "tcp", (0, 0, TCP_OFFSET)))
    # Intel RealSense D405 on the Hand-E body.
    R = camera_mount_rotation()
    cam_vis = [_box((0.042, 0.042, 0.023), (0, 0, -0.0115), "dark")]
    parts.append(_link("camera_link", cam_vis, 0.06))
    parts.append(_fixed("tool0-camera_link", "tool0", "camera_link", CAMERA_XYZ, rpy_from_matrix(R)))
    parts.append(_link("camera_color_optical_frame", []))
    parts.append(_fixed("camera_link-optical", "camera_link", "camera_color_optical_frame"))
    parts.append("</robot>")
    return "\n".join(parts) + "\n"


def default_urdf_path() -> Path:
    """``sample_data/robot/gp4.urdf`` of this checkout."""
    return Path(__file__).resolve().parents[2] / "sample_data" / "robot" / "gp4.urdf"


def write_urdf(path: str | Path | None = None) -> Path:
    """Generate the URDF and write it atomically (default: the sample_data copy)."""
    from gta_core.io import atomic_write_text

    return atomic_write_text(path or default_urdf_path(), generate_urdf())


if __name__ == "__main__":  # pragma: no cover
    print(write_urdf())
