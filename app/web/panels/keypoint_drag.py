"""Dragging a placed keypoint: its marker follows the pointer over the reference, and so does its heatmap.

viser reports a drag on a scene node as a phase (start, update at about 20 Hz, end) and the pointer's
position on a camera-aligned plane; the ray from the camera through that position meets the reference
image plane (a marker on the image) or its cloud (a marker on the cloud), which gives the keypoint's new
pixel. Each update moves the keypoint and announces :class:`~app.web.panels.events.KeypointsChanged`, so
the heatmap is recomputed at the server's heatmap speed; an update that arrives while the last one is
still drawing is skipped. The whole drag is one undo step.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np

from app.web import scene_views
from app.web.annotate import pick_cloud, pick_image
from app.web.panels.context import PanelContext
from app.web.panels.events import KeypointsChanged
from app.web.panels.widgets import safe_name
from gta_core.errors import GTAError


class KeypointDrag:
    """The drag handlers of the keypoint markers, and the markers' handles (filled by the Annotate panel)."""

    def __init__(self, ctx: PanelContext) -> None:
        self.ctx = ctx
        #: The keypoint being dragged, if any (markers are not redrawn meanwhile).
        self.dragging: str | None = None
        self.drags = 0
        self._lock = threading.Lock()
        #: Marker handles by node name (``img_<name>``, ``pt_<name>``).
        self.markers: dict[str, Any] = {}

    def ray_to_reference(self, o: np.ndarray, d: np.ndarray, on_image: bool) -> np.ndarray | None:
        """The reference pixel (2,) a ray meets: on the image plane (``on_image``) or the cloud."""
        frames = self.ctx.frames
        ref = frames.ref
        if ref is None:
            return None
        if on_image:
            return pick_image(o, d, frames.ref_plane) if frames.ref_plane is not None else None
        if ref.cloud is None:
            return None
        idx = pick_cloud(o, d, ref.cloud.points + frames.ref_offset, tol_abs=0.01, tol_rel=0.03)
        return None if idx is None else ref.cloud.pixels[idx].astype(np.float64)

    def on_drag(self, name: str, on_image: bool, event: Any) -> None:
        """A keypoint marker dragged: move the keypoint under the pointer; the heatmap follows."""
        ctx = self.ctx
        ann = ctx.state.annotation
        if name not in ann.keypoints:
            return
        if event.phase == "start":
            with ctx.lock:
                ann.move(name, ann.keypoints[name])  # one undo step for the whole drag
                ctx.state.selected = name
                self.dragging = name
            return
        if event.phase == "end":
            self.dragging = None
            ctx.autosave()
            ctx.events.emit(KeypointsChanged())
            return
        if not self._lock.acquire(blocking=False):  # still drawing the last position: skip this one
            return
        try:
            o = np.asarray(event.client.camera.position, dtype=np.float64)
            d = np.asarray(event.end_position, dtype=np.float64) - o
            uv = self.ray_to_reference(o, d, on_image)
            if uv is None:
                return
            with ctx.lock:
                ann.keypoints[name] = np.asarray(uv, dtype=np.float64)
                self.move_markers(name, uv)
                self.drags += 1
                ctx.events.emit(KeypointsChanged())
        finally:
            self._lock.release()

    def move_markers(self, name: str, uv: np.ndarray) -> None:
        """Put the dragged keypoint's markers at reference pixel uv without redrawing the others."""
        frames, safe = self.ctx.frames, safe_name(name)
        h_img = self.markers.get(f"img_{safe}")
        if h_img is not None and frames.ref_plane is not None:
            h_img.position = tuple(frames.ref_plane.pixel_to_scene(uv)[0] + [0, 0, 0.002])
        h_pt = self.markers.get(f"pt_{safe}")
        if h_pt is not None and frames.ref is not None:
            try:
                h_pt.position = tuple(frames.ref.frame.lift(uv)[0] + frames.ref_offset)
            except GTAError:
                pass

    def selected_screen(self) -> list[float] | None:
        """Where the selected keypoint's cloud marker is on this tab's screen (None before the camera is known)."""
        ctx = self.ctx
        ref, sel = ctx.frames.ref, ctx.state.selected
        if ref is None or sel not in ctx.state.annotation.keypoints or not ref.frame.has_depth:
            return None
        try:
            p3 = ref.frame.lift(ctx.state.annotation.keypoints[sel])[0] + ctx.frames.ref_offset
            return scene_views.project_to_screen(ctx.client.camera, p3)
        except (GTAError, AssertionError, AttributeError, ValueError):
            return None
