"""Photo references: the target seen from the direction that best explains the photo's silhouette."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from gta_core.features import photo as photo_mod
from gta_core.features.geometry import DEFAULT_CONFIG
from gta_core.features.geometry_segment import fill_holes, segment_depth
from gta_core.features.photo import PHOTO_CONFIG, photo_pair
from gta_core.features.photo_views import UprightFrame, best_view, view_bases
from gta_core.parsing import parse_scene
from gta_core.scene import Camera, Frame, load_frame
from tests.conftest import SAMPLE_DATA

MUG = SAMPLE_DATA / "mug" / "target_v1_c0"


def _object_mask(frame: Frame) -> np.ndarray:
    seg = segment_depth(frame, DEFAULT_CONFIG)
    return fill_holes(seg.mask | seg.holes)


def _up(frame: Frame) -> np.ndarray:
    return frame.camera.T_world_camera[:3, :3].T @ parse_scene(frame).normal


def test_upright_frame_maps_the_box_to_the_unit_square() -> None:
    mask = np.zeros((60, 80), dtype=bool)
    mask[10:30, 20:60] = True
    f = UprightFrame.of_mask(mask, 0.0)
    corners = f.normalise(np.array([[20.0, 10.0], [59.0, 29.0]]))
    np.testing.assert_allclose(corners, [[-1, -1], [1, 1]])
    # no principal axis: the box turned by 90 degrees in the image is not the same silhouette
    assert not np.allclose(UprightFrame.of_mask(mask.T, 0.0).half, f.half)


@pytest.mark.parametrize("elevation", [0.0, 40.0, 80.0])
def test_views_are_upright_and_look_down_at_their_elevation(elevation: float) -> None:
    up = np.array([0.0, -0.8, -0.6])  # a camera tilted down at a table
    views = view_bases(up, [elevation], 6)
    assert views[0][0] == "camera" and len(views) == 7
    for _, basis in views[1:]:
        np.testing.assert_allclose(basis @ basis.T, np.eye(2), atol=1e-9)
        forward = np.cross(basis[0], basis[1])
        assert forward @ up == pytest.approx(-np.sin(np.radians(elevation)), abs=1e-9)
        # the image's down is the table's down, as far as the elevation lets it be
        assert basis[1] @ up == pytest.approx(-np.cos(np.radians(elevation)), abs=1e-9)


def test_a_targets_own_silhouette_picks_a_view_like_its_camera() -> None:
    target = load_frame(MUG)
    mask = _object_mask(target)
    view = best_view(mask, target, mask, PHOTO_CONFIG)
    assert view.iou > 0.8
    # the chosen view's points fill the photo's box: normalised object pixels span about [-1, 1]
    v, u = np.nonzero(mask)
    xy = view.normalise(np.column_stack([u, v])[::7].astype(float))
    assert np.all(np.abs(np.quantile(xy, [0.02, 0.98], axis=0)) < 1.3)


def test_a_round_photo_of_a_mug_seen_from_the_side_takes_a_view_from_above() -> None:
    target = load_frame(MUG)
    mask = _object_mask(target)
    disk = np.zeros((200, 200), dtype=np.uint8)
    cv2.circle(disk, (100, 100), 70, 1, -1)
    side = np.zeros((200, 200), dtype=np.uint8)
    cv2.rectangle(side, (60, 20), (140, 180), 1, -1)  # a tall can from the side
    top = best_view(disk > 0, target, mask, PHOTO_CONFIG)
    low = best_view(side > 0, target, mask, PHOTO_CONFIG)

    def elevation(basis: np.ndarray) -> float:  # degrees above the table the view looks down from
        return float(np.degrees(np.arcsin(-np.cross(basis[0], basis[1]) @ _up(target))))

    assert top.name != "camera" and elevation(top.basis) >= 55
    assert elevation(low.basis) < elevation(top.basis)


def _photo_of(frame: Frame, mask: np.ndarray) -> Frame:
    return Frame(frame.color.copy(), Camera.nominal(frame.width, frame.height), None, name="photo", focus=mask)


def test_only_a_compact_photo_takes_the_view_search(monkeypatch: pytest.MonkeyPatch) -> None:
    target = load_frame(MUG)
    mask = _object_mask(target)
    compact = _photo_of(target, mask)
    bar = np.zeros_like(mask)
    bar[200:220, 100:400] = True  # elongated: log ratio far above view_max_elongation
    elongated = _photo_of(target, bar)
    on = {k: photo_pair(p, target, DEFAULT_CONFIG)[1].grid for k, p in (("c", compact), ("e", elongated))}
    monkeypatch.setitem(photo_mod.PHOTO_CONFIG, "view_search", False)
    off = {k: photo_pair(p, target, DEFAULT_CONFIG)[1].grid for k, p in (("c", compact), ("e", elongated))}
    assert not np.allclose(on["c"], off["c"])  # the compact photo's target is described in a virtual view
    np.testing.assert_array_equal(on["e"], off["e"])  # the elongated one keeps its image-plane frame


def test_a_target_without_depth_under_the_mask_still_gets_a_view() -> None:
    target = load_frame(MUG)
    mask = _object_mask(target)
    holed = dataclasses.replace(target, depth=np.where(mask, 0, target.depth).astype(target.depth.dtype))
    ring = cv2.dilate(mask.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    view = best_view(mask, holed, ring, PHOTO_CONFIG)  # only the ring around the object has depth
    assert np.isfinite(view.normalise(np.array([[float(target.width // 2), float(target.height // 2)]]))).all()
