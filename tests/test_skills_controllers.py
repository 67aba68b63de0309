"""The four controllers: task rows against finite differences, convergence, anti-windup, JSON."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from gta_core.errors import GroundingError, SchemaError
from gta_core.skills.base import WorldState
from gta_core.skills.controllers import (
    AxisAlign,
    ForceAlign,
    PosAlign,
    PosWaypoint,
    controller_from_json,
    offset_rotation,
)


def make_state(T: np.ndarray, tool_pts: dict, tool_axes: dict, world_pts: dict, world_axes: dict) -> WorldState:
    """Tool points/axes are given in the TCP frame (attached); world ones are fixed."""
    R, t = T[:3, :3], T[:3, 3]
    pts = {k: R @ v + t for k, v in tool_pts.items()} | dict(world_pts)
    axes = {k: R @ v for k, v in tool_axes.items()} | dict(world_axes)
    return WorldState(T.copy(), pts, axes)


def apply_twist(T: np.ndarray, xi: np.ndarray, dt: float) -> np.ndarray:
    """Move the TCP by the world-frame twist xi = [v, w] at the TCP for dt seconds."""
    out = T.copy()
    out[:3, 3] = T[:3, 3] + xi[:3] * dt
    out[:3, :3] = Rotation.from_rotvec(xi[3:] * dt).as_matrix() @ T[:3, :3]
    return out


def random_pose(rng: np.random.Generator) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
    T[:3, 3] = rng.uniform(-0.3, 0.3, 3) + [0.4, 0, 0.2]
    return T


TOOL_PTS = {"spatula.tip": np.array([0.05, 0.02, 0.12])}
TOOL_AXES = {"spatula.tip_dir": np.array([0.2, 0.1, 0.97]) / np.linalg.norm([0.2, 0.1, 0.97])}
WORLD_PTS = {"pan.center": np.array([0.4, -0.05, 0.01])}
WORLD_AXES = {"pan.down": np.array([0.0, 0.0, -1.0]), "pan.scrape_dir": np.array([1.0, 0.0, 0.0])}


def state_at(T):
    return make_state(T, TOOL_PTS, TOOL_AXES, WORLD_PTS, WORLD_AXES)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000))
def test_point_rows_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    T = random_pose(rng)
    c = PosAlign("spatula.tip", "pan.center")
    rows = c.rows(state_at(T), 0.01)
    xi = rng.normal(size=6)
    h = 1e-6
    p0 = state_at(T).points["spatula.tip"]
    p1 = state_at(apply_twist(T, xi, h)).points["spatula.tip"]
    np.testing.assert_allclose(rows.A @ xi, (p1 - p0) / h, atol=1e-5)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000))
def test_axis_rows_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    T = random_pose(rng)
    c = AxisAlign("spatula.tip_dir", "pan.down", [0, 0, 30], ref="pan.scrape_dir")
    s0 = state_at(T)
    rows = c.rows(s0, 0.01)
    xi = rng.normal(size=6)
    h = 1e-6
    phi0, phi1 = c.angle(s0), c.angle(state_at(apply_twist(T, xi, h)))
    if phi0 < 1e-3 or phi0 > math.pi - 1e-3:
        return
    # phi_dot = -u . w: the first row predicts how fast the error angle closes
    np.testing.assert_allclose(rows.A[0] @ xi, -(phi1 - phi0) / h, atol=1e-4)
    # the rows never ask for rotation about a1 itself
    a1 = s0.axes["spatula.tip_dir"]
    np.testing.assert_allclose(rows.A[:, 3:] @ a1, 0, atol=1e-12)


def test_force_row_matches_finite_differences():
    rng = np.random.default_rng(3)
    T = random_pose(rng)
    c = ForceAlign("pan.down", 5.0, at="spatula.tip")
    rows = c.rows(state_at(T), 0.01)
    xi = rng.normal(size=6)
    h = 1e-6
    p0 = state_at(T).points["spatula.tip"]
    p1 = state_at(apply_twist(T, xi, h)).points["spatula.tip"]
    assert rows.A.shape == (1, 6)
    np.testing.assert_allclose(rows.A[0] @ xi, np.array([0, 0, -1.0]) @ (p1 - p0) / h, atol=1e-5)


def simulate(controllers, T, steps=600, dt=0.01, force_fn=None):
    """Least-squares on the stacked rows (no robot): enough to see that the requests converge."""
    for c in controllers:
        c.reset()
    for _ in range(steps):
        s = state_at(T)
        if force_fn is not None:
            s.force = force_fn(s)
        rs = [c.rows(s, dt) for c in controllers]
        A = np.vstack([r.A for r in rs])
        b = np.concatenate([r.b for r in rs])
        xi = np.linalg.lstsq(A, b, rcond=None)[0]
        T = apply_twist(T, xi, dt)
    s = state_at(T)
    if force_fn is not None:
        s.force = force_fn(s)
    return s


def test_posalign_with_offset_and_axisalign_converge():
    T = np.eye(4)
    T[:3, 3] = [0.3, 0.2, 0.3]
    pa = PosAlign("spatula.tip", "pan.center", theta=0.05, alpha="world.up")
    aa = AxisAlign("spatula.tip_dir", "pan.down", [0, 0, 45], ref="pan.scrape_dir")
    s = simulate([aa, pa], T)
    assert pa.done(s) and aa.done(s)
    np.testing.assert_allclose(s.points["spatula.tip"], WORLD_PTS["pan.center"] + [0, 0, 0.05], atol=3e-3)
    tgt = aa.target(s)
    np.testing.assert_allclose(tgt, [math.sqrt(0.5), 0, -math.sqrt(0.5)], atol=1e-12)
    assert math.degrees(aa.angle(s)) < 1.0


def test_posalign_alpha_latched_at_step_start():
    T = np.eye(4)
    T[:3, 3] = [0.4, -0.05, 0.3]  # tip starts above the centre: alpha = unit(g1 - g2) ~ up
    pa = PosAlign("spatula.tip", "pan.center", theta=0.1)
    s = state_at(T)
    pa.rows(s, 0.01)
    a0 = pa.approach(s).copy()
    T2 = apply_twist(T, np.array([0.5, 0, 0, 0, 0, 0]), 0.1)
    pa.rows(state_at(T2), 0.01)
    np.testing.assert_array_equal(pa.approach(state_at(T2)), a0)
    pa.reset()
    pa.rows(state_at(T2), 0.01)
    assert not np.allclose(pa.approach(state_at(T2)), a0)


def test_waypoints_scalar_and_circle():
    T = np.eye(4)
    T[:3, 3] = [0.3, 0.0, 0.2]
    wp = PosWaypoint("spatula.tip", "pan.center", "pan.scrape_dir", [-0.03, 0.0, 0.03])
    s = simulate([wp], T, steps=800)
    assert wp.done(s) and wp.index == 2
    np.testing.assert_allclose(s.points["spatula.tip"], WORLD_PTS["pan.center"] + [0.03, 0, 0], atol=3e-3)

    circ = PosWaypoint(
        "spatula.tip",
        "pan.center",
        "pan.down",
        [[0, 0.03 * math.cos(t), 0.03 * math.sin(t)] for t in np.linspace(0, 6.28, 9)],
    )
    wps = circ.waypoints(state_at(T))
    np.testing.assert_allclose(np.linalg.norm(wps - WORLD_PTS["pan.center"], axis=1), 0.03, atol=1e-9)
    np.testing.assert_allclose(wps[:, 2], WORLD_PTS["pan.center"][2], atol=1e-12)  # circle in the plane normal to alpha


def test_null_axes_remove_the_force_direction():
    T = np.eye(4)
    T[:3, 3] = [0.3, 0.0, 0.2]
    wp = PosWaypoint("spatula.tip", "pan.center", "pan.scrape_dir", [0.0])
    wp.null_axes = [np.array([0, 0, -1.0])]
    r = wp.rows(state_at(T), 0.01)
    assert r.A.shape == (2, 6)
    np.testing.assert_allclose(r.A[:, 2], 0, atol=1e-12)  # no row moves the tip along the push axis


def contact_force(s: WorldState) -> np.ndarray:
    """Spring floor at z = 0.01 under the tip: 2000 N/m; force on the tool points up."""
    depth = 0.01 - s.points["spatula.tip"][2]
    return np.array([0, 0, 2000.0 * max(depth, 0.0)])


def test_force_reaches_target_against_a_spring():
    T = np.eye(4)
    T[:3, 3] = [0.4, -0.05, 0.0]  # tip 1 cm above the floor
    T[:3, 3] -= TOOL_PTS["spatula.tip"] - [0, 0, 0.01 + 0.01]
    fa = ForceAlign("pan.down", 5.0, at="spatula.tip", tolerance=0.05)
    s = simulate([fa], T, steps=1500, force_fn=contact_force)
    assert fa.done(s), fa.measured(s)
    assert abs(fa.measured(s) - 5.0) < 0.25


def test_force_anti_windup():
    fa = ForceAlign("pan.down", 5.0, kp=0.002, ki=0.01, integral_limit=0.01, max_speed=0.04)
    for _ in range(10_000):  # 100 s of free motion (no contact): the integral must not wind up
        s = fa.command(0.0, 0.01)
    assert fa.ki * fa.integral <= fa.integral_limit + 1e-12
    assert s <= fa.max_speed
    # once the force overshoots, the command reverses within a few steps instead of unwinding for seconds
    steps = 0
    while fa.command(20.0, 0.01) > 0:
        steps += 1
        assert steps < 100
    assert steps < 100


def test_force_sign_convention():
    fa = ForceAlign("pan.down", 5.0)
    s = state_at(np.eye(4))
    s.force = np.array([0, 0, 5.0])  # the pan pushes the tool up: the tool pushes down with 5 N
    assert fa.measured(s) == pytest.approx(5.0)
    assert fa.done(s)


def test_offset_rotation_convention():
    # rz tilts the frame's x toward its y
    np.testing.assert_allclose(offset_rotation([0, 0, 90]) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(offset_rotation([90, 0, 0]) @ [1, 0, 0], [1, 0, 0], atol=1e-12)


@pytest.mark.parametrize(
    "c",
    [
        PosAlign("a.p", "b.q", theta=0.02, alpha="world.up"),
        PosWaypoint("a.p", "b.q", "b.dir", [[0, 0.01, 0], [0, 0, 0.01]], ref="world.up"),
        AxisAlign("gripper.z", "world.down", [0, 0, 45]),
        ForceAlign("b.down", 7.5, at="a.p"),
    ],
)
def test_controller_json_round_trip(c):
    c.priority = 2
    c.fixed_axes = {
        "a2" if c.type == "AxisAlign" else ("a1" if c.type == "ForceAlign" else "alpha"): np.array([0, 0, 1.0])
    }
    c.null_axes = [np.array([1.0, 0, 0])]
    c.grounded = {"target": [0.1, 0.2, 0.3]}
    d = c.to_json()
    back = controller_from_json(d)
    assert back.to_json() == d
    assert type(back) is type(c) and back.priority == 2


def test_bad_parameters_raise_schema_errors():
    with pytest.raises(SchemaError, match="theta"):
        ForceAlign("a.b", -1.0)
    with pytest.raises(SchemaError, match="3 numbers"):
        AxisAlign("a.b", "c.d", [0, 45])
    with pytest.raises(SchemaError, match="mix"):
        PosWaypoint("a.p", "b.q", "b.d", [0.1, [0, 0, 1]])
    with pytest.raises(SchemaError, match="unknown type"):
        controller_from_json({"type": "PosAlgn"})


def test_unknown_name_at_runtime_lists_known():
    with pytest.raises(GroundingError, match="known points"):
        PosAlign("spatula.tipp", "pan.center").rows(state_at(np.eye(4)), 0.01)
