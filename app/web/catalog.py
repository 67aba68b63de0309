"""Frames the app can show, shared read-only between clients.

Clients pick frames by an opaque *key* from a dropdown (``sample:spatula/reference_0``,
``cli:reference``, ``upload:3``); they never send a server path. The catalog is built
from ``sample_data/index.json`` (or a scan of ``sample_data`` when there is no index),
the frame directories given on the command line, and uploads. Loaded frames and their clouds
are cached in the app's memory budget (:class:`app.web.memory.ByteBudget`, under
``("frame", key)``), least recently used out first; an evicted frame (an upload too) is loaded
again from its directory on its next use. Clouds are downsampled to at most ``max_points``
points (uint8 colours).
"""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.web.memory import DEFAULT_CACHE_MB, MIB, ByteBudget
from gta_core.errors import FrameError
from gta_core.scene import Frame, load_frame

#: Hard cap on points sent to the browser for one cloud.
MAX_POINTS_LIMIT = 100_000


@dataclass
class FrameEntry:
    """One selectable frame.

    Attributes:
        key: opaque id shown to clients.
        label: human-readable name for the dropdown.
        path: frame directory on the server (never sent to clients).
        role: ``reference``, ``target`` or ``any``.
        cls: object class, when known (``spatula``...).
    """

    key: str
    label: str
    path: Path
    role: str = "any"
    cls: str = ""


@dataclass
class Cloud:
    """A downsampled coloured cloud of a frame.

    Attributes:
        points: (N, 3) float32 world metres.
        colors: (N, 3) uint8 RGB.
        pixels: (N, 2) int [u, v] pixel of each point.
    """

    points: np.ndarray
    colors: np.ndarray
    pixels: np.ndarray


@dataclass
class LoadedFrame:
    entry: FrameEntry
    frame: Frame
    cloud: Cloud | None
    gt: dict[str, Any] = field(default_factory=dict)


