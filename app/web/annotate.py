"""Picking: turn a click ray into a reference pixel.

viser has no click event on point clouds, so a scene click gives a ray
(origin and unit direction in the scene frame) and the server intersects it:

- with the reference cloud (:func:`pick_cloud`): the point nearest to the ray
  within a tolerance that grows with distance, preferring the first surface hit;
- with the reference image plane (:func:`pick_image`): the ray-plane intersection
  mapped to a pixel ``[u, v]``.

A click on a clickable node (the image plane, a keypoint sphere) also reaches the
scene-level callback, in either order; :class:`ClickDeduper` drops whichever copy comes second.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

#: Ray-to-point tolerance: ``PICK_TOL_ABS + PICK_TOL_REL * distance`` metres.
PICK_TOL_ABS = 0.004
PICK_TOL_REL = 0.012


def pick_cloud(
    origin: np.ndarray,
    direction: np.ndarray,
    points: np.ndarray,
    tol_abs: float = PICK_TOL_ABS,
    tol_rel: float = PICK_TOL_REL,
) -> int | None:
    """Index of the cloud point a ray hits, or None.

    Args:
        origin: (3,) ray origin, metres.
        direction: (3,) ray direction (normalised here).
        points: (N, 3) cloud points in the same frame, metres.
        tol_abs, tol_rel: a point counts as hit when its distance to the ray is below
            ``tol_abs + tol_rel * t`` (t = distance along the ray).

    Returns:
        Among the points hit, the one nearest the ray within the first 1 cm of depth
        of the nearest hit (the visible surface), or None when nothing is hit.
    """
    o = np.asarray(origin, dtype=np.float64).reshape(3)
    d = np.asarray(direction, dtype=np.float64).reshape(3)
    n = np.linalg.norm(d)
    if len(points) == 0 or not np.isfinite(n) or n < 1e-12 or not np.isfinite(o).all():
        return None
    d = d / n
    rel = np.asarray(points, dtype=np.float64) - o
    t = rel @ d
    perp = np.linalg.norm(rel - t[:, None] * d, axis=1)
    hit = (t > 0) & (perp < tol_abs + tol_rel * np.maximum(t, 0))
    if not hit.any():
        return None
    idx = np.nonzero(hit)[0]
    t_front = t[idx].min()
    front = idx[t[idx] < t_front + 0.01]
    return int(front[np.argmin(perp[front])])


@dataclass(frozen=True)
class ImagePlane:
    """Where an image of size (width, height) px lies in the scene.

    Local frame as viser draws images: x right, y down (image rows), centred, of size
    (render_width, render_height) metres; R (3, 3) and t (3,) map local to scene.
    """

    width: int
    height: int
    render_width: float
    render_height: float
    R: np.ndarray
    t: np.ndarray

    def pixel_to_scene(self, uv: np.ndarray) -> np.ndarray:
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        x = ((uv[:, 0] + 0.5) / self.width - 0.5) * self.render_width
        y = ((uv[:, 1] + 0.5) / self.height - 0.5) * self.render_height
        local = np.stack([x, y, np.zeros_like(x)], axis=1)
        return local @ self.R.T + self.t


def pick_image(origin: np.ndarray, direction: np.ndarray, plane: ImagePlane) -> np.ndarray | None:
    """Pixel (2,) ``[u, v]`` where the ray meets the image, or None when it misses."""
    o = np.asarray(origin, dtype=np.float64).reshape(3)
    d = np.asarray(direction, dtype=np.float64).reshape(3)
    o_l = plane.R.T @ (o - plane.t)
    d_l = plane.R.T @ d
    if abs(d_l[2]) < 1e-9:
        return None
    s = -o_l[2] / d_l[2]
    if s <= 0:
        return None
    p = o_l + s * d_l
    u = (p[0] / plane.render_width + 0.5) * plane.width - 0.5
    v = (p[1] / plane.render_height + 0.5) * plane.height - 0.5
    if not (-0.5 <= u <= plane.width - 0.5 and -0.5 <= v <= plane.height - 0.5):
        return None
    return np.array([u, v])


def ray_distance(origin: np.ndarray, direction: np.ndarray, point: np.ndarray) -> float:
    """How far along the ray (origin, direction (3,)) a point (3,) lies, metres: which of two hits is in front."""
    d = np.asarray(direction, dtype=np.float64).reshape(3)
    return float((np.asarray(point, dtype=np.float64).reshape(3) - np.asarray(origin, dtype=np.float64)) @ d) / max(
        float(np.linalg.norm(d)), 1e-12
    )


def ray_hit(
    origin: np.ndarray,
    direction: np.ndarray,
    plane: ImagePlane | None,
    points: np.ndarray | None,
    pixels: np.ndarray | None,
) -> tuple[np.ndarray, float] | None:
    """(pixel (2,), distance along the ray) where a click ray meets a frame's image or its cloud, or None.

    The image plane is tried first; the cloud's ``points`` (N, 3), scene metres, carry their frame ``pixels``.
    """
    if plane is not None:
        uv = pick_image(origin, direction, plane)
        if uv is not None:
            return uv, ray_distance(origin, direction, plane.pixel_to_scene(uv)[0])
    if points is not None and pixels is not None:
        idx = pick_cloud(origin, direction, points)
        if idx is not None:
            return pixels[idx].astype(np.float64), ray_distance(origin, direction, points[idx])
    return None


class ClickDeduper:
    """Lets one copy of a click through: a click on a clickable node reaches both the node's callback and the
    scene's, in either order, with rays that differ a little (viser computes them apart). The copy that
    arrives second (a ray from the same origin, within ``angle_rad`` of the first, within ``window_s``) is
    dropped."""

    def __init__(self, window_s: float = 0.5, angle_rad: float = 0.01) -> None:
        self.window_s = window_s
        self.cos = float(np.cos(angle_rad))
        self._last: tuple[float, np.ndarray, np.ndarray] | None = None

    def first(self, origin: tuple[float, ...], direction: tuple[float, ...]) -> bool:
        """True for a click's first copy (and remember it), False for its second."""
        now = time.monotonic()
        o = np.asarray(origin, dtype=np.float64)
        d = np.asarray(direction, dtype=np.float64)
        d = d / max(float(np.linalg.norm(d)), 1e-12)
        if self._last is not None:
            t, o0, d0 = self._last
            if now - t < self.window_s and np.allclose(o, o0, atol=1e-5) and float(d @ d0) > self.cos:
                self._last = None  # a third, later click on the same ray is a new click
                return False
        self._last = (now, o, d)
        return True
