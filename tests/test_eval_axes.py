"""Axis recipes from local geometry on hand-made frames: a rod lying on a table (principal direction),
a tilted support plane (support normal), and the guard around the geometry backbone's per-frame memo."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gta_core import evaluation as ev
from gta_core.errors import DegenerateAxisError, GroundingError
from gta_core.features.base import FeatureMap
from gta_core.scene import Camera, Frame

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


def test_principal_recipe_measures_a_rod_on_the_table_signed_head_to_tip():
    frame, axis, head, tip = rod_frame()
    pts = {"head": head, "tip": tip}
    rec = ev.AxisRecipe("principal", ("head", "tip"), radius=0.03, min_height=0.003)
    got = ev.ground_axis(rec, pts, frame, "screw_axis")
    assert _err(got, axis) < 1.0  # the rod's visible top runs along its axis
    assert got.provenance.startswith("principal@mid(head,tip)")
    # The sign follows the keypoints: tip -> head is the opposite axis.
    back = ev.ground_axis(ev.AxisRecipe("principal", ("tip", "head"), 0.03, min_height=0.003), pts, frame, "s")
    assert _err(back, -axis) < 1.0
    # Keypoints that are off by a few millimetres (a transfer error) barely move a measured axis ...
    noisy = {"head": head + [0.004, -0.003, 0.002], "tip": tip + [-0.003, 0.004, -0.001]}
    assert _err(ev.ground_axis(rec, noisy, frame, "screw_axis"), axis) < 1.5
    # ... while the keypoint axis through them is several degrees off.
    kp = ev.ground_axis(ev.AxisRecipe("keypoints", ("head", "tip")), noisy, frame, "screw_axis")
    assert _err(kp, axis) > 4.0


def test_principal_recipe_centred_on_a_keypoint_near_one_end():
    frame, axis, head, tip = rod_frame(length=0.12, radius=0.003)  # a screwdriver's shaft
    near_tip = tip - axis * 0.003
    pts = {"handle": head, "tip": near_tip}
    rec = ev.AxisRecipe("principal", ("tip", "handle", "tip"), radius=0.03, min_height=0.003)
    got = ev.ground_axis(rec, pts, frame, "shaft_dir")
    assert _err(got, axis) < 1.0
    assert got.provenance.startswith("principal@tip")
    np.testing.assert_allclose(got.origin, near_tip)


def test_principal_recipe_needs_the_table_removed():
    frame, axis, head, tip = rod_frame()
    pts = {"head": head, "tip": tip}
    with_table = ev.AxisRecipe("principal", ("head", "tip"), radius=0.03)
    try:
        err = _err(ev.ground_axis(with_table, pts, frame, "a"), axis)
    except DegenerateAxisError:
        err = 180.0
    without = _err(
        ev.ground_axis(ev.AxisRecipe("principal", ("head", "tip"), 0.03, min_height=0.003), pts, frame, "a"), axis
    )
    assert err > without + 1.0


def test_principal_recipe_refuses_bad_input():
    frame, _, head, tip = rod_frame()
    with pytest.raises(GroundingError, match="takes \\(a, b\\) or \\(at, a, b\\)"):
        ev.ground_axis(ev.AxisRecipe("principal", ("head",)), {"head": head}, frame, "a")
    with pytest.raises(GroundingError, match="needs keypoint 'tip'"):
        ev.ground_axis(ev.AxisRecipe("principal", ("head", "tip")), {"head": head}, frame, "a")
    # Nothing above the table within the radius: too few points, a typed error (never a NaN axis).
    far = {"head": np.array([0.30, 0.02, 0.0]), "tip": np.array([0.32, 0.02, 0.0])}
    with pytest.raises(GroundingError, match="target points"):
        ev.ground_axis(ev.AxisRecipe("principal", ("head", "tip"), 0.01, min_height=0.003), far, frame, "a")


def test_support_normal_is_the_table_under_the_object_even_tilted():
    n = np.array([0.0, math.sin(math.radians(8.0)), math.cos(math.radians(8.0))])
    frame, axis, head, tip = rod_frame(centre=(0.40, 0.10, 0.02), table_normal=n)
    mid = 0.5 * (head + tip)
    up = ev.support_normal(frame, mid, 0.10, name="up", at="mid")
    assert ev.rotation_error_deg(up.vector, n) < 0.3  # oriented toward the camera above
    assert up.provenance.startswith("support@mid")
    # Deterministic.
    np.testing.assert_array_equal(ev.support_normal(frame, mid, 0.10).vector, up.vector)
    with pytest.raises(GroundingError, match="radius must be a positive"):
        ev.support_normal(frame, mid, 0.0)


def test_mug_recipes_up_from_the_support_and_pour_axis_from_rim_and_handle():
    frame, *_ = rod_frame(centre=(0.40, 0.10, 0.03))
    # A mug standing on the table: the handle on one side, the pour point on the rim opposite it.
    centre = np.array([0.40, 0.10, 0.095])
    rim = centre + [-0.04, 0.0, 0.0]
    handle = centre + [0.055, 0.0, -0.02]
    pts = {"rim": rim, "handle": handle, "center": centre}
    specs = {s.target: s for s in ev.CANONICAL["mug"]}
    up = ev.ground_axis(specs["up"].recipe, pts, frame, "up")
    assert ev.rotation_error_deg(up.vector, [0, 0, 1]) < 0.3
    pour = ev.ground_axis(specs["pour_axis"].recipe, pts, frame, "pour_axis")
    truth = np.cross([0.0, 0.0, 1.0], rim - centre)  # the definition of the true axis
    assert ev.rotation_error_deg(pour.vector, truth) < 0.3
    assert "bottom" not in specs["up"].keypoints and "center" not in specs["pour_axis"].keypoints


def test_canonical_recipes_use_local_geometry_for_thin_tools():
    specs = {(c, s.target): s.recipe for c, ss in ev.CANONICAL.items() for s in ss if s.recipe}
    screw, driver = specs[("screw", "screw_axis")], specs[("screwdriver", "shaft_dir")]
    assert screw.kind == driver.kind == "principal"
    assert screw.min_height == driver.min_height == ev.THIN_MIN_HEIGHT
    assert driver.args[0] == "tip" and driver.args[1:] == ("handle", "tip")  # near the tip, handle -> tip
    assert screw.args == ("head", "tip")


# --------------------------------------------------------------------------- the per-frame memo guard


def _fm(frame: Frame) -> FeatureMap:
    return FeatureMap.covering(np.ones((2, 4, 4), np.float32), (frame.height, frame.width), "fake")


class _PairBackbone:
    """Stand-in for a pair-building backbone: analyze + a describe step + extract_pair through them."""

    name = "fake-pair"

    def __init__(self) -> None:
        self.calls = {"analyze": 0, "describe": 0}

    def analyze(self, frame):
        self.calls["analyze"] += 1
        return ("geo", id(frame))

    def describe(self, frame, geo, planar_local=None, fill_px=0):
        self.calls["describe"] += 1
        return _fm(frame)

    def extract_pair(self, reference, target):
        return self.describe(reference, self.analyze(reference), fill_px=2), self.describe(target, self.analyze(target))


class _PrivateDescribe(_PairBackbone):
    def _describe(self, frame, geo, planar_local=None, fill_px=0):
        return _PairBackbone.describe(self, frame, geo, planar_local, fill_px)

    describe = None  # type: ignore[assignment]

    def extract_pair(self, reference, target):
        return self._describe(reference, self.analyze(reference), fill_px=2), self._describe(
            target, self.analyze(target)
        )


class _Renamed:
    """A backbone whose internals changed: a describe step with another signature."""

    name = "renamed"

    def analyze(self, frame):
        return 1

    def _describe(self, frame, geo, view=None):
        return _fm(frame)

    def extract_pair(self, reference, target):
        return _fm(reference), _fm(target)


@pytest.mark.parametrize("cls", [_PairBackbone, _PrivateDescribe])
def test_memo_analyses_each_frame_once(cls):
    bb = cls()
    assert ev.memoize_frame_work(bb) is True
    frame, *_ = rod_frame()
    ref = Frame(frame.color, frame.camera, None, name="ref")
    for _ in range(3):
        bb.extract_pair(ref, frame)
    assert bb.calls == {"analyze": 2, "describe": 2}
    ev.memoize_frame_work(bb)  # idempotent
    bb.extract_pair(ref, frame)
    assert bb.calls == {"analyze": 2, "describe": 2}


def test_memo_leaves_a_backbone_with_other_internals_alone():
    bb = _Renamed()
    original = bb._describe
    assert ev.memoize_frame_work(bb) is False
    assert bb._describe == original and getattr(bb, "_gta_eval_memo", None) is None
    frame, *_ = rod_frame()
    r, t = bb.extract_pair(frame, frame)  # still works, through the backbone's own code
    assert r.grid.shape == t.grid.shape


def test_memo_on_the_real_geometry_backbone_is_recognised():
    from gta_core.features import get_backbone

    bb = get_backbone("geometry")
    assert ev._describe_method(bb) is not None, "geometry's per-frame describe step changed: update the memo"
