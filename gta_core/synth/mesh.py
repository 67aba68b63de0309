"""Small numpy triangle-mesh toolkit for the procedural objects.

A :class:`Part` is one piece of an object with one material (colour, pattern,
shininess). Parts keep their own vertices, so normals are smooth inside a part and
sharp between parts. All coordinates are metres in the object frame.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class Material:
    """Surface appearance of a part.

    Attributes:
        color: (3,) base albedo in [0, 1] (linear RGB).
        pattern: "plain", "wood", "stripes", "dots", "brushed", "rings" or "slot".
        color2: (3,) second colour used by the pattern.
        scale: pattern frequency in cycles per metre.
        specular: 0..1 strength of the highlight; shininess: Blinn-Phong exponent.
    """

    color: tuple[float, float, float]
    pattern: str = "plain"
    color2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    scale: float = 60.0
    specular: float = 0.1
    shininess: float = 20.0
    params: dict[str, Any] = field(default_factory=dict)


@dataclass
class Part:
    """Triangles of one material.

    Attributes:
        vertices: (N, 3) float64 metres.
        triangles: (M, 3) int32 vertex indices.
        material: the surface appearance.
        name: e.g. "handle", "blade".
    """

    vertices: np.ndarray
    triangles: np.ndarray
    material: Material
    name: str = "part"
    #: (4, 4) map from object coordinates to the part's own construction frame (patterns live there).
    frame: np.ndarray = field(default_factory=lambda: np.eye(4))

    def transformed(self, T: np.ndarray) -> Part:
        """The part moved by the rigid (4, 4) ``T``; its pattern moves with it."""
        v = self.vertices @ T[:3, :3].T + T[:3, 3]
        return Part(v, self.triangles.copy(), self.material, self.name, self.frame @ np.linalg.inv(T))


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(N, 3) area-weighted unit vertex normals (orientation follows the winding)."""
    a, b, c = (vertices[triangles[:, i]] for i in range(3))
    fn = np.cross(b - a, c - a)
    vn = np.zeros_like(vertices)
    for i in range(3):
        np.add.at(vn, triangles[:, i], fn)
    n = np.linalg.norm(vn, axis=1, keepdims=True)
    return vn / np.maximum(n, 1e-12)


