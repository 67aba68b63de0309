"""Per-client view state and the annotation model with undo.

Every browser tab is a viser client with its own :class:`ClientState` (which frames
it shows, its keypoints in progress, the selected keypoint, the heatmap settings,
the preview time). Loaded frames and cached features are shared read-only between
clients (see :mod:`app.web.catalog`); nothing here is shared.

Keypoints are pixels ``[u, v]`` in the reference image. An :class:`Annotation` keeps
them in insertion order and records every edit on an undo stack, so ``undo()``
reverts add, move, rename and delete alike. Work in progress is autosaved by
:class:`StateStore` into the app's workspace (atomically, via :mod:`gta_core.io`), under the
browser's session token, and restored only when that session reconnects: a new session never
sees another session's work.
"""

from __future__ import annotations

import json
import re
import threading
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gta_core.errors import KeypointsError
from gta_core.io import write_json
from gta_core.scene import parse_keypoints

ESTIMATORS = ("argmax", "soft-argmax", "windowed")
#: Backbones the app offers (``auto`` resolves to the best one whose weights are present).
BACKBONES = ("auto", "geometry", "geometry-sift", "sift", "dinov2", "sd", "sd-dino")

_NAME_RE = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")
_TOKEN_RE = re.compile(r"^[0-9a-f]{16,64}$")


def check_keypoint_name(name: str) -> str:
    """Return ``name`` stripped, or raise :class:`KeypointsError` if it is not a valid keypoint name."""
    name = (name or "").strip()
    if not _NAME_RE.match(name):
        raise KeypointsError(
            f"keypoint name {name!r} is not valid: use 1-64 letters, digits, '_', '-' or '.' (e.g. 'tip')"
        )
    return name


@dataclass
class Annotation:
    """Named reference keypoints (pixels ``[u, v]``) with an undo stack.

    Attributes:
        keypoints: name -> (2,) float pixel, in insertion order.
        history: snapshots taken before each edit (most recent last).
    """

    keypoints: dict[str, np.ndarray] = field(default_factory=dict)
    history: list[dict[str, np.ndarray]] = field(default_factory=list)
    max_history: int = 200

    def _push(self) -> None:
        self.history.append({k: v.copy() for k, v in self.keypoints.items()})
        if len(self.history) > self.max_history:
            del self.history[0]

    @staticmethod
    def _pixel(uv: Iterable[float]) -> np.ndarray:
        a = np.asarray(list(uv), dtype=np.float64).reshape(-1)
        if a.shape != (2,) or not np.isfinite(a).all():
            raise KeypointsError(f"a keypoint pixel must be two finite numbers [u, v], got {a.tolist()}")
        return a

    def set(self, name: str, uv: Iterable[float]) -> None:
        """Add keypoint ``name`` at pixel ``uv`` or move it there if it exists."""
        name = check_keypoint_name(name)
        px = self._pixel(uv)
        self._push()
        self.keypoints[name] = px

    def move(self, name: str, uv: Iterable[float]) -> None:
        """Move an existing keypoint."""
        if name not in self.keypoints:
            raise KeypointsError(f"no keypoint named '{name}' to move (have: {', '.join(self.keypoints) or 'none'})")
        self.set(name, uv)

    def rename(self, old: str, new: str) -> None:
        """Rename keypoint ``old`` to ``new``, keeping its position in the list."""
        new = check_keypoint_name(new)
        if old not in self.keypoints:
            raise KeypointsError(f"no keypoint named '{old}' to rename")
        if new == old:
            return
        if new in self.keypoints:
            raise KeypointsError(f"cannot rename '{old}' to '{new}': a keypoint with that name exists")
        self._push()
        self.keypoints = {(new if k == old else k): v for k, v in self.keypoints.items()}

    def delete(self, name: str) -> None:
        if name not in self.keypoints:
            raise KeypointsError(f"no keypoint named '{name}' to delete")
        self._push()
        del self.keypoints[name]

    def clear(self) -> None:
        if self.keypoints:
            self._push()
            self.keypoints = {}

    def replace(self, keypoints: dict[str, np.ndarray]) -> None:
        """Replace all keypoints (e.g. after loading a file); undoable."""
        clean = {check_keypoint_name(k): self._pixel(v) for k, v in keypoints.items()}
        self._push()
        self.keypoints = clean

    def undo(self) -> bool:
        """Revert the last edit; False when there is nothing to undo."""
        if not self.history:
            return False
        self.keypoints = self.history.pop()
        return True

    def next_required(self, required: Iterable[str]) -> str | None:
        """The first required name not annotated yet (None when all are done)."""
        for name in required:
            if name not in self.keypoints:
                return name
        return None

    def to_json(self, extra: dict[str, Any] | None = None) -> dict[str, Any]:
        """The keypoints-file contract: ``{"keypoints": {name: {"pixel": [u, v]}}}``."""
        doc: dict[str, Any] = {
            "keypoints": {k: {"pixel": [float(v[0]), float(v[1])]} for k, v in self.keypoints.items()}
        }
        if extra:
            doc.update(extra)
        return doc

    @staticmethod
    def parse(data: Any, where: str = "keypoints") -> dict[str, np.ndarray]:
        """Parse keypoints-file JSON (raises :class:`KeypointsError`)."""
        return parse_keypoints(data, where)


