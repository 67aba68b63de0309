"""Correspondence: exact fast heatmaps, reference descriptors, estimators, matching."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gta_core.correspondence import (
    ESTIMATORS,
    MASKED_VALUE,
    clear_cache,
    cosine_heatmap,
    match,
    naive_cosine_heatmap,
    prepare_target,
    reference_descriptors,
)
from gta_core.errors import BackboneError, GroundingError, KeypointsError
from gta_core.features.base import FeatureMap
from gta_core.scene import Camera, Frame
from tests.fakes import ColourBackbone

# --------------------------------------------------------------------------- helpers


def _fm(grid: np.ndarray, h: int, w: int) -> FeatureMap:
    return FeatureMap.covering(grid.astype(np.float32), (h, w), "test")


def _frame(h: int, w: int, depth: np.ndarray | None = None, z: float = 0.5) -> Frame:
    K = np.array([[100.0, 0, (w - 1) / 2], [0, 100.0, (h - 1) / 2], [0, 0, 1]])
    d = np.full((h, w), z, np.float32) if depth is None else depth
    return Frame(np.zeros((h, w, 3), np.uint8), Camera(w, h, K), d, name="tgt")


def _onehot_fm(h: int, w: int, peak_uv: tuple[int, int], c: int = 6, seed: int = 0) -> FeatureMap:
    """A full-resolution (grid = image) map whose feature at ``peak_uv`` is unique."""
    rng = np.random.default_rng(seed)
    g = rng.normal(size=(c, h, w)).astype(np.float32)
    return _fm(g, h, w)


# --------------------------------------------------------------------------- exact heatmap


@settings(max_examples=40, deadline=None)
@given(
    c=st.integers(1, 12),
    hg=st.integers(1, 9),
    wg=st.integers(1, 9),
    h=st.integers(1, 40),
    w=st.integers(1, 40),
    n=st.integers(1, 4),
    seed=st.integers(0, 10_000),
    positive=st.booleans(),
)
def test_fast_heatmap_equals_naive(c, hg, wg, h, w, n, seed, positive):
    rng = np.random.default_rng(seed)
    g = rng.normal(size=(c, hg, wg))
    if positive:  # non-negative features (e.g. after ReLU): cosines near 1, the hard case for cancellation
        g = np.abs(g)
    fm = _fm(g, h, w)
    d = rng.normal(size=(n, c)).astype(np.float32)
    fast = cosine_heatmap(fm, d)
    naive = naive_cosine_heatmap(fm, d)
    assert fast.shape == (n, h, w) and fast.dtype == np.float32
    # Cosine is ill-conditioned where the interpolated feature nearly vanishes (float32 dot products: error
    # ~1e-7 max|F| / |f|), e.g. a 1-channel grid changing sign; compare where |f| >= 1% of the largest cell.
    norms = np.linalg.norm(fm.upsample().astype(np.float64), axis=0)
    ok = norms >= 1e-2 * np.linalg.norm(g, axis=0).max()
    np.testing.assert_allclose(fast[:, ok], naive[:, ok], atol=1e-5)


@pytest.mark.parametrize(
    ("hg", "wg", "h", "w"),
    [(4, 6, 37, 53), (60, 60, 97, 131), (3, 5, 480, 640), (7, 3, 50, 21), (1, 1, 5, 5), (10, 10, 10, 10)],
)
def test_fast_heatmap_non_square_non_integer_scale(hg, wg, h, w):
    rng = np.random.default_rng(hg * 100 + wg)
    fm = _fm(rng.normal(size=(16, hg, wg)), h, w)
    d = rng.normal(size=(3, 16))
    np.testing.assert_allclose(cosine_heatmap(fm, d), naive_cosine_heatmap(fm, d), atol=1e-5)


def test_fast_heatmap_custom_offset_and_scale():
    """A grid that does not cover the image uniformly (explicit affine map, border clamping)."""
    rng = np.random.default_rng(3)
    g = rng.normal(size=(5, 6, 8)).astype(np.float32)
    fm = FeatureMap(g, (30, 40), (4.5, 3.7), (2.0, -1.0), "test")
    d = rng.normal(size=(2, 5))
    np.testing.assert_allclose(cosine_heatmap(fm, d), naive_cosine_heatmap(fm, d), atol=1e-5)


def test_heatmap_mask_and_zero_features():
    rng = np.random.default_rng(1)
    g = rng.normal(size=(4, 5, 5)).astype(np.float32)
    g[:, 0, 0] = 0.0  # a zero cell: the pixels at its centre have zero feature -> cosine 0
    fm = _fm(g, 20, 20)
    mask = np.ones((20, 20), bool)
    mask[5:9, 3:12] = False
    d = rng.normal(size=(2, 4))
    fast = cosine_heatmap(fm, d, mask)
    naive = naive_cosine_heatmap(fm, d, mask)
    np.testing.assert_allclose(fast, naive, atol=1e-5)
    assert (fast[:, ~mask] == MASKED_VALUE).all()
    assert np.isfinite(fast).all()
    assert fast[0, 0, 0] == pytest.approx(0.0, abs=1e-6)


def test_heatmap_errors():
    fm = _fm(np.ones((3, 2, 2)), 4, 4)
    with pytest.raises(BackboneError, match=r"\(N, 3\)"):
        cosine_heatmap(fm, np.ones((1, 4)))
    with pytest.raises(GroundingError, match="all zeros"):
        cosine_heatmap(fm, np.zeros((1, 3)))
    with pytest.raises(GroundingError, match="mask"):
        cosine_heatmap(fm, np.ones((1, 3)), np.ones((3, 3), bool))
    bad = _fm(np.full((3, 2, 2), np.nan), 4, 4)
    with pytest.raises(BackboneError, match="NaN"):
        cosine_heatmap(bad, np.ones((1, 3)))


def test_target_precomputation_is_cached():
    clear_cache()
    fm = _fm(np.random.default_rng(0).normal(size=(8, 6, 6)), 30, 30)
    p1 = prepare_target(fm)
    assert prepare_target(fm) is p1
    fm2 = _fm(np.random.default_rng(1).normal(size=(8, 6, 6)), 30, 30)
    assert prepare_target(fm2) is not p1
    clear_cache()
    assert prepare_target(fm) is not p1


# --------------------------------------------------------------------------- descriptors


def test_reference_descriptor_is_window_mean():
    rng = np.random.default_rng(2)
    fm = _fm(rng.normal(size=(5, 4, 4)), 16, 16)
    uv = np.array([[7.3, 8.6], [0.0, 0.0]])
    d = reference_descriptors(fm, uv, window=3)
    up = fm.upsample()
    # Integer pixel: mean of the 3x3 upsampled block.
    d1 = reference_descriptors(fm, np.array([[5.0, 9.0]]), window=3)
    np.testing.assert_allclose(d1[0], up[:, 8:11, 4:7].mean(axis=(1, 2)), atol=1e-6)
    # Corner: window clamped to the image.
    block = up[:, [0, 0, 1], :][:, :, [0, 0, 1]]
    np.testing.assert_allclose(d[1], block.mean(axis=(1, 2)), atol=1e-6)
    assert d.shape == (2, 5) and d.dtype == np.float32
    np.testing.assert_allclose(reference_descriptors(fm, uv, window=1), fm.sample(uv), atol=1e-6)
    with pytest.raises(GroundingError, match="odd"):
        reference_descriptors(fm, uv, window=2)


# --------------------------------------------------------------------------- estimators


def _bump_fm(h: int, w: int, centre: tuple[float, float], sigma: float) -> FeatureMap:
    """Features whose cosine with e0 is a Gaussian bump of height 1 at ``centre`` (pixels)."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    s = np.exp(-((u - centre[0]) ** 2 + (v - centre[1]) ** 2) / (2 * sigma**2))
    # unit features (cos theta, sin theta) with cos theta = s
    g = np.stack([s, np.sqrt(np.maximum(0.0, 1 - s**2))])
    return _fm(g, h, w)


