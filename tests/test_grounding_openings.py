"""lift_off_surface: points in the air (a plate's hole centre, a cup's opening) on analytic scenes."""

from __future__ import annotations

import numpy as np
import pytest

from gta_core.grounding import lift_off_surface
from gta_core.scene import Camera, Frame

W, H = 320, 240


def _camera(tilt_deg: float) -> Camera:
    """Looking down at (0.4, 0, 0) from 0.4 m away, tilted about the world x axis."""
    K = np.array([[215.0, 0, (W - 1) / 2], [0, 215.0, (H - 1) / 2], [0, 0, 1]])
    a = np.radians(tilt_deg)
    z_cam = np.array([0.0, np.sin(a), -np.cos(a)])  # optical axis
    x_cam = np.array([1.0, 0.0, 0.0])
    y_cam = np.cross(z_cam, x_cam)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x_cam, y_cam, z_cam])
    T[:3, 3] = np.array([0.4, 0.0, 0.0]) - 0.4 * z_cam
    return Camera(W, H, K, 0.0001, T)


def _render(cam: Camera, solid, zmax: float) -> Frame:
    """Depth by marching each pixel's ray (1 mm steps) to the first point inside ``solid`` or the table."""
    v, u = np.mgrid[0:H, 0:W]
    o, d = cam.ray(np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64))
    t_top = (o[2] - zmax) / -d[:, 2]
    depth_axis = d @ cam.T_world_camera[:3, 2]
    t_hit = (o[2] - 0.0) / -d[:, 2]  # the table
    hit = np.full(len(d), np.inf)
    for k in range(0, 400):
        t = t_top + 0.00025 * k
        p = o + t[:, None] * d
        inside = solid(p) & ~np.isfinite(hit) & (p[:, 2] >= 0)
        hit[inside] = t[inside]
    t = np.where(np.isfinite(hit), hit, t_hit)
    z = (t * depth_axis).reshape(H, W).astype(np.float32)
    return Frame(np.zeros((H, W, 3), np.uint8), cam, z, name="analytic")


def _plate(p: np.ndarray, c=(0.41, 0.01), r=0.008, T=0.015) -> np.ndarray:
    in_sq = (np.abs(p[:, 0] - 0.4) < 0.07) & (np.abs(p[:, 1]) < 0.07) & (p[:, 2] <= T)
    return in_sq & (np.hypot(p[:, 0] - c[0], p[:, 1] - c[1]) > r)


def _cup(p: np.ndarray, R=0.04, t=0.005, Hc=0.08, b=0.008) -> np.ndarray:
    rr = np.hypot(p[:, 0] - 0.4, p[:, 1])
    wall = (rr <= R) & (rr >= R - t) & (p[:, 2] <= Hc)
    return wall | ((rr <= R) & (p[:, 2] <= b))


@pytest.mark.parametrize("tilt", [0.0, 20.0])
def test_plate_hole_centre_is_cut_with_the_top_surface(tilt):
    cam = _camera(tilt)
    frame = _render(cam, _plate, 0.015)
    truth = np.array([0.41, 0.01, 0.015])
    uv, _ = cam.project(truth[None])
    got = lift_off_surface(frame, uv[0], radius=0.02, support_height=0.003)
    assert got is not None
    assert np.linalg.norm(got.point - truth) < 0.002
    assert got.plane_normal[2] > 0.99 and got.gap > 0.01
    assert got.provenance.startswith("surface-ring")
    # a pixel on the plain top surface is not an opening
    uv2, _ = cam.project(np.array([[0.38, -0.03, 0.015]]))
    assert lift_off_surface(frame, uv2[0], radius=0.02) is None


def test_cup_opening_centre_and_the_support_test():
    cam = _camera(0.0)
    frame = _render(cam, _cup, 0.08)
    truth = np.array([0.4, 0.0, 0.08])
    uv, _ = cam.project(truth[None])
    got = lift_off_surface(frame, uv[0], radius=0.05)
    assert got is not None and abs(got.point[2] - 0.08) < 0.003
    assert np.linalg.norm(got.point[:2] - truth[:2]) < 0.002
    # the automatic (support) test keeps the inner bottom: it is a surface, not the table through a hole
    assert lift_off_surface(frame, uv[0], radius=0.05, support_height=0.003) is None


def test_match_lifts_a_hole_centre_automatically():
    from gta_core.correspondence import match
    from gta_core.features.base import FeatureMap

    cam = _camera(20.0)
    frame = _render(cam, _plate, 0.015)
    truth = np.array([0.41, 0.01, 0.015])
    uv = np.round(cam.project(truth[None])[0][0])
    g = np.random.default_rng(0).normal(size=(8, H, W)).astype(np.float32)
    fm = FeatureMap.covering(g, (H, W), "test")
    m = match(fm, {"hole": uv}, fm, frame, estimator="argmax", descriptor_window=1)["hole"]
    assert m.lift == "surface-ring" and np.linalg.norm(m.point - truth) < 0.003
    raw = match(fm, {"hole": uv}, fm, frame, estimator="argmax", descriptor_window=1, lift_openings=False)["hole"]
    assert raw.lift == "argmax" and raw.point[2] < 0.002  # the table seen through the hole


def test_a_pixel_on_the_holes_wall_is_lifted_but_a_cups_inside_is_not():
    # A steep view into a wide hole of a thick plate: pixels near the hole's centre see its far wall.
    def thick_plate(p):
        return _plate(p, c=(0.41, 0.01), r=0.012, T=0.02)

    cam = _camera(35.0)
    frame = _render(cam, thick_plate, 0.02)
    truth = np.array([0.41, 0.01, 0.02])
    uv, _ = cam.project(truth[None])
    ui, vi = int(round(uv[0, 0])), int(round(uv[0, 1]))
    p0 = frame.lift(np.array([[ui, vi]]))[0]
    assert p0[2] > 0.003, "the test needs a pixel that sees the wall, not the table"
    assert lift_off_surface(frame, uv[0], radius=0.02, support_height=0.003) is None  # the table-only rule
    got = lift_off_surface(frame, uv[0], radius=0.02, support_height=0.003, max_wall_gap=0.025)
    assert got is not None and np.linalg.norm(got.point - truth) < 0.003
    # a deep container's inner bottom lies far behind its rim: never lifted, with or without the wall rule
    cup = _render(_camera(0.0), _cup, 0.08)
    uvc, _ = cup.camera.project(np.array([[0.4, 0.0, 0.08]]))
    assert lift_off_surface(cup, uvc[0], radius=0.05, support_height=0.003, max_wall_gap=0.025) is None
