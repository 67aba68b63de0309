"""PosWaypoint: one task-axis controller (see :mod:`gta_core.skills.controllers`)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from gta_core.errors import SchemaError
from gta_core.skills.base import TaskRows, WorldState
from gta_core.skills.controllers.base import TaskAxisController, as_number, as_vec3
from gta_core.skills.controllers.world import axis_frame, point_rows, resolve_axis, resolve_point, saturate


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
                as_vec3(t, f"theta[{i}]", self.type).tolist() for i, t in enumerate(theta)
            ]
        elif any(isinstance(t, (list, tuple)) for t in theta):
            raise SchemaError(f"{self.type}.theta: mix of numbers and 3-vectors; use one kind for all offsets")
        else:
            self.theta = [as_number(t, f"theta[{i}]", self.type, positive=False) for i, t in enumerate(theta)]
        self.speed = as_number(speed, "speed", self.type)
        self.gain = as_number(gain, "gain", self.type)
        self.max_speed = as_number(max_speed, "max_speed", self.type)
        self.tolerance = as_number(tolerance, "tolerance", self.type)
        self.pass_tolerance = as_number(pass_tolerance, "pass_tolerance", self.type)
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
