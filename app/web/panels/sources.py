"""Where the user's own frames come from, in the Scenes tab: an upload (frame files, a zip of a frame
directory, a ROS ``.bag`` or a zip of a ROS 2 bag folder, then a frame picked from it), or a capture from
a connected RealSense camera.

Each new frame becomes a catalog upload entry and is handed to ``use(entry, frame, role)`` (the Scenes
panel loads it as the reference or the target). Errors (a bad file, :class:`~gta_core.errors.RecordingError`,
:class:`~gta_core.errors.CameraError`) become notifications.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import viser

from app.web.bag_upload import MAX_BAG_BYTES, looks_like_bag, store_bag
from app.web.panels.context import PanelContext
from app.web.uploads import PendingFrame, store_frame
from gta_core.errors import GTAError
from gta_core.scene import Frame, load_frame

#: How many of a bag's frames the frame menu lists (evenly spread over the recording).
MAX_BAG_CHOICES = 200


class FrameSources:
    """The upload button (frames and bags), the bag frame picker and the Capture button."""

    def __init__(self, ctx: PanelContext, use: Callable[[Any, Frame, str], None]) -> None:
        self.ctx = ctx
        self.use = use
        self.pending = PendingFrame()
        self.bag: Path | None = None
        self.bag_stamps: list[Any] = []
        gui = ctx.client.gui
        self.role = gui.add_dropdown("Use as", ("target", "reference"), initial_value="target")
        self.upload_btn = gui.add_upload_button(
            "Upload frame, zip or bag",
            icon=viser.Icon.UPLOAD,
            hint=f"color.png, depth.png/.npy, camera.json, a zip of them, a .bag or a zipped ROS 2 bag "
            f"(bags up to {MAX_BAG_BYTES // 2**20} MiB); as reference, one photo (.jpg/.png/.webp)",
        )
        self.upload_btn.on_upload(lambda _e: ctx.guarded("Upload", self._on_upload))
        self.md = gui.add_markdown("")
        self.bag_folder = gui.add_folder("Recording", visible=False)
        with self.bag_folder:
            self.bag_dd = gui.add_dropdown("Bag frame", ("(none)",), initial_value="(none)")
            self.bag_btn = gui.add_button("Use this frame", icon=viser.Icon.PHOTO_CHECK)
        self.bag_btn.on_click(lambda _e: ctx.background("Reading the bag", self.use_bag_frame))
        self.capture_btn = gui.add_button("Capture (RealSense)", icon=viser.Icon.CAMERA)
        self.capture_btn.on_click(lambda _e: ctx.background("Capturing", self.capture))

    # ------------------------------------------------------------------ uploads

    def _on_upload(self) -> None:
        f = self.upload_btn.value
        if looks_like_bag(f.name, f.content):
            self.open_bag(store_bag(f.name, f.content, self.ctx.app.workspace))
            return
        held = self.pending.add(f.name, f.content)
        if not self.pending.complete_for(str(self.role.value)):  # a lone photo is a whole reference
            self.md.content = f"Have {', '.join(held)}; still need {', '.join(self.pending.missing())}."
            return
        files, self.pending = self.pending.files, PendingFrame()
        path, frame = store_frame(files, self.ctx.app.workspace, label=Path(f.name.replace("\\", "/")).stem)
        self._add(path, frame)

    def _add(self, path: Path, frame: Frame, note: str = "") -> None:
        entry = self.ctx.app.catalog.add_upload(path, frame)
        self.md.content = f"Loaded **{entry.label}** ({frame.width}x{frame.height}, depth: {frame.has_depth}){note}."
        self.ctx.notify("Frame", f"{entry.label} is ready", "green", 4)
        self.use(entry, frame, str(self.role.value))

    # ------------------------------------------------------------------ bags

    def open_bag(self, bag: Path) -> None:
        """List a stored bag's colour frames in the frame menu."""
        from gta_core.recordings import list_frames

        stamps = list_frames(bag)
        if not stamps:
            raise GTAError("the recording holds no colour frames")
        step = max(1, len(stamps) // MAX_BAG_CHOICES)
        self.bag, self.bag_stamps = bag, stamps[::step]
        opts = tuple(f"{s.index}: {s.t:.2f} s" for s in self.bag_stamps)
        self.bag_dd.options = opts
        self.bag_dd.value = opts[0]
        self.bag_folder.visible = True
        self.md.content = f"Recording with **{len(stamps)} frames**: pick one, then *Use this frame*."

    def use_bag_frame(self) -> None:
        """Read the chosen frame out of the bag, write it as a frame directory and load it."""
        from gta_core.recordings import read_frame, write_frame

        if self.bag is None:
            raise GTAError("upload a recording first")
        index = int(str(self.bag_dd.value).split(":", 1)[0])
        imported = read_frame(self.bag, index=index)
        for w in imported.warnings:
            self.ctx.notify("Recording", str(w), "yellow", 10)
        out = write_frame(imported, self.ctx.app.workspace / "uploads" / f"bag_{uuid.uuid4().hex[:12]}")
        if not imported.has_pose:
            self.ctx.notify(
                "Recording", "no camera pose (TF) in the bag: the frame is in camera coordinates", "yellow", 10
            )
        self._add(out, load_frame(out), note=f", bag frame {index}")

    # ------------------------------------------------------------------ capture

    def capture(self) -> None:
        """Capture one RGB-D frame from a connected RealSense, write it and load it (as the target by default)."""
        from gta_core.capture import CaptureConfig, capture_frame
        from gta_core.scene import save_frame

        frame = capture_frame(CaptureConfig())
        out = save_frame(frame, self.ctx.app.workspace / "uploads" / f"capture_{uuid.uuid4().hex[:12]}")
        self._add(out, load_frame(out), note=", captured")
