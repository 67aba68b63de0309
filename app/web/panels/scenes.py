"""Scenes tab: which reference and target the tab shows, frame uploads, and the scene layout.

The panel owns the ``/reference`` and ``/target`` clouds, images, coloured plates and labels (laid out by
:mod:`app.web.scene_views` and :mod:`app.web.scene_dress`), ``/target/object`` (the outline of the target
object a click chose) and ``/context``: the chosen task's other objects. One dropdown chooses the task
for the frames (the sample tasks and any ``--task`` file); the user's own frames open with none. Choosing a frame loads it,
restores this session's keypoints on a new reference, redraws, and emits
:class:`~app.web.panels.events.ReferenceChanged` or :class:`~app.web.panels.events.TargetChanged`.

Key concepts:

- dropdown values are catalog labels; only labels the server offered map to a frame (never a path);
- the user's own frames come in through :mod:`app.web.panels.sources` (uploads, bags, a camera capture);
- the first frames come from the command line, the restored session, the task, or the spatula sample;
- a task's objects are drawn only with that task, under its name.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from app.web import scene_dress, scene_views
from app.web.panels.context import Panel, PanelContext
from app.web.panels.events import KeypointsChanged, ReferenceChanged, TargetChanged, TaskChanged
from app.web.panels.sources import FrameSources
from app.web.panels.widgets import draw_image, remove_node
from app.web.tasks_menu import NO_TASK
from gta_core.errors import GTAError

log = logging.getLogger("gta.app")


class ScenesPanel(Panel):
    """Reference and target choice, uploads, and the layout of both frames in the scene."""

    tab = ("Scenes", viser.Icon.PHOTO)

    def __init__(self, ctx: PanelContext) -> None:
        super().__init__(ctx)
        #: Called with viser's click event on the reference image (set by the session: annotation).
        self.reference_image_click: Callable[[Any], None] | None = None
        gui, cat = ctx.client.gui, ctx.app.catalog
        ref_opts = [cat.label(k) for k in cat.choices("reference")] or ["(none)"]
        tgt_opts = [cat.label(k) for k in cat.choices("target")] or ["(none)"]
        self.legend = gui.add_html(scene_dress.legend_html())
        menu = ctx.app.task_menu
        self.task_dd = gui.add_dropdown("Task", tuple(menu.labels()), initial_value=NO_TASK)
        self.task_dd.on_update(self.on("Task", self._pick_task))
        self.ref_dd = gui.add_dropdown("Reference", ref_opts, initial_value=ref_opts[0])
        self.tgt_dd = gui.add_dropdown("Target", tgt_opts, initial_value=tgt_opts[0])
        self.ref_dd.on_update(self.on("Loading reference", self._pick_reference))
        self.tgt_dd.on_update(self.on("Loading target", self._pick_target))
        with gui.add_folder("Your own frames", expand_by_default=True):
            self.sources = FrameSources(ctx, self.use)
        #: (lo, hi) world bounds of what is drawn, by part (``reference``, ``target``, ``context``).
        self.boxes: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def add_groups(self) -> None:
        """Create the scene groups this panel draws into (so the preview can hide them)."""
        for name in ("/target", "/reference", "/context"):
            self.ctx.groups.add(name)

    # ------------------------------------------------------------------ first frames

    def _task_default_keys(self) -> tuple[str | None, str | None]:
        """Catalog keys of the task's tool object's reference and target (e.g. the spatula)."""
        objs = getattr(self.ctx.app.task, "objects", None) or {}
        if not isinstance(objs, dict):
            return None, None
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
        self._choose_first_task(ref_key, tgt_key)
        ctx.guarded("Loading reference", self.set_reference, ref_key)
        ctx.guarded("Loading target", self.set_target, tgt_key)
        self.default_camera()
        if selected in ctx.state.annotation.keypoints:
            ctx.state.selected = selected
            ctx.events.emit(KeypointsChanged())
        if restored:
            ctx.notify("Session restored", "your frames, settings and keypoints are back", "green", 4)

    def _choose_first_task(self, ref_key: str, tgt_key: str) -> None:
        """The first task: ``--task``, else the sample task that names the target frame, else none.

        The user's own target (command line, upload) opens with no task: its scene shows alone.
        """
        menu, cat = self.ctx.app.task_menu, self.ctx.app.catalog
        label = menu.extra_label
        entry = cat.entries.get(tgt_key)
        if label is None and entry is not None and tgt_key.startswith("sample:"):
            label = menu.label_naming(entry.path)
        self.task_dd.value = label or NO_TASK
        self.ctx.guarded("Task", self.set_task, label or NO_TASK)
        del ref_key

    def default_camera(self) -> None:
        """Frame every cloud and image on show (with a margin), in the canvas left of the panel."""
        boxes = list(self.boxes.values())
        if not boxes:
            return
        lo, hi = scene_dress.plate_bounds(boxes)
        cam = self.ctx.client.camera
        fov, aspect = 1.3, 1.6
        try:
            fov, aspect = float(cam.fov), float(cam.aspect)
        except Exception:  # noqa: BLE001 - the browser has not reported its camera yet: viser's defaults
            pass
        scene_dress.frame_camera(cam, lo, hi, fov=fov, aspect=max(aspect, 1.0))

    # ------------------------------------------------------------------ choosing frames

    def _pick_reference(self) -> None:
        key = self.ctx.app.catalog.key_for_label(str(self.ref_dd.value))
        if key and key != self.ctx.state.reference:
            self.set_reference(key)

    def _pick_task(self) -> None:
        label = str(self.task_dd.value)
        if label != self.ctx.frames.task_label:
            self.set_task(label)

    def set_task(self, label: str) -> None:
        """Choose the task for the frames (``NO_TASK``: none); redraw its objects, tell the panels."""
        ctx = self.ctx
        with ctx.lock:
            try:
                task = ctx.app.task_menu.get(label)
            except Exception:
                self.task_dd.value = ctx.frames.task_label
                raise
            ctx.frames.task, ctx.frames.task_label = task, label if task is not None else NO_TASK
            if ctx.frames.tgt is not None:
                ctx.guarded("Task objects", self._draw_context)
            ctx.events.emit(TaskChanged(ctx.frames.task_label))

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
            ctx.frames.tgt_object = None
            remove_node(ctx.client.scene, "/target/object")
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
            plo, phi = scene_dress.plate_bounds([(lo, hi), scene_dress.image_box(frames.tgt_plane)])
            self.boxes["target"] = (plo, phi)
            scene_dress.draw_plate(sc, "/target", plo, phi, scene_dress.TARGET_RGB, "target: " + tgt.entry.label)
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
            plo, phi = scene_dress.plate_bounds([(lo, hi), scene_dress.image_box(frames.ref_plane)])
            self.boxes["reference"] = (plo, phi)
            scene_dress.draw_plate(
                sc, "/reference", plo, phi, scene_dress.REFERENCE_RGB, "reference: " + ref.entry.label
            )
        ctx.groups.set_visible(True)
        ctx.update_probe()

    def _draw_context(self) -> None:
        """The chosen task's other objects (e.g. the pan next to the spatula), under the task's name."""
        ctx = self.ctx
        remove_node(ctx.client.scene, "/context")
        ctx.groups.add("/context")
        self.boxes.pop("context", None)
        shown = ctx.frames.tgt.entry.path if ctx.frames.tgt else None
        box = scene_dress.draw_task_objects(ctx.client.scene, ctx.app.catalog, ctx.frames.task, shown)
        if box is not None:
            self.boxes["context"] = box

    # ------------------------------------------------------------------ uploads

    def use(self, entry: Any, frame: Any, role: str) -> None:
        """Offer a new frame (an upload, a bag frame, a capture) in both menus and load it as ``role``."""
        for dd in (self.ref_dd, self.tgt_dd):
            dd.options = tuple(dict.fromkeys([*dd.options, entry.label]))
        if role == "reference":
            self.ref_dd.value = entry.label
            self.set_reference(entry.key)
            return
        if not frame.has_depth:
            raise GTAError(f"{entry.label}: a target needs depth (upload depth.png or depth.npy with it)")
        self.tgt_dd.value = entry.label
        self.set_target(entry.key)

    # ------------------------------------------------------------------ test probe

    def probe(self) -> dict[str, Any]:
        ctx = self.ctx
        obj = ctx.frames.tgt_object
        info: dict[str, Any] = {
            "target": ctx.state.target,
            "task": ctx.frames.task_label,
            "target_object": None if obj is None else obj.index,
            "context": sorted(n for n in self.boxes if n == "context"),
        }
        try:
            cam = ctx.client.camera
            info["camera"] = {
                "position": [float(x) for x in cam.position],
                "wxyz": [float(x) for x in cam.wxyz],
                "fov": float(cam.fov),
                "aspect": float(cam.aspect),
            }
        except Exception:  # noqa: BLE001 - before the browser reported its camera
            pass
        ref = ctx.frames.ref
        if ref and ref.cloud is not None:
            pts = ref.cloud.points + ctx.frames.ref_offset
            obj = pts[ref.cloud.points[:, 2] > 0.008]  # a point on the object, not the table
            c = np.median(obj if len(obj) > 20 else pts, axis=0)
            j = int(np.argmin(np.linalg.norm(pts - c, axis=1)))
            info["ref_point"] = pts[j].tolist()
            info["ref_screen"] = self._screen(pts[j])
        plane = ctx.frames.ref_plane
        if ref and plane is not None:  # the reference image's corner pixels on screen (a photo has no cloud)
            w, h = plane.width - 1, plane.height - 1
            corners = plane.pixel_to_scene(np.array([[0, 0], [w, 0], [w, h], [0, h]], dtype=np.float64))
            info["ref_image_size"] = [plane.width, plane.height]
            info["ref_image_corners"] = [self._screen(c) for c in corners]
        return info

    def _screen(self, p: np.ndarray) -> list[float] | None:
        """Where world point p (3,) is on this tab's screen; None before the browser reported its camera."""
        try:
            return scene_views.project_to_screen(self.ctx.client.camera, p)
        except (AssertionError, AttributeError, ValueError):
            return None
