"""The weights-free ``geometry`` backbone: shapes, validity, determinism, RGB-only, errors, transfer quality."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from conftest import SAMPLE_DATA, top_camera
from hypothesis import given, settings
from hypothesis import strategies as st

from gta_core.errors import BackboneError
from gta_core.features.base import FeatureMap
from gta_core.features.geometry import DEFAULT_CONFIG, GeometryBackbone, canonical_frame
from gta_core.scene import Frame, load_frame


def _sample(cls: str, name: str) -> tuple[Frame, dict]:
    d = SAMPLE_DATA / cls / name
    if not d.is_dir():
        pytest.skip(f"{d} not present (run gta synth)")
    return load_frame(d), json.loads((d / "gt.json").read_text())


def test_shapes_valid_and_config():
    frame, _ = _sample("spatula", "target_v0_c0")
    bb = GeometryBackbone()
    fm = bb.extract(frame)
    assert isinstance(fm, FeatureMap)
    s = DEFAULT_CONFIG["stride"]
    assert fm.image_size == (frame.height, frame.width)
    assert fm.backbone == "geometry" and fm.config["stride"] == s
    assert fm.valid is not None and fm.valid.shape == fm.grid_size
    assert 50 < fm.valid.sum() < 0.5 * fm.valid.size
    assert np.isfinite(fm.grid).all()
    norms = np.linalg.norm(fm.grid, axis=0)
    assert np.all(norms[~fm.valid] == 0)
    assert np.all(norms[fm.valid] > 0.5)
    # The grid covers the valid cells' box and a one-cell zero margin, placed on the frame's stride-px lattice.
    hg, wg = fm.grid_size
    assert fm.valid[1:-1, 1:-1].sum() == fm.valid.sum() and fm.valid[1].any() and fm.valid[:, -2].any()
    assert hg < -(-frame.height // s) and wg < -(-frame.width // s)
    x0, y0 = (np.asarray(fm.offset) - (s - 1) / 2) / s
    assert x0 == int(x0) and y0 == int(y0) and fm.scale == (float(s), float(s))
    # Read anywhere in the frame, it is the whole-frame grid it replaces: that grid, zero off the box.
    full = np.zeros((fm.channels, -(-frame.height // s), -(-frame.width // s)), np.float32)
    full[:, int(y0) : int(y0) + hg, int(x0) : int(x0) + wg] = fm.grid
    whole = FeatureMap.covering(full, fm.image_size, fm.backbone)
    uv = np.random.default_rng(0).uniform([0, 0], [frame.width - 1, frame.height - 1], (400, 2))
    uv = np.concatenate([uv, fm.grid_to_pixel(np.argwhere(fm.valid)[:, ::-1].astype(float))[:50] + 0.7])
    assert np.allclose(fm.sample(uv), whole.sample(uv), atol=1e-6)


def test_deterministic_and_config_changes_output():
    frame, _ = _sample("pan", "target_v0_c0")
    a = GeometryBackbone().extract(frame)
    b = GeometryBackbone().extract(frame)
    assert np.array_equal(a.grid, b.grid)
    c = GeometryBackbone(seed=1).extract(frame)
    assert c.config != a.config and not np.array_equal(a.grid, c.grid)


def test_rgb_only_frame_works():
    ref, gt = _sample("spatula", "reference_1")
    assert not ref.has_depth
    fm = GeometryBackbone().extract(ref)
    assert fm.valid.sum() > 50
    tip = np.array(gt["keypoints"]["tip"]["pixel"])
    assert np.linalg.norm(fm.sample(tip[None])) > 0.5


def test_objectless_frame_raises_backbone_error():
    cam = top_camera()
    color = np.full((480, 640, 3), 150, dtype=np.uint8)
    depth = np.full((480, 640), 0.45, dtype=np.float32)  # the bare table z = 0
    with pytest.raises(BackboneError, match="no object"):
        GeometryBackbone().extract(Frame(color, cam, depth, name="bare"))
    with pytest.raises(BackboneError, match="no object"):
        GeometryBackbone().extract(Frame(color, cam, None, name="bare-rgb"))


def test_unknown_option_is_refused():
    with pytest.raises(BackboneError, match="unknown option"):
        GeometryBackbone(strdie=2)


def test_registry_builds_it():
    from gta_core.features.registry import get_backbone

    assert isinstance(get_backbone("geometry"), GeometryBackbone)


def _tool_cloud(yaw: float, t: np.ndarray) -> np.ndarray:
    """A flat 'spatula' footprint: a wide blade (x in [0, 0.08]) and a thin handle (x in [-0.18, 0])."""
    g = np.mgrid[-0.18:0.08:0.002, -0.04:0.04:0.002].reshape(2, -1).T
    keep = ((g[:, 0] >= 0) & (np.abs(g[:, 1]) < 0.035)) | ((g[:, 0] < 0) & (np.abs(g[:, 1]) < 0.008))
    g = g[keep]
    c, s = np.cos(yaw), np.sin(yaw)
    xy = g @ np.array([[c, s], [-s, c]]) + t
    return np.column_stack([xy, np.full(len(xy), 0.005)])


@settings(max_examples=25, deadline=None)
@given(st.floats(-np.pi, np.pi), st.floats(0.2, 0.6), st.floats(-0.2, 0.2))
def test_canonical_frame_follows_the_object(yaw, x, y):
    """e1 points to the thin handle whatever the pose; the frame turns with the object."""
    pts = _tool_cloud(yaw, np.array([x, y]))
    cf = canonical_frame(pts, np.array([0.0, 0, 1]), 0.0, DEFAULT_CONFIG)
    handle_dir = np.array([-np.cos(yaw), -np.sin(yaw), 0.0])
    assert cf.R[:, 0] @ handle_dir > np.cos(np.radians(3))
    assert np.allclose(cf.R[:, 2], [0, 0, 1])
    assert np.allclose(cf.R.T @ cf.R, np.eye(3), atol=1e-9)
    assert abs(cf.size - 0.26) < 0.01


def _ring_with_handle(yaw: float, t: np.ndarray, handle: bool = True) -> np.ndarray:
    """A mug seen from the side: a ring of rim points and a square handle at +x."""
    g = np.mgrid[-0.07:0.07:0.0015, -0.07:0.07:0.0015].reshape(2, -1).T
    r = np.linalg.norm(g, axis=1)
    keep = (r > 0.036) & (r < 0.041)
    if handle:
        keep |= (g[:, 0] > 0.041) & (g[:, 0] < 0.07) & (np.abs(g[:, 1]) < 0.006)
    c, s = np.cos(yaw), np.sin(yaw)
    xy = g[keep] @ np.array([[c, s], [-s, c]]) + t
    return np.column_stack([xy, np.full(len(xy), 0.05)])


@settings(max_examples=20, deadline=None)
@given(st.floats(-np.pi, np.pi), st.floats(0.2, 0.6))
def test_round_body_frame_points_to_the_handle(yaw, x):
    """A round body's frame turns with its one protrusion (a mug's handle seen from the side: a ring)."""
    pts = _ring_with_handle(yaw, np.array([x, 0.1]))
    cf = canonical_frame(pts, np.array([0.0, 0, 1]), 0.0, DEFAULT_CONFIG)
    assert cf.sign_source == "round-body"
    assert cf.R[:, 0] @ np.array([np.cos(yaw), np.sin(yaw), 0.0]) > np.cos(np.radians(5))
    # coordinates in body radii from the body's axis (a longer handle does not move them)
    assert np.linalg.norm(cf.origin[:2] - [x, 0.1]) < 0.003 and abs(cf.hi[0] - 0.041) < 0.003
    assert cf.size > 0.09 and cf.extent_centre[0] > 0.005  # the extent (with the handle) is kept apart
    plain = canonical_frame(pts, np.array([0.0, 0, 1]), 0.0, {**DEFAULT_CONFIG, "round_body_frame": False})
    assert np.allclose(plain.extent_centre, 0) and plain.hi[0] > 0.045


def test_round_body_rule_needs_a_round_body_and_a_protrusion():
    """A bare ring (no handle) and an elongated tool are not round bodies with a protrusion."""
    from gta_core.features.canonical import canonical_frame as cframe

    ring = cframe(
        _ring_with_handle(0.3, np.array([0.4, 0.1]), handle=False), np.array([0.0, 0, 1]), 0.0, DEFAULT_CONFIG
    )
    assert ring.sign_source != "round-body"
    # a bowl-like ring is still centred on its circle and scaled by its radius
    assert np.linalg.norm(ring.origin[:2] - [0.4, 0.1]) < 0.002 and abs(ring.hi[0] - 0.041) < 0.003
    tool = cframe(_tool_cloud(0.3, np.zeros(2)), np.array([0.0, 0, 1]), 0.0, DEFAULT_CONFIG)
    assert tool.sign_source == "thin-end"


def test_a_round_body_whose_handle_is_too_small_for_the_rule_keeps_its_coordinates():
    """A mug whose handle is mostly hidden (less of it beyond the circle than ``protrusion_min_area``) but whose
    footprint is elongated by it: the thin end gives e1, and the coordinates stay in body radii from the body's
    axis, as in the frames where the handle shows (an extent-centred frame put the handle 0.3 radii nearer)."""
    g = np.mgrid[-0.07:0.07:0.0015, -0.07:0.07:0.0015].reshape(2, -1).T
    r = np.linalg.norm(g, axis=1)
    keep = (r > 0.030) & (r < 0.041)
    keep |= (g[:, 0] > 0.040) & (g[:, 0] < 0.050) & (np.abs(g[:, 1]) < 0.005)  # 1 cm^2 beyond the circle
    pts = np.column_stack([g[keep] + [0.4, 0.1], np.full(int(keep.sum()), 0.05)])
    cf = canonical_frame(pts, np.array([0.0, 0, 1]), 0.0, DEFAULT_CONFIG)
    assert cf.sign_source != "round-body" and cf.anisotropy >= DEFAULT_CONFIG["isotropy_ratio"]
    assert cf.R[:, 0] @ np.array([1.0, 0.0, 0.0]) > np.cos(np.radians(10))
    assert np.linalg.norm(cf.origin[:2] - [0.4, 0.1]) < 0.002 and abs(cf.hi[0] - 0.041) < 0.003


def test_a_thin_end_the_skewness_contradicts_gives_way():
    """A whisk whose cage's far wires have no depth: the cage's outer end looks thinner than the handle's,
    but the footprint's mass (the cage) says the handle is the thin end, and the skewness decides."""
    g = np.mgrid[-0.15:0.12:0.002, -0.03:0.03:0.002].reshape(2, -1).T
    x, y = g[:, 0], np.abs(g[:, 1])
    keep = ((x < 0) & (y < 0.007)) | ((x >= 0) & (x < 0.07) & (y < 0.03)) | ((x >= 0.07) & (y < 0.002))
    pts = np.column_stack([g[keep], np.full(int(keep.sum()), 0.01)])
    cf = canonical_frame(pts, np.array([0.0, 0, 1]), 0.0, DEFAULT_CONFIG)
    assert cf.sign_source == "skew" and cf.R[0, 0] < -0.99  # toward the handle (-x)
    ends_only = canonical_frame(pts, np.array([0.0, 0, 1]), 0.0, {**DEFAULT_CONFIG, "skew_veto": float("inf")})
    assert ends_only.sign_source == "thin-end" and ends_only.R[0, 0] > 0.99  # the outer ends alone: the cage


