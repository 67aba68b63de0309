"""Contact model for the preview: a spring-damper against the grounded target surface.

Two surfaces: the grounded **plane** (:class:`PlaneContact`) or the target's **local
point cloud** (:class:`CloudContact`), where the plane's height is re-estimated
at every step from the cloud points around the tool point.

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
        object: name of the object whose cloud is the surface (``"pan"`` for ``pan.center``), for the cloud model.
    """

    tool_point: str
    surface_point: np.ndarray
    surface_normal: np.ndarray
    stiffness: float = 2000.0
    damping: float = 20.0
    object: str | None = None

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


class CloudContact(PlaneContact):
    """The same spring-damper against the *local* surface of a point cloud near the tool point.

    At tool point ``p`` the local surface is the weighted least-squares plane of the cloud points
    within ``depth_window`` of ``p`` along ``n`` (the grounded surface normal), weighted by
    ``exp(-l^2 / (2 radius^2))`` of their distance ``l`` across ``n`` and cut at ``3 radius``: its
    weighted centroid, and the normal of the weighted scatter (kept only within ``max_tilt`` of ``n``
    and where the patch is planar). The weights make the estimate vary smoothly as the tool slides, and
    at the cloud's edge the nearest patch is extrapolated as its plane. Penetration and force then
    follow the module docstring with that local plane. With fewer than ``min_points`` points in reach
    (the tool is off the cloud) the grounded plane is used and :attr:`fallbacks` counts it.

    Args:
        spec: the contact; ``surface_point``/``surface_normal`` define the fallback plane and ``n``.
        cloud: (N, 3) world points of the target surface, m (at the pose the target has during the step).
        radius: m, the lateral weight's standard deviation.  depth_window: m, along ``n`` either side of ``p``.
        min_points: points needed for a local estimate.  max_tilt: rad.
    """

    def __init__(
        self,
        spec: ContactSpec,
        cloud: np.ndarray,
        radius: float = 0.008,
        depth_window: float = 0.01,
        min_points: int = 8,
        max_tilt: float = 0.5,
    ) -> None:
        super().__init__(spec)
        pts = np.asarray(cloud, dtype=np.float64).reshape(-1, 3)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if len(pts) < min_points:
            raise RobotError(
                f"contact on {spec.object or 'the target'}: its cloud has {len(pts)} finite points, "
                f"at least {min_points} are needed for the local-surface contact (use the plane instead)"
            )
        if not (radius > 0 and depth_window > 0):
            raise RobotError(f"contact: radius {radius} and depth_window {depth_window} must be > 0 m")
        from scipy.spatial import cKDTree

        self.cloud = pts
        self.tree = cKDTree(pts)
        self.radius, self.depth_window = float(radius), float(depth_window)
        self.min_points, self.cos_tilt = int(min_points), float(np.cos(max_tilt))
        self.fallbacks = 0
        self.queries = 0
        self._normal = self.spec.surface_normal

    def local_surface(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """(point (3,), unit normal (3,)) of the cloud's local plane under ``p``, or None off the cloud."""
        p = np.asarray(p, dtype=np.float64).reshape(3)
        n = self.spec.surface_normal
        idx = self.tree.query_ball_point(p, float(np.hypot(3 * self.radius, self.depth_window)))
        if len(idx) < self.min_points:
            return None
        rel = self.cloud[idx] - p
        h = rel @ n
        lateral = rel - h[:, None] * n
        l2 = np.einsum("ij,ij->i", lateral, lateral)
        keep = (l2 <= 9 * self.radius**2) & (np.abs(h) <= self.depth_window)
        if int(keep.sum()) < self.min_points:
            return None
        w = np.exp(-l2[keep] / (2 * self.radius**2))
        w /= w.sum()
        rk = rel[keep]
        centroid = w @ rk
        d = rk - centroid
        cov = (d * w[:, None]).T @ d
        evals, evecs = np.linalg.eigh(cov)
        cand = evecs[:, 0] if evecs[:, 0] @ n >= 0 else -evecs[:, 0]
        planar = evals[0] < 0.25 * evals[1]  # a plane, not a line or a blob
        normal = cand if planar and cand @ n >= self.cos_tilt else n
        return p + centroid, normal

    def penetration(self, p: np.ndarray) -> float:
        self.queries += 1
        local = self.local_surface(p)
        if local is None:
            self.fallbacks += 1
            return super().penetration(p)
        point, normal = local
        self._normal = normal
        return float(-(np.asarray(p, dtype=np.float64) - point) @ normal)

    def force(self, p: np.ndarray, v: np.ndarray) -> np.ndarray:
        self._normal = self.spec.surface_normal
        d = self.penetration(p)
        if d <= 0.0:
            return np.zeros(3)
        n = self._normal
        mag = self.spec.stiffness * d - self.spec.damping * float(np.asarray(v, dtype=np.float64) @ n)
        return max(0.0, mag) * n


def force_along(force: np.ndarray, axis: np.ndarray) -> float:
    """The push the tool exerts along ``axis`` (N): ``-force . unit(axis)`` (the reaction of the contact force)."""
    a = np.asarray(axis, dtype=np.float64)
    na = float(np.linalg.norm(a))
    if na < 1e-12:
        return 0.0
    return float(-np.asarray(force, dtype=np.float64) @ (a / na))
