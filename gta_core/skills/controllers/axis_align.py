"""AxisAlign: one task-axis controller (see :mod:`gta_core.skills.controllers`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from gta_core.skills.base import TaskRows, WorldState
from gta_core.skills.controllers.base import TaskAxisController, as_number, as_vec3
from gta_core.skills.controllers.world import (
    angle_between,
    any_perpendicular,
    axis_frame,
    is_moving_name,
    offset_rotation,
    resolve_axis,
    unit,
)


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
        self.theta = as_vec3(list(theta), "theta", self.type).tolist()
        self.gain = as_number(gain, "gain", self.type)
        self.max_speed = as_number(max_speed, "max_speed", self.type)
        self.tolerance = as_number(tolerance, "tolerance", self.type)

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