@dataclass
class HeatmapSettings:
    backbone: str = "auto"
    temperature: float = 0.01
    estimator: str = "soft-argmax"


@dataclass
class ClientState:
    """Everything one browser tab sees and edits.

    Attributes:
        client_id: the viser client id.
        reference: catalog key of the reference frame.
        target: catalog key of the target frame.
        annotation: keypoints in progress on the reference.
        selected: the keypoint whose heatmap is shown, if any.
        heatmap: backbone, temperature and estimator.
        preview_time: playback time of the rollout, seconds.
        playing: whether the preview is playing.
        token: the browser's session token (kept in its localStorage), "" until known.
        work: reference key -> keypoints in progress on that reference, for this token.
    """

    client_id: int
    token: str = ""
    work: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    reference: str = ""
    target: str = ""
    annotation: Annotation = field(default_factory=Annotation)
    selected: str | None = None
    heatmap: HeatmapSettings = field(default_factory=HeatmapSettings)
    preview_time: float = 0.0
    playing: bool = False
    last_node_click: tuple[float, tuple[float, ...]] | None = None


def _safe_stem(key: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.\-]+", "_", key).strip("._")[:120] or "frame"


class StateStore:
    """Per-client states keyed by client id, with per-session autosave into ``workspace/autosave/<token>``.

    Thread-safe: viser runs callbacks on a thread pool.
    """

    def __init__(self, workspace: Path) -> None:
        self.workspace = Path(workspace)
        self.autosave_dir = self.workspace / "autosave"
        self._states: dict[int, ClientState] = {}
        self._lock = threading.RLock()

    def get(self, client_id: int) -> ClientState:
        with self._lock:
            if client_id not in self._states:
                self._states[client_id] = ClientState(client_id)
            return self._states[client_id]

    def drop(self, client_id: int) -> None:
        with self._lock:
            self._states.pop(client_id, None)

    def clients(self) -> list[int]:
        with self._lock:
            return list(self._states)

    def autosave_path(self, reference: str, token: str = "") -> Path:
        """Where a session's keypoints in progress on ``reference`` are autosaved.

        ``workspace/autosave/<token>/<reference>.json``: one file per session and reference, so two tabs
        on one reference never share or overwrite each other's work. Without a valid token the path has
        no session folder; :meth:`autosave` never writes there.
        """
        stem = f"{_safe_stem(reference)}.json"
        return self.autosave_dir / token / stem if self.valid_token(token) else self.autosave_dir / stem

    def autosave(self, state: ClientState) -> Path | None:
        """Write the session's keypoints in progress on its reference (atomic); None without token or reference."""
        if not state.reference or not self.valid_token(state.token):
            return None
        path = self.autosave_path(state.reference, state.token)
        return write_json(path, state.annotation.to_json({"reference": state.reference}))

    def open_reference(self, state: ClientState, reference: str) -> dict[str, np.ndarray] | None:
        """Make ``reference`` the state's reference, with this session's own keypoints in progress on it.

        The keypoints come from the session's work (this run) or its autosave (an earlier run), never from
        another session's; the undo history and the selection are cleared. Returns the restored keypoints
        (None or empty when there were none).
        """
        state.reference = reference
        mine = state.work.get(reference)
        restored = mine if mine is not None else self.restore(reference, state.token)
        state.annotation.keypoints = dict(restored) if restored else {}
        state.annotation.history.clear()
        state.selected = None
        return restored

    # Sessions: a browser's token (localStorage) -> its frames, settings and keypoints in progress.

    @staticmethod
    def valid_token(token: Any) -> bool:
        return isinstance(token, str) and bool(_TOKEN_RE.match(token))

    def session_path(self, token: str) -> Path:
        if not self.valid_token(token):
            raise KeypointsError(f"session token {token!r} is not valid (16-64 hex digits)")
        return self.workspace / "sessions" / f"{token}.json"

    def save_session(self, state: ClientState) -> Path | None:
        """Write the client's session (frames, heatmap settings, keypoints per reference) atomically."""
        if not self.valid_token(state.token):
            return None
        if state.reference:
            state.work[state.reference] = {k: v.copy() for k, v in state.annotation.keypoints.items()}
        doc = {
            "reference": state.reference,
            "target": state.target,
            "selected": state.selected,
            "heatmap": {
                "backbone": state.heatmap.backbone,
                "temperature": float(state.heatmap.temperature),
                "estimator": state.heatmap.estimator,
            },
            "work": {
                ref: {"keypoints": {k: {"pixel": [float(v[0]), float(v[1])]} for k, v in kps.items()}}
                for ref, kps in state.work.items()
            },
        }
        return write_json(self.session_path(state.token), doc)

    def load_session(self, token: str, state: ClientState) -> bool:
        """Fill ``state`` from the token's saved session; False when there is none (or it is corrupt)."""
        if not self.valid_token(token):
            return False
        path = self.session_path(token)
        if not path.is_file():
            return False
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            if not isinstance(data, dict):
                return False
            work: dict[str, dict[str, np.ndarray]] = {}
            for ref, doc in (data.get("work") or {}).items():
                kps = doc.get("keypoints") if isinstance(doc, dict) else None
                work[str(ref)] = parse_keypoints(doc, f"{path}: work.{ref}") if kps else {}
            hs = data.get("heatmap") or {}
        except (OSError, ValueError, KeypointsError, AttributeError, TypeError):
            return False
        state.token = token
        state.work = work
        state.reference = str(data.get("reference") or "")
        state.target = str(data.get("target") or "")
        sel = data.get("selected")
        state.selected = str(sel) if isinstance(sel, str) else None
        if isinstance(hs, dict):
            if isinstance(hs.get("backbone"), str):
                state.heatmap.backbone = hs["backbone"]
            t = hs.get("temperature")
            if isinstance(t, int | float) and np.isfinite(t) and t > 0:
                state.heatmap.temperature = float(t)
            if hs.get("estimator") in ESTIMATORS:
                state.heatmap.estimator = hs["estimator"]
        return True

    def restore(self, reference: str, token: str) -> dict[str, np.ndarray] | None:
        """Keypoints the session ``token`` autosaved on ``reference``, or None.

        None when the token is not valid, the session never autosaved this reference, or the file is
        corrupt: another session's work is never returned.
        """
        if not self.valid_token(token):
            return None
        path = self.autosave_path(reference, token)
        if not path.is_file():
            return None
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            if isinstance(data, dict) and data.get("keypoints") == {}:
                return {}
            return parse_keypoints(data, str(path))
        except (OSError, ValueError, KeypointsError):
            return None
