"""Scenes tab: which reference and target the tab shows, frame uploads, and the scene layout.

The panel owns the ``/reference`` and ``/target`` clouds, images and labels (laid out by
:mod:`app.web.scene_views`), and ``/context``: the task's other objects. Choosing a frame loads it,
restores this session's keypoints on a new reference, redraws, and emits
:class:`~app.web.panels.events.ReferenceChanged` or :class:`~app.web.panels.events.TargetChanged`.

Key concepts:

- dropdown values are catalog labels; only labels the server offered map to a frame (never a path);
- an upload collects a frame file by file (or as a zip) before it becomes a catalog entry;
- the first frames come from the command line, the restored session, the task, or the spatula sample.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import viser

from app.web import scene_views
from app.web.panels.context import Panel, PanelContext
from app.web.panels.events import KeypointsChanged, ReferenceChanged, TargetChanged
from app.web.panels.widgets import draw_image, remove_node, safe_name
from app.web.uploads import PendingFrame, store_frame
from gta_core.errors import GTAError

log = logging.getLogger("gta.app")


class ScenesPanel(Panel):
    """Reference and target choice, uploads, and the layout of both frames in the scene."""

    tab = ("Scenes", viser.Icon.PHOTO)

    def __init__(self, ctx: PanelContext) -> None:
        super().__init__(ctx)
        self.pending = PendingFrame()
        #: Called with viser's click event on the reference image (set by the session: annotation).
        self.reference_image_click: Callable[[Any], None] | None = None
        gui, cat = ctx.client.gui, ctx.app.catalog
        ref_opts = [cat.label(k) for k in cat.choices("reference")] or ["(none)"]
        tgt_opts = [cat.label(k) for k in cat.choices("target")] or ["(none)"]
        self.ref_dd = gui.add_dropdown("Reference", ref_opts, initial_value=ref_opts[0])
        self.tgt_dd = gui.add_dropdown("Target", tgt_opts, initial_value=tgt_opts[0])
        self.ref_dd.on_update(self.on("Loading reference", self._pick_reference))
        self.tgt_dd.on_update(self.on("Loading target", self._pick_target))
        self.upload_role = gui.add_dropdown("Upload as", ("target", "reference"), initial_value="target")
        self.upload_btn = gui.add_upload_button(
            "Upload frame file or .zip",
            icon=viser.Icon.UPLOAD,
            hint="color.png, depth.png/.npy, camera.json or a zip; as reference, one photo (.jpg/.png/.webp)",
        )
        self.upload_btn.on_upload(self.on("Upload", self._on_upload))
        self.upload_md = gui.add_markdown("")

    def add_groups(self) -> None:
        """Create the scene groups this panel draws into (so the preview can hide them)."""
        for name in ("/target", "/reference", "/context"):
            self.ctx.groups.add(name)

    # ------------------------------------------------------------------ first frames

    def _task_default_keys(self) -> tuple[str | None, str | None]:
        """Catalog keys of the task's tool object's reference and target (e.g. the spatula)."""
        objs = getattr(self.ctx.app.task, "objects", None) or {}
        specs = sorted(objs.values(), key=lambda o: getattr(o, "role", "") != "tool")
        for spec in specs:
            ref = self.ctx.app.catalog.key_for_path(spec.reference_frame)
            tgt = self.ctx.app.catalog.key_for_path(spec.target) if spec.target is not None else None
            if ref or tgt:
                return ref, tgt
        return None, None

    def first_frames(self, restored: bool) -> tuple[str | None, str | None]:
        """Catalog keys to open with: the command line's, the restored session's, the task's, a spatula."""
        ctx = self.ctx
        cat = ctx.app.catalog
        ref_key = "cli:reference" if "cli:reference" in cat.entries else None
        tgt_key = "cli:target" if "cli:target" in cat.entries else None
        if restored:
            ref_key = ctx.state.reference if ctx.state.reference in cat.entries else ref_key
            tgt_key = ctx.state.target if ctx.state.target in cat.entries else tgt_key
        task_ref, task_tgt = self._task_default_keys()
        ref_key = ref_key or task_ref
        tgt_key = tgt_key or task_tgt
        refs, tgts = cat.choices("reference"), cat.choices("target")
        if ref_key is None:
            pref = [k for k in refs if "spatula/reference" in k]
            ref_key = (pref or refs or [None])[0]
        if tgt_key is None:
            pref = [k for k in tgts if "spatula/target" in k]
            tgt_key = (pref or tgts or [None])[0]
        return ref_key, tgt_key

    def open_first(self, restored: bool) -> None:
        """The first view: show the first frames, point the camera at them, reselect a restored keypoint."""
        ctx = self.ctx
        ref_key, tgt_key = self.first_frames(restored)
        if ref_key is None or tgt_key is None:
            ctx.notify("No frames", "No sample data or frame directories: upload a frame (Scenes tab).", "yellow")
            return
        cat = ctx.app.catalog
        self.ref_dd.value = cat.label(ref_key)
        self.tgt_dd.value = cat.label(tgt_key)
        selected = ctx.state.selected if restored else None
        ctx.guarded("Loading reference", self.set_reference, ref_key)
        ctx.guarded("Loading target", self.set_target, tgt_key)
        self.default_camera()
        if selected in ctx.state.annotation.keypoints:
            ctx.state.selected = selected
            ctx.events.emit(KeypointsChanged())
        if restored:
            ctx.notify("Session restored", "your frames, settings and keypoints are back", "green", 4)

    def default_camera(self) -> None:
        frames = self.ctx.frames
        pts = []
        if frames.tgt and frames.tgt.cloud is not None:
            pts.append(frames.tgt.cloud.points)
        if frames.ref and frames.ref.cloud is not None:
            pts.append(frames.ref.cloud.points + frames.ref_offset)
        if not pts:
            return
        allp = np.concatenate(pts)
        lo, hi = scene_views.bounds(allp, np.zeros(3))
        c = (lo + hi) / 2
        span = 0.75 * (float(np.max(hi - lo)) + 0.25)
        camera = self.ctx.client.camera
        # Position first: viser's position setter also translates look_at.
        camera.up_direction = (0.0, 0.0, 1.0)
        camera.position = (float(c[0]) + 0.8 * span, float(c[1]) + 0.3 * span, 0.85 * span)
        camera.look_at = (float(c[0]) + 0.1 * span, float(c[1]) + 0.3 * span, 0.0)

    # ------------------------------------------------------------------ choosing frames

    def _pick_reference(self) -> None:
        key = self.ctx.app.catalog.key_for_label(str(self.ref_dd.value))
        if key and key != self.ctx.state.reference:
            self.set_reference(key)

    def _pick_target(self) -> None:
        key = self.ctx.app.catalog.key_for_label(str(self.tgt_dd.value))
        if key and key != self.ctx.state.target:
            self.set_target(key)

    def set_reference(self, key: str) -> None:
        """Load reference ``key`` with this session's own keypoints on it, lay it out, tell the panels."""
        ctx = self.ctx
        with ctx.lock:
            if ctx.frames.ref is not None:  # keep the work on the reference we leave (not on a restored, unloaded one)
                ctx.autosave()
            ctx.frames.ref = ctx.app.catalog.get(key)
            restored = ctx.app.store.open_reference(ctx.state, key)
            self.layout()
            ctx.events.emit(ReferenceChanged(key))
            try:
                ctx.app.store.save_session(ctx.state)
            except (GTAError, OSError) as e:
                log.warning("session save failed: %s", e)
            if restored:
                ctx.notify("Restored", f"{len(restored)} autosaved keypoints restored", "green", 4)

    def set_target(self, key: str) -> None:
        """Load target ``key``, lay it out with the task's other objects, tell the panels."""
        ctx = self.ctx
        with ctx.lock:
            ctx.frames.tgt = ctx.app.catalog.get(key)
            ctx.state.target = key
            self.layout()
            ctx.guarded("Task objects", self._draw_context)
            ctx.autosave()
            ctx.events.emit(TargetChanged(key))

    # ------------------------------------------------------------------ drawing

    def layout(self) -> None:
        """(Re)draw both clouds and both images, side by side."""
        ctx, frames = self.ctx, self.ctx.frames
        sc = ctx.client.scene
        ref, tgt = frames.ref, frames.tgt
        ref_pts = ref.cloud.points if ref and ref.cloud is not None else None
        tgt_pts = tgt.cloud.points if tgt and tgt.cloud is not None else None
        frames.ref_offset = scene_views.reference_offset(ref_pts, tgt_pts)
        if tgt is not None:
            f = tgt.frame
            lo, hi = scene_views.bounds(tgt_pts, np.array([0.4, -0.05, 0.0]))
            if tgt.cloud is not None:
                sc.add_point_cloud(
                    "/target/cloud", tgt.cloud.points, tgt.cloud.colors, point_size=0.003, point_shape="rounded"
                )
            frames.tgt_plane = scene_views.image_plane(f.width, f.height, lo, hi)
            draw_image(sc, "/target/image", f.color, frames.tgt_plane)
            sc.add_label("/target/label", "target: " + tgt.entry.label, position=hi + [0, 0, 0.03])
        if ref is not None:
            f = ref.frame
            pts = ref_pts + frames.ref_offset if ref_pts is not None else None
            lo, hi = scene_views.bounds(pts, np.array([0.4, 0.3, 0.0]))
            if pts is not None and ref.cloud is not None:
                sc.add_point_cloud("/reference/cloud", pts, ref.cloud.colors, point_size=0.003, point_shape="rounded")
            else:
                remove_node(sc, "/reference/cloud")
            frames.ref_plane = scene_views.image_plane(f.width, f.height, lo, hi)
            h = draw_image(sc, "/reference/image", f.color, frames.ref_plane)
            if self.reference_image_click is not None:
                h.on_click(self.reference_image_click)
            sc.add_label("/reference/label", "reference: " + ref.entry.label, position=hi + [0, 0, 0.03])
        ctx.groups.set_visible(True)
        ctx.update_probe()

    def _draw_context(self) -> None:
        """The task's other objects (e.g. the pan next to the spatula), as clouds of their target frames."""
        ctx = self.ctx
        sc = ctx.client.scene
        remove_node(sc, "/context")
        ctx.groups.add("/context")
        objs = getattr(ctx.app.task, "objects", None) or {}
        shown = ctx.frames.tgt.entry.path.resolve() if ctx.frames.tgt else None
        for name, spec in objs.items():
            if spec.target is None or Path(spec.target).resolve() == shown:
                continue
            key = ctx.app.catalog.key_for_path(spec.target)
            if key is None:
                continue
            lf = ctx.app.catalog.get(key)
            if lf.cloud is None:
                continue
            keep = lf.cloud.points[:, 2] > 0.003  # the object, not the table around it
            if not keep.any():
                continue
            pts = lf.cloud.points[keep]
            safe = safe_name(name)
            sc.add_point_cloud(f"/context/{safe}", pts, lf.cloud.colors[keep], point_size=0.003, point_shape="rounded")
            top = pts[np.argmax(pts[:, 2])]
            sc.add_label(f"/context/{safe}_label", f"{name} (task object)", position=tuple(top + [0, 0, 0.04]))

    # ------------------------------------------------------------------ uploads

    def _on_upload(self) -> None:
        ctx = self.ctx
        f = self.upload_btn.value
        held = self.pending.add(f.name, f.content)
        if not self.pending.complete_for(str(self.upload_role.value)):
            self.upload_md.content = f"Have {', '.join(held)}; still need {', '.join(self.pending.missing())}."
            return
        files, self.pending = self.pending.files, PendingFrame()
        path, frame = store_frame(files, ctx.app.workspace, label=Path(f.name.replace("\\", "/")).stem)
        entry = ctx.app.catalog.add_upload(path, frame)
        for dd in (self.ref_dd, self.tgt_dd):
            dd.options = tuple(dict.fromkeys([*dd.options, entry.label]))
        self.upload_md.content = f"Uploaded **{entry.label}** ({frame.width}x{frame.height}, depth: {frame.has_depth})."
        ctx.notify("Upload", f"{entry.label} is ready", "green", 4)
        if self.upload_role.value == "reference":
            self.ref_dd.value = entry.label
            self.set_reference(entry.key)
        else:
            if not frame.has_depth:
                raise GTAError(f"{entry.label}: a target needs depth (upload depth.png or depth.npy with it)")
            self.tgt_dd.value = entry.label
            self.set_target(entry.key)

    # ------------------------------------------------------------------ test probe

    def probe(self) -> dict[str, Any]:
        ctx = self.ctx
        info: dict[str, Any] = {"target": ctx.state.target}
        ref = ctx.frames.ref
        if ref and ref.cloud is not None:
            pts = ref.cloud.points + ctx.frames.ref_offset
            obj = pts[ref.cloud.points[:, 2] > 0.008]  # a point on the object, not the table
            c = np.median(obj if len(obj) > 20 else pts, axis=0)
            j = int(np.argmin(np.linalg.norm(pts - c, axis=1)))
            info["ref_point"] = pts[j].tolist()
            info["ref_screen"] = self._screen(pts[j])
        return info

    def _screen(self, p: np.ndarray) -> list[float] | None:
        """Where world point p (3,) is on this tab's screen; None before the browser reported its camera."""
        try:
            return scene_views.project_to_screen(self.ctx.client.camera, p)
        except (AssertionError, AttributeError, ValueError):
            return None
