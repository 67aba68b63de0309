"""The object-centric canonical frame of the ``geometry`` backbone, from the object's footprint on the table.

The object's points are dropped onto the support plane, rasterised into ``footprint_cell`` cells and closed
(``close_m``), so the statistics do not depend on the camera's pixel density and a whisk's wires become one
blob. The up axis is the table normal and ``e2 = up x e1``; ``e1`` is, in this order:

1. for a *round body with one protrusion* (a mug's or pan's body and its handle): the direction from the body's
   circle to the protrusion (:func:`round_body_protrusion`), since the principal axes of a circle are a guess;
   in depth frames (``round_body_frame``) the origin is then the circle's centre and both planar axes are
   normalised by its radius, so a handle's start keeps its coordinates whatever the handle's length (a round,
   isotropic footprint without a protrusion, a bowl, is centred and scaled the same way);
2. for a nearly isotropic footprint (bowls, square plates): world x;
3. else the footprint's major principal axis, pointing to the *thin* end (the end whose outer ``end_fraction``
   holds clearly less area) unless the footprint's skewness points clearly the other way (``skew_veto``: an end
   whose depth is missing looks thin); when the ends hold alike areas, to the end that stands *lower* (depth
   frames: a screw's tip against its head); failing that by the skewness, and failing that world +x.

A round body's protrusion also has coordinates of its own (:func:`protrusion_coords`): how far a point lies
on it, and its height below the protrusion's top, which the descriptor's ``part`` group uses.

Coordinates are normalised by the footprint's extent (a round body's: by its radius) and the height by the
object's height, so instances of different size align. Across the major axis the unit is at least
``minor_floor`` times the one along it, so a slender object's lateral position is not magnified by its small
width.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from gta_core.errors import BackboneError
from gta_core.features.kernels import fourier_features


@dataclass
class CanonicalFrame:
    """An object-centric frame on the table.

    Attributes:
        origin: (3,) world point on the table plane below the footprint's extent centre (metres).
        R: (3, 3) columns e1, e2, up in world coordinates.
        lo, hi: (2,) footprint extent along e1, e2 (metres, relative to ``origin``; lo = -hi).
        height_scale: metres that map to uh = 1.
        sign_source: how e1 was chosen: "round-body", "thin-end", "low-end", "skew", "world-x" (isotropic
            footprints, or nothing to tell the ends apart), or "given" (by the caller).
        skew: the footprint's skewness along e1 (after the sign choice: >= 0 when sign_source is "skew").
        anisotropy: major/minor eigenvalue ratio of the footprint.
        length: the footprint's extent along e1 (metres), whatever the normalisation (a round body's is its radius).
        extent_centre: (2,) the footprint extent's centre in metric local coordinates (s1, s2): zero, except for
            a round body, whose origin is its circle's centre.
        body_radius: the round body's radius (metres) when the coordinates are in body radii from its axis
            (``round_body_frame``), else 0.
    """

    origin: np.ndarray
    R: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    height_scale: float
    sign_source: str
    skew: float
    anisotropy: float
    length: float
    extent_centre: np.ndarray
    body_radius: float = 0.0

    def to_local(self, points: np.ndarray) -> np.ndarray:
        """World points (N, 3) -> metric canonical coordinates (N, 3) [s1, s2, h]."""
        return (np.asarray(points, dtype=np.float64).reshape(-1, 3) - self.origin) @ self.R

    def to_world(self, local: np.ndarray) -> np.ndarray:
        """Metric canonical coordinates (N, 3) -> world points (N, 3)."""
        return np.asarray(local, dtype=np.float64).reshape(-1, 3) @ self.R.T + self.origin

    def normalise(self, local: np.ndarray) -> np.ndarray:
        """Metric canonical (N, 3) -> normalised (N, 3) [u1, u2, uh]: u in [-1, 1] over the footprint."""
        half = np.maximum((self.hi - self.lo) / 2, 1e-4)
        return np.column_stack([local[:, 0] / half[0], local[:, 1] / half[1], local[:, 2] / self.height_scale])

    @property
    def size(self) -> float:
        """Footprint length along e1 (metres)."""
        return float(self.length)


def plane_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane with normal n; t1 follows world x where possible."""
    ref = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t1 = ref - (ref @ n) * n
    t1 /= np.linalg.norm(t1)
    return t1, np.cross(n, t1)


