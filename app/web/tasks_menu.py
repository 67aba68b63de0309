"""The task menu: the sample tasks and any ``--task`` file, loaded once and shared by every tab.

A tab's frames take a task only by choice (one dropdown) or because the task names them: the sample
scene (the scraping task's spatula) opens with its task; the user's own frames (from the command line or
uploaded) open with none, unless ``--task`` was given, and then show alone (no sample-task objects).
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

from gta_core.errors import GTAError

#: The menu entry for "no task": grounding shows the plain keypoint transfer.
NO_TASK = "(none: keypoint transfer)"


class TaskMenu:
    """Menu labels -> task files; tasks loaded lazily, cached, thread-safe."""

    def __init__(self, sample_root: Path, extra: Path | None = None) -> None:
        self.paths: dict[str, Path] = {}
        self.extra_label: str | None = None
        if extra is not None:
            self.extra_label = f"{Path(extra).stem} (--task)"
            self.paths[self.extra_label] = Path(extra)
        for p in sorted((Path(sample_root) / "tasks").glob("*.yaml")):
            if self.extra_label is None or p.resolve() != Path(extra).resolve():
                self.paths[f"{p.stem} (sample)"] = p
        self._tasks: dict[str, Any] = {}
        self.errors: dict[str, str] = {}
        self._lock = threading.Lock()

    def labels(self) -> list[str]:
        return [NO_TASK, *self.paths]

    def get(self, label: str) -> Any:
        """The lifted task of menu entry ``label`` (None for :data:`NO_TASK`); raises GTAError for a bad file."""
        if label not in self.paths:
            return None
        with self._lock:
            if label in self._tasks:
                return self._tasks[label]
        from gta_core.skills.tasks import load_task

        try:
            task = load_task(self.paths[label])
        except GTAError as e:
            self.errors[label] = str(e)
            raise
        with self._lock:
            self._tasks[label] = task
        return task

    def label_naming(self, frame_dir: Path | None) -> str | None:
        """The first sample task (or the ``--task`` file) with an object whose reference or target is ``frame_dir``."""
        if frame_dir is None:
            return None
        want = Path(frame_dir).resolve()
        for label in self.paths:
            try:
                task = self.get(label)
            except GTAError:
                continue
            for spec in (getattr(task, "objects", None) or {}).values():
                for p in (getattr(spec, "target", None), getattr(spec, "reference_frame", None)):
                    if p is not None and Path(p).resolve() == want:
                        return label
        return None


def required_names(task: Any, lf: Any) -> list[str]:
    """Keypoint names a reference ``lf`` (a loaded frame) needs: from ``task``'s object of its class, else gt.json."""
    cls = lf.entry.cls if lf else ""
    if task is not None:
        objs = getattr(task, "objects", None) or {}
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
