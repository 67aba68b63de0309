"""Grounding: lifting across holes, axes from keypoints and from local geometry (analytic surfaces)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gta_core.errors import DegenerateAxisError, GroundingError
from gta_core.grounding import (
    GroundedAxis,
    GroundedKeypoint,
    axis_from_keypoints,
    axis_global,
    edge_direction,
    ground_keypoints,
    lift_pixels,
    principal_direction,
    project_onto_plane,
    surface_normal,
)
from gta_core.scene import Camera, Frame

W, H, F = 320, 240, 300.0


def _camera(pos=(0.4, 0.0, 0.45), tilt_deg: float = 0.0) -> Camera:
    """A camera above the table looking down (world -z), optionally tilted about world x."""
    x_c = np.array([1.0, 0.0, 0.0])
    y_c = np.array([0.0, -1.0, 0.0])
    z_c = np.array([0.0, 0.0, -1.0])
    R = np.stack([x_c, y_c, z_c], axis=1)
    a = np.radians(tilt_deg)
    Rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    T = np.eye(4)
    T[:3, :3] = Rx @ R
    T[:3, 3] = pos
    K = np.array([[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1]])
    return Camera(W, H, K, 0.001, T)


def _rays(cam: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Camera centre (3,) and world ray directions (H, W, 3) scaled so that t = camera depth."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    dc = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u)], axis=-1)
    return cam.position, dc @ cam.T_world_camera[:3, :3].T


def _render(cam: Camera, t: np.ndarray) -> Frame:
    d = np.where(np.isfinite(t) & (t > 0), t, 0).astype(np.float32)
    return Frame(np.zeros((H, W, 3), np.uint8), cam, d, name="analytic")


def _plane(cam: Camera, p0: np.ndarray, n: np.ndarray) -> np.ndarray:
    o, d = _rays(cam)
    with np.errstate(divide="ignore", invalid="ignore"):
        return ((p0 - o) @ n) / (d @ n)


def _sphere(cam: Camera, c: np.ndarray, r: float) -> np.ndarray:
    o, d = _rays(cam)
    oc = o - c
    a = np.sum(d * d, axis=-1)
    b = 2 * d @ oc
    cc = oc @ oc - r * r
    disc = b * b - 4 * a * cc
    with np.errstate(invalid="ignore"):
        return np.where(disc >= 0, (-b - np.sqrt(disc)) / (2 * a), np.inf)


def _cylinder_x(cam: Camera, c: np.ndarray, r: float) -> np.ndarray:
    """A cylinder of radius r whose axis is the world line through c along x."""
    o, d = _rays(cam)
    oc = (o - c)[1:]
    dd = d[..., 1:]
    a = np.sum(dd * dd, axis=-1)
    b = 2 * dd @ oc
    cc = oc @ oc - r * r
    disc = b * b - 4 * a * cc
    with np.errstate(invalid="ignore"):
        return np.where(disc >= 0, (-b - np.sqrt(disc)) / (2 * a), np.inf)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def _surface_point(frame: Frame, uv: tuple[int, int]) -> np.ndarray:
    return frame.lift(np.array([uv], dtype=float))[0]


# --------------------------------------------------------------------------- normals on analytic surfaces


@pytest.mark.parametrize("tilt", [0.0, 25.0])
@pytest.mark.parametrize(
    "n", [np.array([0.0, 0.0, 1.0]), np.array([0.3, -0.2, 1.0]), np.array([-0.5, 0.4, 1.0])], ids=["flat", "t1", "t2"]
)
def test_normal_of_a_plane(tilt, n):
    cam = _camera(tilt_deg=tilt)
    n = n / np.linalg.norm(n)
    frame = _render(cam, _plane(cam, np.array([0.4, 0.0, 0.02]), n))
    p = _surface_point(frame, (150, 130))
    ax = surface_normal(frame, p, radius=0.015, name="n", at="plane.p")
    assert _angle_deg(ax.vector, n) < 1.0  # oriented toward the camera (which is above)
    assert ax.provenance.startswith("normal@plane.p (PCA, r=0.015 m, ")
    np.testing.assert_allclose(ax.origin, p)


@pytest.mark.parametrize("uv", [(160, 120), (175, 110), (140, 135)])
def test_normal_of_a_sphere(uv):
    cam = _camera()
    c = np.array([0.4, 0.0, 0.0])
    frame = _render(cam, _sphere(cam, c, 0.08))
    p = _surface_point(frame, uv)
    ax = surface_normal(frame, p, radius=0.012)
    assert _angle_deg(ax.vector, p - c) < 1.0


@pytest.mark.parametrize("uv", [(160, 120), (100, 105), (220, 132)])
def test_normal_of_a_cylinder(uv):
    cam = _camera()
    c = np.array([0.4, 0.0, 0.0])
    frame = _render(cam, _cylinder_x(cam, c, 0.06))
    p = _surface_point(frame, uv)
    ax = surface_normal(frame, p, radius=0.012)
    radial = p - c
    radial[0] = 0.0
    assert _angle_deg(ax.vector, radial) < 1.0
    # The principal direction of a thin strip along the cylinder is its axis (x), sign: largest component > 0.
    thin = _render(cam, _cylinder_x(cam, c, 0.004))
    q = _surface_point(thin, (160, 120))
    pd = principal_direction(thin, q, radius=0.02, name="axis")
    assert _angle_deg(pd.vector, np.array([1.0, 0, 0])) < 1.0
    pd2 = principal_direction(thin, q, radius=0.02, name="axis", toward=np.array([-1.0, 0, 0]))
    assert _angle_deg(pd2.vector, np.array([-1.0, 0, 0])) < 1.0
    assert pd.provenance.startswith("principal@point")


def test_principal_direction_of_a_disc_is_degenerate():
    cam = _camera()
    frame = _render(cam, _plane(cam, np.array([0.4, 0.0, 0.0]), np.array([0.0, 0, 1])))
    p = _surface_point(frame, (160, 120))
    with pytest.raises(DegenerateAxisError, match="no dominant direction"):
        principal_direction(frame, p, radius=0.015)


def test_edge_direction_of_a_box_edge():
    cam = _camera()
    o, d = _rays(cam)
    t_table = _plane(cam, np.zeros(3), np.array([0.0, 0, 1]))
    t_top = _plane(cam, np.array([0.0, 0, 0.05]), np.array([0.0, 0, 1]))
    top = o + t_top[..., None] * d
    on_box = (top[..., 0] < 0.40) & (np.abs(top[..., 1]) < 0.2)  # a box whose edge x = 0.40 runs along y
    frame = _render(cam, np.where(on_box, t_top, t_table))
    p = np.array([0.3995, 0.01, 0.05])
    ax = edge_direction(frame, p, radius=0.015, name="edge", at="box.edge")
    assert _angle_deg(ax.vector, np.array([0.0, 1.0, 0.0])) < 1.0
    assert ax.provenance.startswith("edge@box.edge")
    with pytest.raises(GroundingError, match="depth-edge points"):
        edge_direction(frame, np.array([0.33, 0.0, 0.05]), radius=0.01)


def test_local_geometry_errors():
    cam = _camera()
    frame = _render(cam, _plane(cam, np.array([0.4, 0.0, 0.0]), np.array([0.0, 0, 1])))
    with pytest.raises(GroundingError, match="only 0 target points"):
        surface_normal(frame, np.array([0.4, 0.0, 0.2]), radius=0.01)  # in mid-air
    with pytest.raises(GroundingError, match="radius"):
        surface_normal(frame, np.array([0.4, 0.0, 0.0]), radius=-1)
    with pytest.raises(GroundingError, match="behind the camera"):
        surface_normal(frame, np.array([0.4, 0.0, 1.0]))
    rgb = Frame(np.zeros((H, W, 3), np.uint8), cam, None)
    with pytest.raises(GroundingError, match="no depth"):
        surface_normal(rgb, np.array([0.4, 0.0, 0.0]))


# --------------------------------------------------------------------------- lifting


def test_lifting_across_holes():
    cam = _camera()
    t = _plane(cam, np.array([0.4, 0.0, 0.0]), np.array([0.0, 0, 1]))
    t[100:140, 140:180] = 0.0  # a hole
    frame = _render(cam, t)
    pix = np.array([[120.0, 80.0], [160.0, 120.0], [141.0, 139.0]])
    pts, filled = lift_pixels(frame, pix)
    assert filled.tolist() == [False, True, True]
    # Holes take the nearest valid depth (the plane is fronto-parallel: same depth everywhere) on their own ray.
    np.testing.assert_allclose(pts[:, 2], 0.0, atol=1e-6)
    uv, _ = cam.project(pts)
    np.testing.assert_allclose(uv, pix, atol=1e-6)
    gk = ground_keypoints(frame, {"a": pix[0], "b": pix[1]}, {"a": 0.9})
    assert gk["a"].score == pytest.approx(0.9) and gk["b"].score == 1.0
    t2 = t.copy()
    t2[:, :] = 0.0
    t2[0, 0] = 0.45
    with pytest.raises(GroundingError, match="no valid depth within"):
        lift_pixels(_render(cam, t2), pix[1:2])
    with pytest.raises(GroundingError, match="no depth"):
        lift_pixels(Frame(np.zeros((H, W, 3), np.uint8), cam, None), pix)


# --------------------------------------------------------------------------- keypoint and global axes


def test_axes_from_keypoints_and_global():
    a = GroundedKeypoint("pan.handle", [1, 2], [0.5, 0.0, 0.02], 0.8)
    b = np.array([0.4, 0.0, 0.02])
    ax = axis_from_keypoints("scrape_dir", "pan.handle", a, "pan.center", b)
    np.testing.assert_allclose(ax.vector, [-1, 0, 0])
    np.testing.assert_allclose(ax.origin, a.point)
    assert ax.provenance == "keypoints:pan.handle->pan.center"
    with pytest.raises(DegenerateAxisError, match="coincide"):
        axis_from_keypoints("x", "a", b, "b", b + 1e-8)
    g = axis_global("gravity", [0, 0, -9.81])
    np.testing.assert_allclose(g.vector, [0, 0, -1])
    assert g.origin is None and g.provenance == "global"
    with pytest.raises(DegenerateAxisError):
        axis_global("zero", [0, 0, 0])
    with pytest.raises(GroundingError, match="NaN"):
        axis_global("bad", [np.nan, 0, 1])


@settings(max_examples=50, deadline=None)
@given(
    v=st.lists(st.floats(-10, 10), min_size=3, max_size=3),
    n=st.lists(st.floats(-10, 10), min_size=3, max_size=3),
)
def test_project_onto_plane_is_unit_and_orthogonal(v, n):
    v, n = np.array(v), np.array(n)
    if np.linalg.norm(v) < 1e-3 or np.linalg.norm(n) < 1e-3:
        return
    ax = GroundedAxis("a", v, None, "global")
    nu = n / np.linalg.norm(n)
    residual = np.linalg.norm(ax.vector - (ax.vector @ nu) * nu)
    if residual < 1e-7:  # parallel (the library's threshold is 1e-6)
        with pytest.raises(DegenerateAxisError):
            project_onto_plane(ax, n)
        return
    if residual < 1e-5:  # too close to the threshold to say
        return
    p = project_onto_plane(ax, GroundedAxis("n", n))
    assert np.linalg.norm(p.vector) == pytest.approx(1.0)
    assert abs(p.vector @ nu) < 1e-6
    assert p.vector @ ax.vector >= -1e-9  # same side: the in-plane part of v
    assert "projected onto plane normal to n" in p.provenance


def test_parallel_projection_is_degenerate():
    with pytest.raises(DegenerateAxisError, match="parallel"):
        project_onto_plane(GroundedAxis("a", [0, 0, 2.0]), np.array([0, 0, -1.0]))


def test_json_round_trip():
    k = GroundedKeypoint("tip", [3.5, 4.0], [0.1, 0.2, 0.3], 0.7, True)
    assert GroundedKeypoint.from_json(k.to_json()).to_json() == k.to_json()
    a = GroundedAxis("n", [0, 0, 3.0], [1, 2, 3], "normal@x")
    b = GroundedAxis.from_json(a.to_json())
    np.testing.assert_allclose(b.vector, [0, 0, 1])
    assert b.to_json() == a.to_json()
    assert GroundedAxis.from_json({"vector": [1, 0, 0]}, name="g").origin is None
    with pytest.raises(GroundingError, match="missing 'point'"):
        GroundedKeypoint.from_json({"name": "x", "pixel": [1, 2]})
    with pytest.raises(GroundingError, match=r"shape \(3,\)"):
        GroundedAxis("x", [1, 2])
