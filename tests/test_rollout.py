"""Rollout: grasp, carry, contact force, release, limits, typed failures (test controllers against base.py)."""

from __future__ import annotations

import numpy as np

from gta_core.robot.contact import force_along
from gta_core.skills.base import Controller, TaskRows, WorldState


def skew(r):
    return np.array([[0, -r[2], r[1]], [r[2], 0, -r[0]], [-r[1], r[0], 0]])


class PointTo(Controller):
    type = "PosAlign"
    translational = True

    def __init__(self, point, target, priority=0, gain=2.0, vmax=0.3, tol=1e-3):
        self.point, self.target, self.priority, self.gain, self.vmax, self.tol = (
            point,
            np.asarray(target, float),
            priority,
            gain,
            vmax,
            tol,
        )

    def _err(self, s):
        return self.target - s.points[self.point]

    def rows(self, s: WorldState, dt):
        e = self._err(s)
        r = s.points[self.point] - s.tcp
        A = np.hstack([np.eye(3), -skew(r)])
        b = self.gain * e
        n = np.linalg.norm(b)
        if n > self.vmax:
            b *= self.vmax / n
        return TaskRows(A, b, float(np.linalg.norm(e)), "m")

    def done(self, s):
        return float(np.linalg.norm(self._err(s))) < self.tol


class AxisTo(Controller):
    type = "AxisAlign"
    translational = False

    def __init__(self, axis, target, priority=1, gain=2.0, tol=np.deg2rad(0.5)):
        self.axis, self.target, self.priority, self.gain, self.tol = (
            axis,
            np.asarray(target, float) / np.linalg.norm(target),
            priority,
            gain,
            tol,
        )

    def _angle(self, s):
        a = s.axes[self.axis]
        return float(np.arccos(np.clip(a @ self.target, -1, 1)))

    def rows(self, s, dt):
        a = s.axes[self.axis]
        c = np.cross(a, self.target)
        ang = self._angle(s)
        u = c / np.linalg.norm(c) if np.linalg.norm(c) > 1e-9 else np.zeros(3)
        # two rows spanning the plane orthogonal to a
        tmp = np.eye(3)[np.argmin(np.abs(a))]
        e1 = np.cross(a, tmp)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(a, e1)
        P = np.vstack([e1, e2])
        A = np.hstack([np.zeros((2, 3)), P])
        b = P @ (self.gain * ang * u)
        return TaskRows(A, b, ang, "rad")

    def done(self, s):
        return self._angle(s) < self.tol


class PushForce(Controller):
    type = "ForceAlign"
    translational = True

    def __init__(self, axis, theta, priority=0, gain=0.002, tol=0.05):
        self.a1, self.theta, self.priority, self.gain, self.tol = (
            np.asarray(axis, float),
            float(theta),
            priority,
            gain,
            tol,
        )

    def rows(self, s, dt):
        f = force_along(s.force, self.a1)
        A = np.hstack([self.a1, np.zeros(3)])[None]
        v = self.gain * (self.theta - f)
        return TaskRows(A, [np.clip(v, -0.05, 0.05)], abs(self.theta - f), "N")

    def done(self, s):
        return abs(force_along(s.force, self.a1) - self.theta) < self.tol * self.theta


import json  # noqa: E402

import pytest  # noqa: E402

from gta_core.errors import StepFailedError, UnreachableTargetError  # noqa: E402
from gta_core.robot.contact import ContactSpec, PlaneContact  # noqa: E402
from gta_core.robot.plot import plot_trajectory  # noqa: E402
from gta_core.robot.rollout import RolloutObject, RolloutStep, rollout  # noqa: E402

DOWN = [0, 0, -1]


