"""Grounded skills: a task whose keypoints, axes and controllers live in the world.

:func:`gta_core.skills.tasks.ground_task` builds a :class:`GroundedTask`; the robot
layer executes its steps (controllers by ``priority``, 0 highest; the
translational and rotational lists are :attr:`GroundedStep.translational` and
:attr:`GroundedStep.rotational`). Everything round-trips through JSON
(:meth:`GroundedTask.to_json` / :meth:`GroundedTask.from_json`).

World-state names (see :mod:`gta_core.skills.controllers`): keypoints are
``"<object>.<keypoint>"``, axes ``"<object>.<axis>"`` and ``"world.<name>"``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gta_core.errors import SchemaError
from gta_core.grounding import GroundedAxis, GroundedKeypoint
from gta_core.skills.base import WorldState
from gta_core.skills.controllers import (
    WORLD_AXES,
    AxisAlign,
    ForceAlign,
    PosAlign,
    PosWaypoint,
    TaskAxisController,
    controller_from_json,
)

#: Default termination values (m, deg, fraction of the force, s).
DEFAULT_POSITION_TOL = 0.003
DEFAULT_ROTATION_TOL = 1.0
DEFAULT_FORCE_TOL = 0.1
DEFAULT_TIMEOUT = 20.0


@dataclass
class GroundedObject:
    """One object of the task, grounded in its target frame.

    Attributes:
        name: the task's name for it (e.g. ``"spatula"``).
        cls: its class (``"spatula"``).
        role: ``"tool"`` (grasped and carried) or ``"target"`` (stays put).
        frame_name: the target frame it was grounded in (folder name).
        keypoints: ``{keypoint: GroundedKeypoint}`` (world metres).
        axes: ``{axis: GroundedAxis}`` (world unit vectors, with provenance).
        cloud: (N, 3) float32 world points of the object (N <= 5000), metres.
        colors: (N, 3) uint8 RGB of ``cloud``.
        frame_path: where the target frame was loaded from, if anywhere.
    """

    name: str
    cls: str
    role: str
    frame_name: str
    keypoints: dict[str, GroundedKeypoint]
    axes: dict[str, GroundedAxis] = field(default_factory=dict)
    cloud: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    colors: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.uint8))
    frame_path: str | None = None

    def __post_init__(self) -> None:
        self.cloud = np.asarray(self.cloud, dtype=np.float32).reshape(-1, 3)
        self.colors = np.asarray(self.colors, dtype=np.uint8).reshape(-1, 3)
        if len(self.cloud) != len(self.colors):
            raise SchemaError(f"object {self.name}: {len(self.cloud)} cloud points but {len(self.colors)} colours")

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "class": self.cls,
            "role": self.role,
            "frame": self.frame_name,
            "frame_path": self.frame_path,
            "keypoints": {k: v.to_json() for k, v in self.keypoints.items()},
            "axes": {k: v.to_json() for k, v in self.axes.items()},
            "cloud": np.round(self.cloud.astype(np.float64), 5).tolist(),
            "colors": self.colors.astype(int).tolist(),
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> GroundedObject:
        return cls(
            name=d["name"],
            cls=d["class"],
            role=d["role"],
            frame_name=d.get("frame", ""),
            keypoints={k: GroundedKeypoint.from_json(v, v.get("name", k)) for k, v in d.get("keypoints", {}).items()},
            axes={k: GroundedAxis.from_json(v, v.get("name", k)) for k, v in d.get("axes", {}).items()},
            cloud=np.asarray(d.get("cloud", []), dtype=np.float32).reshape(-1, 3),
            colors=np.asarray(d.get("colors", []), dtype=np.uint8).reshape(-1, 3),
            frame_path=d.get("frame_path"),
        )


@dataclass
class GroundedStep:
    """One step of a grounded task.

    Attributes:
        name: step name.
        controllers: ordered by ``priority`` (0 highest), translational and rotational mixed.
        grasp: ``{"object", "at", "point": (3,) world m}`` or None: at the END of the step, close
            the gripper and attach ``object`` rigidly.
        release: open the gripper and detach the tool at the end of the step.
        contact: ``{"tool_point", "surface_point", "surface_normal", "stiffness" (N/m),
            "damping" (N s/m), "point": (3,), "normal": (3,)}`` or None (the preview's spring).
        termination: ``{"converged": {"position": m, "rotation": deg}, "force": {"tolerance": f},
            "waypoints": True, "timeout": s}`` (any subset; see :meth:`done`).
        dropped: descriptions of controllers dropped by the projection.
    """

    name: str
    controllers: list[TaskAxisController]
    grasp: dict[str, Any] | None = None
    release: bool = False
    contact: dict[str, Any] | None = None
    termination: dict[str, Any] = field(default_factory=dict)
    dropped: list[str] = field(default_factory=list)

    @property
    def translational(self) -> list[TaskAxisController]:
        """Translational controllers, highest priority first."""
        return sorted((c for c in self.controllers if c.translational), key=lambda c: c.priority)

    @property
    def rotational(self) -> list[TaskAxisController]:
        """Rotational controllers, highest priority first."""
        return sorted((c for c in self.controllers if not c.translational), key=lambda c: c.priority)

    @property
    def timeout(self) -> float:
        """Seconds after which the step fails (or, with no goal listed, simply ends)."""
        return float(self.termination.get("timeout", DEFAULT_TIMEOUT))

    def reset(self) -> None:
        """Reset every controller (call when the step starts)."""
        for c in self.controllers:
            c.reset()

    def goals(self) -> list[str]:
        """The goal conditions listed in the termination (``converged``, ``force``, ``waypoints``)."""
        return [k for k in ("converged", "force", "waypoints") if k in self.termination]

    def done(self, state: WorldState) -> bool:
        """Whether every listed goal holds now.

        ``converged``: every PosAlign/PosWaypoint/AxisAlign is done; ``waypoints``: every
        PosWaypoint is done; ``force``: every ForceAlign is within its tolerance. With no goal
        listed (only a timeout), the step ends when ``state.t >= timeout``.
        """
        goals = self.goals()
        if not goals:
            return state.t >= self.timeout
        for g in goals:
            kinds: tuple[type, ...] = {
                "converged": (PosAlign, PosWaypoint, AxisAlign),
                "waypoints": (PosWaypoint,),
                "force": (ForceAlign,),
            }[g]
            if not all(c.done(state) for c in self.controllers if isinstance(c, kinds)):
                return False
        return True

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "controllers": [c.to_json() for c in sorted(self.controllers, key=lambda c: c.priority)],
            "grasp": _plain(self.grasp),
            "release": bool(self.release),
            "contact": _plain(self.contact),
            "termination": _plain(self.termination),
            "dropped": list(self.dropped),
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> GroundedStep:
        return cls(
            name=d["name"],
            controllers=[controller_from_json(c) for c in d.get("controllers", [])],
            grasp=d.get("grasp"),
            release=bool(d.get("release", False)),
            contact=d.get("contact"),
            termination=dict(d.get("termination") or {}),
            dropped=list(d.get("dropped", [])),
        )


@dataclass
class GroundedTask:
    """A task grounded on target frames: objects, world axes, and executable steps.

    Attributes:
        name, description: from the task file.
        objects: ``{name: GroundedObject}``.
        steps: in execution order.
        backbone: the feature backbone used (``"geometry"``, ``"sd-dino"``...).
        backbone_reason: why it was chosen (``auto`` explains itself).
        warnings: everything a user should see (low-confidence matches, dropped axes...).
        world_axes: ``{"world.<name>": GroundedAxis}``, including the built-in ones.
        source: the task file it came from, if any.
    """

    name: str
    objects: dict[str, GroundedObject]
    steps: list[GroundedStep]
    backbone: str = "geometry"
    backbone_reason: str = ""
    warnings: list[str] = field(default_factory=list)
    world_axes: dict[str, GroundedAxis] = field(default_factory=dict)
    description: str = ""
    source: str | None = None

    # -- world-state names
    def points(self) -> dict[str, np.ndarray]:
        """``{"<object>.<keypoint>": (3,)}`` world points at grounding (before any motion), metres."""
        return {f"{o}.{k}": kp.point.copy() for o, obj in self.objects.items() for k, kp in obj.keypoints.items()}

    def axes(self) -> dict[str, np.ndarray]:
        """``{"<object>.<axis>" | "world.<name>": (3,)}`` world unit axes at grounding."""
        out = {f"world.{k}": v.copy() for k, v in WORLD_AXES.items()}
        out.update({k: a.vector.copy() for k, a in self.world_axes.items()})
        for o, obj in self.objects.items():
            out.update({f"{o}.{k}": a.vector.copy() for k, a in obj.axes.items()})
        return out

    def world_state(self, T_world_tcp: np.ndarray | None = None) -> WorldState:
        """A :class:`WorldState` with every grounded point and axis (nothing grasped yet)."""
        T = np.eye(4) if T_world_tcp is None else np.asarray(T_world_tcp, dtype=np.float64)
        return WorldState(T, self.points(), self.axes())

    def tools(self) -> list[str]:
        return [n for n, o in self.objects.items() if o.role == "tool"]

    # -- tables
    def summary(self) -> list[dict[str, Any]]:
        """One row per controller: ``{"step", "priority", "type", "kind", "params", "unit"}`` (for tables)."""
        rows: list[dict[str, Any]] = []
        for s in self.steps:
            for c in sorted(s.controllers, key=lambda c: c.priority):
                rows.append(
                    {
                        "step": s.name,
                        "priority": c.priority,
                        "type": c.type,
                        "kind": "translational" if c.translational else "rotational",
                        "params": c.describe(),
                        "unit": c.error_unit(),
                    }
                )
            for d in s.dropped:
                rows.append({"step": s.name, "priority": None, "type": "dropped", "kind": "", "params": d, "unit": ""})
        return rows

    def summary_text(self) -> str:
        """The summary as a fixed-width text table (for the CLI)."""
        rows = self.summary()
        head = ("step", "prio", "type", "params")
        data = [(r["step"], "" if r["priority"] is None else str(r["priority"]), r["type"], r["params"]) for r in rows]
        widths = [max(len(h), *(len(d[i]) for d in data)) if data else len(h) for i, h in enumerate(head)]
        widths[-1] = len(head[-1])
        line = lambda cells: "  ".join(c.ljust(w) for c, w in zip(cells, widths, strict=True)).rstrip()  # noqa: E731
        return "\n".join([line(head), line(tuple("-" * w for w in widths)), *(line(d) for d in data)])

    # -- JSON
    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict (numbers and lists only; no NaN)."""
        return {
            "name": self.name,
            "description": self.description,
            "source": self.source,
            "backbone": self.backbone,
            "backbone_reason": self.backbone_reason,
            "warnings": list(self.warnings),
            "world_axes": {k: v.to_json() for k, v in self.world_axes.items()},
            "objects": {k: v.to_json() for k, v in self.objects.items()},
            "steps": [s.to_json() for s in self.steps],
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> GroundedTask:
        """Inverse of :meth:`to_json`.

        Raises:
            SchemaError: when a required field is missing.
        """
        if not isinstance(d, dict):
            raise SchemaError(f"grounded task: expected a JSON object, got {type(d).__name__}")
        for key in ("name", "objects", "steps"):
            if key not in d:
                raise SchemaError(f"grounded task: missing field '{key}'")
        try:
            return cls(
                name=d["name"],
                objects={k: GroundedObject.from_json(v) for k, v in d["objects"].items()},
                steps=[GroundedStep.from_json(s) for s in d["steps"]],
                backbone=d.get("backbone", ""),
                backbone_reason=d.get("backbone_reason", ""),
                warnings=list(d.get("warnings", [])),
                world_axes={k: GroundedAxis.from_json(v, k) for k, v in d.get("world_axes", {}).items()},
                description=d.get("description", ""),
                source=d.get("source"),
            )
        except (KeyError, TypeError) as e:
            raise SchemaError(f"grounded task: malformed ({type(e).__name__}: {e})") from None


def _plain(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return [float(x) for x in o.reshape(-1)]
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, dict):
        return {str(k): _plain(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_plain(x) for x in o]
    if isinstance(o, float) and not math.isfinite(o):
        raise SchemaError(f"grounded task: non-finite number {o} cannot be serialised")
    return o


__all__ = ["GroundedObject", "GroundedStep", "GroundedTask"]