def _read_index(root: Path) -> list[FrameEntry]:
    index = root / "index.json"
    entries: list[FrameEntry] = []
    if index.is_file():
        try:
            data = json.loads(index.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            data = None
        rows = data.get("frames", data.get("entries", [])) if isinstance(data, dict) else data
        if isinstance(rows, list):
            for row in rows:
                if not isinstance(row, dict) or not isinstance(row.get("path"), str):
                    continue
                rel = row["path"]
                p = (root / rel).resolve()
                if root.resolve() not in p.parents or not (p / "color.png").is_file():
                    continue
                entries.append(
                    FrameEntry(f"sample:{rel}", rel, p, str(row.get("role", "any")), str(row.get("class", "")))
                )
    if not entries and root.is_dir():
        for cam in sorted(root.glob("*/*/camera.json")):
            d = cam.parent
            rel = f"{d.parent.name}/{d.name}"
            role = "reference" if d.name.startswith("reference") else "target" if d.name.startswith("target") else "any"
            entries.append(FrameEntry(f"sample:{rel}", rel, d, role, d.parent.name))
    return entries


#: Objects stand on the table plane z = 0 (world convention); points above this are "object".
TABLE_EPS_M = 0.003
#: Table margin kept around the objects in the displayed cloud, metres.
TABLE_MARGIN_M = 0.06


def _display_mask(frame: Frame) -> np.ndarray | None:
    """(H, W) bool: the objects and a margin of table around them, when the frame shows a table at z = 0.

    Frames of a wide table would otherwise spend the point budget on bare table and push the
    reference far to the side. None (keep everything) when there is no such table plane.
    """
    try:
        pts = frame.points_map()
    except Exception:  # noqa: BLE001 - display helper: fall back to the full cloud
        return None
    valid = frame.valid & np.isfinite(pts).all(axis=-1)
    if valid.sum() < 100:
        return None
    z = pts[..., 2]
    table = valid & (np.abs(z) <= TABLE_EPS_M)
    above = valid & (z > TABLE_EPS_M)
    n = int(valid.sum())
    if table.sum() < 0.3 * n or above.sum() < 0.005 * n:
        return None
    import cv2

    # Depth noise grows with range and speckles the far table above z = 0: objects are the
    # above-table pixels that survive a morphological opening.
    solid = cv2.morphologyEx(above.astype(np.uint8), cv2.MORPH_OPEN, np.ones((7, 7), np.uint8)).astype(bool)
    if solid.sum() < 50:
        return None
    xy = pts[solid][:, :2]
    lo, hi = np.percentile(xy, 0.5, axis=0) - TABLE_MARGIN_M, np.percentile(xy, 99.5, axis=0) + TABLE_MARGIN_M
    inside = (pts[..., 0] >= lo[0]) & (pts[..., 0] <= hi[0]) & (pts[..., 1] >= lo[1]) & (pts[..., 1] <= hi[1])
    return valid & inside


class Catalog:
    """Selectable frames and their loaded, downsampled data (thread-safe, shared)."""

    def __init__(self, sample_root: Path | None, max_points: int = 30_000, budget: ByteBudget | None = None) -> None:
        self.max_points = int(min(max(max_points, 100), MAX_POINTS_LIMIT))
        self.entries: dict[str, FrameEntry] = {}
        self.budget = budget if budget is not None else ByteBudget(DEFAULT_CACHE_MB * MIB)
        self._lock = threading.RLock()
        self._uploads = 0
        if sample_root is not None:
            for e in _read_index(Path(sample_root)):
                self.entries[e.key] = e

    def add_dir(self, key: str, path: Path, role: str = "any", label: str | None = None) -> FrameEntry:
        path = Path(path)
        entry = FrameEntry(key, label or path.name, path, role)
        with self._lock:
            self.entries[key] = entry
            self.budget.discard(("frame", key))
        return entry

    def add_upload(self, path: Path, frame: Frame) -> FrameEntry:
        with self._lock:
            self._uploads += 1
            key = f"upload:{self._uploads}"
            entry = FrameEntry(key, f"upload {self._uploads}: {frame.name}", path, "any")
            self.entries[key] = entry
        self.budget.put(("frame", key), self._make(entry, frame))
        return entry

    def choices(self, role: str) -> list[str]:
        """Keys usable for ``role`` (references first for ``reference``; any frame with depth for targets)."""
        with self._lock:
            keys = [k for k, e in self.entries.items() if e.role in (role, "any")]
            return keys or list(self.entries)

    def label(self, key: str) -> str:
        e = self.entries.get(key)
        return e.label if e else key

    def key_for_label(self, label: str) -> str | None:
        for k, e in self.entries.items():
            if e.label == label:
                return k
        return None

    def key_for_path(self, path: Path | str) -> str | None:
        """The key of the entry whose frame directory is ``path`` (resolved), if any."""
        want = Path(path).resolve()
        with self._lock:
            for k, e in self.entries.items():
                if Path(e.path).resolve() == want:
                    return k
        return None

    def get(self, key: str) -> LoadedFrame:
        """The loaded frame for ``key`` (raises FrameError for an unknown key or a bad frame)."""
        hit = self.budget.get(("frame", key))
        if hit is not None:
            return hit
        with self._lock:
            entry = self.entries.get(key)
        if entry is None:
            raise FrameError(f"unknown frame '{key}': pick one from the list")
        return self.budget.put(("frame", key), self._make(entry, load_frame(entry.path)))

    def _make(self, entry: FrameEntry, frame: Frame) -> LoadedFrame:
        cloud = None
        if frame.has_depth:
            pts, cols, px = frame.point_cloud(max_points=self.max_points, mask=_display_mask(frame))
            if len(pts):
                cloud = Cloud(pts.astype(np.float32), np.ascontiguousarray(cols, dtype=np.uint8), px.astype(np.int32))
        gt: dict[str, Any] = {}
        for name in ("gt.json", "keypoints.json"):
            p = entry.path / name
            if p.is_file():
                try:
                    gt = json.loads(p.read_text(encoding="utf-8"))
                    break
                except (OSError, ValueError):
                    gt = {}
        return LoadedFrame(entry, frame, cloud, gt if isinstance(gt, dict) else {})