def grid_surface(points: np.ndarray, wrap: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate a (K, S, 3) grid of points (rows K along the profile, S around).

    ``wrap`` closes the surface around (the last column joins the first).
    Returns vertices (K*S, 3) and triangles.
    """
    K, S, _ = points.shape
    idx = np.arange(K * S).reshape(K, S)
    cols = S if wrap else S - 1
    tris = []
    for j in range(cols):
        j2 = (j + 1) % S
        a, b, c, d = idx[:-1, j], idx[:-1, j2], idx[1:, j], idx[1:, j2]
        tris.append(np.stack([a, c, b], axis=1))
        tris.append(np.stack([b, c, d], axis=1))
    return points.reshape(-1, 3).astype(np.float64), np.concatenate(tris).astype(np.int32)


def lathe(
    profile: np.ndarray,
    segments: int = 48,
    radius_fn: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Surface of revolution about +z.

    Args:
        profile: (K, 2) rows (r, z) in metres, in order along the surface.
        segments: vertices around.
        radius_fn: optional ``f(k_index (K,1), phi (1,S)) -> (K,S)`` radius multiplier
            (threads, flutes).
    """
    profile = np.asarray(profile, dtype=np.float64)
    phi = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    r = profile[:, :1] * np.ones((1, segments))
    if radius_fn is not None:
        r = r * radius_fn(np.arange(len(profile))[:, None], phi[None, :])
    z = profile[:, 1:2] * np.ones((1, segments))
    pts = np.stack([r * np.cos(phi)[None], r * np.sin(phi)[None], z], axis=-1)
    return grid_surface(pts, wrap=True)


def tube(
    path: np.ndarray, radius: float | np.ndarray, segments: int = 10, up: np.ndarray | None = None, ry: Any = None
) -> tuple[np.ndarray, np.ndarray]:
    """A tube along a (K, 3) polyline with (K,) or scalar radius, capped with fans.

    ``ry`` (scalar or (K,)) makes an elliptical section: ``radius`` along the frame's
    first normal, ``ry`` along the second. ``up`` seeds the frame (default world z).
    """
    path = np.asarray(path, dtype=np.float64)
    K = len(path)
    rx = np.broadcast_to(np.asarray(radius, dtype=np.float64), (K,))
    rys = rx if ry is None else np.broadcast_to(np.asarray(ry, dtype=np.float64), (K,))
    t = np.gradient(path, axis=0)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    ref = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, dtype=np.float64)
    if abs(float(np.dot(ref, t[0]))) > 0.95:
        ref = np.array([0.0, 1.0, 0.0])
    n1 = np.zeros_like(path)
    n = ref - np.dot(ref, t[0]) * t[0]
    n /= np.linalg.norm(n)
    for k in range(K):  # parallel transport
        n = n - np.dot(n, t[k]) * t[k]
        n /= max(np.linalg.norm(n), 1e-12)
        n1[k] = n
    n2 = np.cross(t, n1)
    phi = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring = (
        path[:, None, :]
        + (rx[:, None] * np.cos(phi)[None])[..., None] * n1[:, None, :]
        + (rys[:, None] * np.sin(phi)[None])[..., None] * n2[:, None, :]
    )
    v, f = grid_surface(ring, wrap=True)
    caps_v = np.stack([path[0], path[-1]])
    base = len(v)
    s = np.arange(segments)
    cap0 = np.stack([np.full(segments, base), (s + 1) % segments, s], axis=1)
    cap1 = np.stack([np.full(segments, base + 1), (K - 1) * segments + s, (K - 1) * segments + (s + 1) % segments], 1)
    return np.concatenate([v, caps_v]), np.concatenate([f, cap0, cap1]).astype(np.int32)


def extrude(outline: np.ndarray, z0: float, z1: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """Prism from a star-shaped (P, 2) outline (about its centroid) between z0 and z1.

    Returns three (vertices, triangles) pieces: top, bottom and side, so the rim edge
    shades sharp.
    """
    outline = np.asarray(outline, dtype=np.float64)
    P = len(outline)
    c = outline.mean(axis=0)
    s = np.arange(P)
    pieces = []
    for z, flip in ((z1, False), (z0, True)):
        v = np.concatenate([np.r_[c, z][None], np.c_[outline, np.full(P, z)]])
        f = np.stack([np.zeros(P, int), 1 + s, 1 + (s + 1) % P], axis=1)
        pieces.append((v, f[:, [0, 2, 1]] if flip else f))
    side = np.stack([np.c_[outline, np.full(P, z0)], np.c_[outline, np.full(P, z1)]])
    pieces.append(grid_surface(side, wrap=True))
    return [(v, f.astype(np.int32)) for v, f in pieces]


def box(
    size: tuple[float, float, float], center: tuple[float, float, float] = (0, 0, 0)
) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned box with 4 vertices per face (flat shading)."""
    sx, sy, sz = (s / 2 for s in size)
    c = np.asarray(center, dtype=np.float64)
    faces = []
    for axis in range(3):
        for sign in (-1, 1):
            u, w = [a for a in range(3) if a != axis]
            quad = np.zeros((4, 3))
            quad[:, axis] = sign
            quad[:, u] = [-1, 1, 1, -1]
            quad[:, w] = [-1, -1, 1, 1]
            faces.append(quad)
    v = np.concatenate(faces) * np.array([sx, sy, sz]) + c
    f = []
    for i in range(6):
        b = 4 * i
        f += [[b, b + 1, b + 2], [b, b + 2, b + 3]]
    return v, np.asarray(f, dtype=np.int32)


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def rigid(R: np.ndarray | None = None, t: Any = (0, 0, 0)) -> np.ndarray:
    """(4, 4) transform from a rotation (3, 3) and a translation (3,)."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=np.float64)
    return T


#: Rotation taking the lathe axis +z onto +x (for objects that lie along x).
Z_TO_X = rot_y(np.pi / 2)
