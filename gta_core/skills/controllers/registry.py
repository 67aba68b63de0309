"""Controllers by type name, and back from JSON."""

from __future__ import annotations

from typing import Any

import numpy as np

from gta_core.errors import SchemaError
from gta_core.skills.controllers.axis_align import AxisAlign
from gta_core.skills.controllers.base import TaskAxisController
from gta_core.skills.controllers.force_align import ForceAlign
from gta_core.skills.controllers.pos_align import PosAlign
from gta_core.skills.controllers.pos_waypoint import PosWaypoint

CONTROLLER_TYPES: dict[str, type[TaskAxisController]] = {
    c.type: c for c in (PosAlign, PosWaypoint, AxisAlign, ForceAlign)
}


def controller_from_json(d: dict[str, Any]) -> TaskAxisController:
    """Inverse of :meth:`TaskAxisController.to_json`.

    Raises:
        SchemaError: on an unknown type or bad parameters.
    """
    if not isinstance(d, dict) or d.get("type") not in CONTROLLER_TYPES:
        got = d.get("type") if isinstance(d, dict) else d
        raise SchemaError(f"controller: unknown type {got!r}; expected one of {', '.join(CONTROLLER_TYPES)}")
    body = dict(d)
    cls = CONTROLLER_TYPES[body.pop("type")]
    fixed = body.pop("fixed_axes", {}) or {}
    null = body.pop("null_axes", []) or []
    grounded = body.pop("grounded", {}) or {}
    try:
        c = cls(**body)
    except TypeError as e:
        raise SchemaError(f"controller {cls.type}: {e}") from None
    c.fixed_axes = {k: np.asarray(v, dtype=np.float64).reshape(3) for k, v in fixed.items()}
    c.null_axes = [np.asarray(v, dtype=np.float64).reshape(3) for v in null]
    c.grounded = dict(grounded)
    return c
