"""The one small base of the four controllers: names, priority, static projection, JSON."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np

from gta_core.errors import SchemaError
from gta_core.skills.base import Controller, WorldState
from gta_core.skills.controllers.world import is_moving_name, resolve_axis
from gta_core.skills.projection import null_space_basis


def as_number(x: Any, field: str, who: str, positive: bool = True, allow_zero: bool = False) -> float:
    """A constructor parameter as a finite float (positive unless told otherwise), else :class:`SchemaError`."""
    if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)):
        raise SchemaError(f"{who}.{field}: expected a number, got {x!r}")
    v = float(x)
    if not math.isfinite(v):
        raise SchemaError(f"{who}.{field}: expected a finite number, got {x!r}")
    if positive and (v < 0 or (v == 0 and not allow_zero)):
        raise SchemaError(f"{who}.{field}: expected a {'non-negative' if allow_zero else 'positive'} number, got {v}")
    return v


def as_vec3(x: Any, field: str, who: str) -> np.ndarray:
    """A constructor parameter as a (3,) float vector, else :class:`SchemaError` naming ``who.field``."""
    if isinstance(x, np.ndarray):
        x = x.tolist()
    if not isinstance(x, (list, tuple)) or len(x) != 3:
        raise SchemaError(f"{who}.{field}: expected a list of 3 numbers, got {x!r}")
    return np.array([as_number(t, f"{field}[{i}]", who, positive=False) for i, t in enumerate(x)])


class TaskAxisController(Controller):
    """Shared plumbing of the four controllers: names, priority, projection, JSON.

    Attributes:
        priority: 0 is highest (the position in the step's controller list).
        fixed_axes: ``{param: (3,) unit}`` world-fixed axes replaced by their projected value.
        null_axes: (3,) unit higher-priority translational axes removed from position rows.
        grounded: values at grounding time for display and JSON (metres, unit vectors).
    """

    type: ClassVar[str] = "TaskAxisController"
    #: names of the constructor parameters that are point names / axis names.
    POINT_PARAMS: ClassVar[tuple[str, ...]] = ()
    AXIS_PARAMS: ClassVar[tuple[str, ...]] = ()
    #: the parameter whose (world-fixed) axis takes part in the static projection, if any.
    PROJECTED_PARAM: ClassVar[str | None] = None

    def __init__(self, priority: int = 0) -> None:
        if isinstance(priority, bool) or not isinstance(priority, (int, np.integer)) or priority < 0:
            raise SchemaError(f"{self.type}.priority: expected a non-negative integer, got {priority!r}")
        self.priority = int(priority)
        self.fixed_axes: dict[str, np.ndarray] = {}
        self.null_axes: list[np.ndarray] = []
        self.grounded: dict[str, Any] = {}

    # -- subclass hooks
    def params(self) -> dict[str, Any]:
        """Constructor parameters (JSON-friendly)."""
        raise NotImplementedError

    def reset(self) -> None:
        """Forget the per-step state (call at the start of a step)."""

    def error_unit(self) -> str:
        return "m" if self.translational else "rad"

    # -- names
    def refs(self) -> dict[str, str]:
        """``{param: name}`` of every point and axis this controller reads."""
        p = self.params()
        return {k: p[k] for k in (*self.POINT_PARAMS, *self.AXIS_PARAMS) if p.get(k) is not None}

    def axis(self, state: WorldState, param: str) -> np.ndarray:
        """The axis ``param`` now: its projected fixed value if grounding set one, else resolved by name."""
        if param in self.fixed_axes:
            return self.fixed_axes[param]
        return resolve_axis(state, self.params()[param], self.type)

    def task_axis(self, state: WorldState, tools: Sequence[str] = ()) -> np.ndarray | None:
        """The world-fixed axis this controller acts along (for the static projection), or None.

        Axes on the gripper or on a tool (``tools``) move, so they take no part.
        """
        if self.PROJECTED_PARAM is None:
            return None
        name = self.params().get(self.PROJECTED_PARAM)
        if name is None or is_moving_name(name, tools):
            return None
        return self._projected_value(state)

    def _projected_value(self, state: WorldState) -> np.ndarray:
        assert self.PROJECTED_PARAM is not None
        return self.axis(state, self.PROJECTED_PARAM)

    def set_projected(self, vector: np.ndarray) -> None:
        """Store the projected task axis (called by grounding)."""
        assert self.PROJECTED_PARAM is not None
        self.fixed_axes[self.PROJECTED_PARAM] = np.asarray(vector, dtype=np.float64).reshape(3)

    def _dirs(self) -> np.ndarray:
        """(m, 3) orthonormal translational directions left after removing ``null_axes``."""
        return null_space_basis(self.null_axes) if self.null_axes else np.eye(3)

    # -- serialization
    def to_json(self) -> dict[str, Any]:
        d: dict[str, Any] = {"type": self.type, "priority": self.priority}
        d.update(_jsonable(self.params()))
        if self.fixed_axes:
            d["fixed_axes"] = {k: [float(x) for x in v] for k, v in self.fixed_axes.items()}
        if self.null_axes:
            d["null_axes"] = [[float(x) for x in v] for v in self.null_axes]
        d["grounded"] = _jsonable(self.grounded)
        return d

    def describe(self) -> str:
        """One line of parameters for tables, e.g. ``g1=spatula.tip g2=pan.center theta=0``."""
        parts = []
        for k, v in self.params().items():
            if v is None or k in ("gain", "max_speed", "tolerance", "kp", "ki", "integral_limit", "pass_tolerance"):
                continue
            parts.append(f"{k}={_short(v)}")
        return " ".join(parts)

    def __repr__(self) -> str:
        return f"{self.type}({self.describe()}, priority={self.priority})"


def _short(v: Any) -> str:
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_short(x) for x in v) + "]"
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def _jsonable(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(x) for x in o]
    return o
