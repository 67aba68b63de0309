"""geometry segmentation of thin parts (wires, shafts) in RGB-D and RGB-only frames."""

from __future__ import annotations

import numpy as np

from gta_core.features.geometry import DEFAULT_CONFIG
from gta_core.features.geometry_segment import segment_color, segment_depth
from gta_core.scene import Frame
from tests.conftest import top_camera


def _tool(depth: bool) -> Frame:
    """A 60x16 px handle (2 cm tall) with a 1 px wide wire (3 cm tall) running 120 px on from its end."""
    h, w, H = 480, 640, 0.45
    color = np.full((h, w, 3), 235, np.uint8)
    z = np.full((h, w), H, np.float32)
    color[232:248, 200:260] = (40, 160, 60)
    z[232:248, 200:260] = H - 0.02
    color[240, 260:380] = (120, 120, 125)  # grey steel, little chroma
    z[240, 260:380] = H - 0.03
    return Frame(color, top_camera(H), z if depth else None, name="tool")


def test_depth_wire_is_kept_whole():
    seg = segment_depth(_tool(True), dict(DEFAULT_CONFIG))
    assert seg.mask[240, 375], "the far end of the wire belongs to the object"
    assert seg.mask[240, 210] and not seg.mask[200, 300]


def test_rgb_only_thin_grey_wire_is_found_by_contrast():
    seg = segment_color(_tool(False), dict(DEFAULT_CONFIG))
    assert seg.mask[240, 375] and seg.mask[240, 210]
    assert not seg.mask[200, 300]
    off = segment_color(_tool(False), {**DEFAULT_CONFIG, "thin_window_px": 0})
    assert not off.mask[240, 375]


def test_depth_holes_are_lifted_onto_the_object_for_the_frame():
    """Pixels seen through a cage (a hole of the silhouette) count at the cage's height, not the table's."""
    from gta_core.features.geometry import GeometryBackbone
    from gta_core.features.geometry_segment import relift_holes

    h, w, H = 480, 640, 0.45
    color = np.full((h, w, 3), 235, np.uint8)
    z = np.full((h, w), H, np.float32)
    z[200:280, 250:390] = H - 0.03  # a 3 cm tall frame ...
    z[210:270, 260:380] = H  # ... with the table seen through its middle
    color[200:280, 250:390] = (40, 160, 60)
    frame = Frame(color, top_camera(H), z, name="cage")
    geo = GeometryBackbone().analyze(frame)
    seg = geo.segment
    assert seg.holes.any()
    pts, heights = relift_holes(frame, seg, geo.box)
    n_mask = int(seg.mask.sum())
    assert len(pts) == n_mask + int(seg.holes.sum())
    assert np.allclose(heights[n_mask:], 0.03, atol=2e-3)
    assert np.allclose(pts[n_mask:, 2], 0.03, atol=2e-3)
    assert np.isfinite(pts).all()


def test_a_targets_matches_stay_on_its_own_pixels_not_the_table_seen_through_it():
    """A depth target's pixel_mask is its object's pixels: not the table seen through its middle."""
    from gta_core.features.geometry import GeometryBackbone

    h, w, H = 480, 640, 0.45
    color = np.full((h, w, 3), 235, np.uint8)
    z = np.full((h, w), H, np.float32)
    z[200:280, 250:390] = H - 0.03
    z[210:270, 260:380] = H
    color[200:280, 250:390] = (40, 160, 60)
    cage = Frame(color, top_camera(H), z, name="cage")
    bb = GeometryBackbone()
    fr, ft = bb.extract_pair(cage, cage)
    assert fr.pixel_mask is None  # a reference describes its holes too (a click may land there)
    assert ft.pixel_mask is not None and ft.pixel_mask[205, 300] and not ft.pixel_mask[240, 320]
    assert bb.analyze(cage).segment.holes.any()
    off = GeometryBackbone(match_on_object=False).extract_pair(cage, cage)[1]
    assert off.pixel_mask is None
