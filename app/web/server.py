"""The GTA Studio web app on viser.

One :class:`GTAApp` holds what all browser tabs share read-only (the frame catalog,
cached features, the loaded task, the robot description); each connected client gets
a :class:`ClientSession` with its own scene, GUI and :class:`~app.web.state.ClientState`.
Long work (feature extraction, grounding, rollouts) runs on a thread pool with a
progress bar and notifications, so the UI never freezes; every user error becomes a
notification and the server keeps running.

Key concepts:

- scene clicks arrive as rays (``client.scene.on_click``); the server intersects them
  with the reference cloud or the reference image plane (:mod:`app.web.annotate`);
- the heatmap is the exact fast cosine map of :mod:`gta_core.correspondence`, timed
  server-side and logged;
- keypoints in progress are autosaved into the workspace per session (browser token) and restored
  when that session reconnects, also after a server restart; a new session never sees another's.
"""

from __future__ import annotations

import base64
import json
import logging
import os
import threading
import time
import traceback
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import viser

from app.web import scene_views
from app.web.annotate import ClickDeduper, ImagePlane, pick_cloud, pick_image
from app.web.catalog import Catalog, LoadedFrame
from app.web.grounding_view import (
    KEYPOINT_RGB,
    LOW_CONF_RGB,
    OTHER_RGB,
    ROTATIONAL_RGB,
    TRANSLATIONAL_RGB,
    GroundingViewData,
    from_grounded_task,
    from_transfer,
)
from app.web.heatmap_view import FeatureStore, colorize, compute_heatmap, heat_range, legend_html, warm_target
from app.web.state import ESTIMATORS, ClientState, StateStore
from app.web.uploads import PendingFrame, store_frame
from gta_core.errors import GTAError
from gta_core.io import write_json

log = logging.getLogger("gta.app")

ROOT = Path(__file__).resolve().parents[2]
STATIC = ROOT / "static"
SAMPLE_DATA = ROOT / "sample_data"
BACKBONES = ("auto", "geometry", "dinov2", "sd", "sd-dino")
BRAND_RGB = (16, 122, 140)
#: localStorage key of the browser's session token.
TOKEN_KEY = "gta-studio-session"
REF_RGB = (30, 110, 230)


@dataclass
class AppConfig:
    """Settings of one app process (from the CLI)."""

    host: str = "127.0.0.1"
    port: int = 8080
    backbone: str = "auto"
    reference: Path | None = None
    target: Path | None = None
    task: Path | None = None
    workspace: Path = Path(".gta_workspace")
    max_points: int = 30_000
    sample_root: Path = SAMPLE_DATA
    test_hooks: bool = False


def _data_url_svg(path: Path) -> str | None:
    if not path.is_file():
        return None
    return "data:image/svg+xml;base64," + base64.b64encode(path.read_bytes()).decode("ascii")


class GTAApp:
    """The server: shared data plus one session per client."""

    def __init__(self, cfg: AppConfig) -> None:
        self.cfg = cfg
        self.workspace = Path(cfg.workspace).resolve()
        self.workspace.mkdir(parents=True, exist_ok=True)
        self.catalog = Catalog(cfg.sample_root, cfg.max_points)
        if cfg.reference is not None:
            self.catalog.add_dir("cli:reference", cfg.reference, "reference", f"{Path(cfg.reference).name} (cli)")
        if cfg.target is not None:
            self.catalog.add_dir("cli:target", cfg.target, "target", f"{Path(cfg.target).name} (cli)")
        self.store = StateStore(self.workspace)
        self.features = FeatureStore()
        self.pool = ThreadPoolExecutor(max_workers=4, thread_name_prefix="gta-work")
        self.task: Any = None
        self.task_error: str | None = None
        self.task_path = cfg.task or self._default_task()
        self._load_task()
        self.urdf: Any = None
        self.sessions: dict[int, ClientSession] = {}
        self.server = viser.ViserServer(host=cfg.host, port=cfg.port, label="GTA Studio", verbose=False)
        self._configure_theme(self.server)
        self.server.scene.set_up_direction("+z")
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)

    # ------------------------------------------------------------------ shared

    def _default_task(self) -> Path | None:
        p = self.cfg.sample_root / "tasks" / "scraping.yaml"
        return p if p.is_file() else None

    def _load_task(self) -> None:
        if self.task_path is None:
            return
        try:
            from gta_core.skills.tasks import load_task
        except ImportError:
            self.task_error = "task loading is not available yet (gta_core.skills.tasks)"
            return
        try:
            self.task = load_task(self.task_path)
        except GTAError as e:
            self.task_error = str(e)

    def required_names(self, lf: LoadedFrame | None) -> list[str]:
        """Keypoint names the reference needs: from the task's object of that class, else from gt.json."""
        cls = lf.entry.cls if lf else ""
        if self.task is not None:
            objs = getattr(self.task, "objects", None) or {}
            items = objs.items() if isinstance(objs, dict) else ((getattr(o, "name", ""), o) for o in objs)
            for oname, obj in items:
                ocls = str(getattr(obj, "cls", getattr(obj, "class_name", oname)))
                names = getattr(obj, "keypoint_names", None) or getattr(obj, "keypoints", None)
                if names and cls and cls in (ocls, oname):
                    return [str(n) for n in names]
        if lf is not None:
            kps = lf.gt.get("keypoints") if isinstance(lf.gt, dict) else None
            if isinstance(kps, dict):
                return [str(k) for k in kps]
        return []

    def backbone_status(self, requested: str) -> tuple[str, str]:
        """(resolved name, why) for a requested backbone."""
        if requested != "auto":
            return requested, "asked for"
        try:
            from gta_core.features import resolve_auto

            return resolve_auto()
        except GTAError as e:
            return "geometry", str(e)

    def _configure_theme(self, target: Any) -> None:
        theme = {}
        p = STATIC / "theme.json"
        if p.is_file():
            try:
                theme = json.loads(p.read_text(encoding="utf-8"))
            except ValueError:
                theme = {}
        logo = _data_url_svg(STATIC / "logo.svg")
        titlebar = None
        if logo:
            titlebar = {
                "buttons": ({"text": "Help", "icon": "Description", "href": None},),
                "image": {"image_url_light": logo, "image_url_dark": logo, "image_alt": "GTA Studio", "href": None},
            }
        target.gui.configure_theme(
            titlebar_content=titlebar,
            control_width=theme.get("control_width", "large"),
            dark_mode=bool(theme.get("dark_mode", False)),
            show_logo=False,
            show_share_button=False,
            brand_color=tuple(theme.get("brand_color", BRAND_RGB)),
        )

    def _on_connect(self, client: viser.ClientHandle) -> None:
        try:
            self.sessions[client.client_id] = ClientSession(self, client)
        except Exception:  # noqa: BLE001 - one broken client must not stop the server
            log.exception("client %s: setup failed", client.client_id)

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        sess = self.sessions.pop(client.client_id, None)
        if sess is not None:
            sess.autosave()
        self.store.drop(client.client_id)

    def serve_forever(self) -> None:
        url = f"http://{self.cfg.host}:{self.server.get_port()}"
        print(f"GTA Studio serving on {url}  (workspace: {self.workspace})", flush=True)
        try:
            while True:
                time.sleep(3600)
        except KeyboardInterrupt:
            pass
        finally:
            self.server.stop()