def test_soft_argmax_recovers_gaussian_bump_centre():
    h, w = 60, 80
    centre = (31.4, 22.7)
    tgt = _bump_fm(h, w, centre, sigma=12.0)  # softmax(s / 0.01) is then a Gaussian of ~1.2 px
    ref = _fm(np.stack([np.ones((4, 4)), np.zeros((4, 4))]), 8, 8)
    frame = _frame(h, w)
    kp = {"k": np.array([3.0, 3.0])}
    m2d = match(ref, kp, tgt, frame, estimator="soft-argmax-2d", temperature=0.01)["k"]
    np.testing.assert_allclose(m2d.pixel, centre, atol=0.05)
    m3d = match(ref, kp, tgt, frame, estimator="soft-argmax", temperature=0.01)["k"]
    # On a fronto-parallel plane at 0.5 m the 3D expectation projects back to the centre.
    np.testing.assert_allclose(m3d.pixel, centre, atol=0.05)
    expect = frame.camera.pixel_to_world(np.array([centre]), np.array([0.5]))[0]
    np.testing.assert_allclose(m3d.point, expect, atol=1e-4)
    am = match(ref, kp, tgt, frame, estimator="argmax")["k"]
    np.testing.assert_allclose(am.pixel, np.round(centre), atol=0)
    assert am.score == pytest.approx(1.0, abs=1e-2)
    assert not am.low_confidence
    for est in ESTIMATORS:
        assert match(ref, kp, tgt, frame, estimator=est)["k"].estimator == est