def test_alike_ends_take_the_lower_end():
    """A rod whose two ends cover the same area: with depth, e1 points to the end that stands lower."""
    g = np.mgrid[-0.04:0.04:0.001, -0.005:0.005:0.001].reshape(2, -1).T
    h = np.where(g[:, 0] < 0, 0.016, 0.010)  # a screw's head (left) against its tip (right)
    pts = np.column_stack([g, h])
    cf = canonical_frame(pts, np.array([0.0, 0, 1]), 0.0, DEFAULT_CONFIG)
    assert cf.sign_source == "low-end"
    assert cf.R[0, 0] > 0.99
    flipped = canonical_frame(pts * [-1, 1, 1], np.array([0.0, 0, 1]), 0.0, DEFAULT_CONFIG)
    assert flipped.R[0, 0] < -0.99


def test_transfer_between_instances_spatula():
    """Nearest-descriptor transfer between different spatulas (one RGB-D, one RGB-only reference)."""
    from gta_core.correspondence import match

    bb = GeometryBackbone()
    errs, times = [], []
    for ref_name in ("reference_0", "reference_1"):
        ref, rgt = _sample("spatula", ref_name)
        kps = {k: np.array(v["pixel"]) for k, v in rgt["keypoints"].items()}
        for tgt_name in ("target_v0_c0", "target_v1_c0"):
            tgt, tgt_gt = _sample("spatula", tgt_name)
            t0 = time.perf_counter()
            rfm, tfm = bb.extract_pair(ref, tgt)
            times.append(time.perf_counter() - t0)
            m = match(rfm, kps, tfm, tgt, estimator="argmax")
            for k in kps:
                errs.append(np.linalg.norm(m[k].point - np.array(tgt_gt["keypoints"][k]["point"])))
    # Measured 1.03 cm (12 keypoint transfers, argmax); the bound is that plus a 0.2 cm margin.
    assert np.median(errs) < 0.0123, f"median error {np.median(errs) * 100:.2f} cm"
    assert np.all(np.isfinite(errs))


