"""Grounding and preview adapters: library results -> what the app draws.

:func:`ground_for_view` grounds the loaded task (``gta_core.skills.tasks``) when that
module is available, and otherwise grounds the current reference annotation on the
current target (keypoint transfer, and keypoint-defined axes between consecutive
keypoints). Either way it returns a :class:`GroundingViewData`: labelled points,
axes tagged translational or rotational, and table rows for the GUI.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gta_core.errors import GTAError

#: Arrow colours: translational controllers (orange), rotational (violet), other axes (grey).
TRANSLATIONAL_RGB = (245, 130, 32)
ROTATIONAL_RGB = (140, 80, 220)
OTHER_RGB = (120, 120, 120)
LOW_CONF_RGB = (230, 30, 30)
KEYPOINT_RGB = (20, 170, 90)


@dataclass
class ViewKeypoint:
    name: str
    point: np.ndarray
    score: float
    low_confidence: bool


@dataclass
class ViewAxis:
    name: str
    origin: np.ndarray
    vector: np.ndarray
    kind: str  # "translational" | "rotational" | "axis"
    controller: str = ""


@dataclass
class GroundingViewData:
    keypoints: list[ViewKeypoint] = field(default_factory=list)
    axes: list[ViewAxis] = field(default_factory=list)
    rows: list[dict[str, str]] = field(default_factory=list)
    source: str = ""
    raw: Any = None

    def table_markdown(self) -> str:
        if not self.rows:
            return "_No controllers grounded yet._"
        cols = list(self.rows[0].keys())
        lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
        for r in self.rows:
            lines.append("| " + " | ".join(str(r.get(c, "")).replace("|", "/") for c in cols) + " |")
        return "\n".join(lines)


def _fmt(v: Any) -> str:
    a = np.asarray(v, dtype=float).reshape(-1)
    return "[" + ", ".join(f"{x:.3f}" for x in a) + "]"


def from_transfer(matches: dict[str, Any], axis_pairs: list[tuple[str, str]] | None = None) -> GroundingViewData:
    """View data from keypoint matches (``{name: Match}``) on one target."""
    from gta_core.grounding import axis_from_keypoints

    data = GroundingViewData(source="keypoint transfer (no task grounding available)")
    pts: dict[str, np.ndarray] = {}
    for name, m in matches.items():
        if m.point is None:
            continue
        p = np.asarray(m.point, dtype=float)
        pts[name] = p
        data.keypoints.append(ViewKeypoint(name, p, float(m.score), bool(m.low_confidence)))
        data.rows.append(
            {
                "item": f"keypoint {name}",
                "kind": "point",
                "grounded": _fmt(p) + " m",
                "score": f"{float(m.score):.2f}" + (" LOW" if m.low_confidence else ""),
            }
        )
    names = list(pts)
    pairs = axis_pairs if axis_pairs is not None else list(zip(names[:-1], names[1:], strict=False))
    for a, b in pairs:
        if a not in pts or b not in pts:
            continue
        try:
            ax = axis_from_keypoints(f"{a}->{b}", a, pts[a], b, pts[b])
        except GTAError:
            continue
        data.axes.append(ViewAxis(ax.name, pts[a], np.asarray(ax.vector, dtype=float), "axis"))
        data.rows.append({"item": f"axis {ax.name}", "kind": "axis", "grounded": _fmt(ax.vector), "score": ""})
    return data


def _kind_of_controller(c: Any) -> str:
    if hasattr(c, "translational"):
        return "translational" if c.translational else "rotational"
    kind = str(getattr(c, "kind", "") or getattr(c, "space", "") or "").lower()
    cname = type(c).__name__.lower()
    if "rot" in kind or "axisalign" in cname:
        return "rotational"
    return "translational"


def from_grounded_task(gt: Any) -> GroundingViewData:
    """View data from a ``GroundedTask`` (duck-typed: objects with keypoints/axes; steps with controllers)."""
    data = GroundingViewData(source="task grounding", raw=gt)
    objects = getattr(gt, "objects", {}) or {}
    items = objects.items() if isinstance(objects, dict) else ((getattr(o, "name", "?"), o) for o in objects)
    axis_origin: dict[str, np.ndarray] = {}
    for oname, obj in items:
        kps = getattr(obj, "keypoints", {}) or {}
        for kname, kp in kps.items() if isinstance(kps, dict) else ((k.name, k) for k in kps):
            p = np.asarray(getattr(kp, "point", kp), dtype=float).reshape(3)
            full = kname if "." in kname else f"{oname}.{kname}"
            data.keypoints.append(
                ViewKeypoint(full, p, float(getattr(kp, "score", 1.0)), bool(getattr(kp, "low_confidence", False)))
            )
            axis_origin.setdefault(oname, p)
        axes = getattr(obj, "axes", {}) or {}
        for aname, ax in axes.items() if isinstance(axes, dict) else ((a.name, a) for a in axes):
            origin = getattr(ax, "origin", None)
            o = np.asarray(origin, dtype=float) if origin is not None else axis_origin.get(oname, np.zeros(3))
            full = aname if "." in aname else f"{oname}.{aname}"
            data.axes.append(ViewAxis(full, o, np.asarray(ax.vector, dtype=float), "axis"))
    by_name = {a.name: a for a in data.axes}
    for si, step in enumerate(getattr(gt, "steps", []) or []):
        sname = getattr(step, "name", f"step {si + 1}")
        ctrls = list(getattr(step, "controllers", []) or [])
        for c in ctrls:
            kind = _kind_of_controller(c)
            cname = type(c).__name__
            params = getattr(c, "describe", None)
            desc = params() if callable(params) else ""
            if not desc:
                fields = getattr(c, "__dict__", {})
                desc = ", ".join(
                    f"{k}={_fmt(v) if isinstance(v, np.ndarray | list | tuple) else v}"
                    for k, v in fields.items()
                    if not k.startswith("_") and isinstance(v, np.ndarray | float | int | str | list | tuple)
                )[:200]
            for attr in ("axis", "a1", "a2", "alpha"):
                ax = getattr(c, attr, None)
                aname = ax if isinstance(ax, str) else getattr(ax, "name", None)
                if aname and aname in by_name:
                    by_name[aname].kind = kind
                    by_name[aname].controller = cname
            data.rows.append({"step": str(sname), "controller": cname, "kind": kind, "grounded": str(desc)})
    summary = getattr(gt, "summary", None)
    if summary:
        rows = summary() if callable(summary) else summary
        data.rows = [{k: "" if v is None else str(v) for k, v in dict(r).items()} for r in rows]
    return data
