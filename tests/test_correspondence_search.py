"""Correspondence: the cached per-target search space and the blocked per-target preparation."""

from __future__ import annotations

import numpy as np
import pytest

from gta_core import correspondence as corr
from gta_core.correspondence import (
    MASKED_VALUE,
    SearchSpace,
    clear_cache,
    cosine_heatmap,
    heatmap,
    match,
    prepare_search,
)
from gta_core.errors import BackboneError, GroundingError
from gta_core.features.base import FeatureMap
from gta_core.scene import Camera, Frame


def _frame(h: int, w: int, depth: np.ndarray) -> Frame:
    K = np.array([[100.0, 0, (w - 1) / 2], [0, 100.0, (h - 1) / 2], [0, 0, 1]])
    return Frame(np.zeros((h, w, 3), np.uint8), Camera(w, h, K), depth, name="tgt")


def _fm(c: int, hg: int, wg: int, h: int, w: int, seed: int = 0) -> FeatureMap:
    g = np.random.default_rng(seed).normal(size=(c, hg, wg)).astype(np.float32)
    return FeatureMap.covering(g, (h, w), "test")


def _holed_depth(h: int, w: int) -> np.ndarray:
    d = np.full((h, w), 0.5, np.float32)
    d[2:5, 3:9] = 0.0
    d[-1, :] = 0.0
    return d


def test_prepare_search_is_cached_and_matches_valid_depth():
    clear_cache()
    h, w = 12, 16
    f = _frame(h, w, _holed_depth(h, w))
    fm = _fm(4, 3, 4, h, w)
    s = prepare_search(f, fm)
    assert isinstance(s, SearchSpace) and s.has_depth and s.image_size == (h, w)
    assert prepare_search(f, fm) is s  # repeated calls reuse the work
    assert not s.idx.flags.writeable and not s.outside.flags.writeable  # shared: read-only
    assert s.outside is not None and np.array_equal(s.outside, ~f.valid)
    v, u = np.nonzero(f.valid)
    assert np.array_equal(s.idx, v * w + u)
    assert np.array_equal(s.uv, np.stack([u, v], axis=1))
    assert s.z is not None and np.array_equal(s.z, f.depth[v, u])
    pts = s.points(np.arange(3))
    assert np.allclose(pts, f.camera.pixel_to_world(s.uv[:3], s.z[:3]))


def test_prepare_search_follows_a_new_depth_array_and_frame():
    h, w = 10, 12
    f = _frame(h, w, _holed_depth(h, w))
    fm = _fm(3, 2, 3, h, w)
    s = prepare_search(f, fm)
    f.depth = np.full((h, w), 0.4, np.float32)  # a replaced depth array is re-prepared
    s2 = prepare_search(f, fm)
    assert s2 is not s and len(s2.idx) == h * w and not s2.outside.any()
    g = _frame(h, w, _holed_depth(h, w))  # an equal but distinct frame has its own entry
    assert prepare_search(g, fm) is not s2


def test_a_pixel_mask_restricts_the_search_and_survives_the_cache():
    """A target map's pixel_mask (the object's own pixels) is searched only, and is kept by the feature cache."""
    from gta_core.features.cache import from_bytes, to_bytes

    clear_cache()
    h, w = 12, 16
    f = _frame(h, w, _holed_depth(h, w))
    fm = _fm(4, 3, 4, h, w)
    pm = np.zeros((h, w), bool)
    pm[6:10, 2:14] = True
    masked = FeatureMap(fm.grid, fm.image_size, fm.scale, fm.offset, fm.backbone, fm.config, None, pm)
    s = prepare_search(f, masked)
    assert np.array_equal(np.sort(s.idx), np.flatnonzero(f.valid & pm))
    assert prepare_search(f, fm) is not s and len(prepare_search(f, fm).idx) == f.valid.sum()
    back = from_bytes(to_bytes(masked))
    assert back.pixel_mask is not None and np.array_equal(back.pixel_mask, pm)
    assert from_bytes(to_bytes(fm)).pixel_mask is None
    gone = FeatureMap(fm.grid, fm.image_size, fm.scale, fm.offset, fm.backbone, fm.config, None, ~f.valid)
    assert len(prepare_search(f, gone).idx) == f.valid.sum()  # no valid pixel in the mask: it is ignored


def test_prepare_search_without_depth_and_errors():
    h, w = 6, 8
    fm = _fm(3, 2, 2, h, w)
    s = prepare_search(None, fm)
    assert not s.has_depth and s.outside is None and len(s.idx) == h * w
    with pytest.raises(GroundingError, match="no depth"):
        s.points(np.arange(2))
    with pytest.raises(GroundingError, match="no valid depth"):
        prepare_search(_frame(h, w, np.zeros((h, w), np.float32)), fm)
    with pytest.raises(GroundingError, match="8x6 image"):
        prepare_search(_frame(h + 1, w, np.ones((h + 1, w), np.float32)), fm)


def test_match_heatmaps_are_masked_and_repeat_calls_agree():
    h, w = 12, 16
    f = _frame(h, w, _holed_depth(h, w))
    fm = _fm(5, 3, 4, h, w, seed=1)
    kps = {"a": np.array([5.0, 6.0]), "b": np.array([12.0, 3.0])}
    m1 = match(fm, kps, fm, f, return_heatmaps=True)
    m2 = match(fm, kps, fm, f, return_heatmaps=True)
    full = cosine_heatmap(fm, corr.reference_descriptors(fm, np.stack(list(kps.values()))))
    for i, n in enumerate(kps):
        heat = m1[n].heatmap
        assert heat is not None and np.all(heat[~f.valid] == MASKED_VALUE)
        assert np.allclose(heat[f.valid], full[i][f.valid], atol=1e-6)
        assert np.array_equal(heat, m2[n].heatmap) and np.allclose(m1[n].pixel, m2[n].pixel)
    s = prepare_search(f, fm)
    assert np.array_equal(s.outside, ~f.valid)  # the cached mask was not modified by the masking


def test_blocked_preparation_equals_float64_naive(monkeypatch):
    monkeypatch.setattr(heatmap, "_PREP_BLOCK_BYTES", 8 * 5 * 6)  # one channel per block
    monkeypatch.setattr(heatmap, "_PREP_ROWS", 7)  # row blocks that do not divide the image height
    fm = _fm(9, 5, 6, 23, 31, seed=2)
    desc = np.random.default_rng(3).normal(size=(2, 9)).astype(np.float32)
    clear_cache()
    fast = cosine_heatmap(fm, desc)
    clear_cache()
    assert np.abs(fast - corr.naive_cosine_heatmap(fm, desc)).max() < 1e-5
    bad = fm.grid.copy()
    bad[7, 1, 1] = np.nan  # a NaN in a later channel block is still caught
    with pytest.raises(BackboneError, match="NaN"):
        cosine_heatmap(FeatureMap.covering(bad, (23, 31), "test"), desc)
