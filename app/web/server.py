"""The GTA Studio web app on viser.

One :class:`GTAApp` holds what all browser tabs share read-only (the frame catalog,
cached features, the loaded task, the robot description); each connected client gets
a :class:`ClientSession` with its own scene, GUI and :class:`~app.web.state.ClientState`.
The session builds one panel per tab (:mod:`app.web.panels`: scenes, annotate, heatmap,
grounding, preview) and wires them together; the panels hold the GUI, the handlers and
the scene nodes. Heavy work (feature extraction, grounding, rollouts) goes through one
server-wide queue (:mod:`app.web.jobs`) with its place in line and a progress bar, so the UI
never freezes; every user error becomes a notification and the server keeps running. The
feature, cloud and robot caches share one byte budget (:mod:`app.web.memory`).

Key concepts:

- a tab's life: give the access token where the server asks for one (:mod:`app.web.access`),
  claim its session (browser token), build the panels, show the first view;
- panels talk through the session state and four events (:mod:`app.web.panels.events`);
- the session's services reach the panels through a :class:`~app.web.panels.PanelContext`:
  ``notify``, ``guarded``, ``background``, ``autosave`` and the test probe;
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
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import viser

from app.web.access import AccessGate, AccessPrompt, client_address, is_loopback
from app.web.bridge import Bridge
from app.web.catalog import Catalog, LoadedFrame
from app.web.heatmap_view import FeatureStore
from app.web.jobs import QUEUED, RUNNING, Job, JobQueue, default_workers
from app.web.memory import DEFAULT_CACHE_MB, MIB, ByteBudget, deep_nbytes, return_large_blocks
from app.web.panels import (
    AnnotatePanel,
    EventBus,
    FrameView,
    GroundingPanel,
    HeatmapPanel,
    Panel,
    PanelContext,
    PreviewPanel,
    SceneGroups,
    ScenesPanel,
    StatusBar,
)
from app.web.panels.quickstart import Progress, QuickStart
from app.web.panels.target_pick import TargetPicker
from app.web.state import BACKBONES, ClientState, StateStore
from app.web.tasks_menu import TaskMenu, required_names
from gta_core.errors import GTAError

log = logging.getLogger("gta.app")

ROOT = Path(__file__).resolve().parents[2]
STATIC = ROOT / "static"
SAMPLE_DATA = ROOT / "sample_data"
BRAND_RGB = (16, 122, 140)
#: localStorage key of the browser's session token.
TOKEN_KEY = "gta-studio-session"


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
    #: The access token (None: no gate; see :mod:`app.web.access`) and where it came from.
    token: str | None = None
    token_source: str = "loopback"
    #: Heavy jobs that run at once, server-wide (None: 1 on CPU, 2 with a CUDA GPU).
    workers: int | None = None
    #: The one byte budget of the feature, cloud and robot caches, MiB.
    cache_mb: float = DEFAULT_CACHE_MB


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
        self.cache = ByteBudget(int(cfg.cache_mb * MIB))
        self.gate = AccessGate(cfg.token)
        self.catalog = Catalog(cfg.sample_root, cfg.max_points, self.cache)
        if cfg.reference is not None:
            self.catalog.add_dir("cli:reference", cfg.reference, "reference", f"{Path(cfg.reference).name} (cli)")
        if cfg.target is not None:
            self.catalog.add_dir("cli:target", cfg.target, "target", f"{Path(cfg.target).name} (cli)")
        self.store = StateStore(self.workspace)
        self.features = FeatureStore(self.cache)
        self.jobs = JobQueue(cfg.workers or default_workers())
        self.pool = self.jobs  # the older name, for callers that wait on it (``pool.shutdown(wait=True)``)
        self.task: Any = None
        self.task_error: str | None = None
        self.task_path = cfg.task or self._default_task()
        self._load_task()
        self.task_menu = TaskMenu(cfg.sample_root, cfg.task)
        self.sessions: dict[int, ClientSession] = {}
        self.server = viser.ViserServer(host=cfg.host, port=cfg.port, label="GTA Studio", verbose=False)
        self._configure_theme(self.server)
        self.server.scene.set_up_direction("+z")
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)

    # ------------------------------------------------------------------ shared

    @property
    def urdf(self) -> Any:
        """The robot description the preview draws (a yourdfpy URDF of ``sample_root/robot/gp4.urdf``).

        It lives in the memory budget under ``("robot", "display")`` and is loaded again on demand after an
        eviction, so it is never None while the file exists.
        """
        path = self.cfg.sample_root / "robot" / "gp4.urdf"
        if not path.is_file():
            return self.cache.get(("robot", "display"))

        def load() -> Any:
            import yourdfpy

            return yourdfpy.URDF.load(str(path))

        return self.cache.get_or_put(("robot", "display"), load)

    @urdf.setter
    def urdf(self, value: Any) -> None:
        if value is None:
            self.cache.discard(("robot", "display"))
        else:
            self.cache.put(("robot", "display"), value, deep_nbytes(value))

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
        return required_names(self.task, lf)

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
        self.jobs.cancel_owner(client.client_id)
        sess = self.sessions.pop(client.client_id, None)
        if sess is not None:
            sess.autosave()
        self.store.drop(client.client_id)

    def serving_line(self) -> str:
        """``GTA Studio serving on http://H:P/``, with ``(access token: T)`` when there is a gate."""
        line = f"GTA Studio serving on http://{self.cfg.host}:{self.server.get_port()}/"
        if self.cfg.token is not None:
            shown = self.cfg.token if self.cfg.token_source != "GTA_APP_TOKEN" else "from GTA_APP_TOKEN"
            line += f" (access token: {shown})"
        elif not is_loopback(self.cfg.host):
            line += " (NO access token: anyone who reaches this port can use the app)"
        return line

    def serve_forever(self) -> None:
        print(self.serving_line(), flush=True)
        print(
            f"workspace: {self.workspace}; {self.jobs.workers} worker(s); cache budget {self.cfg.cache_mb:g} MB",
            flush=True,
        )
        try:
            while True:
                time.sleep(3600)
        except KeyboardInterrupt:
            pass
        finally:
            self.server.stop()


