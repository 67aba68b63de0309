"""Scene parsing (gta_core.parsing): the support plane and the objects of real and synthetic RGB-D frames."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from gta_core.errors import FrameError
from gta_core.parsing import parse_scene
from gta_core.scene import Camera, Frame, load_frame

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT.parent / "shared" / "realdata"
SAMPLE = ROOT / "sample_data"

K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])


def _table_scene(boxes: list[tuple[int, int, int, int, float]], z_table: float = 0.8) -> Frame:
    """A camera looking straight down at a table at ``z_table`` with boxes ``(u0, v0, u1, v1, height)`` on it."""
    depth = np.full((480, 640), z_table, dtype=np.float32)
    color = np.full((480, 640, 3), 150, dtype=np.uint8)
    for i, (u0, v0, u1, v1, h) in enumerate(boxes):
        depth[v0:v1, u0:u1] = z_table - h
        color[v0:v1, u0:u1] = (200, 40 + 80 * i, 40)
    return Frame(color, Camera(640, 480, K, 1.0), depth, name="boxes")


def test_objects_on_a_table_without_a_pose() -> None:
    f = _table_scene([(100, 100, 200, 220, 0.08), (205, 100, 300, 220, 0.12), (400, 300, 470, 360, 0.05)])
    p = parse_scene(f)
    assert p.has_plane and not p.warnings
    # No pose: world = camera; the table faces the camera (up = -z of the camera).
    assert p.normal @ np.array([0.0, 0.0, -1.0]) > 0.99
    assert abs(p.offset - 0.8) < 0.01
    assert len(p.objects) == 3
    # Two boxes 5 px apart in the image, at different heights, never merge.
    a, b = p.object_at([150, 160]), p.object_at([250, 160])
    assert a is not None and b is not None and a != b
    heights = sorted(round(o.height, 2) for o in p.objects)
    assert heights == [0.05, 0.08, 0.12]
    assert p.object_at([600, 50]) is None  # the table
    k, d = p.nearest_object([600, 50])
    assert k is not None and d > 100


def test_depthless_part_joins_its_object_and_gets_an_estimated_depth() -> None:
    f = _table_scene([(100, 100, 200, 220, 0.08)])
    depth = f.depth.copy()
    color = f.color.copy()
    # A "handle" continuing the box's colour, with no depth (thin steel, black plastic).
    depth[150:160, 200:215] = 0
    color[150:160, 200:215] = color[150, 150]
    g = Frame(color, f.camera, depth, name="handle")
    p = parse_scene(g)
    k = p.object_at([150, 150])
    assert k is not None
    assert p.labels[155, 207] == k
    assert p.estimated[155, 207] and not p.estimated[150, 150]
    assert p.depth[155, 207] == pytest.approx(0.72, abs=0.01)
    # A depth-less patch of another colour, far from every object, joins nothing.
    depth2 = depth.copy()
    depth2[400:420, 500:520] = 0
    p2 = parse_scene(Frame(color, f.camera, depth2, name="hole"))
    assert p2.labels[410, 510] == -1


def test_no_plane_is_a_warning_not_an_exception() -> None:
    v, u = np.mgrid[0:480, 0:640]
    # A close-up of a ball (radius 10 cm, centre 20 cm ahead) that fills most of the view: no plane anywhere.
    d = np.stack([(u - 319.5) / 500.0, (v - 239.5) / 500.0, np.ones_like(u, dtype=float)], axis=-1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    b = 0.2 * d[..., 2]
    disc = b**2 - (0.2**2 - 0.1**2)
    t = b - np.sqrt(np.clip(disc, 0, None))
    depth = np.where(disc > 0, t * d[..., 2], 0).astype(np.float32)
    f = Frame(np.full((480, 640, 3), 90, np.uint8), Camera(640, 480, K, 1.0), depth, name="dome")
    p = parse_scene(f)
    assert not p.has_plane
    assert len(p.warnings) == 1 and "no support plane" in p.warnings[0]
    assert len(p.objects) == 1 and p.objects[0].n_pixels > 0.9 * (depth > 0).sum()


def test_rgb_only_frames_are_refused_clearly() -> None:
    f = Frame(np.zeros((48, 64, 3), np.uint8), Camera(64, 48, K, 1.0), None, name="rgb")
    with pytest.raises(FrameError, match="needs depth"):
        parse_scene(f)
    with pytest.raises(FrameError, match="unknown option"):
        parse_scene(_table_scene([]), eps=1.0)


@pytest.mark.parametrize(("cls", "share"), [("pan", 0.75), ("mug", 0.95)])
def test_synthetic_frame_has_its_object_on_the_world_plane(cls: str, share: float) -> None:
    f = load_frame(SAMPLE / cls / "target_v1_c0")
    p = parse_scene(f)
    assert p.normal @ np.array([0.0, 0.0, 1.0]) > np.cos(np.radians(1.0))
    assert abs(p.offset) < 0.005
    assert len(p.objects) >= 1
    # The object is the largest one, and lies on the generator's mask (a pan's flat bottom, under 4 mm
    # above the table, is not all of it; its raised handle is).
    mask = cv2.imread(str(SAMPLE / cls / "target_v1_c0" / "mask.png"), 0) > 0
    big = p.objects[0].mask
    assert (big & mask).sum() / mask.sum() > share
    assert (big & ~mask).sum() < 0.02 * big.sum()


def _surface_scene(height: np.ndarray, name: str, z_table: float = 0.8) -> Frame:
    """A camera looking straight down at a table with a surface of ``height`` (H, W metres) on it."""
    depth = (z_table - height).astype(np.float32)
    color = np.full((480, 640, 3), 150, dtype=np.uint8)
    color[height > 0] = (200, 120, 40)
    return Frame(color, Camera(640, 480, K, 1.0), depth, name=name)


def _pixel_x(z: float = 0.8) -> np.ndarray:
    """(H, W) metres: the x of every pixel on a plane ``z`` in front of the camera."""
    u = np.arange(640, dtype=np.float64)[None, :].repeat(480, axis=0)
    return (u - K[0, 2]) / K[0, 0] * z


def test_objects_side_by_side_at_one_depth_split_at_their_concave_crease() -> None:
    """Two cans lying side by side, touching: no depth jump between them, but a concave crease."""
    x, r = _pixel_x(), 0.04
    v = np.arange(480)[:, None].repeat(640, axis=1)
    h = np.zeros((480, 640))
    for xc in (-r, r):
        inside = (np.abs(x - xc) < r) & (v > 140) & (v < 340)
        h = np.where(inside, np.maximum(h, r + np.sqrt(np.clip(r**2 - (x - xc) ** 2, 0, None))), h)
    f = _surface_scene(h, "two cans")
    p = parse_scene(f)
    left, right = p.object_at([319.5 - 25, 240]), p.object_at([319.5 + 25, 240])
    assert len(p.objects) == 2 and left is not None and right is not None and left != right
    assert len(parse_scene(f, crease_concavity=0.0).objects) == 1  # without the crease test they merge


def test_a_cup_seen_from_above_is_one_object() -> None:
    """The cup's bottom, cut from its rim by the depth jump, lies inside the rim: it is the cup's."""
    x = _pixel_x()
    y = (np.arange(480, dtype=np.float64)[:, None].repeat(640, axis=1) - K[1, 2]) / K[1, 1] * 0.8
    rho = np.hypot(x, y)
    h = np.where(rho < 0.05, 0.09, 0.0)
    h = np.where(rho < 0.042, 0.015, h)
    p = parse_scene(_surface_scene(h, "cup"))
    assert len(p.objects) == 1
    assert p.object_at([319.5, 239.5]) == p.object_at([319.5 + 0.046 / 0.8 * 500, 239.5]) == 0


REAL_FRAMES = sorted(p.name for p in REAL.iterdir() if p.is_dir()) if REAL.is_dir() else []


@pytest.mark.skipif(not REAL_FRAMES, reason="needs ../shared/realdata beside the checkout")
@pytest.mark.parametrize("name", REAL_FRAMES)
def test_every_real_frame_parses_into_objects_with_features(name: str) -> None:
    """Every real frame loads, parses, has objects, and its largest object gets features (counts with -s)."""
    from gta_core.correspondence.objects import focused
    from gta_core.features.hybrid import GeometrySiftBackbone

    f = load_frame(REAL / name)
    p = parse_scene(f)
    print(f"{name}: {len(p.objects)} objects, plane {'found' if p.has_plane else 'none'}")
    assert p.has_plane, p.warnings
    assert len(p.objects) >= 1
    assert p.labels.shape == (f.height, f.width)
    for o in p.objects:
        assert o.n_pixels >= 150
        assert (p.labels[o.mask] == o.index).all()
    fm = GeometrySiftBackbone().extract(focused(f, p, 0))
    assert fm.valid is not None and fm.valid.sum() > 10
    assert np.isfinite(fm.grid).all()


def test_the_support_plane_refit_settles_on_one_plane_from_nearby_starts() -> None:
    """Open3D's threaded RANSAC returns slightly different planes run to run; the refit makes them one."""
    from gta_core.support_plane import refine_plane

    rng = np.random.default_rng(0)
    xy = rng.uniform(-0.4, 0.4, (20000, 2))
    pts = np.column_stack([xy, 0.8 + 0.05 * xy[:, 0] + rng.normal(0, 0.002, len(xy))])
    pts = np.vstack([pts, rng.uniform([-0.4, -0.4, 0.6], [0.4, 0.4, 0.78], (3000, 3))])  # clutter above
    n0 = np.array([-0.05, 0.0, 1.0]) / np.linalg.norm([-0.05, 0.0, 1.0])
    starts = [(n0, -0.8 * n0[2]), (n0 + [0.003, -0.002, 0.0], -0.8 * n0[2] + 0.002)]
    fits = [refine_plane(pts, n / np.linalg.norm(n), d, 0.008) for n, d in starts]
    assert np.array_equal(fits[0][0], fits[1][0]) and fits[0][1] == fits[1][1]
    assert abs(fits[0][0] @ n0) > 0.9999


