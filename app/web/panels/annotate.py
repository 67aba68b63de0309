"""Annotate tab: reference keypoints placed by clicking, edited, saved and loaded.

A click on the reference (its cloud or its image) arrives as a ray; :mod:`app.web.annotate` turns
it into a reference pixel, which becomes the next keypoint the task requires (or moves the selected
one). A placed keypoint's marker can be dragged (:mod:`app.web.panels.keypoint_drag`): the keypoint follows
the pointer over the reference and the heatmap follows it as it moves. A click on the target goes to ``target_click`` (the target object).
Every edit is undoable, autosaved, and announced with
:class:`~app.web.panels.events.KeypointsChanged`; this panel redraws its list and its markers
(``/reference/kps``) on that event and on :class:`~app.web.panels.events.ReferenceChanged`.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from app.web.annotate import ClickDeduper, ray_hit
from app.web.panels.context import Panel, PanelContext
from app.web.panels.events import KeypointsChanged, ReferenceChanged
from app.web.panels.keypoint_drag import KeypointDrag
from app.web.panels.widgets import remove_node, safe_name
from app.web.tasks_menu import required_names
from app.web.uploads import check_type
from gta_core.errors import GTAError
from gta_core.io import write_json

#: Colour of the reference keypoint markers; the selected one is yellow.
REF_RGB = (30, 110, 230)
SELECTED_RGB = (250, 200, 0)


class AnnotatePanel(Panel):
    """The keypoint list, its edit and file buttons, scene clicks and the keypoint markers."""

    tab = ("Annotate", viser.Icon.POINTER)

    def __init__(self, ctx: PanelContext) -> None:
        super().__init__(ctx)
        self.dedupe = ClickDeduper()
        #: Called with a click ray (origin, direction) that missed the reference (set by the session).
        self.target_click: Callable[[np.ndarray, np.ndarray], None] | None = None
        #: where a click ray meets the target (pixel, distance along the ray), or None: set by the app
        self.target_hit: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, float] | None] | None = None
        self.drag = KeypointDrag(ctx)
        gui = ctx.client.gui
        self.required_md = gui.add_markdown("")
        self.kp_dd = gui.add_dropdown("Keypoint", ("(none)",), initial_value="(none)")
        self.kp_dd.on_update(self.on("Select", self._on_select))
        self.move_cb = gui.add_checkbox("Next click moves the selected keypoint", False)
        self.name_txt = gui.add_text("New name", "")
        with gui.add_folder("Edit", expand_by_default=True):
            b_rename = gui.add_button("Rename", icon=viser.Icon.PENCIL)
            b_delete = gui.add_button("Delete", icon=viser.Icon.TRASH, color="red")
            b_undo = gui.add_button("Undo", icon=viser.Icon.ARROW_BACK_UP)
        b_rename.on_click(self.on("Rename", self._rename))
        b_delete.on_click(self.on("Delete", self._delete))
        b_undo.on_click(self.on("Undo", self._undo))
        with gui.add_folder("File", expand_by_default=True):
            b_save = gui.add_button("Save keypoints", icon=viser.Icon.DEVICE_FLOPPY)
            b_bundled = gui.add_button("Load the reference's keypoints", icon=viser.Icon.FILE_IMPORT)
            self.kp_upload = gui.add_upload_button("Load keypoints.json", icon=viser.Icon.UPLOAD, mime_type=".json")
        b_save.on_click(self.on("Save", self._save))
        b_bundled.on_click(self.on("Load keypoints", self._load_bundled))
        self.kp_upload.on_upload(self.on("Load keypoints", self._load_uploaded_keypoints))
        self.kp_md = gui.add_markdown("")
        ctx.events.subscribe(ReferenceChanged, lambda _e: self.refresh())
        ctx.events.subscribe(KeypointsChanged, lambda _e: self.refresh())

    def listen_to_clicks(self) -> None:
        """Take clicks anywhere in the scene (rays; those off the reference are ignored)."""
        self.ctx.client.scene.on_click()(self._on_scene_click)

    # ------------------------------------------------------------------ clicks

    def _on_scene_click(self, event: Any) -> None:
        o, d = tuple(event.ray_origin), tuple(event.ray_direction)
        if self.dedupe.first(o, d):
            self.ctx.guarded("Click", self._click_ray, np.asarray(o), np.asarray(d))

    def on_image_click(self, event: Any) -> None:
        """A click on the reference image node (viser also reports it as a scene click: deduplicated)."""
        o, d = tuple(event.ray_origin), tuple(event.ray_direction)
        if self.dedupe.first(o, d):
            self.ctx.guarded("Click", self._click_ray, np.asarray(o), np.asarray(d))

    def _click_ray(self, o: np.ndarray, d: np.ndarray) -> None:
        """Ray origin o (3,) and direction d (3,), world metres -> a keypoint on the reference, if it hits it.

        A ray that meets both clouds goes to the one in front (the surface the user sees under the pointer):
        a click on the target object must not place a reference keypoint on the cloud behind it.
        """
        if self.ctx.frames.ref is None:
            return
        ref_hit = self.reference_hit(o, d)
        tgt_hit = self.target_hit(o, d) if self.target_hit is not None else None
        if ref_hit is None or (tgt_hit is not None and tgt_hit[1] < ref_hit[1]):
            if self.target_click is not None:
                self.target_click(o, d)
            return
        self.place_keypoint(ref_hit[0])

    def reference_hit(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, float] | None:
        """(pixel (2,), distance along the ray) where a click ray meets the reference image or cloud, or None."""
        frames = self.ctx.frames
        ref = frames.ref
        if ref is None:
            return None
        cloud = ref.cloud
        pts = None if cloud is None else cloud.points + frames.ref_offset
        return ray_hit(o, d, frames.ref_plane, pts, None if cloud is None else cloud.pixels)

    def place_keypoint(self, uv: np.ndarray) -> str:
        """Add the next required keypoint at reference pixel uv (2,) (or move the selected one); its name."""
        ctx = self.ctx
        with ctx.lock:
            ann = ctx.state.annotation
            if self.move_cb.value and ctx.state.selected in ann.keypoints:
                name = str(ctx.state.selected)
                ann.move(name, uv)
            else:
                name = ann.next_required(required_names(ctx.frames.task, ctx.frames.ref)) or self._fresh_name()
                ann.set(name, uv)
            ctx.state.selected = name
            ctx.autosave()
            ctx.events.emit(KeypointsChanged())
        return name

    def _fresh_name(self) -> str:
        kps = self.ctx.state.annotation.keypoints
        i = len(kps) + 1
        while f"kp{i}" in kps:
            i += 1
        return f"kp{i}"

    # ------------------------------------------------------------------ edits

    def _on_select(self) -> None:
        state = self.ctx.state
        v = str(self.kp_dd.value)
        if v in state.annotation.keypoints and v != state.selected:
            state.selected = v
            self.name_txt.value = v
            self.ctx.events.emit(KeypointsChanged())

    def _rename(self) -> None:
        state = self.ctx.state
        if not state.selected:
            raise GTAError("select a keypoint to rename first")
        new = str(self.name_txt.value).strip()
        state.annotation.rename(state.selected, new)
        state.selected = new
        self.ctx.autosave()
        self.ctx.events.emit(KeypointsChanged(moved=False))

    def _delete(self) -> None:
        state = self.ctx.state
        if not state.selected:
            raise GTAError("select a keypoint to delete first")
        state.annotation.delete(state.selected)
        state.selected = next(iter(state.annotation.keypoints), None)
        self._changed()

    def _undo(self) -> None:
        state = self.ctx.state
        if not state.annotation.undo():
            self.ctx.notify("Undo", "nothing to undo", "yellow", 3)
            return
        if state.selected not in state.annotation.keypoints:
            state.selected = next(reversed(state.annotation.keypoints), None)
        self._changed()

    def _replace(self, kps: dict[str, np.ndarray]) -> None:
        state = self.ctx.state
        state.annotation.replace(kps)
        state.selected = next(iter(kps), None)
        self._changed()

    def _changed(self) -> None:
        self.ctx.autosave()
        self.ctx.events.emit(KeypointsChanged())

    # ------------------------------------------------------------------ files

    def _save(self) -> None:
        ctx = self.ctx
        ann = ctx.state.annotation
        if not ann.keypoints:
            raise GTAError("no keypoints to save: click on the reference first")
        path = ctx.app.workspace / "keypoints" / f"{safe_name(ctx.state.reference)}.json"
        doc = ann.to_json({"reference": ctx.frames.ref.entry.label if ctx.frames.ref else ""})
        write_json(path, doc)
        ctx.client.send_file_download("keypoints.json", (json.dumps(doc, indent=2) + "\n").encode())
        ctx.notify("Saved", f"{len(ann.keypoints)} keypoints saved to the workspace", "green", 4)

    def _load_bundled(self) -> None:
        ref = self.ctx.frames.ref
        if ref is None or not ref.gt:
            raise GTAError("this reference has no keypoints.json or gt.json")
        self._replace(self.ctx.state.annotation.parse(ref.gt, f"{ref.entry.label}/keypoints.json"))

    def _load_uploaded_keypoints(self) -> None:
        f = self.kp_upload.value
        if check_type(f.name, f.content) != "json":
            raise GTAError(f"{f.name}: a keypoints file must be JSON")
        try:
            data = json.loads(f.content.decode("utf-8"))
        except (UnicodeDecodeError, ValueError) as e:
            raise GTAError(f"{f.name[:80]}: not valid JSON ({e})") from None
        kps = self.ctx.state.annotation.parse(data, f.name[:80])
        ref = self.ctx.frames.ref
        if ref is not None:
            from gta_core.scene import parse_keypoints

            parse_keypoints(data, f.name[:80], ref.frame.camera)
        self._replace(kps)

    # ------------------------------------------------------------------ drawing

    def refresh(self) -> None:
        """Redraw the required-names checklist, the keypoint list and the markers on the reference."""
        ctx = self.ctx
        ann, ref = ctx.state.annotation, ctx.frames.ref
        required = required_names(ctx.frames.task, ref)
        nxt = ann.next_required(required)
        lines = []
        for n in required:
            mark = "[x]" if n in ann.keypoints else ("**[next]**" if n == nxt else "[ ]")
            lines.append(f"- {mark} `{n}`")
        extra = [n for n in ann.keypoints if n not in required]
        self.required_md.content = (
            (
                "**Required keypoints**\n\n" + "\n".join(lines)
                if required
                else "_No required names: clicks add kp1, kp2..._"
            )
            + ("\n\nOther: " + ", ".join(f"`{n}`" for n in extra) if extra else "")
            + "\n\nClick the reference cloud or its image to place "
            + (f"**{nxt}**." if nxt else "a keypoint.")
        )
        opts = tuple(ann.keypoints) or ("(none)",)
        self.kp_dd.options = opts
        self.kp_dd.value = ctx.state.selected if ctx.state.selected in ann.keypoints else opts[0]
        self.kp_md.content = (
            "\n".join(f"- `{n}`: [{v[0]:.1f}, {v[1]:.1f}]" for n, v in ann.keypoints.items()) or "_no keypoints_"
        )
        sc = ctx.client.scene
        if self.drag.dragging is not None:  # the dragged marker must survive: redraw at the drag's end
            return
        remove_node(sc, "/reference/kps")
        markers = self.drag.markers = {}
        if ref is None:
            return
        # Markers on the reference image, and on the cloud when the reference has depth.
        for n, uv in ann.keypoints.items():
            sel = n == ctx.state.selected
            col = SELECTED_RGB if sel else REF_RGB
            safe = safe_name(n)
            if ctx.frames.ref_plane is not None:
                p = ctx.frames.ref_plane.pixel_to_scene(uv)[0] + [0, 0, 0.002]
                h = sc.add_icosphere(f"/reference/kps/img_{safe}", 0.006 if sel else 0.005, col, position=tuple(p))
                h.on_drag(lambda e, n=n: ctx.guarded("Drag", self.drag.on_drag, n, True, e))
                markers[f"img_{safe}"] = h
            if ref.frame.has_depth:
                try:
                    p3 = ref.frame.lift(uv)[0] + ctx.frames.ref_offset
                except GTAError:
                    continue
                h = sc.add_icosphere(f"/reference/kps/pt_{safe}", 0.008 if sel else 0.007, col, position=tuple(p3))
                h.on_drag(lambda e, n=n: ctx.guarded("Drag", self.drag.on_drag, n, False, e))
                markers[f"pt_{safe}"] = h
                sc.add_label(f"/reference/kps/lbl_{safe}", n, position=tuple(p3 + [0, 0, 0.012]))
        ctx.update_probe()

    def probe(self) -> dict[str, Any]:
        ann = self.ctx.state.annotation
        return {
            "keypoints": list(ann.keypoints),
            "keypoint_px": {n: [float(v[0]), float(v[1])] for n, v in ann.keypoints.items()},
            "drags": self.drag.drags,
            "kp_screen": self.drag.selected_screen(),
        }