class ClientSession:
    """One browser tab: it claims the tab's session, builds the panels and wires them together.

    The session offers the panels its services (notifications, guarded handlers, background work,
    autosave, the test probe) through a :class:`~app.web.panels.PanelContext`; the panels talk to one
    another only through the session state and the events of :mod:`app.web.panels.events`.
    """

    def __init__(self, app: GTAApp, client: viser.ClientHandle) -> None:
        self.app = app
        self.client = client
        self.state: ClientState = app.store.get(client.client_id)
        self.state.heatmap.backbone = app.cfg.backbone
        self.lock = threading.RLock()
        self.panels: list[Panel] = []
        self.probe_md: Any = None
        self.ctx: PanelContext | None = None
        self.restored = False
        self.prompt: AccessPrompt | None = None
        self._live_jobs: list[Job] = []  # this tab's queued and running jobs, oldest first
        self._ended_jobs: weakref.WeakSet[Job] = weakref.WeakSet()
        self._jobs_lock = threading.RLock()
        if app.gate.required:  # nothing of the app (no scene, panel, upload or job) before the token
            self.prompt = AccessPrompt(client, app.gate, client_address(app.server, client.client_id), self._start)
        else:
            self._start()

    def _start(self) -> None:
        """Claim the tab's session and open the app (right away, or once the access token was given)."""
        self.prompt = None
        self.restored = self._claim_token()
        self._open()

    def _open(self) -> None:
        """Build the panels in their tabs, wire them, and show the first view."""
        client, gui = self.client, self.client.gui
        status = StatusBar(gui)
        ctx = PanelContext(
            app=self.app,
            client=client,
            state=self.state,
            events=EventBus(),
            lock=self.lock,
            frames=FrameView(),
            groups=SceneGroups(client.scene),
            status=status,
            notify=self.notify,
            guarded=self.guarded,
            background=self.background,
            autosave=self.autosave,
            update_probe=self.update_probe,
        )
        self.ctx = ctx
        self.quickstart = QuickStart(gui, self._progress)
        # The first tab is the one that opens: Annotate, unless this session comes back with keypoints.
        annotate_first = not self._comes_back_with_keypoints()
        tabs = gui.add_tab_group()
        tab_scenes = tabs.add_tab(ScenesPanel.tab[0]) if not annotate_first else None
        with tabs.add_tab(AnnotatePanel.tab[0]):
            annotate = AnnotatePanel(ctx)
        with tab_scenes or tabs.add_tab(ScenesPanel.tab[0]):
            scenes = ScenesPanel(ctx)
        with tabs.add_tab(HeatmapPanel.tab[0]):
            heatmap = HeatmapPanel(ctx)
        with tabs.add_tab(GroundingPanel.tab[0]):
            grounding = GroundingPanel(ctx)
        with tabs.add_tab(PreviewPanel.tab[0]):
            preview = PreviewPanel(ctx, ground=grounding.ground)
        self.panels = [scenes, annotate, heatmap, grounding, preview]
        scenes.reference_image_click = annotate.on_image_click
        picker = TargetPicker(ctx)
        annotate.target_click, annotate.target_hit = picker.pick, picker.hit
        gui.add_button("Help", icon=viser.Icon.HELP).on_click(lambda _: self._help())
        self.bridge = Bridge(gui, on_time=preview.jump_to, on_tab=preview.on_tab)
        self.probe_md = gui.add_markdown("", visible=self.app.cfg.test_hooks)
        heatmap.show_backbone()
        client.scene.set_up_direction("+z")
        scenes.add_groups()
        annotate.listen_to_clicks()
        scenes.open_first(self.restored)
        if self.app.cfg.test_hooks:
            client.camera.on_update(lambda _: self.update_probe())
        self.quickstart.refresh()

    def _comes_back_with_keypoints(self) -> bool:
        """Whether this (restored) session's reference already has keypoints: then the Scenes tab opens first."""
        ref = self.state.reference
        if not self.restored or not ref:
            return False
        try:
            kps = self.state.work.get(ref) or self.app.store.restore(ref, self.state.token)
        except (GTAError, OSError):
            return False
        return bool(kps)

    def _progress(self) -> Progress:
        """How far this tab got through the quick start's four steps."""
        p = {type(x).__name__: x for x in self.panels}
        heat, ground, prev = p.get("HeatmapPanel"), p.get("GroundingPanel"), p.get("PreviewPanel")
        return Progress(
            keypoints=len(self.state.annotation.keypoints),
            heatmaps=heat.count if heat is not None else 0,
            grounded=ground is not None and ground.data is not None,
            rolled_out=prev is not None and prev.trajectory is not None,
        )

    # ------------------------------------------------------------------ services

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

    def background(self, what: str, fn: Any, *args: Any) -> Job:
        """Queue fn as one of this tab's heavy jobs (the server-wide queue); its place in line and a
        progress bar show above the tabs; errors become notifications.

        Raises:
            GTAError: the tab has not opened yet (no access token given).
        """
        if self.ctx is None:
            raise GTAError("enter the access token first")
        status = self.ctx.status

        def on_change(job: Job) -> None:
            # Called by the queue from any thread, holding no lock of the queue or of another tab. The job's
            # state is read now (it only moves forward), so a late report of an earlier state changes nothing.
            with self._jobs_lock:
                live = job.state in (QUEUED, RUNNING)
                if live and job not in self._live_jobs and job not in self._ended_jobs:
                    self._live_jobs.append(job)
                elif not live:
                    self._ended_jobs.add(job)
                    if job in self._live_jobs:
                        self._live_jobs.remove(job)
                shown = next(iter(self._live_jobs), None)
                if shown is None:
                    status.idle()
                elif shown.state == RUNNING:
                    status.busy(shown.what)
                else:
                    status.queued(shown.what, shown.position)

        return self.app.jobs.submit(self.client.client_id, what, lambda: self.guarded(what, fn, *args), on_change)

    def autosave(self) -> None:
        if not self.state.token:  # no session claimed (no access token given yet): nothing to save
            return
        try:
            self.app.store.autosave(self.state)
            self.app.store.save_session(self.state)
        except (GTAError, OSError) as e:
            log.warning("autosave failed: %s", e)

    def _help(self) -> None:
        p = STATIC / "help.md"
        text = p.read_text(encoding="utf-8") if p.is_file() else "GTA Studio help is missing (static/help.md)."
        with self.client.gui.add_modal("GTA Studio help") as modal:
            self.client.gui.add_markdown(text)
            again = self.client.gui.add_button("Show the quick start", icon=viser.Icon.LIST_CHECK)
            self.client.gui.add_button("Close").on_click(lambda _: modal.close())

        def show_quickstart(_: Any) -> None:
            self.quickstart.show(True)
            modal.close()

        again.on_click(show_quickstart)

    def update_probe(self) -> None:
        """Re-mark the quick start; with GTA_APP_TEST_HOOKS=1, publish what the browser tests check."""
        qs = getattr(self, "quickstart", None)
        if qs is not None and self.panels:
            qs.refresh()
        if not self.app.cfg.test_hooks or self.probe_md is None:
            return
        info: dict[str, Any] = {}
        for panel in self.panels:
            info.update(panel.probe())
        info["cache"] = self.app.cache.stats()
        self.probe_md.content = "PROBE " + json.dumps(info)


def run_app(cfg: AppConfig) -> None:
    """Start the app and block until interrupted."""
    logging.basicConfig(level=os.environ.get("GTA_LOG", "INFO"), format="%(asctime)s %(name)s %(message)s")
    return_large_blocks()  # evicted cache entries give their memory back (see app.web.memory)
    GTAApp(cfg).serve_forever()