def test_the_refit_settles_on_one_plane_in_a_real_frame_wherever_ransac_starts(realdata: Path) -> None:
    """tum_desk: from 12 starts around its table plane (0.2 deg, 2 mm apart, as Open3D's threaded RANSAC
    varies), a refit within the inlier band alone rests on 10 different planes; the refit in shrinking bands
    (3, 2, then 1 times the band) on one."""
    from gta_core.parsing import DEFAULT_PARSE, _camera_cloud, remove_flying_pixels
    from gta_core.support_plane import refine_plane

    frame = load_frame(realdata / "tum_desk")
    parse = parse_scene(frame)
    depth = remove_flying_pixels(frame.require_depth(), float(DEFAULT_PARSE["flying_jump"]))
    pts, _ = _camera_cloud(frame, depth)
    pixels = pts[:: max(1, len(pts) // 20000)]
    R, t = frame.camera.T_world_camera[:3, :3], frame.camera.T_world_camera[:3, 3]
    n0, d0 = R.T @ parse.normal, parse.offset + float(parse.normal @ t)
    rng = np.random.default_rng(1)
    planes = set()
    for _ in range(12):
        n = n0 + rng.normal(0, 0.003, 3)
        n, d = refine_plane(pixels, n / np.linalg.norm(n), d0 + rng.normal(0, 0.002), DEFAULT_PARSE["plane_distance"])
        planes.add((*np.round(n, 6), round(d, 6)))
    assert len(planes) == 1, planes


def test_unique_inverse_matches_numpy() -> None:
    """The voxel ids come from one sort of index-packed keys; they must be np.unique's inverse exactly, and
    keys too wide to pack fall back to np.unique."""
    from gta_core.parsing import _unique_inverse

    rng = np.random.default_rng(3)
    for n, hi in ((1, 5), (7, 3), (5000, 40), (300_000, 10**6), (1000, 2**50)):
        key = rng.integers(0, hi, n).astype(np.int64)
        assert np.array_equal(_unique_inverse(key, hi), np.unique(key, return_inverse=True)[1].reshape(-1))