def _spatula() -> RolloutObject:
    pts = {"handle": np.array([0.40, 0.18, 0.02]), "tip": np.array([0.40, 0.36, 0.02])}
    cloud = np.array([[0.40, 0.18 + 0.002 * i, 0.02 + dz] for i in range(-10, 10) for dz in (-0.006, 0.0, 0.006)])
    cloud[:, 0] += np.tile([-0.006, 0.0, 0.006], len(cloud) // 3)
    return RolloutObject("spatula", pts, {"tip_dir": np.array([0.0, 1.0, 0.0])}, cloud)


@pytest.fixture(scope="module")
def traj():
    steps = [
        RolloutStep(
            "approach",
            [PointTo("gripper.tcp", [0.40, 0.18, 0.02]), AxisTo("gripper.z", DOWN), AxisTo("gripper.x", [0, 1, 0], 2)],
            grasp="spatula",
        ),
        RolloutStep("carry", [PointTo("spatula.tip", [0.40, -0.05, 0.03]), AxisTo("gripper.z", DOWN)]),
        RolloutStep(
            "press",
            [PushForce([0, 0, -1], 5.0, gain=0.004), AxisTo("gripper.z", DOWN)],
            contact=ContactSpec("spatula.tip", [0, 0, 0.0], [0, 0, 1], 3000, 20),
            hold=0.5,
        ),
        RolloutStep("release", [PointTo("gripper.tcp", [0.35, 0.0, 0.25]), AxisTo("gripper.z", DOWN)], release=True),
    ]
    return rollout(steps, [_spatula()])


def test_every_step_succeeds_within_limits(traj):
    assert traj.success, [(s.name, s.reason) for s in traj.steps]
    rep = traj.limit_report()
    assert rep["max_position_overshoot_rad"] == 0.0
    assert rep["max_velocity_ratio"] <= 1.0 + 1e-9
    for s in traj.steps:
        for c in s.controllers:
            tol = {"m": 0.005, "rad": np.deg2rad(2.0), "N": 0.15 * 5.0}[c["unit"]]
            assert c["final_error"] <= tol, (s.name, c)


def test_grasp_attaches_and_carries_the_tool(traj):
    grasp = next(a for a in traj.attachments if a["event"] == "grasp")
    i = grasp["sample"]
    assert traj.gripper[0] == pytest.approx(0.025) and traj.gripper[i] < 0.01  # closed on the 12 mm handle
    T_tcp_obj = grasp["T_tcp_object"]
    carry = traj.steps[1]
    T_obj = traj.objects["spatula"][carry.end]
    np.testing.assert_allclose(T_obj, traj.tcp[carry.end] @ T_tcp_obj, atol=1e-9)
    tip = T_obj[:3, :3] @ np.array([0.40, 0.36, 0.02]) + T_obj[:3, 3]
    assert np.linalg.norm(tip - [0.40, -0.05, 0.03]) < 0.005  # the tool tip was driven to its goal
    np.testing.assert_allclose(traj.objects["spatula"][: i + 1], np.broadcast_to(np.eye(4), (i + 1, 4, 4)))


def test_force_phase_holds_within_band(traj):
    press = traj.steps[2]
    assert press.force_target == 5.0
    assert press.force_hold_error is not None and press.force_hold_error <= 0.15
    assert abs(press.force[-1] - 5.0) <= 0.05 * 5.0


def test_release_detaches(traj):
    rel = next(a for a in traj.attachments if a["event"] == "release")
    last = traj.objects["spatula"][-1]
    np.testing.assert_allclose(last, traj.objects["spatula"][rel["sample"]])
    assert traj.gripper[-1] == pytest.approx(0.025)


def test_trajectory_json_schema_and_plot(traj, tmp_path):
    path = traj.save(tmp_path / "trajectory.json")
    d = json.loads(path.read_text())
    assert d["joint_names"][0] == "joint_1_s" and len(d["t"]) == len(d["q"]) == len(d["gripper"])
    s = d["steps"][2]
    assert {"name", "start", "end", "success", "controllers", "force", "force_target"} <= set(s)
    assert s["controllers"][0] == {
        "type": "ForceAlign",
        "priority": 0,
        "final_error": s["controllers"][0]["final_error"],
        "unit": "N",
    }
    assert d["steps"][0]["force"] is None and d["steps"][0]["force_target"] is None
    png = plot_trajectory(traj, tmp_path / "trajectory.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_unreachable_target_is_a_typed_error():
    step = RolloutStep("far", [PointTo("gripper.tcp", [1.5, 0.0, 0.3]), AxisTo("gripper.z", DOWN)], timeout=20)
    with pytest.raises(UnreachableTargetError, match="far"):
        rollout([step], raise_on_failure=True)
    tr = rollout([step])
    assert not tr.success and tr.failed_step.error_type == "UnreachableTargetError"
    assert np.all(np.isfinite(tr.q))


def test_timeout_is_reported_with_step_and_reason():
    step = RolloutStep("slow", [PointTo("gripper.tcp", [0.30, 0.10, 0.10], gain=0.5, vmax=0.01)], timeout=0.3)
    tr = rollout([step])
    assert not tr.success and "timeout" in tr.steps[0].reason and tr.steps[0].error_type == "StepFailedError"
    with pytest.raises(StepFailedError, match="slow"):
        rollout([step], raise_on_failure=True)


def test_contact_never_pulls():
    c = PlaneContact(ContactSpec("x", [0, 0, 0], [0, 0, 2.0], 1000, 50))
    assert np.all(c.force([0, 0, 0.01], [0, 0, 0]) == 0)
    np.testing.assert_allclose(c.force([0, 0, -0.002], [0, 0, 0]), [0, 0, 2.0])
    assert np.all(c.force([0, 0, -0.001], [0, 0, 1.0]) == 0)  # leaving fast: damping cancels, clamped at 0
