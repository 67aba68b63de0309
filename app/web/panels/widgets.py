"""Small wrappers around viser that several panels use, written once.

Key concepts:

- :class:`StatusBar`: the lines above the tabs (active backbone, fallback banner, the job's place in the
  queue or busy text, progress);
- :func:`draw_image`: a frame's image lying on its :class:`~app.web.annotate.ImagePlane`, sent as JPEG
  at most 480 px wide;
- :func:`remove_node`: remove a scene node (and its children) that may not exist;
- :func:`safe_name`: a keypoint or object name made safe for a scene-node path or a file name.
"""

from __future__ import annotations

import re
from typing import Any

import numpy as np

from app.web import scene_views
from app.web.annotate import ImagePlane

#: Widest image sent to the browser, pixels; wider ones are sent at 1/step.
MAX_IMAGE_PX = 480


def safe_name(name: str) -> str:
    """``name`` with every run of characters other than letters, digits, ``_`` and ``-`` replaced by ``_``."""
    return re.sub(r"[^A-Za-z0-9_\-]+", "_", str(name))[:80] or "x"


def image_step(width: int) -> int:
    """The subsampling step that brings an image ``width`` pixels wide to at most :data:`MAX_IMAGE_PX`."""
    return int(np.ceil(width / MAX_IMAGE_PX)) if width > MAX_IMAGE_PX else 1


def remove_node(scene: Any, name: str) -> None:
    """Remove scene node ``name`` and its children; nothing happens when there is none."""
    try:
        scene.remove_by_name(name)
    except Exception:  # noqa: BLE001 - viser raises different errors for a missing node across versions
        pass


def draw_image(scene: Any, name: str, img: np.ndarray, plane: ImagePlane) -> Any:
    """Draw ``img`` (H, W, 3) uint8 as node ``name`` on ``plane``; returns the image handle."""
    small = img
    if img.shape[1] > MAX_IMAGE_PX:
        step = image_step(img.shape[1])
        small = img[::step, ::step]
    return scene.add_image(
        name,
        np.ascontiguousarray(small),
        plane.render_width,
        plane.render_height,
        format="jpeg",
        wxyz=scene_views.rot_to_wxyz(plane.R),
        position=tuple(plane.t),
        receive_shadow=False,
        cast_shadow=False,
    )


class StatusBar:
    """The active backbone, the geometry-fallback banner, a busy line and a progress bar (above the tabs)."""

    def __init__(self, gui: Any) -> None:
        self.status_md = gui.add_markdown("")
        self.banner_md = gui.add_markdown("")
        self.progress = gui.add_progress_bar(0.0, visible=False)
        self.busy_md = gui.add_markdown("")

    def show_backbone(self, name: str) -> None:
        """Name the resolved backbone; warn loudly when it is the weights-free geometry fallback."""
        self.status_md.content = f"**Active backbone:** `{name}`"
        if name in ("geometry", "geometry-sift", "sift"):
            self.banner_md.content = (
                "> **Geometry fallback in use**: no foundation-model weights found, so matching uses the "
                f"weights-free `{name}` backbone (see `gta weights status`)."
            )
        else:
            self.banner_md.content = ""

    def queued(self, what: str, place: int) -> None:
        """A job waits in the server's queue: its place in line (0: just asked for), an empty bar."""
        bar = self.progress
        bar.visible = True
        bar.animated = False
        bar.value = 0.0
        where = f"place {place} in the queue" if place > 0 else "queued"
        self.busy_md.content = f"*{what}: waiting, {where}...*"

    def busy(self, what: str) -> None:
        bar = self.progress
        bar.visible = True
        bar.value = 100.0
        bar.animated = True
        self.busy_md.content = f"*{what}...*"

    def idle(self) -> None:
        self.progress.visible = False
        self.busy_md.content = ""