def test_windowed_soft_argmax_ignores_a_distant_second_mode():
    h, w = 60, 120
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    s = np.exp(-((u - 30.3) ** 2 + (v - 30.0) ** 2) / 18) + 0.9995 * np.exp(-((u - 90.3) ** 2 + (v - 30.0) ** 2) / 18)
    s = np.clip(s, 0, 1)
    tgt = _fm(np.stack([s, np.sqrt(1 - s**2)]), h, w)
    ref = _fm(np.stack([np.ones((2, 2)), np.zeros((2, 2))]), 4, 4)
    frame = _frame(h, w)
    kp = {"k": np.array([1.0, 1.0])}
    glob = match(ref, kp, tgt, frame, estimator="soft-argmax-2d")["k"]
    win = match(ref, kp, tgt, frame, estimator="windowed-2d", window=5)["k"]
    assert 45 < glob.pixel[0] < 75  # pulled between the modes
    assert abs(win.pixel[0] - 30.3) < 0.5  # the window keeps the peak's mode only
    win3 = match(ref, kp, tgt, frame, estimator="windowed", window=5)["k"]
    assert abs(win3.pixel[0] - 30.3) < 0.5
    # The global 3D soft-argmax spread is large (two modes 0.3 m apart): flagged.
    g3 = match(ref, kp, tgt, frame, estimator="soft-argmax")["k"]
    assert g3.spread > 0.1 and g3.low_confidence
    assert not win3.low_confidence


def test_estimators_never_pick_pixels_without_depth():
    h, w = 30, 30
    tgt = _bump_fm(h, w, (10.0, 10.0), sigma=2.0)
    depth = np.full((h, w), 0.5, np.float32)
    depth[5:16, 5:16] = 0.0  # a hole over the true peak
    frame = _frame(h, w, depth)
    ref = _fm(np.stack([np.ones((2, 2)), np.zeros((2, 2))]), 4, 4)
    out = match(ref, {"k": np.array([1.0, 1.0])}, tgt, frame, estimator="argmax", return_heatmaps=True)["k"]
    u, v = out.pixel.astype(int)
    assert depth[v, u] > 0
    assert out.point is not None and np.isfinite(out.point).all()
    assert (out.heatmap[depth == 0] == MASKED_VALUE).all()
    # The 2-D expectation lands in the hole: its point is lifted with the nearest valid depth.
    m2 = match(ref, {"k": np.array([1.0, 1.0])}, tgt, frame, estimator="soft-argmax-2d")["k"]
    assert m2.point is not None and m2.point[2] == pytest.approx(frame.lift(m2.pixel)[0][2])


def test_match_without_depth_searches_every_pixel():
    h, w = 20, 24
    tgt = _bump_fm(h, w, (7.0, 12.0), sigma=8.0)
    ref = _fm(np.stack([np.ones((2, 2)), np.zeros((2, 2))]), 4, 4)
    out = match(ref, {"k": np.array([1.0, 1.0])}, tgt, None, estimator="soft-argmax")["k"]
    assert out.point is None
    np.testing.assert_allclose(out.pixel, (7.0, 12.0), atol=0.05)


