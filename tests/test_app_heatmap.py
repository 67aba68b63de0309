"""App heatmap fast path and sessions: the cached per-target path equals the matcher; sessions round-trip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from app.web.catalog import _display_mask
from app.web.heatmap_view import FAST_ESTIMATORS, FeaturePair, compute_heatmap, target_search
from app.web.state import StateStore
from gta_core.features.base import FeatureMap
from gta_core.scene import load_frame
from tests.test_app_util import make_frame_dir


def _pair(frame, seed: int = 0) -> FeaturePair:
    rng = np.random.default_rng(seed)
    h, w = frame.height, frame.width
    grid = rng.normal(size=(16, h // 8, w // 8)).astype(np.float32)
    ref = FeatureMap.covering(grid + 0.1 * rng.normal(size=grid.shape).astype(np.float32), (h, w), "test")
    tgt = FeatureMap.covering(grid, (h, w), "test")
    return FeaturePair(ref, tgt, "test", "given", 0.0)


@pytest.mark.parametrize("estimator", FAST_ESTIMATORS)
def test_fast_heatmap_equals_the_matcher(tmp_path: Path, estimator: str) -> None:
    frame = load_frame(make_frame_dir(tmp_path / "f", seed=3))
    pair = _pair(frame)
    for uv in ([80.0, 60.0], [30.5, 90.2], [150.0, 10.0]):
        fast = compute_heatmap(pair, "kp", np.array(uv), frame, estimator, 0.02, fast=True)
        full = compute_heatmap(pair, "kp", np.array(uv), frame, estimator, 0.02, fast=False)
        assert np.allclose(fast.heatmap, full.heatmap, atol=1e-5)
        assert np.allclose(fast.pixel, full.pixel, atol=1e-4)
        assert fast.point is not None and full.point is not None
        assert np.allclose(fast.point, full.point, atol=1e-6)
        assert fast.score == pytest.approx(full.score, abs=1e-5)
        assert fast.spread == pytest.approx(full.spread, abs=1e-6)
        assert fast.low_confidence == full.low_confidence
        assert np.isfinite(fast.heatmap).all()


def test_target_search_is_cached_per_frame(tmp_path: Path) -> None:
    frame = load_frame(make_frame_dir(tmp_path / "f"))
    pair = _pair(frame)
    a = target_search(frame, pair.tgt)
    assert a is not None and target_search(frame, pair.tgt) is a
    assert a.outside is not None and a.outside.shape == (frame.height, frame.width)
    assert not a.outside[frame.depth > 0].any()


def test_display_mask_keeps_the_object_and_drops_far_table(tmp_path: Path) -> None:
    frame = load_frame(make_frame_dir(tmp_path / "f", size=(320, 240)))
    m = _display_mask(frame)
    assert m is not None
    pts = frame.points_map()
    on_box = (pts[..., 2] > 0.01) & frame.valid
    assert m[on_box].all()  # every object pixel stays clickable
    assert m.sum() <= frame.valid.sum()


def test_session_round_trip_and_corrupt_session(tmp_path: Path) -> None:
    store = StateStore(tmp_path)
    s = store.get(1)
    s.token = "ab" * 16
    s.reference, s.target = "sample:spatula/reference_0", "sample:spatula/target_v1_c0"
    s.annotation.set("tip", [10, 20])
    s.selected = "tip"
    s.heatmap.estimator, s.heatmap.temperature = "windowed", 0.05
    path = store.save_session(s)
    assert path is not None and path.parent == tmp_path / "sessions"
    fresh = store.get(2)
    assert store.load_session(s.token, fresh)
    assert (fresh.reference, fresh.target, fresh.selected) == (s.reference, s.target, "tip")
    assert np.allclose(fresh.work[s.reference]["tip"], [10, 20])
    assert fresh.heatmap.estimator == "windowed" and fresh.heatmap.temperature == 0.05
    path.write_text("{not json", encoding="utf-8")
    assert not store.load_session(s.token, store.get(3))
    assert not store.load_session("../../etc/passwd", store.get(4))  # tokens never become paths
    assert store.save_session(store.get(5)) is None  # no token yet: nothing written
