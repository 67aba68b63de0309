"""A posed RGB-only reference whose object has the table's colour: the object is the one under the clicks."""

from __future__ import annotations

import numpy as np

from gta_core.correspondence import transfer
from gta_core.features.geometry import DEFAULT_CONFIG, GeometryBackbone
from gta_core.features.geometry_segment import segment_color
from gta_core.features.photo import photo_focus
from gta_core.scene import Frame
from tests.conftest import top_camera

H = 0.45
CENTRE = np.array([300.0, 250.0])


def _pan(depth: bool) -> Frame:
    """A grey pan (the pale table's chroma, a lightness between the table's and a shadow's) with a dark front
    rim and a green handle: by colour alone only the front rim and the handle stand out."""
    h, w = 480, 640
    color = np.full((h, w, 3), (208, 214, 218), np.uint8)
    z = np.full((h, w), H, np.float32)
    yy, xx = np.mgrid[:h, :w]
    rr = np.hypot(xx - CENTRE[0], yy - CENTRE[1])
    body = rr <= 70
    color[body] = (176, 180, 183)
    color[(rr > 67) & body & (yy > 275)] = (40, 40, 42)  # the rim's dark edge, in front only
    z[body] = H - 0.03
    handle = (yy >= 243) & (yy <= 257) & (xx > 300 + 69) & (xx < 300 + 200)
    color[handle] = (70, 170, 90)
    z[handle] = H - 0.02
    return Frame(color, top_camera(), z if depth else None, name="pan")


def test_colour_alone_misses_the_pan_body() -> None:
    seg = segment_color(_pan(False), DEFAULT_CONFIG)
    v, u = np.round(CENTRE[::-1]).astype(int)
    assert not seg.region[v, u]  # the setting of the fix: the centre is not described without the clicks


def test_the_clicks_focus_the_reference_on_the_pan() -> None:
    ref = _pan(False)
    clicks = {"center": CENTRE, "handle": np.array([450.0, 250.0])}
    focused = photo_focus(ref, clicks, DEFAULT_CONFIG)
    assert focused.focus is not None
    yy, xx = np.mgrid[:480, :640]
    body = np.hypot(xx - CENTRE[0], yy - CENTRE[1]) <= 70
    assert (focused.focus & body).sum() >= 0.9 * body.sum()
    seg = segment_color(focused, DEFAULT_CONFIG)
    assert seg.region[250, 300] and seg.region[250, 450]


def test_a_reference_whose_colour_holds_every_click_is_left_alone() -> None:
    ref = _pan(False)
    assert photo_focus(ref, {"handle": np.array([450.0, 250.0])}, DEFAULT_CONFIG).focus is None


def test_the_pan_centre_transfers_from_an_rgb_only_reference() -> None:
    ref, tgt = _pan(False), _pan(True)
    clicks = {"center": CENTRE, "handle": np.array([450.0, 250.0])}
    bb = GeometryBackbone()
    rfm, _ = bb.extract_pair(ref, tgt, keypoints=clicks)
    assert np.linalg.norm(rfm.sample(CENTRE[None])) > 0.5
    bare, _ = bb.extract_pair(ref, tgt)
    assert np.linalg.norm(bare.sample(CENTRE[None])) < 1e-6
    res = transfer([ref], [clicks], tgt, backbone="geometry")
    assert not res.failures  # before the focus: "an all-zero descriptor", the pair refused
    assert np.linalg.norm(res.matches["center"].pixel - CENTRE) < 35.0  # on the pan's inner half


def test_a_frame_without_an_object_by_any_rule_is_left_whole() -> None:
    """A blank RGB-only frame: neither colour nor the clicks find an object; the frame comes back unfocused
    (a backbone that does not segment still gets it), not an error."""
    blank = Frame(np.full((480, 640, 3), 200, np.uint8), top_camera(H), None, name="blank")
    assert photo_focus(blank, {"k": np.array([320.0, 240.0])}, DEFAULT_CONFIG).focus is None


def _plate() -> Frame:
    """A grey plate on the pale table: its far part a lightness between the table's and a shadow's (not
    object by colour), its near part in shade (object by colour), as a plate's lit top and shaded front."""
    color = np.full((480, 640, 3), (208, 214, 218), np.uint8)
    color[170:310, 250:390] = (150, 153, 156)
    color[260:310, 250:390] = (60, 60, 62)
    return Frame(color, top_camera(), None, name="plate")


def test_a_click_beside_the_colour_region_is_not_on_it() -> None:
    """A click on the plate's far part 5 px from its shaded near part: within the descriptors' reach
    (``fill_px``) of the colour region (the shaded part), but not on it. That region is not the object clicked;
    the clicks focus the reference on the whole plate."""
    from gta_core.features.photo import PHOTO_CONFIG
    from gta_core.features.photo_segment import clicks_held

    ref = _plate()
    region = segment_color(ref, DEFAULT_CONFIG).region
    assert region[280, 320] and not region[255, 320]
    clicks = {"hole": np.array([320.0, 255.0]), "corner": np.array([385.0, 305.0])}
    uv = np.array(list(clicks.values()))
    assert clicks_held(region, uv, {**PHOTO_CONFIG, "on_region_px": PHOTO_CONFIG["fill_px"]}) == 2  # the former rule
    assert clicks_held(region, uv, PHOTO_CONFIG) == 1
    focused = photo_focus(ref, clicks, DEFAULT_CONFIG)
    assert focused.focus is not None
    plate = np.zeros((480, 640), dtype=bool)
    plate[170:310, 250:390] = True
    assert (focused.focus & plate).sum() >= 0.9 * plate.sum()
    assert (focused.focus & ~plate).sum() <= 0.05 * plate.sum()