class ClientSession:
    """One browser tab: its scene, GUI and view state."""

    def __init__(self, app: GTAApp, client: viser.ClientHandle) -> None:
        self.app = app
        self.client = client
        self.state: ClientState = app.store.get(client.client_id)
        self.state.heatmap.backbone = app.cfg.backbone
        self.restored = self._claim_token()
        self.dedupe = ClickDeduper()
        self.lock = threading.RLock()
        self.ref: LoadedFrame | None = None
        self.tgt: LoadedFrame | None = None
        self.ref_offset = np.zeros(3)
        self.ref_plane: ImagePlane | None = None
        self.tgt_plane: ImagePlane | None = None
        self.pending = PendingFrame()
        self.grounding: GroundingViewData | None = None
        self.trajectory: Any = None
        self.urdf_view: Any = None
        self._play_thread: threading.Thread | None = None
        self.preview_handles: dict[str, Any] = {}
        self.last_heatmap_ms: float | None = None
        self.heat_count = 0
        self._build_gui()
        client.scene.set_up_direction("+z")
        # Group nodes, so the preview can hide the camera frames in one go.
        self.groups = {n: client.scene.add_frame(n, show_axes=False) for n in ("/target", "/reference", "/context")}
        client.scene.on_click()(self._on_scene_click)
        self._initial_frames()
        if app.cfg.test_hooks:
            client.camera.on_update(lambda _: self._update_probe())

    # ------------------------------------------------------------------ helpers

    def _claim_token(self) -> bool:
        """Read this browser's session token from its localStorage (or issue one); restore its session.

        A token already used by another open tab is not shared: this tab gets a fresh one (and
        the browser's storage then points at the newest tab's session).
        """
        import secrets

        token = None
        try:
            token = self.client.local_storage.get_item(TOKEN_KEY, timeout=3.0)
        except (RuntimeError, TimeoutError) as e:
            log.info("client %s: no localStorage token (%s)", self.client.client_id, e)
        in_use = {s.state.token for s in self.app.sessions.values() if s is not self}
        restored = False
        if self.app.store.valid_token(token) and token not in in_use:
            restored = self.app.store.load_session(str(token), self.state)
            self.state.token = str(token)
        else:
            self.state.token = secrets.token_hex(16)
        try:
            self.client.local_storage.set_item(TOKEN_KEY, self.state.token)
        except Exception:  # noqa: BLE001 - storage is a convenience
            pass
        if self.state.heatmap.backbone not in BACKBONES:
            self.state.heatmap.backbone = self.app.cfg.backbone
        return restored

    def notify(self, title: str, body: str, color: str = "red", seconds: float | None = 8.0) -> None:
        try:
            self.client.add_notification(title, body, color=color, auto_close_seconds=seconds)
        except Exception:  # noqa: BLE001 - the client may be gone
            pass
        log.info("client %s: %s: %s", self.client.client_id, title, body)

    def guarded(self, what: str, fn: Any, *args: Any) -> Any:
        """Run fn; a GTAError becomes a notification, anything else is logged and notified."""
        try:
            return fn(*args)
        except GTAError as e:
            self.notify(f"{what} failed", str(e))
        except Exception as e:  # noqa: BLE001 - bad input must never stop the server
            log.error("client %s: %s: %s", self.client.client_id, what, traceback.format_exc())
            self.notify(f"{what} failed", f"{type(e).__name__}: {e}")
        return None

    def background(self, what: str, fn: Any, *args: Any) -> None:
        """Run fn on the pool with a progress bar; errors become notifications."""
        bar = self.progress
        bar.visible = True
        bar.value = 100.0
        bar.animated = True
        self.busy_md.content = f"*{what}...*"

        def job() -> None:
            try:
                self.guarded(what, fn, *args)
            finally:
                bar.visible = False
                self.busy_md.content = ""

        self.app.pool.submit(job)

    def autosave(self) -> None:
        try:
            self.app.store.autosave(self.state)
            self.app.store.save_session(self.state)
        except (GTAError, OSError) as e:
            log.warning("autosave failed: %s", e)

    # ------------------------------------------------------------------ GUI

    def _build_gui(self) -> None:
        gui = self.client.gui
        app = self.app
        self.status_md = gui.add_markdown("")
        self.banner_md = gui.add_markdown("")
        self.progress = gui.add_progress_bar(0.0, visible=False)
        self.busy_md = gui.add_markdown("")
        tabs = gui.add_tab_group()
        with tabs.add_tab("Scenes", viser.Icon.PHOTO):
            ref_opts = [app.catalog.label(k) for k in app.catalog.choices("reference")] or ["(none)"]
            tgt_opts = [app.catalog.label(k) for k in app.catalog.choices("target")] or ["(none)"]
            self.ref_dd = gui.add_dropdown("Reference", ref_opts, initial_value=ref_opts[0])
            self.tgt_dd = gui.add_dropdown("Target", tgt_opts, initial_value=tgt_opts[0])
            self.ref_dd.on_update(lambda _: self.guarded("Loading reference", self._pick_reference))
            self.tgt_dd.on_update(lambda _: self.guarded("Loading target", self._pick_target))
            self.upload_role = gui.add_dropdown("Upload as", ("target", "reference"), initial_value="target")
            self.upload_btn = gui.add_upload_button(
                "Upload frame file or .zip",
                icon=viser.Icon.UPLOAD,
                hint="color.png, depth.png/.npy, camera.json or a zip",
            )
            self.upload_btn.on_upload(lambda _: self.guarded("Upload", self._on_upload))
            self.upload_md = gui.add_markdown("")
        with tabs.add_tab("Annotate", viser.Icon.POINTER):
            self.required_md = gui.add_markdown("")
            self.kp_dd = gui.add_dropdown("Keypoint", ("(none)",), initial_value="(none)")
            self.kp_dd.on_update(lambda _: self.guarded("Select", self._on_select))
            self.move_cb = gui.add_checkbox("Next click moves the selected keypoint", False)
            self.name_txt = gui.add_text("New name", "")
            with gui.add_folder("Edit", expand_by_default=True):
                b_rename = gui.add_button("Rename", icon=viser.Icon.PENCIL)
                b_delete = gui.add_button("Delete", icon=viser.Icon.TRASH, color="red")
                b_undo = gui.add_button("Undo", icon=viser.Icon.ARROW_BACK_UP)
            b_rename.on_click(lambda _: self.guarded("Rename", self._rename))
            b_delete.on_click(lambda _: self.guarded("Delete", self._delete))
            b_undo.on_click(lambda _: self.guarded("Undo", self._undo))
            with gui.add_folder("File", expand_by_default=True):
                b_save = gui.add_button("Save keypoints", icon=viser.Icon.DEVICE_FLOPPY)
                b_bundled = gui.add_button("Load the reference's keypoints", icon=viser.Icon.FILE_IMPORT)
                self.kp_upload = gui.add_upload_button("Load keypoints.json", icon=viser.Icon.UPLOAD, mime_type=".json")
            b_save.on_click(lambda _: self.guarded("Save", self._save))
            b_bundled.on_click(lambda _: self.guarded("Load keypoints", self._load_bundled))
            self.kp_upload.on_upload(lambda _: self.guarded("Load keypoints", self._load_uploaded_keypoints))
            self.kp_md = gui.add_markdown("")
        with tabs.add_tab("Heatmap", viser.Icon.FLAME):
            self.bb_dd = gui.add_dropdown("Backbone", BACKBONES, initial_value=self.state.heatmap.backbone)
            self.temp_sl = gui.add_slider("Temperature", 0.001, 0.2, 0.001, self.state.heatmap.temperature)
            self.est_dd = gui.add_dropdown("Estimator", ESTIMATORS, initial_value=self.state.heatmap.estimator)
            self.bb_dd.on_update(lambda _: self.guarded("Backbone", self._on_heat_settings, True))
            self.temp_sl.on_update(lambda _: self.guarded("Heatmap", self._on_heat_settings, False))
            self.est_dd.on_update(lambda _: self.guarded("Heatmap", self._on_heat_settings, False))
            self.legend = gui.add_html(legend_html(-1, 1))
            self.heat_md = gui.add_markdown("_Select a keypoint (Annotate tab) to see its heatmap._")
            self.heat_img = gui.add_image(np.zeros((8, 8, 3), np.uint8), label="Target similarity")
        with tabs.add_tab("Grounding", viser.Icon.VECTOR):
            b_ground = gui.add_button("Ground task on the targets", icon=viser.Icon.PLAYER_PLAY)
            b_ground.on_click(lambda _: self.background("Grounding", self._ground))
            self.ground_md = gui.add_markdown("_Not grounded yet._")
        with tabs.add_tab("Preview", viser.Icon.ROBOT):
            b_roll = gui.add_button("Run rollout", icon=viser.Icon.PLAYER_PLAY)
            b_roll.on_click(lambda _: self.background("Rollout", self._rollout))
            self.play_btn = gui.add_button("Play / pause", icon=viser.Icon.PLAYER_PAUSE)
            self.play_btn.on_click(lambda _: self.guarded("Play", self._toggle_play))
            self.time_sl = gui.add_slider("Time (s)", 0.0, 1.0, 0.01, 0.0)
            self.time_sl.on_update(lambda _: self.guarded("Scrub", self._show_time, float(self.time_sl.value)))
            self.frames_cb = gui.add_checkbox("Show camera frames during preview", False)
            self.frames_cb.on_update(lambda _: self._set_frames_visible(bool(self.frames_cb.value)))
            self.steps_md = gui.add_markdown("_No rollout yet._")
            self.plot_img = gui.add_image(np.full((8, 8, 3), 255, np.uint8), label="Task errors and forces")
        b_help = gui.add_button("Help", icon=viser.Icon.HELP)
        b_help.on_click(lambda _: self._help())
        self.probe_md = gui.add_markdown("", visible=self.app.cfg.test_hooks)
        self._update_backbone_banner()

    def _update_backbone_banner(self) -> None:
        name, why = self.app.backbone_status(self.state.heatmap.backbone)
        self.status_md.content = f"**Active backbone:** `{name}`"
        if name == "geometry":
            self.banner_md.content = (
                "> **Geometry fallback in use**: no foundation-model weights found, so matching uses the "
                "weights-free `geometry` backbone (see `gta weights status`)."
            )
        else:
            self.banner_md.content = ""

    def _help(self) -> None:
        p = STATIC / "help.md"
        text = p.read_text(encoding="utf-8") if p.is_file() else "GTA Studio help is missing (static/help.md)."
        with self.client.gui.add_modal("GTA Studio help") as modal:
            self.client.gui.add_markdown(text)
            self.client.gui.add_button("Close").on_click(lambda _: modal.close())

    # ------------------------------------------------------------------ scenes

    def _task_default_keys(self) -> tuple[str | None, str | None]:
        """Catalog keys of the task's tool object's reference and target (e.g. the spatula)."""
        objs = getattr(self.app.task, "objects", None) or {}
        specs = sorted(objs.values(), key=lambda o: getattr(o, "role", "") != "tool")
        for spec in specs:
            ref = self.app.catalog.key_for_path(spec.reference_frame)
            tgt = self.app.catalog.key_for_path(spec.target) if spec.target is not None else None
            if ref or tgt:
                return ref, tgt
        return None, None

    def _initial_frames(self) -> None:
        cat = self.app.catalog
        ref_key = "cli:reference" if "cli:reference" in cat.entries else None
        tgt_key = "cli:target" if "cli:target" in cat.entries else None
        if self.restored:
            ref_key = self.state.reference if self.state.reference in cat.entries else ref_key
            tgt_key = self.state.target if self.state.target in cat.entries else tgt_key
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
        if ref_key is None or tgt_key is None:
            self.notify("No frames", "No sample data or frame directories: upload a frame (Scenes tab).", "yellow")
            return
        self.ref_dd.value = cat.label(ref_key)
        self.tgt_dd.value = cat.label(tgt_key)
        selected = self.state.selected if self.restored else None
        self.guarded("Loading reference", self._set_reference, ref_key)
        self.guarded("Loading target", self._set_target, tgt_key)
        self._default_camera()
        if selected in self.state.annotation.keypoints:
            self.state.selected = selected
            self._refresh_keypoints()
            self._refresh_heatmap()
        if self.restored:
            self.notify("Session restored", "your frames, settings and keypoints are back", "green", 4)

    def _draw_context(self) -> None:
        """The task's other objects (e.g. the pan next to the spatula), as clouds of their target frames."""
        sc = self.client.scene
        try:
            sc.remove_by_name("/context")
        except Exception:  # noqa: BLE001
            pass
        self.groups["/context"] = sc.add_frame("/context", show_axes=False)
        objs = getattr(self.app.task, "objects", None) or {}
        shown = self.tgt.entry.path.resolve() if self.tgt else None
        for name, spec in objs.items():
            if spec.target is None or Path(spec.target).resolve() == shown:
                continue
            key = self.app.catalog.key_for_path(spec.target)
            if key is None:
                continue
            lf = self.app.catalog.get(key)
            if lf.cloud is None:
                continue
            keep = lf.cloud.points[:, 2] > 0.003  # the object, not the table around it
            if not keep.any():
                continue
            pts = lf.cloud.points[keep]
            safe = scene_views_safe(name)
            sc.add_point_cloud(f"/context/{safe}", pts, lf.cloud.colors[keep], point_size=0.003, point_shape="rounded")
            top = pts[np.argmax(pts[:, 2])]
            sc.add_label(f"/context/{safe}_label", f"{name} (task object)", position=tuple(top + [0, 0, 0.04]))

    def _default_camera(self) -> None:
        pts = []
        if self.tgt and self.tgt.cloud is not None:
            pts.append(self.tgt.cloud.points)
        if self.ref and self.ref.cloud is not None:
            pts.append(self.ref.cloud.points + self.ref_offset)
        if not pts:
            return
        allp = np.concatenate(pts)
        lo, hi = scene_views.bounds(allp, np.zeros(3))
        c = (lo + hi) / 2
        span = 0.75 * (float(np.max(hi - lo)) + 0.25)
        # Position first: viser's position setter also translates look_at.
        self.client.camera.up_direction = (0.0, 0.0, 1.0)
        self.client.camera.position = (float(c[0]) + 0.8 * span, float(c[1]) + 0.3 * span, 0.85 * span)
        self.client.camera.look_at = (float(c[0]) + 0.1 * span, float(c[1]) + 0.3 * span, 0.0)

    def _pick_reference(self) -> None:
        key = self.app.catalog.key_for_label(str(self.ref_dd.value))
        if key and key != self.state.reference:
            self._set_reference(key)

    def _pick_target(self) -> None:
        key = self.app.catalog.key_for_label(str(self.tgt_dd.value))
        if key and key != self.state.target:
            self._set_target(key)

    def _set_reference(self, key: str) -> None:
        with self.lock:
            if self.ref is not None:  # keep the work on the reference we leave (not on a restored, unloaded one)
                self.autosave()
            self.ref = self.app.catalog.get(key)
            self.state.reference = key
            mine = self.state.work.get(key)
            # this session's own work only: a new session starts empty, never from another tab's autosave
            restored = mine if mine is not None else self.app.store.restore(key, self.state.token)
            self.state.annotation.keypoints = dict(restored) if restored else {}
            self.state.annotation.history.clear()
            self.state.selected = None
            self._layout()
            self._refresh_keypoints()
            try:
                self.app.store.save_session(self.state)
            except (GTAError, OSError) as e:
                log.warning("session save failed: %s", e)
            if restored:
                self.notify("Restored", f"{len(restored)} autosaved keypoints restored", "green", 4)

    def _set_target(self, key: str) -> None:
        with self.lock:
            self.tgt = self.app.catalog.get(key)
            self.state.target = key
            self._layout()
            self.guarded("Task objects", self._draw_context)
            self.autosave()
            self._refresh_heatmap()

    def _layout(self) -> None:
        """(Re)draw both clouds and both images, side by side."""
        sc = self.client.scene
        ref_pts = self.ref.cloud.points if self.ref and self.ref.cloud is not None else None
        tgt_pts = self.tgt.cloud.points if self.tgt and self.tgt.cloud is not None else None
        self.ref_offset = scene_views.reference_offset(ref_pts, tgt_pts)
        if self.tgt is not None:
            f = self.tgt.frame
            lo, hi = scene_views.bounds(tgt_pts, np.array([0.4, -0.05, 0.0]))
            if self.tgt.cloud is not None:
                sc.add_point_cloud(
                    "/target/cloud",
                    self.tgt.cloud.points,
                    self.tgt.cloud.colors,
                    point_size=0.003,
                    point_shape="rounded",
                )
            self.tgt_plane = scene_views.image_plane(f.width, f.height, lo, hi)
            self._draw_image("/target/image", f.color, self.tgt_plane)
            sc.add_label("/target/label", "target: " + self.tgt.entry.label, position=hi + [0, 0, 0.03])
        if self.ref is not None:
            f = self.ref.frame
            pts = ref_pts + self.ref_offset if ref_pts is not None else None
            default = np.array([0.4, 0.3, 0.0])
            lo, hi = scene_views.bounds(pts, default)
            if pts is not None and self.ref.cloud is not None:
                sc.add_point_cloud(
                    "/reference/cloud", pts, self.ref.cloud.colors, point_size=0.003, point_shape="rounded"
                )
            else:
                try:
                    sc.remove_by_name("/reference/cloud")
                except Exception:  # noqa: BLE001
                    pass
            self.ref_plane = scene_views.image_plane(f.width, f.height, lo, hi)
            h = self._draw_image("/reference/image", f.color, self.ref_plane)
            h.on_click(self._on_ref_image_click)
            sc.add_label("/reference/label", "reference: " + self.ref.entry.label, position=hi + [0, 0, 0.03])
        self._set_frames_visible(True)
        self._update_probe()

    def _draw_image(self, name: str, img: np.ndarray, plane: ImagePlane) -> Any:
        small = img
        if img.shape[1] > 480:
            step = int(np.ceil(img.shape[1] / 480))
            small = img[::step, ::step]
        return self.client.scene.add_image(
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

    def _on_upload(self) -> None:
        f = self.upload_btn.value
        held = self.pending.add(f.name, f.content)
        if not self.pending.complete:
            self.upload_md.content = f"Have {', '.join(held)}; still need {', '.join(self.pending.missing())}."
            return
        files, self.pending = self.pending.files, PendingFrame()
        path, frame = store_frame(files, self.app.workspace, label=Path(f.name.replace("\\", "/")).stem)
        entry = self.app.catalog.add_upload(path, frame)
        for dd in (self.ref_dd, self.tgt_dd):
            dd.options = tuple(dict.fromkeys([*dd.options, entry.label]))
        self.upload_md.content = f"Uploaded **{entry.label}** ({frame.width}x{frame.height}, depth: {frame.has_depth})."
        self.notify("Upload", f"{entry.label} is ready", "green", 4)
        if self.upload_role.value == "reference":
            self.ref_dd.value = entry.label
            self._set_reference(entry.key)
        else:
            if not frame.has_depth:
                raise GTAError(f"{entry.label}: a target needs depth (upload depth.png or depth.npy with it)")
            self.tgt_dd.value = entry.label
            self._set_target(entry.key)

    # ------------------------------------------------------------------ annotate

    def _on_scene_click(self, event: Any) -> None:
        o, d = tuple(event.ray_origin), tuple(event.ray_direction)
        if self.dedupe.is_duplicate(o, d):
            return
        self.guarded("Click", self._click_ray, np.asarray(o), np.asarray(d))

    def _on_ref_image_click(self, event: Any) -> None:
        o, d = tuple(event.ray_origin), tuple(event.ray_direction)
        self.dedupe.node_clicked(o, d)
        self.guarded("Click", self._click_ray, np.asarray(o), np.asarray(d))

    def _click_ray(self, o: np.ndarray, d: np.ndarray) -> None:
        if self.ref is None:
            return
        uv = None
        if self.ref_plane is not None:
            uv = pick_image(o, d, self.ref_plane)
        if uv is None and self.ref.cloud is not None:
            idx = pick_cloud(o, d, self.ref.cloud.points + self.ref_offset)
            if idx is not None:
                uv = self.ref.cloud.pixels[idx].astype(np.float64)
        if uv is None:
            if self.tgt_plane is not None and pick_image(o, d, self.tgt_plane) is not None:
                return
            if self.tgt and self.tgt.cloud is not None and pick_cloud(o, d, self.tgt.cloud.points) is not None:
                return
            return
        self.place_keypoint(uv)

    def place_keypoint(self, uv: np.ndarray) -> str:
        """Add the next required keypoint at reference pixel uv (or move the selected one)."""
        with self.lock:
            ann = self.state.annotation
            if self.move_cb.value and self.state.selected in ann.keypoints:
                name = str(self.state.selected)
                ann.move(name, uv)
            else:
                name = ann.next_required(self.app.required_names(self.ref)) or self._fresh_name()
                ann.set(name, uv)
            self.state.selected = name
            self.autosave()
            self._refresh_keypoints()
        self._refresh_heatmap()
        return name

    def _fresh_name(self) -> str:
        i = len(self.state.annotation.keypoints) + 1
        while f"kp{i}" in self.state.annotation.keypoints:
            i += 1
        return f"kp{i}"

    def _on_select(self) -> None:
        v = str(self.kp_dd.value)
        if v in self.state.annotation.keypoints and v != self.state.selected:
            self.state.selected = v
            self.name_txt.value = v
            self._refresh_keypoints()
            self._refresh_heatmap()

    def _rename(self) -> None:
        if not self.state.selected:
            raise GTAError("select a keypoint to rename first")
        new = str(self.name_txt.value).strip()
        self.state.annotation.rename(self.state.selected, new)
        self.state.selected = new
        self.autosave()
        self._refresh_keypoints()

    def _delete(self) -> None:
        if not self.state.selected:
            raise GTAError("select a keypoint to delete first")
        self.state.annotation.delete(self.state.selected)
        self.state.selected = next(iter(self.state.annotation.keypoints), None)
        self.autosave()
        self._refresh_keypoints()
        self._refresh_heatmap()

    def _undo(self) -> None:
        if not self.state.annotation.undo():
            self.notify("Undo", "nothing to undo", "yellow", 3)
            return
        if self.state.selected not in self.state.annotation.keypoints:
            self.state.selected = next(reversed(self.state.annotation.keypoints), None)
        self.autosave()
        self._refresh_keypoints()
        self._refresh_heatmap()

    def _save(self) -> None:
        if not self.state.annotation.keypoints:
            raise GTAError("no keypoints to save: click on the reference first")
        stem = scene_views_safe(self.state.reference)
        path = self.app.workspace / "keypoints" / f"{stem}.json"
        doc = self.state.annotation.to_json({"reference": self.ref.entry.label if self.ref else ""})
        write_json(path, doc)
        self.client.send_file_download("keypoints.json", (json.dumps(doc, indent=2) + "\n").encode())
        self.notify("Saved", f"{len(self.state.annotation.keypoints)} keypoints saved to the workspace", "green", 4)

    def _load_bundled(self) -> None:
        if self.ref is None or not self.ref.gt:
            raise GTAError("this reference has no keypoints.json or gt.json")
        kps = self.state.annotation.parse(self.ref.gt, f"{self.ref.entry.label}/keypoints.json")
        self.state.annotation.replace(kps)
        self.state.selected = next(iter(kps), None)
        self.autosave()
        self._refresh_keypoints()
        self._refresh_heatmap()

    def _load_uploaded_keypoints(self) -> None:
        f = self.kp_upload.value
        from app.web.uploads import check_type

        if check_type(f.name, f.content) != "json":
            raise GTAError(f"{f.name}: a keypoints file must be JSON")
        try:
            data = json.loads(f.content.decode("utf-8"))
        except (UnicodeDecodeError, ValueError) as e:
            raise GTAError(f"{f.name[:80]}: not valid JSON ({e})") from None
        kps = self.state.annotation.parse(data, f.name[:80])
        if self.ref is not None:
            from gta_core.scene import parse_keypoints

            parse_keypoints(data, f.name[:80], self.ref.frame.camera)
        self.state.annotation.replace(kps)
        self.state.selected = next(iter(kps), None)
        self.autosave()
        self._refresh_keypoints()
        self._refresh_heatmap()

    def _refresh_keypoints(self) -> None:
        sc = self.client.scene
        ann = self.state.annotation
        required = self.app.required_names(self.ref)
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
        self.kp_dd.value = self.state.selected if self.state.selected in ann.keypoints else opts[0]
        self.kp_md.content = (
            "\n".join(f"- `{n}`: [{v[0]:.1f}, {v[1]:.1f}]" for n, v in ann.keypoints.items()) or "_no keypoints_"
        )
        # Scene markers: on the reference image, and on the cloud when the reference has depth.
        try:
            sc.remove_by_name("/reference/kps")
        except Exception:  # noqa: BLE001
            pass
        if self.ref is None:
            return
        for n, uv in ann.keypoints.items():
            sel = n == self.state.selected
            col = (250, 200, 0) if sel else REF_RGB
            safe = scene_views_safe(n)
            if self.ref_plane is not None:
                p = self.ref_plane.pixel_to_scene(uv)[0] + [0, 0, 0.002]
                sc.add_icosphere(f"/reference/kps/img_{safe}", 0.004, col, position=tuple(p))
            if self.ref.frame.has_depth:
                try:
                    p3 = self.ref.frame.lift(uv)[0] + self.ref_offset
                except GTAError:
                    continue
                sc.add_icosphere(f"/reference/kps/pt_{safe}", 0.006 if sel else 0.005, col, position=tuple(p3))
                sc.add_label(f"/reference/kps/lbl_{safe}", n, position=tuple(p3 + [0, 0, 0.012]))
        self._update_probe()

    # ------------------------------------------------------------------ heatmap

    def _on_heat_settings(self, backbone_changed: bool) -> None:
        hs = self.state.heatmap
        hs.backbone = str(self.bb_dd.value)
        hs.temperature = float(self.temp_sl.value)
        hs.estimator = str(self.est_dd.value)
        if backbone_changed:
            self._update_backbone_banner()
        self._refresh_heatmap()

    def _refresh_heatmap(self) -> None:
        """Recompute the selected keypoint's heatmap (features in the background if not cached)."""
        sel = self.state.selected
        if self.ref is None or self.tgt is None or not sel or sel not in self.state.annotation.keypoints:
            return
        hs = self.state.heatmap
        pair = self.app.features.cached(hs.backbone, self.state.reference, self.state.target)
        if pair is None:
            ref, tgt, rk, tk = self.ref, self.tgt, self.state.reference, self.state.target

            def extract() -> None:
                t0 = time.perf_counter()
                note = self.client.add_notification(
                    "Extracting features", f"{hs.backbone} on {ref.entry.label} and {tgt.entry.label}", loading=True
                )
                try:
                    pair = self.app.features.get(hs.backbone, rk, ref.frame, tk, tgt.frame)
                    warm_target(pair, tgt.frame)  # per-target prep now, so the first click is fast too
                finally:
                    note.remove()
                log.info("features %s: %.2fs", hs.backbone, time.perf_counter() - t0)
                self.guarded("Heatmap", self._refresh_heatmap)

            self.background("Extracting features", extract)
            return
        self._draw_heatmap(pair, sel)

    def _draw_heatmap(self, pair: Any, sel: str) -> None:
        assert self.ref is not None and self.tgt is not None
        hs = self.state.heatmap
        uv = self.state.annotation.keypoints[sel]
        t0 = time.perf_counter()
        res = compute_heatmap(pair, sel, uv, self.tgt.frame, hs.estimator, hs.temperature)
        valid = self.tgt.frame.valid if self.tgt.frame.has_depth else None
        lo, hi = heat_range(res.heatmap, valid)
        sc = self.client.scene
        if self.tgt.cloud is not None:
            px = self.tgt.cloud.pixels
            cols = colorize(res.heatmap[px[:, 1], px[:, 0]], lo, hi)
            sc.add_point_cloud("/target/cloud", self.tgt.cloud.points, cols, point_size=0.003, point_shape="rounded")
        # Blend at the resolution the browser gets (images wider than 480 px are sent at 1/step).
        step = int(np.ceil(self.tgt.frame.width / 480)) if self.tgt.frame.width > 480 else 1
        img = self.tgt.frame.color[::step, ::step].astype(np.float32)
        heat_rgb = colorize(res.heatmap[::step, ::step], lo, hi).astype(np.float32)
        blend = (0.35 * img + 0.65 * heat_rgb).astype(np.uint8)
        u, v = int(round(res.pixel[0] / step)), int(round(res.pixel[1] / step))
        blend[max(v - 2, 0) : v + 3, max(u - 2, 0) : u + 3] = (255, 255, 255)
        if self.tgt_plane is not None:
            self._draw_image("/target/image", blend, self.tgt_plane)
        self.heat_img.image = blend
        server_ms = (time.perf_counter() - t0) * 1000.0
        self.last_heatmap_ms = res.ms
        self.heat_count += 1
        col = LOW_CONF_RGB if res.low_confidence else (255, 255, 255)
        if res.point is not None:
            sc.add_icosphere("/target/pred", 0.007, col, position=tuple(res.point))
            sc.add_label(
                "/target/pred_label",
                f"{sel}: {res.score:.2f}" + (" LOW" if res.low_confidence else ""),
                position=tuple(res.point + [0, 0, 0.015]),
            )
        self.legend.content = legend_html(lo, hi)
        conf = "**LOW CONFIDENCE**" if res.low_confidence else "ok"
        self.heat_md.content = (
            f"**{sel}** -> pixel [{res.pixel[0]:.0f}, {res.pixel[1]:.0f}]"
            + (f", point {np.round(res.point, 3).tolist()} m" if res.point is not None else "")
            + f"\n\nscore {res.score:.3f} (peak cosine), spread {res.spread * 100:.1f} cm: {conf}"
            + f"\n\nbackbone `{pair.backbone}`, {hs.estimator}, T={hs.temperature:g}; "
            + f"match {res.ms:.1f} ms, update {server_ms:.1f} ms (server)"
        )
        log.info("heatmap %s: match %.1f ms, update %.1f ms (server)", sel, res.ms, server_ms)
        self._update_probe()

    # ------------------------------------------------------------------ grounding

    def _ground(self) -> None:
        self._set_frames_visible(True)
        app = self.app
        hs = self.state.heatmap
        data: GroundingViewData | None = None
        if app.task is not None:
            try:
                from gta_core.skills.tasks import ground_task

                task, targets, notes = self._task_for_grounding()
                for n in notes:
                    self.notify("Grounding", n, "blue", 8)
                t0 = time.perf_counter()
                gt = ground_task(
                    task, targets, hs.backbone, progress=False, estimator=hs.estimator, temperature=hs.temperature
                )
                log.info("ground_task %s: %.2fs", task.name, time.perf_counter() - t0)
                data = from_grounded_task(gt)
                for w in getattr(gt, "warnings", []) or []:
                    self.notify("Grounding warning", str(w), "yellow", 10)
            except ImportError:
                data = None
        if data is None:
            if self.ref is None or self.tgt is None:
                raise GTAError("load a reference and a target first")
            kps = self.state.annotation.keypoints
            if not kps:
                raise GTAError("annotate at least one reference keypoint (or load the reference's keypoints) first")
            pair = app.features.get(
                hs.backbone, self.state.reference, self.ref.frame, self.state.target, self.tgt.frame
            )
            from gta_core.correspondence import match

            matches = match(
                pair.ref, dict(kps), pair.tgt, self.tgt.frame, estimator=hs.estimator, temperature=hs.temperature
            )
            data = from_transfer(matches)
            why = app.task_error or "no task loaded"
            self.notify("Grounding", f"Task grounding unavailable ({why}); showing keypoint transfer.", "yellow", 6)
        self.grounding = data
        self._draw_grounding(data)

    def _task_for_grounding(self) -> tuple[Any, dict[str, Any], list[str]]:
        """The loaded task with this tab's frames: its target for the object of that class, and its
        annotation as that object's reference when every required keypoint is placed."""
        import dataclasses

        task = self.app.task
        targets: dict[str, Any] = {}
        notes: list[str] = []
        objs = dict(task.objects)

        def cls_of(lf: LoadedFrame | None) -> str:
            return lf.entry.cls if lf is not None else ""

        for name, spec in task.objects.items():
            if self.tgt is not None and self.tgt.frame.has_depth and cls_of(self.tgt) == spec.cls:
                targets[name] = self.tgt.frame
            if self.ref is not None and cls_of(self.ref) == spec.cls:
                kps = self.state.annotation.keypoints
                missing = [k for k in spec.keypoint_names if k not in kps]
                if missing:
                    notes.append(
                        f"{name}: using the task's reference keypoints (annotate {', '.join(missing)} to use yours)"
                    )
                    continue
                path = self.app.workspace / "keypoints" / f"task_{scene_views_safe(name)}.json"
                write_json(path, {"keypoints": {k: {"pixel": [float(x) for x in kps[k]]} for k in spec.keypoint_names}})
                objs[name] = dataclasses.replace(spec, reference_frame=self.ref.entry.path, reference_keypoints=path)
                notes.append(f"{name}: grounding your annotation of {self.ref.entry.label}")
        if self.tgt is not None and not targets:
            notes.append(
                f"target {self.tgt.entry.label} is not of a class in task '{task.name}' "
                f"({', '.join(sorted({o.cls for o in task.objects.values()}))}): grounding on the task's own targets"
            )
        return dataclasses.replace(task, objects=objs), targets, notes

    def _draw_grounding(self, data: GroundingViewData) -> None:
        sc = self.client.scene
        try:
            sc.remove_by_name("/grounding")
        except Exception:  # noqa: BLE001
            pass
        self.groups["/grounding"] = sc.add_frame("/grounding", show_axes=False)
        for i, kp in enumerate(data.keypoints):
            col = LOW_CONF_RGB if kp.low_confidence else KEYPOINT_RGB
            sc.add_icosphere(f"/grounding/kp{i}", 0.008, col, position=tuple(kp.point))
            text = f"{kp.name} ({kp.score:.2f})" + (" LOW CONFIDENCE" if kp.low_confidence else "")
            sc.add_label(f"/grounding/kp{i}_label", text, position=tuple(kp.point + [0, 0, 0.02]))
        if data.axes:
            segs = np.stack([np.stack([a.origin, a.origin + 0.08 * a.vector]) for a in data.axes]).astype(np.float32)
            cols = np.array(
                [
                    TRANSLATIONAL_RGB
                    if a.kind == "translational"
                    else ROTATIONAL_RGB
                    if a.kind == "rotational"
                    else OTHER_RGB
                    for a in data.axes
                ],
                dtype=np.uint8,
            )
            sc.add_arrows("/grounding/axes", segs, cols, shaft_radius=0.002, head_radius=0.005, head_length=0.012)
            for i, a in enumerate(data.axes):
                sc.add_label(f"/grounding/ax{i}_label", a.name, position=tuple(a.origin + 0.085 * a.vector))
        low = [k.name for k in data.keypoints if k.low_confidence]
        legend = (
            "<span style='color:rgb(245,130,32)'>■ translational</span> "
            "<span style='color:rgb(140,80,220)'>■ rotational</span> "
            "<span style='color:rgb(120,120,120)'>■ other axis</span>"
        )
        self.ground_md.content = (
            f"**Source:** {data.source}\n\n{legend}\n\n"
            + (f"**Low confidence:** {', '.join(low)}\n\n" if low else "")
            + data.table_markdown()
        )
        self._update_probe()

    # ------------------------------------------------------------------ preview

    def _ensure_robot(self) -> None:
        if self.urdf_view is not None:
            return
        urdf_path = self.app.cfg.sample_root / "robot" / "gp4.urdf"
        if not urdf_path.is_file():
            raise GTAError(f"{urdf_path}: robot description missing")
        import yourdfpy
        from viser.extras import ViserUrdf

        if self.app.urdf is None:
            self.app.urdf = yourdfpy.URDF.load(str(urdf_path))
        self.urdf_view = ViserUrdf(self.client, self.app.urdf, root_node_name="/robot")
        self.urdf_view.update_cfg(np.zeros(len(self.urdf_view.get_actuated_joint_names())))

    def _rollout(self) -> None:
        self._ensure_robot()
        try:
            from gta_core.robot import rollout as rollout_mod
        except ImportError:
            self.steps_md.content = "_The rollout is not available yet (gta_core.robot.rollout)._"
            self.notify("Preview", "the robot rollout is not available yet; showing the GP4 at home", "yellow", 6)
            return
        if self.grounding is None:
            self._ground()
        assert self.grounding is not None
        traj = None
        raw = self.grounding.raw
        if raw is not None and hasattr(rollout_mod, "rollout_task"):
            traj = rollout_mod.rollout_task(raw)
        if traj is None:
            traj = self._fallback_rollout(rollout_mod)
        self.trajectory = traj
        self._show_rollout(traj)

    def _fallback_rollout(self, rollout_mod: Any) -> Any:
        """Without task rollouts: move the TCP to 8 cm above the first grounded keypoint."""
        from gta_core.skills.controllers import PosAlign

        data = self.grounding
        if data is None or not data.keypoints:
            raise GTAError("nothing grounded to preview: ground the task (or annotate keypoints) first")
        kp = data.keypoints[0]
        obj = rollout_mod.RolloutObject("target", points={"kp": kp.point})
        step = rollout_mod.RolloutStep(
            f"approach {kp.name}", [PosAlign("gripper.tcp", "target.kp", theta=0.08, alpha="world.z")], timeout=6.0
        )
        self.notify("Preview", "task rollout unavailable: previewing an approach to the first keypoint", "yellow", 6)
        return rollout_mod.rollout([step], [obj])

    def _show_rollout(self, traj: Any) -> None:
        t = np.asarray(traj.t, dtype=float)
        self.time_sl.max = float(max(t[-1], 0.01))
        self.time_sl.step = float(max(t[-1] / 200, 0.01))
        lines = []
        for st in traj.steps:
            ok = "[ok]" if st.success else "[FAILED]"
            lines.append(f"- {ok} **{st.name}**" + ("" if st.success else f": {st.reason}"))
        failed = getattr(traj, "failed_step", None)
        failed = failed() if callable(failed) else failed
        if failed is not None:
            self.notify("Step failed", f"{failed.name}: {failed.reason}", "red", None)
        self.steps_md.content = "**Steps**\n\n" + "\n".join(lines) + f"\n\nduration {t[-1]:.2f} s, {len(t)} samples"
        try:
            import tempfile

            from gta_core.robot.plot import plot_trajectory

            with tempfile.TemporaryDirectory() as d:
                png = plot_trajectory(traj, Path(d) / "plot.png", title="rollout")
                import cv2

                img = cv2.cvtColor(cv2.imread(str(png)), cv2.COLOR_BGR2RGB)
            self.plot_img.image = img[::2, ::2]
        except Exception as e:  # noqa: BLE001 - a plot failure must not hide the rollout
            log.warning("plot failed: %s", e)
        self._draw_tool_clouds()
        self._set_frames_visible(bool(self.frames_cb.value))
        self._preview_camera()
        self._show_time(0.0)
        self.state.playing = True
        self._start_player()

    def _preview_camera(self) -> None:
        """Look at the robot and the task objects from the front left."""
        objs = getattr(self.grounding.raw, "objects", {}) if self.grounding else {}
        pts = [np.asarray(o.cloud) for o in (objs or {}).values() if getattr(o, "cloud", None) is not None]
        c = np.concatenate(pts).mean(axis=0) if pts and sum(len(p) for p in pts) else np.array([0.4, 0.05, 0.0])
        target = np.array([0.5 * c[0], 0.5 * c[1], 0.18])  # between the robot base and the objects
        self.client.camera.up_direction = (0.0, 0.0, 1.0)
        self.client.camera.position = tuple(float(x) for x in target + np.array([0.75, -0.75, 0.45]))
        self.client.camera.look_at = tuple(float(x) for x in target)

    def _set_frames_visible(self, on: bool) -> None:
        """Show or hide the camera frames' clouds and images (hidden while previewing)."""
        for h in self.groups.values():
            h.visible = on

    def _draw_tool_clouds(self) -> None:
        """Grounded object clouds, each under its own node so it can follow the gripper."""
        raw = self.grounding.raw if self.grounding else None
        objects = getattr(raw, "objects", {}) or {}
        for name, obj in objects.items() if isinstance(objects, dict) else []:
            cloud = getattr(obj, "cloud", None)
            if cloud is None or len(cloud) == 0:
                continue
            cols = getattr(obj, "colors", None)
            cols = cols if cols is not None else np.full((len(cloud), 3), 200, np.uint8)
            keep = _dense(np.asarray(cloud, np.float64))  # drop depth-noise speckles around the object
            cloud, cols = np.asarray(cloud)[keep], np.asarray(cols)[keep]
            self.preview_handles[name] = self.client.scene.add_point_cloud(
                f"/preview/{scene_views_safe(name)}",
                np.asarray(cloud, np.float32),
                np.asarray(cols, np.uint8),
                point_size=0.003,
            )

    def _start_player(self) -> None:
        if self._play_thread is not None and self._play_thread.is_alive():
            return

        def loop() -> None:
            last = time.perf_counter()
            while self.client.client_id in self.app.sessions and self.trajectory is not None:
                time.sleep(1 / 30)
                now = time.perf_counter()
                if self.state.playing:
                    t_end = float(self.trajectory.t[-1])
                    t = self.state.preview_time + (now - last)
                    if t > t_end:
                        t = t_end
                        self.state.playing = False
                    self.guarded("Preview", self._show_time, t)
                    self.time_sl.value = round(t, 3)
                last = now

        self._play_thread = threading.Thread(target=loop, daemon=True, name=f"gta-play-{self.client.client_id}")
        self._play_thread.start()

    def _toggle_play(self) -> None:
        if self.trajectory is None:
            raise GTAError("run the rollout first")
        if not self.state.playing and self.state.preview_time >= float(self.trajectory.t[-1]) - 1e-6:
            self.state.preview_time = 0.0
        self.state.playing = not self.state.playing
        self._start_player()

    def _show_time(self, t: float) -> None:
        self.state.preview_time = float(t)
        traj = self.trajectory
        if traj is None or self.urdf_view is None:
            return
        ts = np.asarray(traj.t, dtype=float)
        i = int(np.clip(np.searchsorted(ts, t), 0, len(ts) - 1))
        names = list(self.urdf_view.get_actuated_joint_names())
        cfg = np.zeros(len(names))
        for j, jn in enumerate(traj.joint_names):
            if jn in names:
                cfg[names.index(jn)] = traj.q[i, j]
        grip = getattr(traj, "gripper", None)
        for k, jn in enumerate(names):
            if "finger" in jn and grip is not None:
                cfg[k] = float(grip[i])
        self.urdf_view.update_cfg(cfg)
        for name, poses in (getattr(traj, "objects", {}) or {}).items():
            h = self.preview_handles.get(name)
            if h is not None:
                T = np.asarray(poses[i])
                self.tool_moved = max(getattr(self, "tool_moved", 0.0), float(np.linalg.norm(T[:3, 3])))
                h.wxyz = scene_views.rot_to_wxyz(T[:3, :3])
                h.position = tuple(float(x) for x in T[:3, 3])
        self.preview_frames = getattr(self, "preview_frames", 0) + 1
        self._update_probe()

    # ------------------------------------------------------------------ test hooks

    def _screen(self, p: np.ndarray) -> list[float] | None:
        try:
            return project_to_screen(self.client.camera, p)
        except (AssertionError, AttributeError, ValueError):
            return None

    def _update_probe(self) -> None:
        """With GTA_APP_TEST_HOOKS=1: publish screen positions of scene targets for browser tests."""
        if not self.app.cfg.test_hooks:
            return
        info: dict[str, Any] = {
            "keypoints": list(self.state.annotation.keypoints),
            "heatmaps": self.heat_count,
            "heatmap_ms": self.last_heatmap_ms,
            "axes": len(self.grounding.axes) if self.grounding else 0,
            "preview_time": self.state.preview_time,
            "preview_frames": getattr(self, "preview_frames", 0),
            "playing": self.state.playing,
            "tool_moved": getattr(self, "tool_moved", 0.0),
            "target": self.state.target,
        }
        if self.ref and self.ref.cloud is not None:
            pts = self.ref.cloud.points + self.ref_offset
            obj = pts[self.ref.cloud.points[:, 2] > 0.008]  # a point on the object, not the table
            c = np.median(obj if len(obj) > 20 else pts, axis=0)
            j = int(np.argmin(np.linalg.norm(pts - c, axis=1)))
            info["ref_point"] = pts[j].tolist()
            info["ref_screen"] = self._screen(pts[j])
        self.probe_md.content = "PROBE " + json.dumps(info)


def project_to_screen(camera: Any, p: np.ndarray) -> list[float] | None:
    """Normalised screen position (0..1, OpenCV: origin top-left) of world point p for a viser camera."""
    from scipy.spatial.transform import Rotation

    w, x, y, z = (float(a) for a in camera.wxyz)
    R = Rotation.from_quat([x, y, z, w]).as_matrix()
    pc = R.T @ (np.asarray(p, dtype=np.float64) - np.asarray(camera.position, dtype=np.float64))
    if pc[2] <= 0:
        return None
    t = np.tan(float(camera.fov) / 2)
    return [0.5 + pc[0] / pc[2] / (2 * t * float(camera.aspect)), 0.5 + pc[1] / pc[2] / (2 * t)]


def _dense(points: np.ndarray, radius: float = 0.006, min_neighbours: int = 4) -> np.ndarray:
    """(N,) bool: points with at least ``min_neighbours`` others within ``radius`` metres (display only)."""
    if len(points) < 50:
        return np.ones(len(points), dtype=bool)
    from scipy.spatial import cKDTree

    counts = cKDTree(points).query_ball_point(points, radius, return_length=True)
    keep = np.asarray(counts) > min_neighbours
    return keep if keep.sum() >= 0.3 * len(points) else np.ones(len(points), dtype=bool)


def scene_views_safe(name: str) -> str:
    import re

    return re.sub(r"[^A-Za-z0-9_\-]+", "_", str(name))[:80] or "x"


def run_app(cfg: AppConfig) -> None:
    """Start the app and block until interrupted."""
    logging.basicConfig(level=os.environ.get("GTA_LOG", "INFO"), format="%(asctime)s %(name)s %(message)s")
    GTAApp(cfg).serve_forever()
