"""Estimators: one cosine heatmap -> a pixel, a 3D point, a score and a spread.

The estimators (:data:`ESTIMATORS`):

- ``"argmax"``: the best valid-depth pixel;
- ``"soft-argmax"`` (the paper): ``softmax(sim / T)`` over the valid-depth pixels, and the
  point is the weighted mean of their 3D points; the pixel is that point's projection;
- ``"soft-argmax-2d"``: the same weights, expectation in pixel space, then lifted;
- ``"windowed"`` (GeoAware-SC): the soft-argmax restricted to +-``window`` grid cells around
  the argmax, 3D expectation; ``"windowed-2d"``: its pixel-space version.

The searched pixels of a target (its valid-depth pixels) are a :class:`SearchSpace`, cached per
target by :func:`prepare_search`; estimators never pick a pixel outside it.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any

import numpy as np

from gta_core.correspondence.heatmap import clear_target_cache
from gta_core.errors import GroundingError
from gta_core.features.base import FeatureMap
from gta_core.grounding import GroundedKeypoint
from gta_core.scene import Frame

ESTIMATORS = ("argmax", "soft-argmax", "soft-argmax-2d", "windowed", "windowed-2d")

#: Default paper temperature of the soft-argmax (cosine units).
TEMPERATURE = 0.01


def check_estimator(estimator: str, temperature: float | None = None) -> None:
    """Raise :class:`GroundingError` for an estimator not in :data:`ESTIMATORS`, or a ``temperature`` (when given)
    that is not a positive number: the one check of :func:`~gta_core.correspondence.matching.match`'s settings,
    which the evaluations also make before any pair runs."""
    if estimator not in ESTIMATORS:
        raise GroundingError(f"unknown estimator '{estimator}': choose one of {', '.join(ESTIMATORS)}")
    if temperature is not None and not (np.isfinite(temperature) and temperature > 0):
        raise GroundingError(f"temperature must be a positive number, got {temperature}")


#: A match whose peak cosine is below this is flagged low-confidence.
LOW_CONFIDENCE_SCORE = 0.5

#: A 3D match whose soft-argmax spread (metres) exceeds this is flagged low-confidence.
LOW_CONFIDENCE_SPREAD = 0.03


# --------------------------------------------------------------------------- estimators


@dataclass
class Match:
    """One keypoint matched in a target.

    Attributes:
        name: keypoint name.
        pixel: (2,) ``[u, v]`` in the target.
        point: (3,) world metres, or None when the target has no depth.
        score: the peak cosine similarity in [-1, 1] (see the module docstring).
        low_confidence: True when ``score`` or ``spread`` fails its threshold.
        estimator: which estimator produced it (:data:`ESTIMATORS`).
        spread: soft-argmax spread, metres (pixels without depth); see the module docstring.
        heatmap: (H, W) float32 cosine map, if asked for.
        snapped_px: how far (pixels) the reference keypoint was moved because its own descriptor was all
            zeros (the largest move over the references; 0 when none was moved). See :func:`snap_to_valid`.
        lift: how the 3D point was obtained: ``"soft-argmax"``/``"argmax"`` (the estimator's own point),
            ``"depth"`` (a 2-D estimate lifted at its pixel) or ``"surface-ring"`` (the pixel looks through an
            opening; its ray was cut with the surrounding surface, see :func:`gta_core.grounding.lift_off_surface`).
    """

    name: str
    pixel: np.ndarray
    point: np.ndarray | None
    score: float
    low_confidence: bool
    estimator: str
    spread: float = 0.0
    heatmap: np.ndarray | None = None
    snapped_px: float = 0.0
    lift: str = ""

    def to_grounded(self) -> GroundedKeypoint:
        if self.point is None:
            raise GroundingError(f"keypoint '{self.name}': the target has no depth, so it has no 3D point")
        return GroundedKeypoint(self.name, self.pixel, self.point, self.score, self.low_confidence)

    def to_json(self) -> dict[str, Any]:
        return {
            "pixel": [float(x) for x in self.pixel],
            "point": None if self.point is None else [float(x) for x in self.point],
            "score": float(self.score),
            "low_confidence": bool(self.low_confidence),
            "estimator": self.estimator,
            "spread": float(self.spread),
            "snapped_px": float(self.snapped_px),
            "lift": self.lift,
        }


#: Softmax weights below exp(-SOFTMAX_CUTOFF) relative to the peak are dropped (their total is < P e^-40:
#: numerically nothing), so the expectation only touches the pixels near the top of the map.
SOFTMAX_CUTOFF = 40.0


def _softmax(s: np.ndarray, temperature: float) -> np.ndarray:
    z = (s.astype(np.float64) - float(s.max())) / temperature
    e = np.exp(z)
    return e / e.sum()


@dataclass
class SearchSpace:
    """The searched pixels of one target (cached per target by :func:`prepare_search`).

    Attributes:
        idx: (P,) int32 flat indices ``v * W + u`` of the searched pixels, row-major.
        uv: (P, 2) int32 pixels ``[u, v]``.
        z: (P,) float32 depths (metres) of the searched pixels, or None when the target has no depth
            (then every pixel is searched).
        frame: the target frame, or None.
        outside: (H, W) bool, True at pixels outside the search (no valid depth: heatmaps show
            :data:`MASKED_VALUE` there), or None when every pixel is searched.
        image_size: (H, W).

    3D points are computed only for the pixels an estimator actually weighs (:meth:`points`).
    The arrays are shared by every caller of the cache and are read-only.
    """

    idx: np.ndarray
    uv: np.ndarray
    z: np.ndarray | None
    frame: Frame | None
    outside: np.ndarray | None = None
    image_size: tuple[int, int] = (0, 0)

    @property
    def has_depth(self) -> bool:
        return self.z is not None

    def points(self, sel: np.ndarray) -> np.ndarray:
        """(len(sel), 3) world points (metres) of the searched pixels ``sel`` (indices into ``idx``)."""
        if self.z is None or self.frame is None:
            raise GroundingError("this target has no depth, so its searched pixels have no 3D points")
        return self.frame.camera.pixel_to_world(self.uv[sel], self.z[sel])


def estimate(
    heatmap: np.ndarray,
    searched: SearchSpace,
    estimator: str,
    temperature: float,
    window_px: tuple[float, float],
) -> tuple[np.ndarray, np.ndarray | None, float, float, np.ndarray | None]:
    """Apply one estimator to one (H, W) heatmap over the searched pixels.

    Returns:
        pixel (2,), point (3,) or None (None also when the pixel still needs lifting: 2-D estimators),
        score (peak cosine), spread (metres with depth, else pixels), and the pixel-space expectation
        for 2-D estimators (else None).
    """
    s = heatmap.reshape(-1)[searched.idx]
    k = int(np.argmax(s))
    score = float(s[k])
    peak_uv = searched.uv[k]
    # Only pixels within SOFTMAX_CUTOFF temperatures of the peak carry weight.
    sel = np.nonzero(s >= score - SOFTMAX_CUTOFF * temperature)[0]
    if estimator.startswith("windowed"):
        du = np.abs(searched.uv[sel, 0] - peak_uv[0])
        dv = np.abs(searched.uv[sel, 1] - peak_uv[1])
        sel = sel[(du <= window_px[0]) & (dv <= window_px[1])]
    wts = _softmax(s[sel], temperature)
    uv = searched.uv[sel].astype(np.float64)
    three_d = searched.has_depth and not estimator.endswith("-2d")
    if estimator == "argmax":
        if searched.has_depth:
            pts = searched.points(sel)
            pt = searched.points(np.array([k]))[0]
            spread = float(np.sqrt(wts @ np.sum((pts - pt) ** 2, axis=1)))
        else:
            pt = None
            spread = float(np.sqrt(wts @ np.sum((uv - peak_uv) ** 2, axis=1)))
        return peak_uv.astype(np.float64), pt, score, spread, None
    if not three_d:
        pix = wts @ uv
        spread = float(np.sqrt(wts @ np.sum((uv - pix) ** 2, axis=1)))
        return pix, None, score, spread, pix
    pts = searched.points(sel)
    point = wts @ pts
    spread = float(np.sqrt(wts @ np.sum((pts - point) ** 2, axis=1)))
    return peak_uv.astype(np.float64), point, score, spread, None


def _searched_pixels(frame: Frame | None, fm: FeatureMap) -> SearchSpace:
    """Build (uncached) the search space of ``frame``; see :func:`prepare_search`."""
    h, w = fm.image_size
    if frame is not None and frame.depth is not None:
        mask = frame.valid
        if frame.focus is not None:
            mask &= frame.focus  # a scene of several objects: only the chosen target object
        if not mask.any():
            raise GroundingError(f"{frame.name}: the target has no valid depth pixel to match against")
        pm = fm.pixel_mask
        if pm is not None and pm.shape == mask.shape and (mask & pm).any():
            mask &= pm  # the pixels the descriptors describe (the object's own, not what is seen through it)
        v, u = np.nonzero(mask)
        v, u = v.astype(np.int32), u.astype(np.int32)
        np.logical_not(mask, out=mask)
        return SearchSpace(v * np.int32(w) + u, np.stack([u, v], axis=1), frame.depth[v, u], frame, mask, (h, w))
    v, u = np.mgrid[0:h, 0:w].astype(np.int32)
    uv = np.stack([u.ravel(), v.ravel()], axis=1)
    return SearchSpace(np.arange(h * w, dtype=np.int32), uv, None, None, None, (h, w))


_SEARCH_CACHE: dict[
    tuple[int, int, int, int, int], tuple[Frame | None, np.ndarray | None, SearchSpace, np.ndarray | None]
] = {}
_SEARCH_CACHE_SIZE = 8
_SEARCH_LOCK = threading.Lock()


def prepare_search(frame: Frame | None, fm: FeatureMap) -> SearchSpace:
    """The cached search space of a target: its valid-depth pixels, their depths and the outside mask.

    Args:
        frame: the target frame (its valid depth is the search), or None (every pixel is searched).
        fm: the target feature map (its image size, and its ``pixel_mask`` where it has one).

    The cache holds the last few targets, keyed by identity (the frame object and its depth array)
    and the image size, so repeated :func:`match` calls on one target skip the per-target work. A
    frame whose depth is changed *in place* must be re-prepared with :func:`clear_cache`.

    Raises:
        GroundingError: the frame has depth but no valid depth pixel; the frame and map sizes differ.
    """
    h, w = fm.image_size
    if frame is not None and (frame.height, frame.width) != (h, w):
        raise GroundingError(
            f"target feature map is for a {w}x{h} image but the target frame is {frame.width}x{frame.height}"
        )
    depth = None if frame is None else frame.depth
    pm = fm.pixel_mask
    key = (id(frame), id(depth), id(pm), h, w)  # a frame's focus is fixed with it: a new focus is a new Frame
    with _SEARCH_LOCK:
        hit = _SEARCH_CACHE.get(key)
        if hit is not None and hit[0] is frame and hit[1] is depth and hit[3] is pm:
            return hit[2]
    space = _searched_pixels(frame, fm)
    for arr in (space.idx, space.uv, space.z, space.outside):
        if arr is not None:
            arr.setflags(write=False)  # shared by every caller of this target
    with _SEARCH_LOCK:
        _SEARCH_CACHE.pop(key, None)
        while len(_SEARCH_CACHE) >= _SEARCH_CACHE_SIZE:
            _SEARCH_CACHE.pop(next(iter(_SEARCH_CACHE)))
        _SEARCH_CACHE[key] = (frame, depth, space, pm)
    return space


def clear_cache() -> None:
    """Forget every cached target precomputation (:func:`prepare_target` and :func:`prepare_search`)."""
    clear_target_cache()
    with _SEARCH_LOCK:
        _SEARCH_CACHE.clear()
