"""What makes the scene read at a glance: coloured plates under the reference and the target, their
labels beside (not over) the clouds, the legend, and a first camera that frames every cloud.

Key concepts:

- a *plate* is a coloured frame (an outline on the table) around a cloud and its image: blue for the
  reference, orange for the target; the GUI legend says which is which;
- labels stand at the far edge of their plate, on the table, so they never cover the cloud they name;
- :func:`frame_camera` fits the bounds of everything shown into the part of the canvas the control panel
  leaves free, with a margin.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

REFERENCE_RGB = (30, 110, 230)
TARGET_RGB = (235, 130, 20)
#: Margin of a plate around what it frames, metres.
PLATE_MARGIN = 0.02
#: Share of the canvas width the floating control panel covers (right side) at the usual window sizes.
PANEL_SHARE = 0.3


def legend_html() -> str:
    """The reference / target legend, as HTML for a GUI element."""

    def sw(rgb: tuple[int, int, int], text: str) -> str:
        r, g, b = rgb
        return (
            f"<span style='display:inline-block;width:0.9em;height:0.9em;border:3px solid rgb({r},{g},{b});"
            f"border-radius:2px;vertical-align:-0.15em;margin-right:0.3em'></span>{text}"
        )

    return (
        "<div style='font-size:0.85em;padding:2px 0'>"
        + sw(REFERENCE_RGB, "<b>reference</b>: annotate here")
        + "&nbsp;&nbsp;&nbsp;"
        + sw(TARGET_RGB, "<b>target</b>: where the task runs")
        + "</div>"
    )


def plate_bounds(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) (3,) of several (lo, hi) boxes, grown by :data:`PLATE_MARGIN` in x and y."""
    lo = np.min([p[0] for p in parts], axis=0).astype(np.float64)
    hi = np.max([p[1] for p in parts], axis=0).astype(np.float64)
    lo[:2] -= PLATE_MARGIN
    hi[:2] += PLATE_MARGIN
    return lo, hi


def plate_segments(lo: np.ndarray, hi: np.ndarray, z: float = 0.001) -> np.ndarray:
    """(4, 2, 3) segments of the rectangle [lo, hi] in x and y at height z."""
    c = np.array([[lo[0], lo[1], z], [hi[0], lo[1], z], [hi[0], hi[1], z], [lo[0], hi[1], z]])
    return np.stack([c, np.roll(c, -1, axis=0)], axis=1).astype(np.float32)


def draw_plate(scene: Any, name: str, lo: np.ndarray, hi: np.ndarray, rgb: tuple[int, int, int], text: str) -> None:
    """A coloured frame on the table around [lo, hi], and its label at the frame's far edge (smallest x)."""
    scene.add_line_segments(f"{name}/plate", plate_segments(lo, hi), rgb, thickness=0.006)
    scene.add_label(f"{name}/label", text, position=(float(lo[0]) - 0.03, float((lo[1] + hi[1]) / 2), 0.0))


def image_box(plane: Any) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) (3,) of an image plane's footprint."""
    corners = plane.pixel_to_scene(np.array([[0, 0], [plane.width - 1, plane.height - 1]], dtype=np.float64))
    return corners.min(axis=0), corners.max(axis=0)


def frame_camera(
    camera: Any, lo: np.ndarray, hi: np.ndarray, fov: float = 1.3, aspect: float = 1.6, margin: float = 1.15
) -> tuple[np.ndarray, np.ndarray]:
    """Put ``camera`` in front of the box [lo, hi] (from +x, above), the whole box in the free part of the view.

    Args:
        camera: a viser camera handle (position, look_at and up are set).
        lo, hi: (3,) world bounds, metres.
        fov: vertical field of view, radians; aspect: the canvas width / height.
        margin: scale on the fitted distance (1.15: 15 % around).

    Returns:
        (position, look_at), (3,) each.
    """
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    c = (lo + hi) / 2
    ext = hi - lo
    elev = np.deg2rad(50.0)
    view = np.array([np.cos(elev), 0.0, np.sin(elev)])  # from the look-at point toward the camera
    free = 1.0 - PANEL_SHARE
    tan_v = np.tan(fov / 2)
    tan_h = tan_v * aspect * free
    half_w = ext[1] / 2
    half_h = (ext[0] * np.sin(elev) + ext[2] * np.cos(elev)) / 2
    dist = margin * max(half_w / tan_h, half_h / tan_v) + ext[0] * np.cos(elev) / 2
    # Shift the look-at to the right (+y on screen) so the box centres in the canvas left of the panel.
    shift = (PANEL_SHARE / 2) * 2 * dist * tan_v * aspect
    look = c + np.array([0.0, shift, 0.0])
    pos = look + dist * view
    camera.up_direction = (0.0, 0.0, 1.0)
    camera.position = tuple(float(x) for x in pos)  # position first: viser's setter also moves look_at
    camera.look_at = tuple(float(x) for x in look)
    return pos, look


def draw_task_objects(scene: Any, catalog: Any, task: Any, shown: Path | None) -> tuple[np.ndarray, np.ndarray] | None:
    """Draw ``task``'s objects other than the frame on show (``shown``) under ``/context``, named with the task.

    Each object is the above-table part of its target frame's cloud, at its world position (where
    grounding puts it). Returns the (lo, hi) bounds of what was drawn, or None.
    """
    objs = getattr(task, "objects", None) or {}
    tname = getattr(task, "name", "task")
    los, his = [], []
    for name, spec in objs.items():
        if spec.target is None or (shown is not None and Path(spec.target).resolve() == Path(shown).resolve()):
            continue
        key = catalog.key_for_path(spec.target)
        if key is None:
            continue
        lf = catalog.get(key)
        if lf.cloud is None:
            continue
        keep = lf.cloud.points[:, 2] > 0.003  # the object, not the table around it
        if not keep.any():
            continue
        pts = lf.cloud.points[keep]
        safe = re.sub(r"[^A-Za-z0-9_\-]+", "_", str(name))[:80] or "x"
        scene.add_point_cloud(f"/context/{safe}", pts, lf.cloud.colors[keep], point_size=0.003, point_shape="rounded")
        lo, hi = np.percentile(pts, 1, axis=0), np.percentile(pts, 99, axis=0)
        los.append(lo)
        his.append(hi)
        top = pts[np.argmax(pts[:, 2])]
        scene.add_label(
            f"/context/{safe}_label", f"{name} ({tname} task)", position=(float(lo[0]) - 0.03, float(top[1]), 0.0)
        )
    if not los:
        return None
    return np.min(los, axis=0), np.max(his, axis=0)
