"""PosAlign: one task-axis controller (see :mod:`gta_core.skills.controllers`)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from gta_core.skills.base import TaskRows, WorldState
from gta_core.skills.controllers.base import TaskAxisController, as_number
from gta_core.skills.controllers.world import WORLD_AXES, point_rows, resolve_point, saturate, unit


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
        self.theta = as_number(theta, "theta", self.type, positive=False)
        self.gain = as_number(gain, "gain", self.type)
        self.max_speed = as_number(max_speed, "max_speed", self.type)
        self.tolerance = as_number(tolerance, "tolerance", self.type)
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
