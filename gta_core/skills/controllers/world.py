"""World-state names (points and axes) and the small vector math the controllers share.

Names are resolved as the package docstring (:mod:`gta_core.skills.controllers`) says.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from gta_core.errors import GroundingError
from gta_core.skills.base import WorldState

#: Built-in global axes (``world.<name>``).
WORLD_AXES: dict[str, np.ndarray] = {
    "up": np.array([0.0, 0.0, 1.0]),
    "down": np.array([0.0, 0.0, -1.0]),
    "x": np.array([1.0, 0.0, 0.0]),
    "y": np.array([0.0, 1.0, 0.0]),
    "z": np.array([0.0, 0.0, 1.0]),
}

_GRIPPER_AXES = {"gripper.x": 0, "gripper.y": 1, "gripper.z": 2}


def skew(r: np.ndarray) -> np.ndarray:
    """(3, 3) matrix ``[r]x`` with ``[r]x w = r x w``."""
    x, y, z = np.asarray(r, dtype=np.float64).reshape(3)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def unit(v: np.ndarray, eps: float = 1e-12) -> np.ndarray | None:
    """``v / |v|``, or None when ``|v| < eps`` or not finite."""
    v = np.asarray(v, dtype=np.float64).reshape(3)
    n = float(np.linalg.norm(v))
    if not math.isfinite(n) or n < eps:
        return None
    return v / n


def saturate(v: np.ndarray, limit: float) -> np.ndarray:
    """``v`` scaled down so that ``|v| <= limit`` (direction kept)."""
    n = float(np.linalg.norm(v))
    return v if n <= limit or n == 0.0 else v * (limit / n)


def any_perpendicular(a: np.ndarray) -> np.ndarray:
    """A deterministic unit vector perpendicular to unit ``a`` (world z projected, or world x)."""
    ref = WORLD_AXES["z"] if abs(float(a[2])) < 0.9 else WORLD_AXES["x"]
    p = ref - (ref @ a) * a
    return p / np.linalg.norm(p)


def axis_frame(x: np.ndarray, ref: np.ndarray | None = None) -> np.ndarray:
    """(3, 3) right-handed frame (columns ``[x, y, z]``) built from a unit axis ``x``.

    ``y`` is ``ref`` made perpendicular to ``x`` (default: world z, or world x when ``x`` is
    within ~25 deg of vertical); ``z = x cross y``.
    """
    xv = unit(x)
    if xv is None:
        raise GroundingError("axis_frame: the axis has zero length")
    y = None
    if ref is not None:
        r = np.asarray(ref, dtype=np.float64).reshape(3)
        y = unit(r - (r @ xv) * xv, 1e-6)
    if y is None:
        y = any_perpendicular(xv)
    return np.column_stack([xv, y, np.cross(xv, y)])


def offset_rotation(theta_deg: Sequence[float]) -> np.ndarray:
    """``Rz(rz) @ Ry(ry) @ Rx(rx)`` from ``[rx, ry, rz]`` in degrees (x applied first)."""
    rx, ry, rz = (math.radians(float(t)) for t in theta_deg)
    cx, sx, cy, sy, cz, sz = math.cos(rx), math.sin(rx), math.cos(ry), math.sin(ry), math.cos(rz), math.sin(rz)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def angle_between(a: np.ndarray, b: np.ndarray) -> float:
    """Angle in radians between two vectors, via ``atan2(|a x b|, a . b)`` (exact near 0 and pi)."""
    return float(math.atan2(float(np.linalg.norm(np.cross(a, b))), float(a @ b)))


def point_rows(D: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Rows ``D [I, -[r]x]`` (m, 6): the velocity of an attached point (lever ``r`` from the TCP) along ``D``'s rows."""
    return np.asarray(D, dtype=np.float64).reshape(-1, 3) @ np.hstack([np.eye(3), -skew(r)])


def resolve_point(state: WorldState, name: str, who: str = "controller") -> np.ndarray:
    """World position (3,) of the point called ``name`` in ``state``.

    Raises:
        GroundingError: when the name is unknown, listing the known points.
    """
    if name in state.points:
        return np.asarray(state.points[name], dtype=np.float64).reshape(3)
    if name == "gripper.tcp":
        return np.asarray(state.tcp, dtype=np.float64).reshape(3)
    known = ", ".join(sorted({*state.points, "gripper.tcp"}))
    raise GroundingError(f"{who}: point '{name}' is not in the world state; known points: {known}")


def resolve_axis(state: WorldState, name: str, who: str = "controller") -> np.ndarray:
    """World unit axis (3,) called ``name`` in ``state`` (see the module docstring for the names).

    Raises:
        GroundingError: when the name is unknown or the axis has zero length.
    """
    if name in state.axes:
        v = np.asarray(state.axes[name], dtype=np.float64).reshape(3)
    elif name in _GRIPPER_AXES:
        v = np.asarray(state.T_world_tcp, dtype=np.float64)[:3, _GRIPPER_AXES[name]]
    elif name.startswith("world.") and name[6:] in WORLD_AXES:
        v = WORLD_AXES[name[6:]]
    else:
        known = ", ".join(sorted({*state.axes, *_GRIPPER_AXES, *(f"world.{k}" for k in WORLD_AXES)}))
        raise GroundingError(f"{who}: axis '{name}' is not in the world state; known axes: {known}")
    u = unit(v)
    if u is None:
        raise GroundingError(f"{who}: axis '{name}' has zero length or is not finite")
    return u


def is_moving_name(name: str, tools: Sequence[str] = ()) -> bool:
    """Whether ``name`` moves with the gripper: a ``gripper.*`` frame or a name on one of ``tools``."""
    head = name.split(".", 1)[0]
    return head == "gripper" or head in tools
