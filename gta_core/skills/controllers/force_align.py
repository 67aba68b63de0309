"""ForceAlign: one task-axis controller (see :mod:`gta_core.skills.controllers`)."""

from __future__ import annotations

from typing import Any

import numpy as np

from gta_core.skills.base import TaskRows, WorldState
from gta_core.skills.controllers.base import TaskAxisController, as_number
from gta_core.skills.controllers.world import point_rows, resolve_point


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
        self.theta = as_number(theta, "theta", self.type)
        self.kp = as_number(kp, "kp", self.type)
        self.ki = as_number(ki, "ki", self.type, allow_zero=True)
        self.max_speed = as_number(max_speed, "max_speed", self.type)
        self.integral_limit = as_number(integral_limit, "integral_limit", self.type, allow_zero=True)
        self.tolerance = as_number(tolerance, "tolerance", self.type)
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
