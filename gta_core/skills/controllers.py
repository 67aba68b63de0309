"""The four task-axis controllers: PosAlign, PosWaypoint, AxisAlign, ForceAlign.

Every controller turns a :class:`~gta_core.skills.base.WorldState` into task rows
``A xi = b`` on the TCP twist ``xi = [v, w]`` (world frame at the TCP, m/s and
rad/s; see :mod:`gta_core.skills.base`).

Names (``g1``, ``a1``...) are resolved in the world state at every step:

- ``"gripper.tcp"``: the TCP position; ``"gripper.x|y|z"``: the TCP frame axes in the
  world (``y`` is the finger axis of the Hand-E, ``z`` the approach axis); both fall
  back to ``T_world_tcp`` when the state does not list them;
- ``"world.<name>"``: global axes (``world.up``, ``world.down``, ``world.x|y|z`` are built in);
- ``"<object>.<keypoint>"`` (points) and ``"<object>.<axis>"`` (axes).

Kinematics used by the rows. A point ``p`` rigidly attached to the TCP moves at

    p_dot = v + w x r = v - [r]x w,        r = p - p_tcp,

so the row asking ``a . p_dot = s`` is ``[a^T, (r x a)^T] xi = s``. An attached
axis moves as ``a_dot = w x a``. The moving names (``g1``, ``a1``, ForceAlign's
``at``) must therefore be gripper frames or keypoints/axes of the grasped tool.

Controllers are stateful within a step (PosAlign fixes its approach direction,
PosWaypoint walks its waypoints, ForceAlign integrates): call :meth:`reset` when
a step starts; the first :meth:`rows` call after a reset latches the step-start values.

Static projection. At grounding, :func:`gta_core.skills.tasks.ground_task` projects
the world-fixed axes of a step's controllers (see :meth:`TaskAxisController.task_axis`)
into the null space of the higher ones. A projected axis is stored in
``fixed_axes`` and used instead of the name; the higher-priority translational
axes are stored in ``null_axes`` and removed from a position controller's rows,
so e.g. a PosWaypoint under a ForceAlign never fights the force direction.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np

from gta_core.errors import GroundingError, SchemaError
from gta_core.skills.base import Controller, TaskRows, WorldState
from gta_core.skills.projection import null_space_basis

#: Built-in global axes (``world.<name>``).
WORLD_AXES: dict[str, np.ndarray] = {
    "up": np.array([0.0, 0.0, 1.0]),
    "down": np.array([0.0, 0.0, -1.0]),
    "x": np.array([1.0, 0.0, 0.0]),
    "y": np.array([0.0, 1.0, 0.0]),
    "z": np.array([0.0, 0.0, 1.0]),
}

_GRIPPER_AXES = {"gripper.x": 0, "gripper.y": 1, "gripper.z": 2}


# --------------------------------------------------------------------------- small math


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


# --------------------------------------------------------------------------- name resolution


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


# --------------------------------------------------------------------------- base


def _num(x: Any, field: str, who: str, positive: bool = True, allow_zero: bool = False) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)):
        raise SchemaError(f"{who}.{field}: expected a number, got {x!r}")
    v = float(x)
    if not math.isfinite(v):
        raise SchemaError(f"{who}.{field}: expected a finite number, got {x!r}")
    if positive and (v < 0 or (v == 0 and not allow_zero)):
        raise SchemaError(f"{who}.{field}: expected a {'non-negative' if allow_zero else 'positive'} number, got {v}")
    return v


def _vec3(x: Any, field: str, who: str) -> np.ndarray:
    if isinstance(x, np.ndarray):
        x = x.tolist()
    if not isinstance(x, (list, tuple)) or len(x) != 3:
        raise SchemaError(f"{who}.{field}: expected a list of 3 numbers, got {x!r}")
    return np.array([_num(t, f"{field}[{i}]", who, positive=False) for i, t in enumerate(x)])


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


# --------------------------------------------------------------------------- PosAlign


class PosAlign(TaskAxisController):
    """Move point ``g1`` to ``g2 + theta * alpha``.

    Math: ``alpha = unit(g1 - g2)`` evaluated once, at the first control step after
    :meth:`reset` (so the goal does not move as ``g1`` approaches it; if ``g1 == g2``
    then, ``alpha`` is world up). Naming an axis in ``alpha`` fixes the approach
    direction instead (e.g. ``world.up`` for "8 cm above the handle"). With the goal
    ``p* = g2 + theta alpha`` and the error ``e = p* - g1`` (m):

        D [I, -[r]x] xi = D sat(gain e, max_speed),     r = g1 - p_tcp,

    ``D = I`` (3 rows), or the directions orthogonal to ``null_axes``.

    Args:
        g1: the moving point (``gripper.tcp`` or a grasped tool keypoint).
        g2: the goal point (a target keypoint).
        theta: offset along ``alpha`` in metres (0: reach ``g2``).
        alpha: optional axis name for the offset direction.
        gain: 1/s.  max_speed: m/s.  tolerance: m, for :meth:`done`.
    """

    type = "PosAlign"
    translational = True
    POINT_PARAMS = ("g1", "g2")
    AXIS_PARAMS = ("alpha",)
    PROJECTED_PARAM = "alpha"

    def __init__(
        self,
        g1: str,
        g2: str,
        theta: float = 0.0,
        alpha: str | None = None,
        gain: float = 3.0,
        max_speed: float = 0.15,
        tolerance: float = 0.003,
        priority: int = 0,
    ) -> None:
        super().__init__(priority)
        self.g1, self.g2, self.alpha = str(g1), str(g2), alpha
        self.theta = _num(theta, "theta", self.type, positive=False)
        self.gain = _num(gain, "gain", self.type)
        self.max_speed = _num(max_speed, "max_speed", self.type)
        self.tolerance = _num(tolerance, "tolerance", self.type)
        self._alpha: np.ndarray | None = None

    def params(self) -> dict[str, Any]:
        return {
            "g1": self.g1,
            "g2": self.g2,
            "theta": self.theta,
            "alpha": self.alpha,
            "gain": self.gain,
            "max_speed": self.max_speed,
            "tolerance": self.tolerance,
        }

    def reset(self) -> None:
        self._alpha = None

    def task_axis(self, state: WorldState, tools: Sequence[str] = ()) -> np.ndarray | None:
        # A position goal acts in all three directions; only a named approach axis with an offset is an axis.
        if self.alpha is None or self.theta == 0.0:
            return None
        return super().task_axis(state, tools)

    def approach(self, state: WorldState) -> np.ndarray:
        """(3,) the offset direction ``alpha`` for this step (latched on first use)."""
        if self._alpha is None:
            if self.alpha is not None:
                self._alpha = self.axis(state, "alpha")
            else:
                a = unit(resolve_point(state, self.g1, self.type) - resolve_point(state, self.g2, self.type), 1e-9)
                self._alpha = WORLD_AXES["up"].copy() if a is None else a
        return self._alpha

    def goal(self, state: WorldState) -> np.ndarray:
        """(3,) world goal point in metres."""
        g2 = resolve_point(state, self.g2, self.type)
        return g2 + self.theta * self.approach(state) if self.theta != 0.0 else g2

    def error_vector(self, state: WorldState) -> np.ndarray:
        """(3,) ``goal - g1`` in metres, restricted to the controlled directions."""
        D = self._dirs()
        return D.T @ (D @ (self.goal(state) - resolve_point(state, self.g1, self.type)))

    def rows(self, state: WorldState, dt: float) -> TaskRows:
        p = resolve_point(state, self.g1, self.type)
        e = self.goal(state) - p
        D = self._dirs()
        v = saturate(self.gain * (D.T @ (D @ e)), self.max_speed)
        return TaskRows(point_rows(D, p - state.tcp), D @ v, float(np.linalg.norm(D @ e)), "m")

    def done(self, state: WorldState) -> bool:
        return float(np.linalg.norm(self.error_vector(state))) <= self.tolerance


# --------------------------------------------------------------------------- PosWaypoint


class PosWaypoint(TaskAxisController):
    """Move point ``g1`` through waypoints ``g2 + offsets`` along the axis ``alpha``.

    Math: at the first step after :meth:`reset` the waypoints are fixed as

        w_k = g2 + theta_k alpha                       (theta_k a number, metres), or
        w_k = g2 + F [theta_k]                         (theta_k a 3-vector, metres),

    with ``F = axis_frame(alpha, ref)``: columns ``alpha``, ``ref`` made perpendicular to
    ``alpha`` (default world z, or world x near vertical), and their cross product; so
    ``[0, r cos t, r sin t]`` draws a circle of radius r around ``alpha``.
    ``g1`` heads to the current waypoint ``w_k``: at ``speed`` (m/s) toward an intermediate
    one, which counts as passed within ``pass_tolerance`` (m); with ``sat(gain e,
    max_speed)`` toward the last. Rows as in :class:`PosAlign` (``D`` removes ``null_axes``).

    Args:
        g1: moving point; g2: base point; alpha: axis name; theta: offsets (list).
        gain: 1/s; max_speed, speed: m/s; tolerance, pass_tolerance: m; ref: optional axis name.
    """

    type = "PosWaypoint"
    translational = True
    POINT_PARAMS = ("g1", "g2")
    AXIS_PARAMS = ("alpha", "ref")
    PROJECTED_PARAM = "alpha"

    def __init__(
        self,
        g1: str,
        g2: str,
        alpha: str,
        theta: Sequence[float] | Sequence[Sequence[float]],
        ref: str | None = None,
        speed: float = 0.05,
        gain: float = 3.0,
        max_speed: float = 0.1,
        tolerance: float = 0.003,
        pass_tolerance: float = 0.008,
        priority: int = 0,
    ) -> None:
        super().__init__(priority)
        self.g1, self.g2, self.alpha, self.ref = str(g1), str(g2), str(alpha), ref
        if isinstance(theta, np.ndarray):
            theta = theta.tolist()
        if not isinstance(theta, (list, tuple)) or len(theta) == 0:
            raise SchemaError(f"{self.type}.theta: expected a non-empty list of offsets (metres), got {theta!r}")
        if all(isinstance(t, (list, tuple)) for t in theta):
            self.theta: list[float] | list[list[float]] = [
                _vec3(t, f"theta[{i}]", self.type).tolist() for i, t in enumerate(theta)
            ]
        elif any(isinstance(t, (list, tuple)) for t in theta):
            raise SchemaError(f"{self.type}.theta: mix of numbers and 3-vectors; use one kind for all offsets")
        else:
            self.theta = [_num(t, f"theta[{i}]", self.type, positive=False) for i, t in enumerate(theta)]
        self.speed = _num(speed, "speed", self.type)
        self.gain = _num(gain, "gain", self.type)
        self.max_speed = _num(max_speed, "max_speed", self.type)
        self.tolerance = _num(tolerance, "tolerance", self.type)
        self.pass_tolerance = _num(pass_tolerance, "pass_tolerance", self.type)
        self._waypoints: np.ndarray | None = None
        self.index = 0

    def params(self) -> dict[str, Any]:
        return {
            "g1": self.g1,
            "g2": self.g2,
            "alpha": self.alpha,
            "theta": self.theta,
            "ref": self.ref,
            "speed": self.speed,
            "gain": self.gain,
            "max_speed": self.max_speed,
            "tolerance": self.tolerance,
            "pass_tolerance": self.pass_tolerance,
        }

    def reset(self) -> None:
        self._waypoints = None
        self.index = 0

    def waypoints(self, state: WorldState) -> np.ndarray:
        """(K, 3) world waypoints in metres (latched on first use)."""
        if self._waypoints is None:
            g2 = resolve_point(state, self.g2, self.type)
            a = self.axis(state, "alpha")
            if isinstance(self.theta[0], list):
                ref = None if self.ref is None else resolve_axis(state, self.ref, self.type)
                F = axis_frame(a, ref)
                self._waypoints = np.array([g2 + F @ np.asarray(t) for t in self.theta])
            else:
                self._waypoints = np.array([g2 + float(t) * a for t in self.theta])  # type: ignore[arg-type]
        return self._waypoints

    def rows(self, state: WorldState, dt: float) -> TaskRows:
        wps = self.waypoints(state)
        p = resolve_point(state, self.g1, self.type)
        D = self._dirs()
        e = D.T @ (D @ (wps[self.index] - p))
        while self.index < len(wps) - 1 and float(np.linalg.norm(e)) <= self.pass_tolerance:
            self.index += 1
            e = D.T @ (D @ (wps[self.index] - p))
        if self.index < len(wps) - 1:
            n = float(np.linalg.norm(e))
            v = e * (min(self.speed, self.gain * n) / n) if n > 0 else np.zeros(3)
        else:
            v = saturate(self.gain * e, self.max_speed)
        remaining = float(np.linalg.norm(e)) + float(np.linalg.norm(np.diff(wps[self.index :], axis=0), axis=1).sum())
        return TaskRows(point_rows(D, p - state.tcp), D @ v, remaining, "m")

    def done(self, state: WorldState) -> bool:
        wps = self.waypoints(state)
        if self.index < len(wps) - 1:
            return False
        D = self._dirs()
        e = D @ (wps[-1] - resolve_point(state, self.g1, self.type))
        return float(np.linalg.norm(e)) <= self.tolerance


# --------------------------------------------------------------------------- AxisAlign


class AxisAlign(TaskAxisController):
    """Rotate the tool axis ``a1`` onto the target axis ``a2`` turned by the offset angles ``theta``.

    Math: the target is ``a2* = F R(theta) e_x`` with ``F = axis_frame(a2, ref)`` (columns
    ``a2``, ``ref`` made perpendicular to ``a2`` (default world z, or world x near vertical),
    and ``a2 x y``) and ``R = Rz(rz) Ry(ry) Rx(rx)`` for ``theta = [rx, ry, rz]`` in degrees
    about the frame's own axes. So ``rz`` tilts ``a2`` toward ``ref`` (``[0, 0, 45]``: 45 deg
    from ``a2`` toward ``ref``), ``ry`` tilts it away from ``a2 x ref``, and ``rx`` (a roll
    about ``a2`` itself) leaves an axis target unchanged.
    With ``phi = atan2(|a1 x a2*|, a1 . a2*)`` (rad) and ``u = unit(a1 x a2*)``, rotating
    about ``u`` at ``omega`` closes the angle: ``a1_dot = w x a1``, ``phi_dot = -u . w``. The
    two rows act on the rotations perpendicular to ``a1`` (rotation about ``a1`` is left free):

        [0, u^T]        xi = sat(gain phi, max_speed)
        [0, (a1 x u)^T] xi = 0

    Args:
        a1: moving axis (``gripper.x|y|z`` or a grasped tool axis).
        a2: target axis name.  theta: [rx, ry, rz] degrees.  ref: optional axis name for F.
        gain: 1/s.  max_speed: rad/s.  tolerance: degrees, for :meth:`done`.
    """

    type = "AxisAlign"
    translational = False
    AXIS_PARAMS = ("a1", "a2", "ref")
    PROJECTED_PARAM = "a2"

    def __init__(
        self,
        a1: str,
        a2: str,
        theta: Sequence[float] = (0.0, 0.0, 0.0),
        ref: str | None = None,
        gain: float = 3.0,
        max_speed: float = 1.0,
        tolerance: float = 1.0,
        priority: int = 0,
    ) -> None:
        super().__init__(priority)
        self.a1, self.a2, self.ref = str(a1), str(a2), ref
        self.theta = _vec3(list(theta), "theta", self.type).tolist()
        self.gain = _num(gain, "gain", self.type)
        self.max_speed = _num(max_speed, "max_speed", self.type)
        self.tolerance = _num(tolerance, "tolerance", self.type)

    def params(self) -> dict[str, Any]:
        return {
            "a1": self.a1,
            "a2": self.a2,
            "theta": self.theta,
            "ref": self.ref,
            "gain": self.gain,
            "max_speed": self.max_speed,
            "tolerance": self.tolerance,
        }

    def task_axis(self, state: WorldState, tools: Sequence[str] = ()) -> np.ndarray | None:
        if is_moving_name(self.a2, tools) or (self.ref is not None and is_moving_name(self.ref, tools)):
            return None
        return self.target(state)

    def target(self, state: WorldState) -> np.ndarray:
        """(3,) unit target axis ``a2*`` in the world."""
        if "a2" in self.fixed_axes:
            return self.fixed_axes["a2"]
        a2 = resolve_axis(state, self.a2, self.type)
        if not any(self.theta):
            return a2
        ref = None if self.ref is None else resolve_axis(state, self.ref, self.type)
        return axis_frame(a2, ref) @ offset_rotation(self.theta) @ np.array([1.0, 0.0, 0.0])

    def angle(self, state: WorldState) -> float:
        """Current error angle in radians."""
        return angle_between(resolve_axis(state, self.a1, self.type), self.target(state))

    def rows(self, state: WorldState, dt: float) -> TaskRows:
        a1 = resolve_axis(state, self.a1, self.type)
        tgt = self.target(state)
        phi = angle_between(a1, tgt)
        u = unit(np.cross(a1, tgt), 1e-9)
        if u is None:  # aligned (nothing to do) or opposite (any perpendicular turns it)
            u = any_perpendicular(a1)
        B = np.vstack([u, np.cross(a1, u)])
        A = np.hstack([np.zeros((2, 3)), B])
        return TaskRows(A, np.array([min(self.gain * phi, self.max_speed), 0.0]), phi, "rad")

    def done(self, state: WorldState) -> bool:
        return self.angle(state) <= math.radians(self.tolerance)


# --------------------------------------------------------------------------- ForceAlign


class ForceAlign(TaskAxisController):
    """Push along ``a1`` until the contact force along it reaches ``theta`` newtons.

    Math: the pushing force is ``f = -F . a1`` (N), with ``F`` the contact force *on the
    tool* (``WorldState.force``; the surface pushes back against ``a1``). An admittance law
    with an integral term gives the speed of the point ``at`` along ``a1`` (m/s):

        I <- clamp(I + (theta - f) dt, +-integral_limit / ki)      (anti-windup)
        s  = clamp(kp (theta - f) + ki I, +-max_speed)
        [a1^T, (r x a1)^T] xi = s,   r = at - p_tcp

    The integral stops growing while the output saturates in the direction of the error
    (conditional integration), and its contribution never exceeds ``integral_limit``.

    Args:
        a1: push axis (a world/target axis, e.g. ``pan.into_surface``; or a tool axis).
        theta: target force in newtons (> 0).
        at: the point that touches (default ``gripper.tcp``; usually the tool tip).
        kp: m/s per N.  ki: m/s per N s.  max_speed, integral_limit: m/s.
        tolerance: fraction of ``theta`` for :meth:`done` (0.1 = within 10 %).
    """

    type = "ForceAlign"
    translational = True
    POINT_PARAMS = ("at",)
    AXIS_PARAMS = ("a1",)
    PROJECTED_PARAM = "a1"

    def __init__(
        self,
        a1: str,
        theta: float,
        at: str = "gripper.tcp",
        kp: float = 0.004,
        ki: float = 0.002,
        max_speed: float = 0.04,
        integral_limit: float = 0.01,
        tolerance: float = 0.1,
        priority: int = 0,
    ) -> None:
        super().__init__(priority)
        self.a1, self.at = str(a1), str(at)
        self.theta = _num(theta, "theta", self.type)
        self.kp = _num(kp, "kp", self.type)
        self.ki = _num(ki, "ki", self.type, allow_zero=True)
        self.max_speed = _num(max_speed, "max_speed", self.type)
        self.integral_limit = _num(integral_limit, "integral_limit", self.type, allow_zero=True)
        self.tolerance = _num(tolerance, "tolerance", self.type)
        self.integral = 0.0  # N s

    def params(self) -> dict[str, Any]:
        return {
            "a1": self.a1,
            "theta": self.theta,
            "at": self.at,
            "kp": self.kp,
            "ki": self.ki,
            "max_speed": self.max_speed,
            "integral_limit": self.integral_limit,
            "tolerance": self.tolerance,
        }

    def error_unit(self) -> str:
        return "N"

    def reset(self) -> None:
        self.integral = 0.0

    def measured(self, state: WorldState) -> float:
        """The pushing force along ``a1`` now, in newtons."""
        return float(-np.asarray(state.force, dtype=np.float64).reshape(3) @ self.axis(state, "a1"))

    def command(self, f: float, dt: float) -> float:
        """Advance the admittance law by ``dt`` seconds at measured force ``f``; returns the speed (m/s)."""
        err = self.theta - f
        unsat = self.kp * err + self.ki * self.integral
        saturated_same_way = abs(unsat) >= self.max_speed and np.sign(unsat) == np.sign(err)
        if not saturated_same_way and dt > 0:
            self.integral += err * dt
        if self.ki > 0:
            lim = self.integral_limit / self.ki
            self.integral = float(np.clip(self.integral, -lim, lim))
        else:
            self.integral = 0.0
        return float(np.clip(self.kp * err + self.ki * self.integral, -self.max_speed, self.max_speed))

    def rows(self, state: WorldState, dt: float) -> TaskRows:
        a1 = self.axis(state, "a1")
        r = resolve_point(state, self.at, self.type) - state.tcp
        f = self.measured(state)
        s = self.command(f, dt)
        return TaskRows(point_rows(a1.reshape(1, 3), r), np.array([s]), abs(self.theta - f), "N")

    def done(self, state: WorldState) -> bool:
        return abs(self.theta - self.measured(state)) <= self.tolerance * self.theta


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


__all__ = [
    "CONTROLLER_TYPES",
    "WORLD_AXES",
    "AxisAlign",
    "ForceAlign",
    "PosAlign",
    "PosWaypoint",
    "TaskAxisController",
    "angle_between",
    "axis_frame",
    "controller_from_json",
    "offset_rotation",
    "point_rows",
    "resolve_axis",
    "resolve_point",
    "skew",
]
