"""Grounding: matched pixels become 3D keypoints, and 3D keypoints become task axes.

A :class:`GroundedKeypoint` is a named world point (metres) with the pixel it came
from and its match score. A :class:`GroundedAxis` is a named world unit vector with
an optional origin and a human-readable *provenance* saying how it was obtained:

- ``axis_global("gravity", [0, 0, -1])`` -> provenance ``"global"``;
- ``axis_from_keypoints("tip_dir", "spatula.neck", neck, "spatula.tip", tip)``
  -> ``unit(tip - neck)``, provenance ``"keypoints:spatula.neck->spatula.tip"``;
- ``surface_normal(frame, center)`` -> PCA of the target's 3D neighbourhood, the
  smallest-variance direction, oriented toward the camera; provenance e.g.
  ``"normal@pan.center (PCA, r=0.015 m, 312 pts)"``;
- ``principal_direction`` / ``edge_direction``: the largest-variance direction of the
  neighbourhood (or of its depth-edge pixels), with a deterministic sign;
- ``project_onto_plane(axis, normal)``: the axis with its normal component removed.

Points in the air (a hole's centre on a plate's top surface, the centre of a cup's opening) are lifted by
:func:`lift_off_surface`: the pixel's ray is cut with the plane of the surface ring around the opening.

All points and vectors are in the world frame (the robot base, z up), in metres.
Failures raise :class:`~gta_core.errors.GroundingError` or its subclass
:class:`~gta_core.errors.DegenerateAxisError`; nothing returns NaNs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from gta_core.errors import DegenerateAxisError, FrameError, GroundingError
from gta_core.scene import Frame

#: Shorter than this (metres, or unitless for directions) counts as zero length.
MIN_AXIS_LENGTH = 1e-6

#: Fewest neighbourhood points a PCA axis is computed from.
MIN_PCA_POINTS = 10
#: With ``min_height``: a neighbourhood point needs this many points within this radius (m) to count.
ISOLATED_MIN_POINTS, ISOLATED_RADIUS_M = 6, 0.004

#: surface_normal: refuse when the two smallest PCA variances are this close (no dominant plane).
NORMAL_AMBIGUITY = 0.8

#: principal/edge direction: refuse when the two largest PCA variances are this close (no dominant line).
DIRECTION_AMBIGUITY = 0.8

#: Largest half-window, in pixels, searched for a neighbourhood.
MAX_WINDOW_PX = 160


# --------------------------------------------------------------------------- values


def _vec(x: Any, n: int, what: str) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise GroundingError(f"{what}: expected {n} numbers, got {x!r}") from None
    if a.shape != (n,):
        raise GroundingError(f"{what}: expected shape ({n},), got {list(np.shape(x))}")
    if not np.isfinite(a).all():
        raise GroundingError(f"{what}: contains NaN or inf: {a.tolist()}")
    return a


@dataclass
class GroundedKeypoint:
    """A keypoint transferred to a target frame and lifted to 3D.

    Attributes:
        name: keypoint name, e.g. ``"tip"`` or ``"spatula.tip"``.
        pixel: (2,) ``[u, v]`` in the target image (pixels).
        point: (3,) world position in metres.
        score: match confidence (see :mod:`gta_core.correspondence`: the peak cosine similarity, in [-1, 1]).
        low_confidence: True when the score is below the matcher's threshold.
    """

    name: str
    pixel: np.ndarray
    point: np.ndarray
    score: float = 1.0
    low_confidence: bool = False

    def __post_init__(self) -> None:
        self.pixel = _vec(self.pixel, 2, f"keypoint '{self.name}' pixel")
        self.point = _vec(self.point, 3, f"keypoint '{self.name}' point")
        self.score = float(self.score)
        self.low_confidence = bool(self.low_confidence)

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "pixel": [float(x) for x in self.pixel],
            "point": [float(x) for x in self.point],
            "score": float(self.score),
            "low_confidence": bool(self.low_confidence),
        }

    @classmethod
    def from_json(cls, d: dict[str, Any], name: str | None = None) -> GroundedKeypoint:
        """Inverse of :meth:`to_json`; ``name`` overrides (or supplies) the name."""
        if not isinstance(d, dict):
            raise GroundingError(f"grounded keypoint: expected an object, got {type(d).__name__}")
        nm = name if name is not None else d.get("name")
        if not isinstance(nm, str) or not nm:
            raise GroundingError("grounded keypoint: missing 'name'")
        for key in ("pixel", "point"):
            if key not in d:
                raise GroundingError(f"grounded keypoint '{nm}': missing '{key}'")
        return cls(nm, d["pixel"], d["point"], float(d.get("score", 1.0)), bool(d.get("low_confidence", False)))


@dataclass
class GroundedAxis:
    """A task axis in the world frame.

    Attributes:
        name: axis name, e.g. ``"pan.scrape_dir"``.
        vector: (3,) unit vector, world frame.
        origin: (3,) world point in metres the axis is attached to, or None (global axes).
        provenance: how the axis was obtained (see the module docstring).
    """

    name: str
    vector: np.ndarray
    origin: np.ndarray | None = None
    provenance: str = "global"

    def __post_init__(self) -> None:
        v = _vec(self.vector, 3, f"axis '{self.name}' vector")
        n = float(np.linalg.norm(v))
        if n < MIN_AXIS_LENGTH:
            raise DegenerateAxisError(f"axis '{self.name}' ({self.provenance}): vector has zero length")
        self.vector = v / n
        if self.origin is not None:
            self.origin = _vec(self.origin, 3, f"axis '{self.name}' origin")

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "vector": [float(x) for x in self.vector],
            "origin": None if self.origin is None else [float(x) for x in self.origin],
            "provenance": self.provenance,
        }

    @classmethod
    def from_json(cls, d: dict[str, Any], name: str | None = None) -> GroundedAxis:
        """Inverse of :meth:`to_json`; ``name`` overrides (or supplies) the name."""
        if not isinstance(d, dict):
            raise GroundingError(f"grounded axis: expected an object, got {type(d).__name__}")
        nm = name if name is not None else d.get("name")
        if not isinstance(nm, str) or not nm:
            raise GroundingError("grounded axis: missing 'name'")
        if "vector" not in d:
            raise GroundingError(f"grounded axis '{nm}': missing 'vector'")
        return cls(nm, d["vector"], d.get("origin"), str(d.get("provenance", "global")))


PointLike = np.ndarray | GroundedKeypoint


def _point(p: PointLike | Any, what: str) -> np.ndarray:
    if isinstance(p, GroundedKeypoint):
        return p.point
    return _vec(p, 3, what)


# --------------------------------------------------------------------------- lifting


def lift_pixels(frame: Frame, pixels: np.ndarray, max_radius: int = 25) -> tuple[np.ndarray, np.ndarray]:
    """World points of pixels, filling depth holes from the nearest valid pixel.

    Args:
        frame: an RGB-D frame.
        pixels: (N, 2) ``[u, v]``.
        max_radius: how far (pixels) to look for valid depth around a hole.

    Returns:
        points (N, 3) world metres, and filled (N,) bool: True where the pixel itself had no depth.
        A filled pixel is back-projected along its own ray at the neighbour's depth.

    Raises:
        GroundingError: when the frame has no depth or a pixel has no valid depth nearby.
    """
    if frame.depth is None:
        raise GroundingError(f"{frame.name}: the target has no depth, so matches cannot be lifted to 3D")
    uv = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    if not np.isfinite(uv).all():
        raise GroundingError(f"{frame.name}: cannot lift non-finite pixels")
    ui = np.clip(np.round(uv[:, 0]).astype(int), 0, frame.width - 1)
    vi = np.clip(np.round(uv[:, 1]).astype(int), 0, frame.height - 1)
    filled = frame.depth[vi, ui] <= 0
    try:
        pts = frame.lift(uv, max_radius)
    except FrameError as e:
        raise GroundingError(f"cannot lift a match to 3D: {e}") from None
    return pts, filled


#: lift_off_surface: the pixel's depth must lie this far (metres) behind the near surface ring to be an opening.
OPENING_GAP = 0.005

#: lift_off_surface: RANSAC inlier distance (metres) of the near surface's plane.
RING_BAND = 0.004


@dataclass
class OffSurfaceLift:
    """Result of :func:`lift_off_surface`.

    Attributes:
        point: (3,) world metres: the pixel's ray cut with the plane of the surrounding surface.
        plane_normal: (3,) unit normal of that plane (toward the camera).
        ring_points: how many points the plane was fitted to.
        gap: how far (metres, along the ray) the pixel's own depth lies behind the plane.
        provenance: e.g. ``"surface-ring (r=0.02 m, 143 pts, gap 15.2 mm)"``.
    """

    point: np.ndarray
    plane_normal: np.ndarray
    ring_points: int
    gap: float
    provenance: str


def lift_off_surface(
    frame: Frame,
    pixel: np.ndarray,
    radius: float = 0.02,
    gap: float = OPENING_GAP,
    band: float = RING_BAND,
    min_sectors: int = 6,
    support_height: float | None = None,
    max_wall_gap: float | None = None,
) -> OffSurfaceLift | None:
    """Lift a pixel that looks *through an opening* (a plate's hole, a cup's mouth) onto the opening's plane.

    A keypoint such as a hole's centre on the top surface, or the centre of a cup's opening, is a point in
    the air: its pixel's depth is the table through the hole, or the cup's inside. Method:

    1. take the target's 3D points within ``radius`` metres (measured across the ray) of the pixel's ray;
    2. their *near surface*: of the points more than ``gap`` nearer (along the ray) than the pixel's own
       point, the largest plane (seeded RANSAC, inliers within ``band`` metres) -- the top surface or the
       rim around the opening;
    3. it must surround the pixel: its points fall in at least ``min_sectors`` of 8 angular sectors around
       the ray, and the pixel's own depth lies more than ``gap`` behind the plane fitted (least squares, SVD)
       to the near cluster;
    4. the result is the pixel's ray cut with that plane.

    With ``support_height`` set, the pixel's own point must also lie within that height of the world table
    plane z = 0 (it sees the support *through* the object): that is the automatic test of
    :func:`gta_core.correspondence.match`, which must not lift a genuine inner surface (a mug's inner bottom).
    With ``max_wall_gap`` set as well, a pixel above the table is still lifted when it lies at most that far
    (metres, along the ray) behind the surrounding surface: it sees the *wall* of a shallow through-hole (a
    plate's hole), not the inside of a deep container, whose bottom lies far behind its rim.

    Returns:
        The lift, or None when the pixel does not look through an opening (then lift it as usual).

    Raises:
        GroundingError: the frame has no depth, or the pixel is not finite.
    """
    d = frame.depth
    if d is None:
        raise GroundingError(f"{frame.name}: no depth, so an opening cannot be measured")
    uv = _vec(pixel, 2, "lift_off_surface pixel")
    cam = frame.camera
    ui = int(np.clip(round(uv[0]), 0, frame.width - 1))
    vi = int(np.clip(round(uv[1]), 0, frame.height - 1))
    z0 = float(d[vi, ui])
    if z0 <= 0:
        return None
    p0 = cam.pixel_to_world(np.array([[ui, vi]]), np.array([z0]))[0]
    above_support = support_height is not None and p0[2] > support_height
    if above_support and max_wall_gap is None:
        return None
    half = int(min(MAX_WINDOW_PX, math.ceil(1.2 * radius * max(cam.fx, cam.fy) / max(z0 * 0.5, 1e-3)) + 2))
    u0, u1 = max(0, ui - half), min(frame.width, ui + half + 1)
    v0, v1 = max(0, vi - half), min(frame.height, vi + half + 1)
    vv, uu = np.nonzero(d[v0:v1, u0:u1] > 0)
    if len(vv) < MIN_PCA_POINTS:
        return None
    uu, vv = uu + u0, vv + v0
    zz = d[vv, uu].astype(np.float64)
    pts = cam.pixel_to_world(np.stack([uu, vv], axis=1), zz)
    origin, direction = cam.ray(uv.reshape(1, 2))
    o, r = origin.reshape(3), direction.reshape(3) / np.linalg.norm(direction)
    rel = pts - o
    along = rel @ r
    across = rel - along[:, None] * r
    dist = np.linalg.norm(across, axis=1)
    keep = (dist <= radius) & (dist > 1e-4)
    if keep.sum() < MIN_PCA_POINTS:
        return None
    along0 = float((p0 - o) @ r)
    cand = np.nonzero(keep & (along < along0 - gap))[0]
    if len(cand) < MIN_PCA_POINTS:
        return None
    ring = np.zeros(len(pts), dtype=bool)
    ring[cand[_ransac_plane(pts[cand], band)]] = True
    if ring.sum() < MIN_PCA_POINTS:
        return None
    # the near cluster must surround the ray (an opening), not lie to one side of it (an edge)
    t1 = np.cross(r, [0.0, 0.0, 1.0] if abs(r[2]) < 0.9 else [1.0, 0.0, 0.0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(r, t1)
    ang = np.arctan2(across[ring] @ t2, across[ring] @ t1)
    sectors = np.unique(np.floor((ang + np.pi) / (2 * np.pi) * 8).astype(int) % 8)
    if len(sectors) < min_sectors:
        return None
    q = pts[ring]
    c = q.mean(axis=0)
    _, _, vt = np.linalg.svd(q - c, full_matrices=False)
    n = vt[2]
    if n @ (cam.position - c) < 0:
        n = -n
    denom = float(n @ r)
    if abs(denom) < 0.1:  # the plane is seen edge-on: the cut is ill-conditioned
        return None
    t = float(n @ (c - o)) / denom
    hit = o + t * r
    behind = float((p0 - o) @ r) - t
    if not (t > 0 and behind > gap):
        return None
    if above_support and behind > float(max_wall_gap):  # type: ignore[arg-type]
        return None
    return OffSurfaceLift(
        hit,
        n,
        int(ring.sum()),
        behind,
        f"surface-ring (r={radius:g} m, {int(ring.sum())} pts, gap {behind * 1000:.1f} mm)",
    )


def _ransac_plane(pts: np.ndarray, tol: float, iters: int = 64, seed: int = 0) -> np.ndarray:
    """Indices of the inliers (within ``tol`` metres) of the best plane through ``pts`` (M, 3); seeded."""
    rng = np.random.default_rng(seed)
    best = np.zeros(0, dtype=np.int64)
    m = len(pts)
    for _ in range(iters):
        a, b, c = pts[rng.choice(m, 3, replace=False)]
        n = np.cross(b - a, c - a)
        ln = float(np.linalg.norm(n))
        if ln < 1e-9:
            continue
        inl = np.nonzero(np.abs((pts - a) @ (n / ln)) <= tol)[0]
        if len(inl) > len(best):
            best = inl
    return best


def ground_keypoints(
    frame: Frame,
    pixels: dict[str, np.ndarray],
    scores: dict[str, float] | None = None,
    max_radius: int = 25,
) -> dict[str, GroundedKeypoint]:
    """Lift named pixels ``{name: (2,)}`` to :class:`GroundedKeypoint` (score 1.0 unless given)."""
    names = list(pixels)
    if not names:
        return {}
    pts, _ = lift_pixels(frame, np.stack([np.asarray(pixels[n], dtype=np.float64) for n in names]), max_radius)
    sc = scores or {}
    return {n: GroundedKeypoint(n, pixels[n], pts[i], float(sc.get(n, 1.0))) for i, n in enumerate(names)}


# --------------------------------------------------------------------------- axes


def axis_global(name: str, vector: np.ndarray | list[float]) -> GroundedAxis:
    """A fixed world axis (e.g. gravity ``[0, 0, -1]`` or world up ``[0, 0, 1]``), normalised."""
    return GroundedAxis(name, _vec(vector, 3, f"axis '{name}'"), None, "global")


def axis_from_keypoints(name: str, a_name: str, a: PointLike, b_name: str, b: PointLike) -> GroundedAxis:
    """``unit(b - a)``, attached at ``a``.

    Raises:
        DegenerateAxisError: when ``|b - a| < 1e-6`` m (the two keypoints coincide).
    """
    pa = _point(a, f"axis '{name}': keypoint '{a_name}'")
    pb = _point(b, f"axis '{name}': keypoint '{b_name}'")
    d = pb - pa
    n = float(np.linalg.norm(d))
    if n < MIN_AXIS_LENGTH:
        raise DegenerateAxisError(
            f"axis '{name}': keypoints '{a_name}' and '{b_name}' coincide ({n:.2e} m apart), so unit({b_name} - "
            f"{a_name}) is undefined; pick keypoints that are apart"
        )
    return GroundedAxis(name, d / n, pa.copy(), f"keypoints:{a_name}->{b_name}")


def neighbourhood(frame: Frame, point: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Target points within ``radius`` metres of ``point``.

    Only pixels in an image window around the point's projection are looked at (the window
    covers ``radius`` at the point's depth, plus a margin), so this costs O(window), not O(image).

    Returns:
        points (M, 3) world metres and their pixels (M, 2) int ``[u, v]``.
    """
    d = frame.depth
    if d is None:
        raise GroundingError(f"{frame.name}: no depth, so local geometry cannot be measured")
    cam = frame.camera
    uv, z = cam.project(point.reshape(1, 3))
    if not np.isfinite(uv).all() or z[0] <= 0:
        raise GroundingError(f"{frame.name}: point {np.round(point, 4).tolist()} is behind the camera")
    half = int(min(MAX_WINDOW_PX, math.ceil(1.5 * radius * max(cam.fx, cam.fy) / z[0]) + 2))
    u0 = int(np.clip(math.floor(uv[0, 0]) - half, 0, frame.width))
    u1 = int(np.clip(math.ceil(uv[0, 0]) + half + 1, 0, frame.width))
    v0 = int(np.clip(math.floor(uv[0, 1]) - half, 0, frame.height))
    v1 = int(np.clip(math.ceil(uv[0, 1]) + half + 1, 0, frame.height))
    if u1 <= u0 or v1 <= v0:
        raise GroundingError(f"{frame.name}: point {np.round(point, 4).tolist()} projects outside the image")
    vv, uu = np.nonzero(d[v0:v1, u0:u1] > 0)
    uu, vv = uu + u0, vv + v0
    pix = np.stack([uu, vv], axis=1)
    pts = cam.pixel_to_world(pix, d[vv, uu])
    keep = np.linalg.norm(pts - point, axis=1) <= radius
    return pts[keep], pix[keep]


def _pca(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (3,) ascending and eigenvectors (3, 3) (columns) of the points' covariance."""
    c = pts - pts.mean(axis=0)
    w, v = np.linalg.eigh(c.T @ c / len(pts))
    return np.maximum(w, 0.0), v


def _sign_fixed(v: np.ndarray, toward: np.ndarray | None) -> np.ndarray:
    """Deterministic sign: along ``toward`` if given, else the largest-magnitude component positive."""
    if toward is not None and abs(float(v @ toward)) > 1e-9:
        return v if v @ toward > 0 else -v
    k = int(np.argmax(np.abs(v)))  # argmax picks the first of equal components: x before y before z
    return v if v[k] > 0 else -v


def surface_normal(
    frame: Frame, point: PointLike, radius: float = 0.015, name: str = "surface_normal", at: str | None = None
) -> GroundedAxis:
    """Surface normal at ``point``: the smallest-variance PCA direction of the target's 3D points
    within ``radius`` metres, oriented toward the camera.

    Args:
        frame: the RGB-D target frame.
        point: (3,) world point (or a :class:`GroundedKeypoint`; its name then labels the provenance).
        radius: neighbourhood radius in metres.
        name: the axis name.
        at: label for the provenance (defaults to the keypoint's name, or ``"point"``).

    Raises:
        GroundingError: too few points near ``point`` (fewer than :data:`MIN_PCA_POINTS`).
        DegenerateAxisError: no dominant plane (the two smallest variances within :data:`NORMAL_AMBIGUITY`).
    """
    p, label = _point(point, f"axis '{name}': point"), _label(point, at)
    pts, _ = _neighbourhood_checked(frame, p, radius, name, label)
    w, v = _pca(pts)
    if w[1] <= 1e-18 or w[0] / w[1] > NORMAL_AMBIGUITY:
        raise DegenerateAxisError(
            f"axis '{name}': the neighbourhood of {label} (r={radius:g} m) has no dominant plane "
            f"(PCA variances {w[0]:.2e}, {w[1]:.2e}, {w[2]:.2e}); try a larger radius"
        )
    n = v[:, 0]
    to_cam = frame.camera.position - p
    n = n if n @ to_cam >= 0 else -n
    return GroundedAxis(name, n, p.copy(), f"normal@{label} (PCA, r={radius:g} m, {len(pts)} pts)")


def principal_direction(
    frame: Frame,
    point: PointLike,
    radius: float = 0.015,
    name: str = "principal_dir",
    at: str | None = None,
    toward: np.ndarray | None = None,
    min_height: float | None = None,
) -> GroundedAxis:
    """Principal direction at ``point``: the largest-variance PCA direction of the 3D neighbourhood.

    The sign is deterministic: if ``toward`` (a (3,) world *direction*) is given, the axis has a
    positive dot product with it; otherwise its largest-magnitude world component is positive
    (ties resolved x, then y, then z).

    ``min_height`` (metres), when given, ignores neighbourhood points less than that far above the
    world plane z = 0 (the table in the robot's world frame), so a thin object lying on the table
    (a screw, a shaft) is measured without the table around it; of the points left, those with fewer than
    :data:`ISOLATED_MIN_POINTS` within :data:`ISOLATED_RADIUS_M` (the table's depth noise that passes the cut,
    scattered over the neighbourhood) are dropped too (Open3D's radius outlier removal).

    Raises:
        GroundingError: too few points near ``point``.
        DegenerateAxisError: no dominant line (the two largest variances within :data:`DIRECTION_AMBIGUITY`).
    """
    p, label = _point(point, f"axis '{name}': point"), _label(point, at)
    pts, _ = _neighbourhood_checked(frame, p, radius, name, label, min_height)
    return _principal(pts, p, name, label, radius, toward, "principal")


def edge_direction(
    frame: Frame,
    point: PointLike,
    radius: float = 0.015,
    name: str = "edge_dir",
    at: str | None = None,
    toward: np.ndarray | None = None,
    jump: float = 0.01,
) -> GroundedAxis:
    """Direction of the depth edge near ``point``: the principal direction of the *edge* points
    within ``radius`` metres. An edge point is a pixel with depth whose 4-neighbour is a hole or
    lies more than ``jump`` metres farther away (an occluding contour, e.g. a rim or a blade edge).
    The sign convention is that of :func:`principal_direction`.

    Raises:
        GroundingError: fewer than :data:`MIN_PCA_POINTS` edge points near ``point``.
        DegenerateAxisError: the edge points have no dominant line.
    """
    p, label = _point(point, f"axis '{name}': point"), _label(point, at)
    pts, pix = neighbourhood(frame, p, radius)
    d = frame.require_depth()
    pad = np.pad(d, 1, mode="constant", constant_values=0.0)
    u, v = pix[:, 0] + 1, pix[:, 1] + 1
    centre = pad[v, u]
    edge = np.zeros(len(pix), dtype=bool)
    for du, dv in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        nb = pad[v + dv, u + du]
        # Only the near side of a depth jump is the object's edge; the far side is the background behind it.
        edge |= (nb <= 0) | (nb - centre > jump)
    epts = pts[edge]
    if len(epts) < MIN_PCA_POINTS:
        raise GroundingError(
            f"axis '{name}': only {len(epts)} depth-edge points within {radius:g} m of {label}; "
            f"need {MIN_PCA_POINTS} (is {label} on an edge?)"
        )
    return _principal(epts, p, name, label, radius, toward, "edge")


def project_onto_plane(axis: GroundedAxis, normal: GroundedAxis | np.ndarray, name: str | None = None) -> GroundedAxis:
    """``axis`` with its component along ``normal`` removed, renormalised (same origin).

    Raises:
        DegenerateAxisError: when ``axis`` is (nearly) parallel to ``normal``.
    """
    n = normal.vector if isinstance(normal, GroundedAxis) else _vec(normal, 3, "plane normal")
    nn = float(np.linalg.norm(n))
    if nn < MIN_AXIS_LENGTH:
        raise DegenerateAxisError("project_onto_plane: the plane normal has zero length")
    n = n / nn
    r = axis.vector - (axis.vector @ n) * n
    out_name = name or axis.name
    if float(np.linalg.norm(r)) < MIN_AXIS_LENGTH:
        raise DegenerateAxisError(
            f"axis '{out_name}': '{axis.name}' is parallel to the plane normal, so its projection onto the plane is zero"
        )
    nlabel = normal.name if isinstance(normal, GroundedAxis) else np.round(n, 4).tolist()
    return GroundedAxis(out_name, r, axis.origin, f"{axis.provenance} projected onto plane normal to {nlabel}")


#: RANSAC settings of :func:`support_normal`: inlier distance (m), hypotheses, and the fewest inliers.
SUPPORT_TOLERANCE = 0.003
SUPPORT_ITERATIONS = 100
#: Points the RANSAC hypotheses are scored on (a fixed-seed subsample; the refit uses every inlier).
SUPPORT_SAMPLE = 2000
SUPPORT_MIN_INLIERS = 50


def support_normal(
    frame: Frame, point: np.ndarray, radius: float = 0.15, name: str = "up", at: str = "point"
) -> GroundedAxis:
    """Normal of the dominant plane among the target's points within ``radius`` m of ``point``.

    With ``radius`` reaching past the object, the dominant plane is the support it stands on (the table).
    The plane is found by RANSAC (:data:`SUPPORT_ITERATIONS` three-point hypotheses scored on a subsample of
    :data:`SUPPORT_SAMPLE` points, all from a fixed seed, so it is deterministic; inliers within
    :data:`SUPPORT_TOLERANCE` m), refined by PCA on its inliers and
    oriented toward the camera.

    Raises:
        GroundingError: fewer than :data:`SUPPORT_MIN_INLIERS` points, or no plane with that many inliers.
    """
    p = _point(point, f"axis '{name}': point at {at}")
    if not (math.isfinite(radius) and radius > 0):
        raise GroundingError(f"axis '{name}': radius must be a positive number of metres, got {radius}")
    pts, _ = neighbourhood(frame, p, radius)
    if len(pts) < SUPPORT_MIN_INLIERS:
        raise GroundingError(
            f"axis '{name}': only {len(pts)} target points within {radius:g} m of {at}; the support plane needs "
            f"{SUPPORT_MIN_INLIERS} (a depth hole, or a radius too small)"
        )
    rng = np.random.default_rng(0)
    sample = pts if len(pts) <= SUPPORT_SAMPLE else pts[rng.choice(len(pts), SUPPORT_SAMPLE, replace=False)]
    best_n, best_count = None, 0
    for _ in range(SUPPORT_ITERATIONS):
        a, b, c = sample[rng.choice(len(sample), 3, replace=False)]
        n = np.cross(b - a, c - a)
        nn = float(np.linalg.norm(n))
        if nn < 1e-9:
            continue
        n = n / nn
        count = int((np.abs((sample - a) @ n) <= SUPPORT_TOLERANCE).sum())
        if count > best_count:
            best_n, best_count, best_a = n, count, a
    if best_n is None or best_count < SUPPORT_MIN_INLIERS:
        raise GroundingError(
            f"axis '{name}': no plane with {SUPPORT_MIN_INLIERS} points within {radius:g} m of {at} "
            f"(best {best_count} of {len(sample)}); is the support in view?"
        )
    inl = pts[np.abs((pts - best_a) @ best_n) <= SUPPORT_TOLERANCE]
    if len(inl) < SUPPORT_MIN_INLIERS:  # pragma: no cover - the subsample's inliers are among them
        raise GroundingError(f"axis '{name}': the support plane near {at} has only {len(inl)} inliers")
    c = inl - inl.mean(axis=0)
    _, v = np.linalg.eigh(c.T @ c)
    n = v[:, 0]
    n = n if n @ (frame.camera.position - p) >= 0 else -n
    return GroundedAxis(name, n, p.copy(), f"support@{at} (RANSAC plane, r={radius:g} m, {len(inl)} pts)")


# --------------------------------------------------------------------------- helpers


def _label(point: Any, at: str | None) -> str:
    if at is not None:
        return at
    if isinstance(point, GroundedKeypoint):
        return point.name
    return "point"


def _neighbourhood_checked(
    frame: Frame, p: np.ndarray, radius: float, name: str, label: str, min_height: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    if not (math.isfinite(radius) and radius > 0):
        raise GroundingError(f"axis '{name}': radius must be a positive number of metres, got {radius}")
    pts, pix = neighbourhood(frame, p, radius)
    if min_height is not None:
        keep = pts[:, 2] >= min_height
        pts, pix = pts[keep], pix[keep]
        if len(pts) > MIN_PCA_POINTS:
            # Table noise that passes the height cut is scattered, the thin object's points are dense: drop
            # the points with fewer than ISOLATED_MIN_POINTS within ISOLATED_RADIUS_M (seed 0 screwdriver
            # shaft axes: up to 5.7 deg off with the scattered points, 1.6 without)
            import open3d as o3d

            cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
            _, dense = cloud.remove_radius_outlier(nb_points=ISOLATED_MIN_POINTS, radius=ISOLATED_RADIUS_M)
            if len(dense) >= MIN_PCA_POINTS:
                pts, pix = pts[dense], pix[dense]
    if len(pts) < MIN_PCA_POINTS:
        raise GroundingError(
            f"axis '{name}': only {len(pts)} target points within {radius:g} m of {label}; need {MIN_PCA_POINTS} "
            "(a depth hole, or a radius too small)"
        )
    return pts, pix


def _principal(
    pts: np.ndarray, p: np.ndarray, name: str, label: str, radius: float, toward: np.ndarray | None, kind: str
) -> GroundedAxis:
    w, v = _pca(pts)
    if w[2] <= 1e-18 or w[1] / w[2] > DIRECTION_AMBIGUITY:
        raise DegenerateAxisError(
            f"axis '{name}': the {kind} points near {label} (r={radius:g} m) have no dominant direction "
            f"(PCA variances {w[0]:.2e}, {w[1]:.2e}, {w[2]:.2e})"
        )
    t = None if toward is None else _vec(toward, 3, f"axis '{name}': toward")
    d = _sign_fixed(v[:, 2], t)
    return GroundedAxis(name, d, p.copy(), f"{kind}@{label} (PCA, r={radius:g} m, {len(pts)} pts)")


__all__ = [
    "GroundedAxis",
    "GroundedKeypoint",
    "axis_from_keypoints",
    "axis_global",
    "edge_direction",
    "ground_keypoints",
    "lift_off_surface",
    "lift_pixels",
    "OffSurfaceLift",
    "neighbourhood",
    "principal_direction",
    "project_onto_plane",
    "support_normal",
    "surface_normal",
]
