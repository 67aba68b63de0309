"""geometry backbone: an opening in a flat top (a plate's hole) is found and its centre is distinctive."""

from __future__ import annotations

import numpy as np

from gta_core.features.geometry import DEFAULT_CONFIG, GeometryBackbone
from gta_core.features.geometry_segment import segment_color, segment_depth
from gta_core.scene import Frame
from tests.conftest import top_camera


def _plate(depth: bool, hole: tuple[int, int] = (300, 250), r_px: int = 8) -> Frame:
    """A 120x120 px plate 1.5 cm thick with a round hole (dark wall, table seen through its middle)."""
    h, w, H = 480, 640, 0.45
    color = np.full((h, w, 3), (225, 215, 190), np.uint8)
    z = np.full((h, w), H, np.float32)
    color[180:300, 260:380] = (60, 150, 70)
    z[180:300, 260:380] = H - 0.015
    yy, xx = np.mgrid[:h, :w]
    rr = np.hypot(xx - hole[0], yy - hole[1])
    color[rr <= r_px] = (25, 60, 30)  # the shaded inner wall
    z[rr <= r_px] = H - 0.007
    color[rr <= r_px / 2] = (225, 215, 190)  # the table through the hole
    z[rr <= r_px / 2] = H
    return Frame(color, top_camera(H), z if depth else None, name="plate")


def _bar(depth: bool) -> Frame:
    """A flat bar with a long slot (elongated: not an opening)."""
    h, w, H = 480, 640, 0.45
    color = np.full((h, w, 3), (225, 215, 190), np.uint8)
    z = np.full((h, w), H, np.float32)
    color[200:280, 220:420] = (60, 150, 70)
    z[200:280, 220:420] = H - 0.01
    color[236:244, 250:390] = (225, 215, 190)
    z[236:244, 250:390] = H
    return Frame(color, top_camera(H), z if depth else None, name="bar")


def test_opening_found_in_depth_and_rgb_frames() -> None:
    for depth in (True, False):
        f = _plate(depth)
        seg = (segment_depth if depth else segment_color)(f, DEFAULT_CONFIG)
        assert seg.opening is not None, depth
        v, u = np.nonzero(seg.opening)
        assert abs(u.mean() - 300) < 1.5 and abs(v.mean() - 250) < 1.5
        assert 150 < seg.opening.sum() < 260  # about pi 8^2 = 201 pixels
        if depth:
            assert abs(seg.opening_height - 0.015) < 0.002


def test_a_small_far_hole_is_an_opening() -> None:
    """A hole of 37 pixels (a plate's hole seen from afar: seed 3's target_v2_c1 shows one that size) is an
    opening at the default ``opening_min_pixels`` = 30; at the former 40 it was not, and the hole matched by
    position alone."""
    for depth in (True, False):
        f = _plate(depth, r_px=3.4)
        seg = (segment_depth if depth else segment_color)(f, DEFAULT_CONFIG)
        assert seg.opening is not None and 30 <= int(seg.opening.sum()) < 40, depth
        v, u = np.nonzero(seg.opening)
        assert abs(u.mean() - 300) < 1.0 and abs(v.mean() - 250) < 1.0
        old = (segment_depth if depth else segment_color)(f, {**DEFAULT_CONFIG, "opening_min_pixels": 40})
        assert old.opening is None


def test_slot_is_not_an_opening() -> None:
    for depth in (True, False):
        f = _bar(depth)
        seg = (segment_depth if depth else segment_color)(f, DEFAULT_CONFIG)
        assert seg.opening is None


def test_hole_centre_matches_hole_centre_across_instances() -> None:
    """Two plates whose holes sit at different places: the reference hole centre's best target cell is the
    target hole's centre, in depth and RGB-only references."""
    bb = GeometryBackbone()
    tgt = _plate(True, hole=(345, 215), r_px=9)
    for depth in (True, False):
        ref = _plate(depth, hole=(300, 250))
        fr, ft = bb.extract_pair(ref, tgt)
        d = fr.sample(np.array([[300.0, 250.0]]))[0]
        g = ft.grid.reshape(ft.grid.shape[0], -1)
        cos = (d @ g) / (np.linalg.norm(d) * np.linalg.norm(g, axis=0) + 1e-9)
        k = int(np.argmax(cos))
        gy, gx = divmod(k, ft.grid.shape[2])
        s = ft.scale[0]
        u, v = gx * s + ft.offset[0], gy * s + ft.offset[1]
        assert np.hypot(u - 345, v - 215) <= 4, (depth, u, v)


def test_an_outline_only_mask_fills_its_hull_and_a_solid_one_stays():
    """RGB-only: edges alone (a grey plate's top taken for shadow) stand for what they enclose."""
    from gta_core.features.geometry_segment import fill_outline

    outline = np.zeros((120, 160), dtype=bool)
    outline[20:100, 30:34] = outline[20:100, 126:130] = outline[96:100, 30:130] = True
    outline[20:23, 30:90] = True  # a gap in the top edge: the outline is not closed
    filled = fill_outline(outline, 0.3)
    assert filled[60, 80] and filled[30, 100]
    assert not filled[10, 80] and not filled[110, 80]
    solid = np.zeros_like(outline)
    solid[30:90, 40:120] = True
    solid[50:70, 60:100] = False  # a solid object with a hole keeps its hole
    assert np.array_equal(fill_outline(solid, 0.3), solid)
    assert np.array_equal(fill_outline(outline, 0.0), outline)
