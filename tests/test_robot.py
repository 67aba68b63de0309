"""GP4 description: the committed URDF, yourdfpy vs Pinocchio FK, Jacobians vs finite differences."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from gta_core.errors import RobotError
from gta_core.robot.description import ARM_JOINT_NAMES, TCP_OFFSET, default_urdf_path, generate_urdf
from gta_core.robot.model import load_robot, load_urdf_display

FRAMES = ["link_6_t", "flange", "tool0", "tcp", "camera_color_optical_frame", "hande_body"]


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def test_committed_urdf_is_the_generated_one():
    assert default_urdf_path().read_text() == generate_urdf(), "run `python -m gta_core.robot.description`"


def test_limits_match_design_facts(robot):
    assert robot.joint_names == ARM_JOINT_NAMES
    np.testing.assert_allclose(np.rad2deg(robot.q_min), [-170, -110, -65, -200, -123, -455], atol=1e-6)
    np.testing.assert_allclose(np.rad2deg(robot.q_max), [170, 130, 200, 200, 123, 455], atol=1e-6)
    np.testing.assert_allclose(np.rad2deg(robot.v_max), [465, 465, 525, 565, 565, 1000], atol=1e-6)
    assert robot.within_limits(robot.q_home)


def test_zero_pose_and_tcp_offset(robot):
    q = np.zeros(6)
    flange = robot.frame_pose(q, "flange")
    np.testing.assert_allclose(flange[:3, 3], [0.290 + 0.072, 0, 0.330 + 0.260 + 0.015], atol=1e-10)
    tcp = robot.fk(q)
    np.testing.assert_allclose(tcp[:3, 2], [1, 0, 0], atol=1e-10)  # approach axis = flange x
    np.testing.assert_allclose(tcp[:3, 3] - flange[:3, 3], [TCP_OFFSET, 0, 0], atol=1e-10)
    # home posture points the gripper straight down above the table
    home = robot.fk(robot.q_home)
    assert home[2, 2] < -0.999 and 0.2 < home[2, 3] < 0.3


def test_yourdfpy_and_pinocchio_agree(robot):
    urdf = load_urdf_display()
    rng = np.random.default_rng(0)
    for _ in range(10):
        q = robot.random_q(rng)
        finger = float(rng.uniform(0, 0.025))
        urdf.update_cfg(robot.full_configuration(q, finger))
        poses = robot.frame_poses(q, FRAMES)
        for f in FRAMES:
            np.testing.assert_allclose(urdf.get_transform(f, "world"), poses[f], atol=1e-9, err_msg=f)
        # finger pads move symmetrically along the finger axis (tcp y)
        left = urdf.get_transform("hande_left_finger", "world")[:3, 3]
        right = urdf.get_transform("hande_right_finger", "world")[:3, 3]
        np.testing.assert_allclose((left - right) @ poses["tcp"][:3, 1], 2 * finger, atol=1e-9)


@pytest.mark.parametrize("frame", ["tcp", "camera_color_optical_frame"])
def test_jacobian_matches_finite_differences(robot, frame):
    rng = np.random.default_rng(1)
    eps = 1e-6
    for _ in range(5):
        q = robot.random_q(rng, margin=0.2)
        J = robot.jacobian(q, frame)
        T0 = robot.frame_pose(q, frame)
        Jfd = np.zeros((6, 6))
        for i in range(6):
            dq = np.zeros(6)
            dq[i] = eps
            T1 = robot.frame_pose(q + dq, frame)
            Jfd[:3, i] = (T1[:3, 3] - T0[:3, 3]) / eps
            Jfd[3:, i] = pin.log3(T1[:3, :3] @ T0[:3, :3].T) / eps  # world-frame angular velocity
        np.testing.assert_allclose(J, Jfd, atol=1e-5)


def test_bad_inputs_raise_typed_errors(robot):
    with pytest.raises(RobotError, match="shape"):
        robot.fk(np.zeros(5))
    with pytest.raises(RobotError, match="non-finite"):
        robot.fk(np.full(6, np.nan))
    with pytest.raises(RobotError, match="no frame"):
        robot.frame_pose(np.zeros(6), "nope")