def canonical_frame(
    points: np.ndarray,
    normal: np.ndarray,
    offset: float,
    cfg: dict[str, Any],
    heights: np.ndarray | None = None,
    axis: np.ndarray | None = None,
) -> CanonicalFrame:
    """The canonical frame of an object from its points (N, 3) world metres on or above a plane.

    Args:
        points: (N, 3) object points (measured, or shadow points on the plane).
        normal, offset: the support plane n . p + d = 0, n unit and toward the camera.
        cfg: the backbone config (footprint_cell, isotropy_ratio, extent_quantile, min_height_scale).
        heights: optional (N,) heights above the plane (defaults to n . p + d).
        axis: optional (3,) world direction in the plane: ``e1`` is given, not chosen by the rules above
            (``sign_source`` "given"); the origin and extents are measured along it.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) < 3:
        raise BackboneError(f"geometry backbone: an object needs at least 3 points for a frame, got {len(pts)}")
    n = np.asarray(normal, dtype=np.float64)
    h = pts @ n + offset if heights is None else np.asarray(heights, dtype=np.float64)
    t1, t2 = plane_basis(n)
    ab = np.column_stack([pts @ t1, pts @ t2])
    cell = float(cfg["footprint_cell"])
    ij = np.floor(ab / cell).astype(np.int64)
    ij0 = ij.min(axis=0)
    ij -= ij0
    span = ij.max(axis=0) + 1
    if span.max() > 4000:
        raise BackboneError(
            f"geometry backbone: the object's footprint is {span.max() * cell:.2f} m across; objects larger than "
            f"{4000 * cell:.0f} m are not supported (is the segmentation right?)"
        )
    r = max(0, int(round(float(cfg["close_m"]) / cell)))
    img = np.zeros((int(span[0]) + 2 * r + 2, int(span[1]) + 2 * r + 2), dtype=np.uint8)
    img[ij[:, 0] + r + 1, ij[:, 1] + r + 1] = 1
    if r > 0:
        import cv2

        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        img = cv2.morphologyEx(img, cv2.MORPH_CLOSE, k)
    occ = np.argwhere(img > 0) - (r + 1) + ij0
    xy = (occ + 0.5) * cell
    if len(xy) < 3:
        raise BackboneError("geometry backbone: the object's footprint is a single cell; it is too small to describe")
    mu = xy.mean(axis=0)
    cov = np.cov((xy - mu).T)
    evals, evecs = np.linalg.eigh(cov)
    anis = float(evals[1] / max(evals[0], 1e-12))
    # A round body whose protrusion is too small for the rule (a mug's handle mostly hidden) still gives the
    # coordinates (body radii from its axis, below) while another rule gives e1: the same mug seen with and
    # without its handle then puts the handle at the same radius.
    body = round_body_protrusion(img, xy, (r + 1) - ij0, cell, cfg)
    if axis is not None:
        d2 = np.array([float(np.asarray(axis) @ t1), float(np.asarray(axis) @ t2)])
        d2, sign_source = d2 / max(float(np.linalg.norm(d2)), 1e-12), "given"
        skew = _skew((xy - mu) @ d2)
    elif body is not None and body[0] is not None:
        d2, sign_source = body[0], "round-body"
        skew = _skew((xy - mu) @ d2)
    elif anis < cfg["isotropy_ratio"]:
        d2 = np.array([1.0, 0.0])  # world x in the (t1, t2) basis (t1 follows world x)
        sign_source, skew = "world-x", 0.0
    else:
        d2, sign_source, skew = _major_axis_sign(xy, mu, evecs[:, 1], ab, h, cfg)
    e1 = d2[0] * t1 + d2[1] * t2
    e2 = np.cross(n, e1)
    q = float(cfg["extent_quantile"])
    p2 = np.array([-d2[1], d2[0]])  # e2 in the (t1, t2) basis
    s1, s2 = (xy - mu) @ d2, (xy - mu) @ p2
    lo = np.array([np.quantile(s1, q), np.quantile(s2, q)])
    hi = np.array([np.quantile(s1, 1 - q), np.quantile(s2, 1 - q)])
    centre2 = mu + ((lo[0] + hi[0]) / 2) * d2 + ((lo[1] + hi[1]) / 2) * p2
    half = (hi - lo) / 2
    length = float(hi[0] - lo[0])
    extent_centre, body_radius = np.zeros(2), 0.0
    if body is not None and cfg.get("round_body_frame", False):
        # a round body's coordinates are in body radii from its axis: where a handle starts does not move
        # with the handle's length (an extent-centred frame slides by half of it), and a bowl seen from the
        # side is centred on its rim's circle, not on the extent of what the camera sees
        off = centre2 - body[1]
        extent_centre = np.array([off @ d2, off @ p2])
        centre2, half, body_radius = body[1], np.full(2, body[2]), float(body[2])
    # A slender object's width is a small part of its length and differs between instances (a screw's hex head
    # against a flat one): normalised by it, a millimetre across is several kernel widths. The e2 extent is at
    # least minor_floor times the e1 extent (1 would measure across and along in one unit).
    half[1] = max(half[1], float(cfg.get("minor_floor", 0.0)) * half[0])
    origin = centre2[0] * t1 + centre2[1] * t2 - offset * n
    hs = max(float(np.quantile(h, 0.98)) if len(h) else 0.0, float(cfg["min_height_scale"]))
    return CanonicalFrame(
        origin,
        np.column_stack([e1, e2, n]),
        -half,
        half,
        hs,
        sign_source,
        skew,
        anis,
        length,
        extent_centre,
        body_radius,
    )


def _major_axis_sign(
    xy: np.ndarray, mu: np.ndarray, d2: np.ndarray, ab: np.ndarray, h: np.ndarray, cfg: dict[str, Any]
) -> tuple[np.ndarray, str, float]:
    """The sign of the major axis d2 (and its refined direction): the thin end, else the low end, else the skew.

    Returns (d2, sign_source, skew): "thin-end" when one end's outer ``end_fraction`` holds clearly less
    footprint area; "low-end" when the areas are alike but one end stands clearly lower (``end_height_ratio``;
    a screw's tip against its head, seen with depth); "skew" from the footprint's skewness; else "world-x".
    """
    s = (xy - mu) @ d2
    lo_s, hi_s = float(s.min()), float(s.max())
    f = float(cfg["end_fraction"]) * (hi_s - lo_s)
    a_hi, a_lo = int(np.sum(s > hi_s - f)), int(np.sum(s < lo_s + f))
    skew = _skew(s)
    if min(a_hi, a_lo) < cfg["end_ratio"] * max(a_hi, a_lo):
        if a_hi > a_lo:
            d2, skew, s = -d2, -skew, -s
        if skew < -float(cfg.get("skew_veto", np.inf)):
            # The whole footprint's mass says the other end is the thin one: an end whose depth is missing
            # (a whisk's far wires) looks thin in its outer fraction alone. The skewness decides.
            return -d2, "skew", -skew
        # refine: e1 from the footprint centroid to the thin end's centroid
        v = xy[s > s.max() - f].mean(axis=0) - mu
        return (v / np.linalg.norm(v) if np.linalg.norm(v) > 1e-6 else d2), "thin-end", skew
    sp = (ab - mu) @ d2
    top_hi, top_lo = _end_height(h, sp > hi_s - f), _end_height(h, sp < lo_s + f)
    ratio = float(cfg["end_height_ratio"])
    if min(top_hi, top_lo) > 0 and min(top_hi, top_lo) < ratio * max(top_hi, top_lo):
        return (-d2 if top_hi > top_lo else d2), "low-end", (-skew if top_hi > top_lo else skew)
    if abs(skew) > cfg["min_skew"]:
        return (-d2, "skew", -skew) if skew < 0 else (d2, "skew", skew)
    return (-d2, "world-x", -skew) if d2[0] < 0 else (d2, "world-x", skew)


def _skew(s: np.ndarray) -> float:
    """The skewness of coordinates s (N,) about their mean of zero."""
    return float(np.mean(s**3) / max(np.std(s) ** 3, 1e-12))


def _end_height(h: np.ndarray, sel: np.ndarray) -> float:
    """The height (90th percentile) of the points at one end; 0 without points or heights."""
    v = h[sel]
    return float(np.quantile(v, 0.9)) if len(v) >= 5 else 0.0


def round_body_protrusion(
    img: np.ndarray, xy: np.ndarray, to_index: np.ndarray, cell: float, cfg: dict[str, Any]
) -> tuple[np.ndarray | None, np.ndarray, float] | None:
    """A round body and its one protrusion (a mug's handle): (unit direction to the protrusion or None, body
    centre, body radius), or None when the footprint is not round.

    A round footprint makes the principal axes a guess (a mug's body is a circle; seen from the side its depth
    points make a ring and a partial handle), while the handle is its one asymmetric part. The footprint's
    outline (``cv2.findContours`` on the closed raster ``img``) is fitted with a circle, robustly (seeded RANSAC,
    then refits on the points within ``round_tolerance`` body radii: :func:`_ransac_circle`). The body is round when at least
    ``round_min_fit`` of the outline lies on the circle and those points go around at least 3/4 of it; the
    protrusion is the footprint beyond the circle by ``protrusion_margin`` radii: at least
    ``protrusion_min_area`` (m^2), on one side (unit directions with a mean length of at least 0.7).

    Args:
        img: (H, W) closed footprint raster; ``xy`` (N, 2) its cells' centres in metres (plane basis);
        to_index: the offset with ``index = xy / cell - 0.5 + to_index``.
    """
    import cv2

    if float(cfg.get("protrusion_min_area", 0.0)) <= 0 or len(xy) < 30:
        return None
    contours, _ = cv2.findContours(img.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None
    c = max(contours, key=len)[:, 0, ::-1].astype(np.float64)  # (row, col) = (t1, t2) indices
    pts = (c - to_index + 0.5) * cell
    if len(pts) < 20:
        return None
    tol = float(cfg["round_tolerance"])
    fit = _ransac_circle(pts, tol, 1.5 * cell)
    if fit is None:
        return None
    centre, rad, keep = fit
    if keep.mean() < float(cfg["round_min_fit"]):
        return None
    ang = np.arctan2(*(pts[keep] - centre).T[::-1])
    if len(np.unique(np.floor((ang + np.pi) / (np.pi / 6)))) < 9:  # 30-degree sectors covered
        return None
    d = xy - centre
    dist = np.linalg.norm(d, axis=1)
    out = dist > rad * (1 + float(cfg["protrusion_margin"])) + cell
    if out.sum() * cell * cell < float(cfg["protrusion_min_area"]):
        return None, centre, rad
    u = d[out] / dist[out, None]
    if np.linalg.norm(u.mean(axis=0)) < 0.7:
        return None, centre, rad
    v = d[out].mean(axis=0)
    return v / np.linalg.norm(v), centre, rad


def protrusion_top(local: np.ndarray, frame: CanonicalFrame, cfg: dict[str, Any]) -> float | None:
    """The height (metres) of the top of a round body's protrusion (a mug's or pan's handle): the
    ``part_top_quantile`` of the heights of the object's points (metric canonical, (N, 3) [s1, s2, h]) that
    lie more than half of ``part_ramp`` body radii beyond the body's radius. None for a frame without
    body-radius coordinates, or with fewer than ``part_min_points`` such points."""
    rad = float(frame.body_radius)
    if rad <= 0 or len(local) == 0:
        return None
    on = _membership(local, rad, cfg) > 0.5
    if on.sum() < int(cfg["part_min_points"]):
        return None
    return float(np.quantile(local[on, 2], float(cfg["part_top_quantile"])))


def protrusion_coords(
    local: np.ndarray, frame: CanonicalFrame, top: float, cfg: dict[str, Any]
) -> tuple[np.ndarray, np.ndarray]:
    """Where points (N, 3) lie on a round body's protrusion, in the protrusion's own terms: (membership (N,) in
    [0, 1], from 0 at the body's radius to 1 at ``part_ramp`` radii beyond it; height below the protrusion's
    ``top`` (:func:`protrusion_top`) (N,), in object heights).

    A handle keypoint near the handle's top keeps that place whatever the handle's style: on the development
    seeds a square handle's top reaches 1.5 body radii out and an ear handle's stays within 1.1, while the
    keypoint lies within 3 mm of the top of each.
    """
    m = _membership(local, float(frame.body_radius), cfg)
    return m, (top - local[:, 2]) / max(frame.height_scale, 1e-6)


def protrusion_features(local: np.ndarray, frame: CanonicalFrame, top: float | None, cfg: dict[str, Any]) -> np.ndarray:
    """The geometry descriptor's ``part`` group (N, 2 ``n_frequencies``) of points (N, 3): membership of the
    protrusion times random Fourier features of the height below its top (:func:`protrusion_coords`, kernel
    width ``sigma_part``); zero off the protrusion, and for a frame without one (``top`` None)."""
    nf, seed = int(cfg["n_frequencies"]), int(cfg["seed"])
    if top is None:
        return np.zeros((len(local), 2 * nf), dtype=np.float32)
    m, dh = protrusion_coords(local, frame, top, cfg)
    return m[:, None] * fourier_features(dh[:, None], np.full(1, float(cfg["sigma_part"])), nf, seed, 9)


def tall_round_body(frame: CanonicalFrame) -> bool:
    """A depth frame's round body with a protrusion, taller than its radius (a mug with its handle in view)."""
    return frame.sign_source == "round-body" and frame.height_scale > frame.body_radius > 0


def protrusion_membership(local: np.ndarray, frame: CanonicalFrame, cfg: dict[str, Any]) -> np.ndarray:
    """(N,) in [0, 1]: how far points (N, 3, metric canonical) lie on a round body's protrusion (0 at the body's
    radius, 1 from ``part_ramp`` radii beyond it); zero for a frame without body-radius coordinates."""
    if frame.body_radius <= 0:
        return np.zeros(len(local))
    return _membership(local, float(frame.body_radius), cfg)


def _membership(local: np.ndarray, rad: float, cfg: dict[str, Any]) -> np.ndarray:
    r = np.hypot(local[:, 0], local[:, 1]) / rad
    return np.clip((r - 1.0) / float(cfg["part_ramp"]), 0.0, 1.0)


def _circle(pts: np.ndarray) -> tuple[np.ndarray, float]:
    """The algebraic least-squares circle (centre, radius) through points (N >= 3, 2)."""
    A = np.column_stack([2 * pts, np.ones(len(pts))])
    sol, *_ = np.linalg.lstsq(A, (pts**2).sum(axis=1), rcond=None)
    return sol[:2], float(np.sqrt(max(sol[2] + sol[:2] @ sol[:2], 0.0)))


def _circles(tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_circle` of each of a batch of point triples (M, 3, 2): centres (M, 2) and radii (M,)."""
    A = np.concatenate([2 * tri, np.ones(tri.shape[:2] + (1,))], axis=2)
    b = (tri**2).sum(axis=2)
    sol = np.empty((len(tri), 3))
    ok = np.abs(np.linalg.det(A)) > 1e-12
    if ok.any():
        sol[ok] = np.linalg.solve(A[ok], b[ok][..., None])[..., 0]
    for i in np.nonzero(~ok)[0]:  # collinear or repeated points: the least-squares circle, as _circle
        sol[i] = np.linalg.lstsq(A[i], b[i], rcond=None)[0]
    rad = np.sqrt(np.maximum(sol[:, 2] + (sol[:, :2] ** 2).sum(axis=1), 0.0))
    return sol[:, :2], rad


def _ransac_circle(
    pts: np.ndarray, tol: float, min_tol: float, iters: int = 200
) -> tuple[np.ndarray, float, np.ndarray] | None:
    """A circle through most of an outline (a handle's part of it does not pull the fit): (centre, radius, inliers).

    Deterministic (seeded) RANSAC over triples of outline points, then two least-squares refits on the points
    within ``max(tol * radius, min_tol)`` of the circle.
    """
    rng = np.random.default_rng(0)
    extent = float(np.ptp(pts, axis=0).max())
    tri = pts[rng.integers(0, len(pts), size=(iters, 3))]  # (iters, 3, 2)
    centres, rads = _circles(tri)
    dist = np.linalg.norm(pts[None, :, :] - centres[:, None, :], axis=2)  # (iters, N)
    n_in = np.sum(np.abs(dist - rads[:, None]) < np.maximum(tol * rads, min_tol)[:, None], axis=1)
    n_in[~((2 * min_tol < rads) & (rads < extent))] = 0
    k = int(np.argmax(n_in))  # the first of the most inliers
    best = (centres[k], float(rads[k])) if n_in[k] > 0 else None
    if best is None:
        return None
    centre, rad = best
    for _ in range(2):
        keep = np.abs(np.linalg.norm(pts - centre, axis=1) - rad) < max(tol * rad, min_tol)
        if keep.sum() < 10:
            return None
        centre, rad = _circle(pts[keep])
    keep = np.abs(np.linalg.norm(pts - centre, axis=1) - rad) < max(tol * rad, min_tol)
    return centre, rad, keep