def test_many_keypoints_and_multiple_references():
    h, w = 24, 24
    rng = np.random.default_rng(5)
    g = rng.normal(size=(16, h, w))
    tgt = _fm(g, h, w)
    frame = _frame(h, w)
    truth = {"a": (3, 4), "b": (17, 9), "c": (20, 20)}
    # References: the same map, shifted by one pixel; keypoints at the shifted locations.
    ref1 = _fm(np.roll(g, 1, axis=2), h, w)
    kp1 = {n: np.array([u + 1.0, v]) for n, (u, v) in truth.items()}
    out = match(ref1, kp1, tgt, frame, estimator="argmax", descriptor_window=1)
    assert list(out) == ["a", "b", "c"]
    for n, (u, v) in truth.items():
        np.testing.assert_allclose(out[n].pixel, (u, v))
        assert out[n].score > 0.99
    # Two references; the second only knows 'a', and a noisy copy. Both combine modes recover the truth.
    ref2 = _fm(g + 0.3 * rng.normal(size=g.shape), h, w)
    kp2 = {"a": np.array([3.0, 4.0])}
    for combine in ("mean", "max"):
        out2 = match([ref1, ref2], [kp1, kp2], tgt, frame, estimator="argmax", combine=combine, descriptor_window=1)
        for n, (u, v) in truth.items():
            np.testing.assert_allclose(out2[n].pixel, (u, v))
    # Per-reference target maps (co-fitted backbones): the mean of cosine maps.
    out3 = match([ref1, ref2], [kp1, kp2], [tgt, _fm(g, h, w)], frame, estimator="argmax", descriptor_window=1)
    np.testing.assert_allclose(out3["a"].pixel, truth["a"])


def test_match_input_errors():
    fm = _fm(np.random.default_rng(0).normal(size=(3, 4, 4)), 8, 8)
    frame = _frame(8, 8)
    kp = {"k": np.array([1.0, 1.0])}
    with pytest.raises(GroundingError, match="unknown estimator"):
        match(fm, kp, fm, frame, estimator="magic")
    with pytest.raises(GroundingError, match="temperature"):
        match(fm, kp, fm, frame, temperature=0)
    with pytest.raises(GroundingError, match="8x8 image but the target frame is 9x9"):
        match(fm, kp, fm, _frame(9, 9))
    with pytest.raises(KeypointsError):
        match(fm, {}, fm, frame)
    with pytest.raises(BackboneError, match="channels"):
        match(_fm(np.ones((4, 2, 2)), 8, 8), kp, fm, frame)
    zero = _fm(np.zeros((3, 2, 2)), 8, 8)
    with pytest.raises(GroundingError, match="all-zero descriptor"):
        match(zero, kp, fm, frame)
    with pytest.raises(GroundingError, match="no valid depth"):
        match(fm, kp, fm, _frame(8, 8, np.zeros((8, 8), np.float32)))


# --------------------------------------------------------------------------- transfer


def test_transfer_keypoints_with_a_backbone_instance():
    from gta_core.correspondence import transfer, transfer_keypoints

    h, w = 30, 40
    ref_img = np.zeros((h, w, 3), np.uint8)
    ref_img[5:8, 5:8] = (255, 0, 0)
    tgt_img = np.zeros((h, w, 3), np.uint8)
    tgt_img[20:23, 30:33] = (255, 0, 0)
    cam = _frame(h, w).camera
    ref = Frame(ref_img, cam, None, name="ref")  # an RGB-only reference
    depth = np.full((h, w), 0.5, np.float32)
    depth[21, 31] = 0.0  # a hole at the blob centre
    tgt = Frame(tgt_img, cam, depth, name="tgt")
    out = transfer_keypoints(ref, {"k": np.array([6.0, 6.0])}, tgt, backbone=ColourBackbone(), estimator="argmax")
    k = out["k"]
    assert 30 <= k.pixel[0] <= 32 and 20 <= k.pixel[1] <= 22 and (k.pixel != (31, 21)).any()
    assert k.score > 0.99 and not k.low_confidence
    np.testing.assert_allclose(k.point, tgt.lift(k.pixel)[0])
    res = transfer([ref, ref], [{"k": np.array([6.0, 6.0])}] * 2, tgt, backbone=ColourBackbone())
    assert res.backbone == "colour" and res.backbone_reason == "given" and res.estimator == "soft-argmax"
    with pytest.raises(KeypointsError, match="outside"):
        transfer_keypoints(ref, {"k": np.array([60.0, 6.0])}, tgt, backbone=ColourBackbone())
    with pytest.raises(GroundingError, match="needs depth"):
        transfer_keypoints(ref, {"k": np.array([6.0, 6.0])}, ref, backbone=ColourBackbone())
