"""Correspondence: reference keypoints with all-zero descriptors snap to the nearest valid cell; backbone choice."""

from __future__ import annotations

import numpy as np
import pytest

from gta_core.correspondence import match, resolve_backbone, snap_to_valid
from gta_core.errors import GroundingError
from gta_core.features.base import FeatureMap
from gta_core.scene import Camera, Frame


def _frame(h: int, w: int) -> Frame:
    K = np.array([[100.0, 0, (w - 1) / 2], [0, 100.0, (h - 1) / 2], [0, 0, 1]])
    return Frame(np.zeros((h, w, 3), np.uint8), Camera(w, h, K), np.full((h, w), 0.5, np.float32), name="tgt")


def _ref_map() -> FeatureMap:
    """A 16x16 reference map (grid = image) with descriptors only in columns 0..5 (the 'object')."""
    g = np.zeros((3, 16, 16), np.float32)
    g[0, :, :6] = 1.0
    g[1, :, :6] = np.linspace(0, 1, 16)[:, None]
    valid = np.zeros((16, 16), bool)
    valid[:, :6] = True
    fm = FeatureMap.covering(g, (16, 16), "test")
    fm.valid = valid
    return fm


def test_snap_to_valid_nearest_cell_and_limit():
    fm = _ref_map()
    np.testing.assert_allclose(snap_to_valid(fm, np.array([9.0, 7.0]), 8.0), [5.0, 7.0])
    assert snap_to_valid(fm, np.array([14.0, 7.0]), 8.0) is None  # 9 px from the nearest valid cell
    assert snap_to_valid(fm, np.array([9.0, 7.0]), 0.0) is None  # snapping off


def test_match_snaps_a_keypoint_just_off_the_object():
    ref = _ref_map()
    tgt = FeatureMap.covering(np.asarray(ref.grid).copy(), (16, 16), "test")
    frame = _frame(16, 16)
    m = match(ref, {"on": np.array([5.0, 7.0]), "off": np.array([9.0, 7.0])}, tgt, frame, estimator="argmax")
    assert m["on"].snapped_px == 0.0
    assert m["off"].snapped_px == pytest.approx(4.0)
    # the snapped keypoint is matched like the on-object one: same row (channel 1 encodes the row)
    assert abs(m["off"].pixel[1] - 7.0) <= 1.0
    assert m["off"].to_json()["snapped_px"] == pytest.approx(4.0)
    with pytest.raises(GroundingError, match="within 2 px"):
        match(ref, {"off": np.array([9.0, 7.0])}, tgt, frame, snap_px=2.0)


def test_resolve_backbone_auto_drops_neural_options_for_geometry(tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.delenv("HF_HUB_CACHE", raising=False)
    monkeypatch.delenv("GTA_WEIGHTS_DIR", raising=False)
    bb, name, reason = resolve_backbone("auto", weights_dir=str(tmp_path / "none"), device="cpu")
    assert name == "geometry-sift" and bb.name == "geometry-sift"  # the weights-free fallback
    assert "geometry-sift" in reason
    bb2, name2, why2 = resolve_backbone("geometry", device="cpu")
    assert name2 == "geometry" and why2 == "asked for"
