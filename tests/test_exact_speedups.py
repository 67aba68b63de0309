"""The faster paths of parsing and features give what their direct computations give.

Each test runs the fast path against a direct, slower computation of the same quantity (written here, or the
module's own whole-frame path), on synthetic data and, where ../shared/realdata is beside the checkout, on real
frames.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gta_core.features.canonical import _circle, _circles, _ransac_circle
from gta_core.support_plane import refine_plane


def _refine_direct(points: np.ndarray, n: np.ndarray, d: float, dist: float, rounds: int = 12):
    """refine_plane as first written: every round refits on its inliers from scratch."""
    for band in (3.0 * dist, 2.0 * dist, dist):
        last = None
        for _ in range(rounds):
            sel = np.abs(points @ n + d) < band
            if sel.sum() < 3 or (last is not None and np.array_equal(sel, last)):
                break
            last = sel
            on = points[sel]
            c = on.mean(axis=0)
            q = on - c
            m = np.linalg.eigh(q.T @ q)[1][:, 0]
            m = m if float(m @ n) > 0 else -m
            n, d = m, -float(m @ c)
    return n, d


def test_refine_plane_running_sums_equal_refits_from_scratch() -> None:
    """A noisy table 0.8 m away with a box on it and outliers: the refit that updates its sums by the points
    crossing the band ends on the direct refit's plane (normal and offset to 1e-9)."""
    rng = np.random.default_rng(5)
    for trial in range(6):
        xy = rng.uniform(-0.4, 0.4, (20000, 2))
        z = 0.8 + 0.002 * rng.standard_normal(20000) + 0.02 * xy[:, 0] * trial
        box = (np.abs(xy[:, 0] - 0.1) < 0.05) & (np.abs(xy[:, 1]) < 0.05)
        z[box] -= 0.08
        z[:300] += rng.uniform(-0.2, 0.2, 300)
        pts = np.column_stack([xy, z])
        n0 = np.array([0.03 * trial, 0.02, -1.0])
        n0 /= np.linalg.norm(n0)
        d0 = 0.79
        a = refine_plane(pts, n0, d0, 0.004)
        b = _refine_direct(pts, n0, d0, 0.004)
        assert np.allclose(a[0], b[0], atol=1e-9) and abs(a[1] - b[1]) < 1e-9, (trial, a, b)


def test_batched_circles_equal_the_least_squares_circle() -> None:
    """Each triple's circle from the batched solve is _circle's, degenerate triples (repeated, collinear)
    included; and the RANSAC circle of a mug-like outline (a circle with a handle) finds the body."""
    rng = np.random.default_rng(2)
    tri = rng.uniform(-0.05, 0.05, (300, 3, 2))
    tri[:20, 1] = tri[:20, 0]  # a repeated point
    tri[20:40, 2] = 2 * tri[20:40, 1] - tri[20:40, 0]  # collinear
    centres, radii = _circles(tri)
    for t, c, r in zip(tri, centres, radii, strict=True):
        c0, r0 = _circle(t)
        assert np.allclose(c, c0, atol=1e-9) and abs(r - r0) < 1e-9
    ang = rng.uniform(0, 2 * np.pi, 300)
    body = np.column_stack([np.cos(ang), np.sin(ang)]) * 0.04 + [0.2, 0.1]
    handle = rng.uniform([0.245, 0.09], [0.265, 0.11], (60, 2))
    fit = _ransac_circle(np.concatenate([body, handle]), 0.08, 0.002)
    assert fit is not None
    assert np.allclose(fit[0], [0.2, 0.1], atol=1e-3) and abs(fit[1] - 0.04) < 1e-3


def _segments_equal(frame) -> None:
    from gta_core.features.geometry import DEFAULT_CONFIG
    from gta_core.features.geometry_segment import segment_depth

    cfg = dict(DEFAULT_CONFIG)
    a, b = segment_depth(frame, cfg), segment_depth(frame, cfg, whole_frame=True)
    for name in ("mask", "holes", "points", "height"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape and np.array_equal(x, y, equal_nan=x.dtype != bool), name
    assert (a.opening is None) == (b.opening is None)
    assert a.opening is None or np.array_equal(a.opening, b.opening)
    assert a.opening_height == b.opening_height and a.plane_source == b.plane_source


def test_a_focused_frame_segments_in_its_box_as_on_the_whole_frame() -> None:
    """Two boxes on a table: each focused frame's segment, computed in its focus's box, is the whole frame's."""
    from test_objects import BLUE, RED, _scene

    from gta_core.correspondence.objects import focused
    from gta_core.parsing import parse_scene

    f = _scene([(60, 150, 200, 260, 0.12, RED), (380, 100, 470, 300, 0.05, BLUE)], "two boxes")
    p = parse_scene(f)
    assert len(p.objects) >= 2
    for o in p.objects:
        _segments_equal(focused(f, p, o.index))


@pytest.mark.parametrize("name", ["uoc_0", "ycbv_1", "tum_desk"])
def test_real_frames_segment_in_the_focus_box_as_on_the_whole_frame(realdata: Path, name: str) -> None:
    """Every parsed object of three development frames (clutter, a far office desk) segments alike both ways."""
    from gta_core.correspondence.objects import focused
    from gta_core.parsing import parse_scene
    from gta_core.scene import load_frame

    f = load_frame(realdata / name)
    p = parse_scene(f)
    assert p.objects
    for o in p.objects[:6]:
        _segments_equal(focused(f, p, o.index))


def test_the_box_keeps_the_frame_centre_for_the_choice_among_candidates() -> None:
    """A focus holding two equal boxes right of the image centre: the segment is the box nearer the frame's
    centre, as on the whole frame, though the other lies nearer the centre of the focus's box."""
    from test_objects import RED, _scene

    from gta_core.correspondence.objects import focused
    from gta_core.parsing import parse_scene

    f = _scene([(400, 200, 460, 260, 0.08, RED), (530, 200, 590, 260, 0.08, RED)], "two alike boxes")
    p = parse_scene(f)
    a, b = p.object_at([430, 230]), p.object_at([560, 230])
    assert a is not None and b is not None and a != b
    g = focused(f, p, a, also=(b,))
    _segments_equal(g)
    from gta_core.features.geometry import DEFAULT_CONFIG
    from gta_core.features.geometry_segment import segment_depth

    seg = segment_depth(g, dict(DEFAULT_CONFIG))
    assert seg.mask[230, 430] and not seg.mask[230, 560]
