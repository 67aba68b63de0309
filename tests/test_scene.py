"""Frames: the frame-directory contract, back-projection, clouds and holes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gta_core.errors import FrameError, KeypointsError
from gta_core.scene import Camera, Frame, load_frame, load_keypoints, save_frame, save_keypoints

REAL_FRAMES = [
    "arc_cam0",
    "arc_cam1",
    "gqcnn_mallet",
    "mankey_mug",
    "pan_a",
    "pan_b",
    "redmug_a",
    "redmug_b",
    "tum_desk",
    "uoc_0",
    "uoc_4",
    "whisk_a",
    "ycbv_1",
    "ycbv_3",
]


def _rot(rx: float, ry: float, rz: float) -> np.ndarray:
    import cv2

    R, _ = cv2.Rodrigues(np.array([rx, ry, rz], dtype=np.float64))
    return R


def _camera(w: int = 64, h: int = 48, T: np.ndarray | None = None) -> Camera:
    K = np.array([[60.0, 0, w / 2 - 0.5], [0, 62.0, h / 2 - 0.5], [0, 0, 1]])
    return Camera(w, h, K, 0.001, np.eye(4) if T is None else T)


@pytest.mark.parametrize("name", REAL_FRAMES)
def test_real_frames_load_with_metric_depth(realdata: Path, name: str) -> None:
    frame = load_frame(realdata / name)
    assert frame.color.dtype == np.uint8 and frame.color.shape == (frame.height, frame.width, 3)
    assert frame.depth is not None
    valid = frame.depth[frame.depth > 0]
    assert valid.size > 0.1 * frame.depth.size
    med = float(np.median(valid))
    # Every dataset here looks at a tabletop or desk: median depth is a plausible number of metres,
    # whatever unit the file stores (mm, 0.1 mm, 1/5000 m, float metres).
    assert 0.2 < med < 4.0, f"{name}: median depth {med} m"
    pts, cols, uv = frame.point_cloud(stride=4)
    assert pts.shape[0] == cols.shape[0] == uv.shape[0] > 100
    assert np.isfinite(pts).all()


def test_realdata_pixel_world_round_trip(realdata: Path) -> None:
    frame = load_frame(realdata / "arc_cam0")
    pts, _, uv = frame.point_cloud(stride=16)
    back, z = frame.camera.project(pts)
    assert np.allclose(back, uv, atol=1e-6)
    assert np.allclose(z, frame.depth[uv[:, 1], uv[:, 0]], atol=1e-5)


@settings(max_examples=200, deadline=None)
@given(
    u=st.floats(0, 63),
    v=st.floats(0, 47),
    z=st.floats(0.05, 5.0),
    rx=st.floats(-3, 3),
    ry=st.floats(-3, 3),
    rz=st.floats(-3, 3),
    t=st.tuples(st.floats(-2, 2), st.floats(-2, 2), st.floats(-2, 2)),
)
def test_backproject_project_round_trip(u, v, z, rx, ry, rz, t) -> None:
    T = np.eye(4)
    T[:3, :3] = _rot(rx, ry, rz)
    T[:3, 3] = t
    cam = _camera(T=T)
    p = cam.pixel_to_world(np.array([[u, v]]), np.array([z]))
    uv, zz = cam.project(p)
    assert np.allclose(uv, [[u, v]], atol=1e-6)
    assert np.allclose(zz, [z], atol=1e-9)
    o, d = cam.ray(np.array([[u, v]]))
    # The world point lies on the pixel's ray.
    assert np.allclose(o + d[0] * np.linalg.norm(p[0] - o), p[0], atol=1e-6)


def test_save_load_round_trip_and_holes(tmp_path: Path) -> None:
    cam = _camera()
    rng = np.random.default_rng(0)
    color = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
    depth = np.full((48, 64), 0.5, dtype=np.float32)
    depth[10:20, 10:20] = 0  # a hole
    save_frame(Frame(color, cam, depth), tmp_path / "f")
    f = load_frame(tmp_path / "f")
    assert np.array_equal(f.color, color)
    assert np.allclose(f.depth, depth, atol=5e-4)
    # Nearest valid pixel for a pixel in the middle of the hole is on the hole's border.
    nv = f.nearest_valid_pixel(np.array([[15.0, 15.0]]))
    assert f.depth[nv[0, 1], nv[0, 0]] > 0
    assert abs(nv[0, 0] - 15) + abs(nv[0, 1] - 15) >= 5
    p = f.lift(np.array([[15.0, 15.0]]))
    assert np.isclose(p[0, 2], 0.5, atol=1e-3)


def test_colour_only_frame(tmp_path: Path) -> None:
    cam = _camera()
    save_frame(Frame(np.zeros((48, 64, 3), np.uint8), cam), tmp_path / "rgb")
    f = load_frame(tmp_path / "rgb")
    assert not f.has_depth
    with pytest.raises(FrameError, match="no depth"):
        f.point_cloud()


def _write_frame(d: Path, cam: dict | str | None = None, depth: np.ndarray | None = None) -> Path:
    import cv2

    d.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(d / "color.png"), np.zeros((48, 64, 3), np.uint8))
    if cam is None:
        cam = _camera().to_json()
    (d / "camera.json").write_text(cam if isinstance(cam, str) else json.dumps(cam))
    if depth is not None:
        cv2.imwrite(str(d / "depth.png"), depth)
    return d


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda c: c.update(K=[[0, 0, 1], [0, 0, 1], [0, 0, 1]]), "singular"),
        (lambda c: c.update(K=[[float("nan"), 0, 1], [0, 1, 1], [0, 0, 1]]), "NaN"),
        (lambda c: c.update(depth_scale=0), "depth_scale"),
        (lambda c: c.update(depth_scale=-1), "depth_scale"),
        (lambda c: c.update(T_world_camera=[[1, 0, 0], [0, 1, 0], [0, 0, 1]]), "4x4"),
        (lambda c: c.pop("K"), "missing field 'K'"),
        (lambda c: c.update(width=100), "camera.json says"),
    ],
)
def test_bad_camera_json(tmp_path: Path, mutate, match: str) -> None:
    cam = _camera().to_json()
    mutate(cam)
    with pytest.raises(FrameError, match=match):
        load_frame(_write_frame(tmp_path / "f", cam))


def test_bad_files(tmp_path: Path) -> None:
    d = _write_frame(tmp_path / "a", "{not json")
    with pytest.raises(FrameError, match="camera.json: not valid JSON"):
        load_frame(d)
    d = _write_frame(tmp_path / "b")
    (d / "color.png").write_bytes((d / "color.png").read_bytes()[:40])
    with pytest.raises(FrameError, match="color.png"):
        load_frame(d)
    d = _write_frame(tmp_path / "c", depth=np.full((48, 64), 9, np.uint8))
    with pytest.raises(FrameError, match="uint16"):
        load_frame(d)
    d = _write_frame(tmp_path / "d", depth=np.full((40, 64), 9, np.uint16))
    with pytest.raises(FrameError, match="depth.png is 64x40"):
        load_frame(d)
    d = _write_frame(tmp_path / "e", depth=np.zeros((48, 64), np.uint16))
    with pytest.raises(FrameError, match="no valid depth"):
        load_frame(d)
    with pytest.raises(FrameError, match="missing"):
        load_frame(_write_frame(tmp_path / "g").parent / "g" / ".." / "a" / "..")


def test_keypoints_round_trip_and_errors(tmp_path: Path) -> None:
    cam = _camera()
    p = save_keypoints(tmp_path / "kp.json", {"tip": [3.0, 4.5]})
    assert load_keypoints(p, cam)["tip"].tolist() == [3.0, 4.5]
    for body, match in [
        ({"keypoints": {}}, "empty"),
        ({"keypoints": {"a": {"pixel": ["x", 1]}}}, "two numbers"),
        ({"keypoints": {"a": {"pixel": [500, 1]}}}, "outside"),
        ({"points": {}}, "'keypoints' field"),
    ]:
        (tmp_path / "bad.json").write_text(json.dumps(body))
        with pytest.raises(KeypointsError, match=match):
            load_keypoints(tmp_path / "bad.json", cam)
