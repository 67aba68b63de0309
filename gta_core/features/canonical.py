"""The object-centric canonical frame of the ``geometry`` backbone, from the object's footprint on the table.

The object's points are dropped onto the support plane, rasterised into ``footprint_cell`` cells and closed
(``close_m``), so the statistics do not depend on the camera's pixel density and a whisk's wires become one
blob. The up axis is the table normal; ``e1`` is the footprint's major principal axis, pointing to the *thin*
end (see :func:`canonical_frame`); ``e2 = up x e1``. Coordinates are normalised per axis by the footprint's
extent and the height by the object's height, so instances of different size align.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from gta_core.errors import BackboneError


@dataclass
class CanonicalFrame:
    """An object-centric frame on the table.

    Attributes:
        origin: (3,) world point on the table plane below the footprint's extent centre (metres).
        R: (3, 3) columns e1, e2, up in world coordinates.
        lo, hi: (2,) footprint extent along e1, e2 (metres, relative to ``origin``; lo = -hi).
        height_scale: metres that map to uh = 1.
        sign_source: how the sign of e1 was chosen ("skew", "world-x" for isotropic footprints).
        skew: the footprint's skewness along e1 (after the sign choice: >= 0 when sign_source is "skew").
        anisotropy: major/minor eigenvalue ratio of the footprint.
    """

    origin: np.ndarray
    R: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    height_scale: float
    sign_source: str
    skew: float
    anisotropy: float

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
        return float(self.hi[0] - self.lo[0])


def plane_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane with normal n; t1 follows world x where possible."""
    ref = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t1 = ref - (ref @ n) * n
    t1 /= np.linalg.norm(t1)
    return t1, np.cross(n, t1)


def canonical_frame(
    points: np.ndarray, normal: np.ndarray, offset: float, cfg: dict[str, Any], heights: np.ndarray | None = None
) -> CanonicalFrame:
    """The canonical frame of an object from its points (N, 3) world metres on or above a plane.

    Args:
        points: (N, 3) object points (measured, or shadow points on the plane).
        normal, offset: the support plane n . p + d = 0, n unit and toward the camera.
        cfg: the backbone config (footprint_cell, isotropy_ratio, extent_quantile, min_height_scale).
        heights: optional (N,) heights above the plane (defaults to n . p + d).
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
    if anis < cfg["isotropy_ratio"]:
        d2 = np.array([1.0, 0.0])  # world x in the (t1, t2) basis (t1 follows world x)
        sign_source, skew = "world-x", 0.0
    else:
        d2 = evecs[:, 1]
        s = (xy - mu) @ d2
        lo_s, hi_s = float(s.min()), float(s.max())
        f = float(cfg["end_fraction"]) * (hi_s - lo_s)
        a_hi, a_lo = int(np.sum(s > hi_s - f)), int(np.sum(s < lo_s + f))
        skew = float(np.mean(s**3) / max(np.std(s) ** 3, 1e-12))
        if min(a_hi, a_lo) < cfg["end_ratio"] * max(a_hi, a_lo):
            sign_source = "thin-end"
            if a_hi > a_lo:
                d2, skew, s = -d2, -skew, -s
            # refine: e1 from the footprint centroid to the thin end's centroid (PCA of a round body with a
            # short handle, as a mug, is poorly conditioned)
            end = xy[s > s.max() - f]
            v = end.mean(axis=0) - mu
            if np.linalg.norm(v) > 1e-6:
                d2 = v / np.linalg.norm(v)
        elif abs(skew) > cfg["min_skew"]:
            sign_source = "skew"
            if skew < 0:
                d2, skew = -d2, -skew
        else:
            sign_source = "world-x"
            if d2[0] < 0:
                d2, skew = -d2, -skew
    e1 = d2[0] * t1 + d2[1] * t2
    e2 = np.cross(n, e1)
    q = float(cfg["extent_quantile"])
    s1, s2 = (xy - mu) @ d2, (xy - mu) @ np.array([-d2[1], d2[0]])
    lo = np.array([np.quantile(s1, q), np.quantile(s2, q)])
    hi = np.array([np.quantile(s1, 1 - q), np.quantile(s2, 1 - q)])
    centre2 = mu + ((lo[0] + hi[0]) / 2) * d2 + ((lo[1] + hi[1]) / 2) * np.array([-d2[1], d2[0]])
    half = (hi - lo) / 2
    origin = centre2[0] * t1 + centre2[1] * t2 - offset * n
    hs = max(float(np.quantile(h, 0.98)) if len(h) else 0.0, float(cfg["min_height_scale"]))
    return CanonicalFrame(origin, np.column_stack([e1, e2, n]), -half, half, hs, sign_source, skew, anis)