def test_real_frame_pan(realdata):
    frame = load_frame(realdata / "pan_a")
    bb = GeometryBackbone()
    fm = bb.extract(frame)
    assert fm.valid.sum() > 500
    geo = bb.analyze(frame)
    assert geo.frame.sign_source in ("round-body", "thin-end", "low-end", "skew", "world-x")


def _screw(head_half_px: int) -> Frame:
    """A screw lying along image x seen from above: a 200 px shaft 12 px wide, 10 mm high, and at its right end a
    head 20 px long, ``head_half_px`` either side of the axis and 16 mm high (1 px is about 1 mm)."""
    h, w, H = 480, 640, 0.45
    color = np.full((h, w, 3), (120, 90, 60), np.uint8)
    z = np.full((h, w), H, np.float32)
    z[234:246, 220:400] = H - 0.010
    color[234:246, 220:400] = (200, 190, 120)
    z[240 - head_half_px : 240 + head_half_px, 400:420] = H - 0.016
    color[240 - head_half_px : 240 + head_half_px, 400:420] = (210, 200, 130)
    return Frame(color, top_camera(H), z, name=f"screw{head_half_px}")


def test_a_slender_object_measures_across_in_the_unit_along():
    """On a screw 12 mm wide and 21 cm long, a click 3 px (about 3 mm) off the axis describes nearly the same place
    as one on it: across the axis the unit is at least 0.75 times the one along it (``minor_floor``). Normalised by
    the screw's own half-width (its head's, 16 mm), 3 mm across is more than two kernel widths, and the two clicks
    share little: a person's click noise would move a keypoint to another part."""
    ref = _screw(16)
    cf = GeometryBackbone().analyze(ref).frame
    assert abs(cf.hi[1] - DEFAULT_CONFIG["minor_floor"] * cf.hi[0]) < 1e-9 and cf.hi[0] > 0.09  # the floor holds
    raw = GeometryBackbone(minor_floor=0.0).analyze(ref).frame
    assert raw.hi[1] < 0.2 * raw.hi[0]  # the screw's own half-width

    def cos(bb: GeometryBackbone) -> float:
        d = bb.extract(ref).sample(np.array([[300.0, 240.0], [300.0, 243.0]]))
        return float(d[0] @ d[1] / (np.linalg.norm(d[0]) * np.linalg.norm(d[1])))

    assert cos(GeometryBackbone()) > 0.85
    # The fine kernels alone (the coarse copies, three times wider, share more of any two nearby places).
    assert cos(GeometryBackbone(w_coarse=0.0)) > 0.85
    assert cos(GeometryBackbone(minor_floor=0.0, w_coarse=0.0)) < 0.5
