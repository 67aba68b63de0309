"""Axis definitions from local geometry on hand-made frames: a rod lying on a table (principal direction),
a tilted support plane (support normal), and the geometry backbone's per-frame cache hook."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gta_core import evaluation as ev
from gta_core.errors import DegenerateAxisError, GroundingError
from gta_core.features.base import FeatureMap
from gta_core.grounding import support_normal
from gta_core.scene import Camera, Frame
from gta_core.skills.task_schema import SchemaError
from tests.axis_util import ground_def

W, H, F = 320, 240, 400.0
CAM = np.array([0.40, 0.10, 0.45])
R_DOWN = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # looking straight down


def _camera(pos: np.ndarray = CAM) -> Camera:
    T = np.eye(4)
    T[:3, :3] = R_DOWN
    T[:3, 3] = pos
    K = np.array([[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1]])
    return Camera(W, H, K, 0.001, T)


def _rays(cam: Camera) -> tuple[np.ndarray, np.ndarray]:
    vv, uu = np.mgrid[0:H, 0:W]
    pix = np.stack([uu.ravel(), vv.ravel()], axis=1).astype(np.float64)
    far = cam.pixel_to_world(pix, np.ones(len(pix)))
    o = cam.position
    d = far - o
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


def rod_frame(
    centre=(0.40, 0.10, 0.006),
    direction=(math.cos(0.5), math.sin(0.5), math.tan(math.radians(3.0))),
    length: float = 0.07,
    radius: float = 0.005,
    table_normal=(0.0, 0.0, 1.0),
) -> tuple[Frame, np.ndarray, np.ndarray, np.ndarray]:
    """A depth frame of a finite cylinder (a screw's shank) above a table plane through the origin.

    Returns:
        the frame, the rod's unit axis, and its two end points (head, tip) on the axis (world metres).
    """
    cam = _camera()
    o, r = _rays(cam)
    c = np.asarray(centre, float)
    a = np.asarray(direction, float)
    a = a / np.linalg.norm(a)
    n = np.asarray(table_normal, float)
    n = n / np.linalg.norm(n)
    # Table plane n . x = 0.
    t_table = -(o @ n) / (r @ n)
    # Cylinder |(x - c) x a| = radius, |(x - c) . a| <= length / 2: solve the quadratic along each ray.
    oc = o - c
    rp = r - np.outer(r @ a, a)
    op = oc - (oc @ a) * a
    qa = np.einsum("ij,ij->i", rp, rp)
    qb = 2 * rp @ op
    qc = op @ op - radius**2
    disc = qb**2 - 4 * qa * qc
    t_rod = np.full(len(r), np.inf)
    ok = disc >= 0
    t1 = (-qb[ok] - np.sqrt(disc[ok])) / (2 * qa[ok])
    axial = (oc + t1[:, None] * r[ok]) @ a
    t_rod[np.flatnonzero(ok)[np.abs(axial) <= length / 2]] = t1[np.abs(axial) <= length / 2]
    t = np.where(t_rod < t_table, t_rod, t_table)
    pts = o + t[:, None] * r
    z_cam = (pts - o) @ cam.T_world_camera[:3, 2]
    depth = z_cam.reshape(H, W).astype(np.float32)
    color = np.full((H, W, 3), 128, np.uint8)
    return Frame(color, cam, depth, name="rod"), a, c - a * length / 2, c + a * length / 2


def _err(axis, want) -> float:
    return ev.rotation_error_deg(axis.vector, want)


SCREW = {"principal_at": ["head", "tip"], "toward": ["head", "tip"], "radius": 0.03, "min_height": 0.003}


def test_principal_axis_measures_a_rod_on_the_table_signed_head_to_tip():
    frame, axis, head, tip = rod_frame()
    pts = {"head": head, "tip": tip}
    got = ground_def({"screw_axis": SCREW}, "screw_axis", pts, frame)
    assert _err(got, axis) < 1.0  # the rod's visible top runs along its axis
    assert got.provenance.startswith("principal@mid(head,tip)")
    # The sign follows the keypoints: tip -> head is the opposite axis.
    back = ground_def({"s": {**SCREW, "toward": ["tip", "head"]}}, "s", pts, frame)
    assert _err(back, -axis) < 1.0
    # Keypoints that are off by a few millimetres (a transfer error) barely move a measured axis ...
    noisy = {"head": head + [0.004, -0.003, 0.002], "tip": tip + [-0.003, 0.004, -0.001]}
    assert _err(ground_def({"screw_axis": SCREW}, "screw_axis", noisy, frame), axis) < 1.5
    # ... while the keypoint axis through them is several degrees off.
    kp = ground_def({"screw_axis": {"from_keypoints": ["head", "tip"]}}, "screw_axis", noisy, frame)
    assert _err(kp, axis) > 4.0


def test_principal_axis_centred_on_a_keypoint_near_one_end():
    frame, axis, head, tip = rod_frame(length=0.12, radius=0.003)  # a screwdriver's shaft
    near_tip = tip - axis * 0.003
    pts = {"handle": head, "tip": near_tip}
    shaft = {"principal_at": "tip", "toward": ["handle", "tip"], "radius": 0.03, "min_height": 0.003}
    got = ground_def({"shaft_dir": shaft}, "shaft_dir", pts, frame)
    assert _err(got, axis) < 1.0
    assert got.provenance.startswith("principal@tip")
    np.testing.assert_allclose(got.origin, near_tip)


def test_principal_axis_needs_the_table_removed():
    frame, axis, head, tip = rod_frame()
    pts = {"head": head, "tip": tip}
    with_table = {k: v for k, v in SCREW.items() if k != "min_height"}
    try:
        err = _err(ground_def({"a": with_table}, "a", pts, frame), axis)
    except DegenerateAxisError:
        err = 180.0
    without = _err(ground_def({"a": SCREW}, "a", pts, frame), axis)
    assert err > without + 1.0


def test_principal_axis_refuses_bad_input():
    frame, _, head, tip = rod_frame()
    with pytest.raises(SchemaError, match="a keypoint or two"):
        ground_def({"a": {"principal_at": ["head", "tip", "head"]}}, "a", {"head": head}, frame)
    with pytest.raises(SchemaError, match="toward only applies to principal_at"):
        ground_def({"a": {"normal_at": "head", "toward": ["head", "tip"]}}, "a", {"head": head}, frame)
    with pytest.raises(GroundingError, match="needs keypoint 'tip'"):
        ground_def({"a": SCREW}, "a", {"head": head}, frame)
    # Nothing above the table within the radius: too few points, a typed error (never a NaN axis).
    far = {"head": np.array([0.30, 0.02, 0.0]), "tip": np.array([0.32, 0.02, 0.0])}
    with pytest.raises(GroundingError, match="target points"):
        ground_def({"a": {**SCREW, "radius": 0.01}}, "a", far, frame)


def test_support_normal_is_the_table_under_the_object_even_tilted():
    n = np.array([0.0, math.sin(math.radians(8.0)), math.cos(math.radians(8.0))])
    frame, axis, head, tip = rod_frame(centre=(0.40, 0.10, 0.02), table_normal=n)
    mid = 0.5 * (head + tip)
    up = support_normal(frame, mid, 0.10, name="up", at="mid")
    assert ev.rotation_error_deg(up.vector, n) < 0.3  # oriented toward the camera above
    assert up.provenance.startswith("support@mid")
    # Deterministic.
    np.testing.assert_array_equal(support_normal(frame, mid, 0.10).vector, up.vector)
    with pytest.raises(GroundingError, match="radius must be a positive"):
        support_normal(frame, mid, 0.0)


def test_mug_axes_up_from_the_support_and_pour_axis_from_rim_and_handle():
    frame, *_ = rod_frame(centre=(0.40, 0.10, 0.03))
    # A mug standing on the table: the handle on one side, the pour point on the rim opposite it.
    centre = np.array([0.40, 0.10, 0.095])
    rim = centre + [-0.04, 0.0, 0.0]
    handle = centre + [0.055, 0.0, -0.02]
    pts = {"rim": rim, "handle": handle, "center": centre}
    proto = ev.load_protocol("mug")
    specs = {s.target: s for s in proto.controllers}
    up = ev.ground_controller(proto, specs["up"], pts, frame)
    assert ev.rotation_error_deg(up.vector, [0, 0, 1]) < 0.3
    pour = ev.ground_controller(proto, specs["pour_axis"], pts, frame)
    truth = np.cross([0.0, 0.0, 1.0], rim - centre)  # the definition of the true axis
    assert ev.rotation_error_deg(pour.vector, truth) < 0.3
    assert "bottom" not in specs["up"].keypoints and "center" not in specs["pour_axis"].keypoints
    assert specs["pour_axis"].keypoints == ("rim", "handle")


def test_shipped_protocol_uses_local_geometry_for_thin_tools():
    screw, driver = ev.load_protocol("screw").task.axes, ev.load_protocol("screwdriver").task.axes
    s, d = screw["object.screw_axis"], driver["object.shaft_dir"]
    assert s.kind == d.kind == "principal_at"
    assert s.min_height == d.min_height == 0.003
    assert d.args == "object.tip" and d.toward == ("object.handle", "object.tip")  # near the tip, handle -> tip
    assert s.args == ["object.head", "object.tip"] and s.toward == ("object.head", "object.tip")


# --------------------------------------------------------------------------- the per-frame cache hook


def _fm(frame: Frame) -> FeatureMap:
    return FeatureMap.covering(np.ones((2, 4, 4), np.float32), (frame.height, frame.width), "fake")


class _NoHook:
    name = "no-hook"

    def extract_pair(self, reference, target):
        return _fm(reference), _fm(target)


def test_memo_is_the_backbones_public_hook_or_nothing():
    assert ev.memoize_frame_work(_NoHook()) is False
    frame, *_ = rod_frame()
    r, t = _NoHook().extract_pair(frame, frame)  # still works, through the backbone's own code
    assert r.grid.shape == t.grid.shape


def test_geometry_frame_cache_analyses_each_frame_once_and_changes_nothing():
    from pathlib import Path

    from gta_core.features import get_backbone
    from gta_core.scene import load_frame

    plain, bb = get_backbone("geometry"), get_backbone("geometry")
    assert ev.memoize_frame_work(bb) is True
    sample = Path(__file__).resolve().parent.parent / "sample_data" / "bowl"
    ref, tgt = load_frame(sample / "reference_1"), load_frame(sample / "target_v0_c0")  # RGB-only, RGB-D
    assert not ref.has_depth and tgt.has_depth
    calls = {"analyze": 0, "describe": 0}
    an, de = bb._analyze, bb._describe

    def count_an(*a, **k):
        calls["analyze"] += 1
        return an(*a, **k)

    def count_de(*a, **k):
        calls["describe"] += 1
        return de(*a, **k)

    bb._analyze, bb._describe = count_an, count_de
    for _ in range(3):
        r, t = bb.extract_pair(ref, tgt)
    # Per frame once; the RGB-only reference's virtual view of the target is the pair's own work, each time.
    assert calls == {"analyze": 2, "describe": 1 + 3}
    pr, pt = plain.extract_pair(ref, tgt)
    np.testing.assert_array_equal(r.grid, pr.grid)
    np.testing.assert_array_equal(t.grid, pt.grid)
    bb.forget_frames()  # the reference's descriptor is computed again (its analysis stays in the backbone's own cache)
    bb.extract_pair(ref, tgt)
    assert calls == {"analyze": 2, "describe": 1 + 3 + 2}


def test_geometry_frame_cache_never_serves_a_frame_another_frame_left_behind():
    """The memo is keyed by id(frame); CPython gives a new object the id of a dropped one. An entry serves only
    the frame object it was made for: planted under another frame's id (as an id reuse leaves it), it is
    recomputed, for the analysis and for the descriptor."""
    from pathlib import Path

    from gta_core.features import get_backbone
    from gta_core.scene import load_frame

    bb = get_backbone("geometry")
    bb.memoize_frames()
    sample = Path(__file__).resolve().parent.parent / "sample_data" / "bowl"
    a, b = load_frame(sample / "target_v0_c0"), load_frame(sample / "target_v1_c0")
    ga = bb.analyze(a)
    fa = bb.describe(a, ga)
    analyses, maps = (m._entries for m in bb._frame_memo)
    analyses[(id(b),)] = analyses[(id(a),)]  # what a dropped frame leaves under the id that b now holds
    gb = bb.analyze(b)
    assert gb is not ga
    assert not np.array_equal(gb.segment.mask, ga.segment.mask)
    assert bb.analyze(b) is gb  # and b's own entry serves b from now on
    (key_a,) = list(maps)
    maps[(id(b), id(gb), *key_a[2:])] = (maps[key_a][0], gb, maps[key_a][2])  # even under b's own analysis
    fb = bb.describe(b, gb)
    assert fb is not fa
    np.testing.assert_array_equal(fb.grid, bb.extract(b).grid)
    assert bb.describe(b, gb) is fb
