"""The target object: which object of a cluttered target frame the task means, chosen by a click.

A click on the target (its cloud or its image) gives a target pixel; :func:`object_at` finds the object
under it in the frame's scene parse (:func:`gta_core.parsing.parse_scene`, memoised on the frame). The
selected object's mask limits the heatmap (:func:`restrict_heatmap`) and grounding
(:func:`object_frame`), and its outline is drawn in the scene (:func:`outline_segments`). The heatmap's
features describe the objects that gta ground's object step focuses (:func:`app.web.heatmap_view.heatmap_frames`).

The parse falls back to the connected parts of the above-table pixels (world z > 4 mm) when the
library's parser is not available, so the app keeps working on synthetic frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from gta_core.errors import FrameError, GTAError
from gta_core.scene import Frame

#: Heatmap value outside the selected object (the matcher's masked value).
MASKED = -1.0
#: Smallest object of the fallback parse, pixels.
MIN_PIXELS = 150


@dataclass(frozen=True)
class TargetObject:
    """One selected object of the target frame.

    Attributes:
        index: the object's index in the scene parse.
        mask: (H, W) bool, the object's pixels.
        pixel: (2,) [u, v], where the user clicked.
        count: how many objects the parse found in the frame.
    """

    index: int
    mask: np.ndarray
    pixel: np.ndarray
    count: int


def _fallback_labels(frame: Frame) -> np.ndarray:
    """(H, W) int32 labels of the connected above-table parts (-1 elsewhere)."""
    pts = frame.points_map()
    above = frame.valid & np.isfinite(pts).all(axis=-1) & (pts[..., 2] > 0.004)
    solid = cv2.morphologyEx(above.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    # Parts a few pixels apart (a mug's rim and its inside) are one object: label the grown mask.
    n, lab = cv2.connectedComponents(cv2.dilate(solid, np.ones((7, 7), np.uint8)), connectivity=8)
    labels = np.full(lab.shape, -1, np.int32)
    k = 0
    for i in range(1, n):
        m = (lab == i) & (solid > 0)
        if m.sum() >= MIN_PIXELS:
            labels[m] = k
            k += 1
    return labels


def scene_labels(frame: Frame) -> np.ndarray:
    """(H, W) int32 object labels of ``frame`` (-1: no object), from the scene parser when available."""
    if not frame.has_depth:
        raise FrameError(f"{frame.name}: choosing a target object needs depth")
    try:
        from gta_core.parsing import parse_scene
    except ImportError:
        return _fallback_labels(frame)
    return np.asarray(parse_scene(frame).labels, dtype=np.int32)


def object_at(frame: Frame, uv: np.ndarray, radius: int = 4) -> TargetObject | None:
    """The object under target pixel ``uv`` (2,) (or within ``radius`` px of it), else None."""
    labels = scene_labels(frame)
    h, w = labels.shape
    u, v = int(round(float(uv[0]))), int(round(float(uv[1])))
    if not (0 <= u < w and 0 <= v < h):
        return None
    win = labels[max(0, v - radius) : v + radius + 1, max(0, u - radius) : u + radius + 1]
    k = int(labels[v, u])
    if k < 0:
        hits = win[win >= 0]
        if hits.size == 0:
            return None
        k = int(np.bincount(hits).argmax())
    count = int(labels.max()) + 1 if labels.size else 0
    return TargetObject(k, labels == k, np.asarray(uv, dtype=np.float64).reshape(2), count)


def restrict_heatmap(heat: np.ndarray, obj: TargetObject | None) -> np.ndarray:
    """The heatmap (H, W) with every pixel outside the selected object at :data:`MASKED` (a copy).

    The one place the app limits matching to the target object; it becomes ``match(..., region=mask)``
    once the matcher takes a region.
    """
    if obj is None:
        return heat
    if obj.mask.shape != heat.shape:
        raise GTAError(f"target object mask {obj.mask.shape} does not match the heatmap {heat.shape}")
    out = np.array(heat, copy=True)
    out[~obj.mask] = MASKED
    return out


def peak_pixel(heat: np.ndarray) -> np.ndarray:
    """(2,) [u, v] of the heatmap's maximum."""
    v, u = np.unravel_index(int(np.nanargmax(heat)), heat.shape)
    return np.array([float(u), float(v)])


def object_frame(frame: Frame, obj: TargetObject | None, grow_px: int = 6) -> Frame:
    """``frame`` with depth kept only on the selected object (grown by ``grow_px``): grounding sees that object."""
    if obj is None or frame.depth is None:
        return frame
    keep = cv2.dilate(obj.mask.astype(np.uint8), np.ones((2 * grow_px + 1,) * 2, np.uint8)).astype(bool)
    depth = np.where(keep, frame.depth, 0.0).astype(np.float32)
    return Frame(frame.color, frame.camera, depth, frame.name, frame.path)


def outline_segments(frame: Frame, obj: TargetObject, lift_m: float = 0.004, max_segments: int = 400) -> np.ndarray:
    """(N, 2, 3) world segments along the object's outline, lifted ``lift_m`` above its surface."""
    cont, _ = cv2.findContours(obj.mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not cont:
        return np.zeros((0, 2, 3), np.float32)
    c = max(cont, key=len).reshape(-1, 2)
    step = max(1, len(c) // max_segments)
    c = c[::step]
    pts_map = frame.points_map()
    # Outline pixels on the object's edge can miss depth: take the nearest object pixel with a point.
    valid = obj.mask & frame.valid & np.isfinite(pts_map).all(axis=-1)
    vv, uu = np.nonzero(valid)
    if len(vv) == 0:
        return np.zeros((0, 2, 3), np.float32)
    from scipy.spatial import cKDTree

    _, idx = cKDTree(np.stack([uu, vv], axis=1)).query(c)
    p = pts_map[vv[idx], uu[idx]] + np.array([0.0, 0.0, lift_m])
    return np.stack([p, np.roll(p, -1, axis=0)], axis=1).astype(np.float32)


def outline_pixels(obj: TargetObject) -> np.ndarray:
    """(H, W) bool: the object's boundary pixels (2 px wide), for painting on the target image."""
    m = obj.mask.astype(np.uint8)
    return (cv2.dilate(m, np.ones((5, 5), np.uint8)) > 0) & ~(cv2.erode(m, np.ones((3, 3), np.uint8)) > 0)
