"""geometry segmentation of a focused object: the depth halo around its foot is cut by colour (GrabCut)."""

from __future__ import annotations

import numpy as np

from gta_core.features.geometry import DEFAULT_CONFIG
from gta_core.features.geometry_segment import segment_depth
from gta_core.scene import Frame
from tests.conftest import top_camera

TABLE = (196, 170, 140)
OBJECT = (40, 150, 70)


def _halo_scene(focus: bool = True) -> Frame:
    """A green block (80x80 px, 8 cm tall) with a low green handle (40x12 px, 2.5 cm) on a beige table, and the
    smoothed depth of a real sensor: a 16 px band of table around both, table-coloured, raised 2 cm at the
    outline down to 4 mm at its outer edge (all above the backbone's 3 mm ``min_height``)."""
    h, w, H = 480, 640, 0.45
    rng = np.random.default_rng(0)
    color = np.clip(np.array(TABLE) + rng.normal(0, 4, (h, w, 3)), 0, 255).astype(np.uint8)
    height = np.zeros((h, w))
    obj = np.zeros((h, w), dtype=bool)
    obj[200:280, 280:360] = True
    handle = np.zeros((h, w), dtype=bool)
    handle[234:246, 360:400] = True
    from scipy.ndimage import distance_transform_edt

    dist = distance_transform_edt(~(obj | handle))
    band = (dist > 0) & (dist <= 16)
    height[band] = 0.02 - (dist[band] - 1) * (0.016 / 15)
    height[obj] = 0.08
    height[handle] = 0.025
    color[obj | handle] = np.clip(np.array(OBJECT) + rng.normal(0, 4, (int((obj | handle).sum()), 3)), 0, 255)
    depth = (H - height).astype(np.float32)
    region = np.zeros((h, w), dtype=bool)
    region[170:310, 250:430] = True  # the parser's object with its focus margin
    return Frame(color, top_camera(H), depth, name="halo", focus=region if focus else None)


def test_the_halo_of_a_focused_object_is_cut_and_its_low_handle_kept():
    seg = segment_depth(_halo_scene(), dict(DEFAULT_CONFIG))
    assert seg.mask[200:280, 280:360].all(), "the block is kept whole, up to its outline"
    assert seg.mask[234:246, 360:400].mean() > 0.95, "a low part of the object's colour is the object's"
    ring = np.zeros_like(seg.mask)
    ring[194:286, 274:366] = True
    ring[200:280, 280:360] = False
    ring[228:252, 360:406] = False  # the handle and its own band
    assert seg.mask[ring].mean() < 0.05, "the raised table around the block is not object"


def test_without_the_cut_or_the_focus_the_halo_stays():
    cfg = dict(DEFAULT_CONFIG)
    ring = (slice(190, 196), slice(300, 340))  # 4-10 px above the block: table raised 12-17 mm
    assert segment_depth(_halo_scene(), {**cfg, "halo_iterations": 0}).mask[ring].all()
    assert segment_depth(_halo_scene(focus=False), cfg).mask[ring].all()
    assert not segment_depth(_halo_scene(), cfg).mask[ring].any()


def test_a_large_box_is_cut_at_a_smaller_scale_with_the_same_outcome():
    """Past ``halo_max_pixels`` the cut runs on a scaled-down box; the block and its halo come out as at full size."""
    cfg = {**DEFAULT_CONFIG, "halo_max_pixels": 4000}  # the box is about 150 x 180 px: cut at about 1/2.6 scale
    seg = segment_depth(_halo_scene(), cfg)
    assert seg.mask[200:280, 280:360].all()
    assert not seg.mask[190:196, 300:340].any()
