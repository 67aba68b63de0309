"""What the panels of one browser tab share, and the small base class every panel derives from.

The session (:class:`app.web.server.ClientSession`) builds one :class:`PanelContext` per tab and
hands it to each panel. Through it a panel reaches the shared app (catalog, features, task, job queue),
its tab's viser client, the session state, the event bus, the frames on show, and the session's
services: notifications, guarded handlers, background work, autosave and the test probe. Nothing
in the context knows a panel.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import viser

from app.web.annotate import ImagePlane
from app.web.catalog import Catalog, LoadedFrame
from app.web.heatmap_view import FeatureStore
from app.web.panels.events import EventBus
from app.web.panels.widgets import StatusBar
from app.web.state import ClientState, StateStore


class AppServices(Protocol):
    """What the panels use of the server-wide app (:class:`app.web.server.GTAApp`), without importing it."""

    workspace: Path
    catalog: Catalog
    store: StateStore
    features: FeatureStore
    task: Any
    task_menu: Any  # app.web.tasks_menu.TaskMenu
    sessions: dict[int, Any]

    def required_names(self, lf: LoadedFrame | None) -> list[str]: ...

    def backbone_status(self, requested: str) -> tuple[str, str]: ...


@dataclass
class FrameView:
    """The frames a tab shows and where the layout put them (written by the Scenes panel).

    Attributes:
        ref: the loaded reference frame, if any.
        tgt: the loaded target frame, if any.
        ref_offset: (3,) metres: the shift that puts the reference cloud beside the target.
        ref_plane: where the reference image lies in the scene.
        tgt_plane: where the target image lies in the scene.
        tgt_object: the target object chosen by a click (:class:`app.web.target_object.TargetObject`), or None.
        task: the task chosen for these frames (a lifted task), or None: keypoint transfer only.
        task_label: that task's entry in the task menu.
    """

    ref: LoadedFrame | None = None
    tgt: LoadedFrame | None = None
    ref_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    ref_plane: ImagePlane | None = None
    tgt_plane: ImagePlane | None = None
    tgt_object: Any = None
    task: Any = None
    task_label: str = "(none)"


class SceneGroups:
    """Top-level scene group nodes (``/target``, ``/reference``, ...), shown or hidden together.

    The preview hides the camera frames in one go; grounding and a new layout show them again.
    """

    def __init__(self, scene: Any) -> None:
        self._scene = scene
        self._nodes: dict[str, Any] = {}

    def add(self, name: str) -> Any:
        """(Re)create the group node ``name`` and return its handle."""
        self._nodes[name] = self._scene.add_frame(name, show_axes=False)
        return self._nodes[name]

    def set_visible(self, on: bool) -> None:
        for handle in self._nodes.values():
            handle.visible = on

    def show(self, name: str, on: bool) -> None:
        """Show or hide one group (nothing happens for a group not created yet)."""
        if name in self._nodes:
            self._nodes[name].visible = on


@dataclass
class PanelContext:
    """One tab's shared pieces; see the module docstring.

    Attributes:
        app: the server's shared data (catalog, feature cache, task, pool, config).
        client: this tab's viser client (its GUI, scene and camera).
        state: this tab's session state.
        events: the bus the panels talk through.
        lock: held while the frames or the annotation change (viser calls handlers on a thread pool).
        frames: the frames on show and their layout.
        groups: the scene's group nodes.
        status: the status lines and progress bar above the tabs.
        notify: ``notify(title, body, color="red", seconds=8.0)``: a notification, also logged.
        guarded: ``guarded(what, fn, *args)``: run fn; any error becomes a notification.
        background: ``background(what, fn, *args)``: queue fn as one of this tab's heavy jobs on the server-wide
            queue (:mod:`app.web.jobs`), with its place in line and a progress bar; returns the job.
        autosave: write the keypoints in progress and the session.
        update_probe: republish the test probe (with ``GTA_APP_TEST_HOOKS=1``).
    """

    app: AppServices
    client: viser.ClientHandle
    state: ClientState
    events: EventBus
    lock: threading.RLock
    frames: FrameView
    groups: SceneGroups
    status: StatusBar
    notify: Callable[..., None]
    guarded: Callable[..., Any]
    background: Callable[..., Any]
    autosave: Callable[[], None]
    update_probe: Callable[[], None]


class Panel:
    """One tab: it builds its GUI in ``__init__`` (inside the tab the session opened for it) and
    keeps its handles, its handlers and its scene nodes.

    ``tab`` is the tab's (title, icon); :meth:`probe` adds the panel's part to the test probe.
    """

    tab: tuple[str, viser.Icon]

    def __init__(self, ctx: PanelContext) -> None:
        self.ctx = ctx

    def on(self, what: str, fn: Callable[..., Any], *args: Any) -> Callable[[Any], Any]:
        """A viser callback that runs ``fn(*args)`` guarded (errors become a notification titled ``what``)."""
        return lambda _event: self.ctx.guarded(what, fn, *args)

    def probe(self) -> dict[str, Any]:
        return {}
