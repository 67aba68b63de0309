"""Contact model for the preview: a spring-damper against the grounded target surface.

The surface is the plane through ``surface_point`` with unit normal
``surface_normal`` (pointing out of the material, into free space). A tool point
``p`` penetrates by ``d = -(p - s) . n``; while ``d > 0`` the surface pushes the
tool back with

    F = max(0, k d - c (v . n)) n        (N, world frame)

``k`` (N/m) the stiffness, ``c`` (N s/m) the damping and ``v`` (m/s) the tool
point's velocity. The surface never pulls (the ``max``). ``F`` is the force *on
the tool*, which is what ``WorldState.force`` carries.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gta_core.errors import RobotError


@dataclass
class ContactSpec:
    """Where the tool touches what.

    Attributes:
        tool_point: name of the WorldState point that touches, e.g. ``"spatula.tip"``.
        surface_point: (3,) a point on the surface, m.
        surface_normal: (3,) unit normal out of the surface.
        stiffness: k, N/m.
        damping: c, N s/m.
    """

    tool_point: str
    surface_point: np.ndarray
    surface_normal: np.ndarray
    stiffness: float = 2000.0
    damping: float = 20.0

    def __post_init__(self) -> None:
        self.surface_point = np.asarray(self.surface_point, dtype=np.float64).reshape(-1)
        n = np.asarray(self.surface_normal, dtype=np.float64).reshape(-1)
        if self.surface_point.shape != (3,) or n.shape != (3,):
            raise RobotError(
                f"contact: surface_point and surface_normal should have shape (3,), got "
                f"{self.surface_point.shape} and {n.shape}"
            )
        norm = float(np.linalg.norm(n))
        if not np.isfinite(norm) or norm < 1e-9:
            raise RobotError(f"contact: surface_normal {n.tolist()} has no direction")
        self.surface_normal = n / norm
        if not (self.stiffness > 0 and self.damping >= 0):
            raise RobotError(f"contact: stiffness must be > 0 and damping >= 0, got {self.stiffness}, {self.damping}")


class PlaneContact:
    """The spring-damper of the module docstring, for one :class:`ContactSpec`."""

    def __init__(self, spec: ContactSpec) -> None:
        self.spec = spec

    def penetration(self, p: np.ndarray) -> float:
        """Depth (m) of point ``p`` (3,) below the surface; negative when above it."""
        return float(-(np.asarray(p, dtype=np.float64) - self.spec.surface_point) @ self.spec.surface_normal)

    def force(self, p: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(3,) force on the tool (N, world) at tool point ``p`` (3,) moving at ``v`` (3,) m/s."""
        d = self.penetration(p)
        if d <= 0.0:
            return np.zeros(3)
        n = self.spec.surface_normal
        mag = self.spec.stiffness * d - self.spec.damping * float(np.asarray(v, dtype=np.float64) @ n)
        return max(0.0, mag) * n


def force_along(force: np.ndarray, axis: np.ndarray) -> float:
    """The push the tool exerts along ``axis`` (N): ``-force . unit(axis)`` (the reaction of the contact force)."""
    a = np.asarray(axis, dtype=np.float64)
    na = float(np.linalg.norm(a))
    if na < 1e-12:
        return 0.0
    return float(-np.asarray(force, dtype=np.float64) @ (a / na))
