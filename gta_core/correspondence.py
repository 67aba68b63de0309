"""Correspondence: reference keypoints -> matched target pixels and 3D points.

The pipeline (the paper's recipe):

1. :func:`reference_descriptors`: average the reference features over the 3x3 pixel window
   around each keypoint (bilinear samples, so RGB-only references work: no depth needed).
2. :func:`cosine_heatmap`: the cosine similarity between each descriptor and the *bilinearly
   upsampled* target feature at every pixel, computed exactly from the grid without
   materialising upsampled features (see below).
3. An estimator turns a heatmap into a pixel and a 3D point (:data:`ESTIMATORS`):

   - ``"argmax"``: the best valid-depth pixel;
   - ``"soft-argmax"`` (the paper): ``softmax(sim / T)`` over the valid-depth pixels, and the
     point is the weighted mean of their 3D points; the pixel is that point's projection;
   - ``"soft-argmax-2d"``: the same weights, expectation in pixel space, then lifted;
   - ``"windowed"`` (GeoAware-SC): the soft-argmax restricted to +-``window`` grid cells around
     the argmax, 3D expectation; ``"windowed-2d"``: its pixel-space version.

Why the exact heatmap is cheap. Bilinear upsampling is linear: the feature at a pixel is
``f = sum_k w_k F_k`` over the 4 surrounding grid cells ``F_k`` with weights ``w`` (4,). So

- ``<d, f> = sum_k w_k <d, F_k>``: the dot product map is the bilinear upsampling of the grid dot
  products ``D = desc @ grid`` (N, Hg*Wg);
- ``|f|^2 = w^T G w`` with ``G`` the 4x4 Gram matrix of the corner cells: only the dot products
  of each cell with itself and its right, lower, lower-right neighbours (and the right cell with the
  lower one) are needed. They are computed once per target feature map and cached, so the norm map
  (H, W) is computed once and every further query costs one (N, C) x (C, Hg*Wg) product plus an
  O(N H W) upsampling.

**Score.** ``Match.score`` is the peak cosine similarity over the searched pixels (in [-1, 1]).
``Match.spread`` is the soft-argmax spread in metres (the weighted RMS distance of the 3D points
from the estimate under ``softmax(sim / T)`` over the searched pixels; pixels when the target has no
depth). A match is ``low_confidence`` when ``score < min_score`` (default
:data:`LOW_CONFIDENCE_SCORE`) or, with depth, ``spread > max_spread`` (default
:data:`LOW_CONFIDENCE_SPREAD` metres).

**Masked pixels.** Pixels outside the search mask (no valid depth) get :data:`MASKED_VALUE` (-1,
the lowest cosine) in returned heatmaps, never NaN; estimators never pick them. A target pixel whose
interpolated feature is zero has cosine 0.
"""

from __future__ import annotations

import threading
import weakref
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from gta_core.errors import BackboneError, GroundingError, KeypointsError
from gta_core.features.base import Backbone, FeatureMap
from gta_core.grounding import GroundedKeypoint, lift_off_surface, lift_pixels
from gta_core.scene import Frame

ESTIMATORS = ("argmax", "soft-argmax", "soft-argmax-2d", "windowed", "windowed-2d")

#: Heatmap value written at pixels outside the search mask.
MASKED_VALUE = -1.0

#: Default paper temperature of the soft-argmax (cosine units).
TEMPERATURE = 0.01

#: A match whose peak cosine is below this is flagged low-confidence.
LOW_CONFIDENCE_SCORE = 0.5

#: A 3D match whose soft-argmax spread (metres) exceeds this is flagged low-confidence.
LOW_CONFIDENCE_SPREAD = 0.03


# --------------------------------------------------------------------------- descriptors


def reference_descriptors(fm: FeatureMap, pixels: np.ndarray, window: int = 3) -> np.ndarray:
    """Reference descriptors: the mean bilinear feature over a ``window`` x ``window`` pixel window.

    Args:
        fm: the reference feature map.
        pixels: (N, 2) keypoint pixels ``[u, v]``.
        window: odd window size in pixels (3 = the paper's 3x3; 1 = the pixel itself).

    Returns:
        (N, C) float32 descriptors (not normalised). Window pixels outside the image are clamped
        to the border.
    """
    if window < 1 or window % 2 == 0:
        raise GroundingError(f"reference descriptor window must be a positive odd number of pixels, got {window}")
    uv = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    if not np.isfinite(uv).all():
        raise KeypointsError("reference keypoint pixels must be finite")
    h, w = fm.image_size
    r = window // 2
    off = np.stack(np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1), indexing="xy"), axis=-1).reshape(-1, 2)
    pts = uv[:, None, :] + off[None, :, :]  # (N, window^2, 2)
    pts[..., 0] = np.clip(pts[..., 0], 0, w - 1)
    pts[..., 1] = np.clip(pts[..., 1], 0, h - 1)
    f = fm.sample(pts.reshape(-1, 2)).reshape(len(uv), window * window, fm.channels)
    if not np.isfinite(f).all():
        raise BackboneError(f"reference feature map from '{fm.backbone}' contains NaN or inf at the keypoints")
    return f.mean(axis=1).astype(np.float32)


# --------------------------------------------------------------------------- exact heatmaps


@dataclass
class _Axis1D:
    """Bilinear interpolation along one image axis: pixel i mixes cells i0 and i0 + 1."""

    i0: np.ndarray  # (P,) int, first cell
    t: np.ndarray  # (P,) float64 weight of the second cell


def _axis(n_pix: int, offset: float, scale: float, n_cells: int) -> _Axis1D:
    g = np.clip((np.arange(n_pix, dtype=np.float64) - offset) / scale, 0.0, n_cells - 1)
    i0 = np.clip(np.floor(g).astype(np.int64), 0, max(n_cells - 2, 0))
    return _Axis1D(i0, g - i0)


@dataclass
class PreparedTarget:
    """Per-target-map precomputation for :func:`cosine_heatmap` (cached by :func:`prepare_target`).

    Attributes:
        flat: (C, Hg2 * Wg2) float32 grid (an edge row/column duplicated when the grid is 1 cell wide).
        grid_hw: (Hg2, Wg2) the padded grid size (each at least 2).
        ax, ay: per-pixel interpolation along u and v.
        inv_norm: (H, W) float32, 1 / |upsampled feature| (0 where the feature is zero).
    """

    flat: np.ndarray
    grid_hw: tuple[int, int]
    ax: _Axis1D
    ay: _Axis1D
    inv_norm: np.ndarray


def _pad_grid(grid: np.ndarray) -> np.ndarray:
    if grid.shape[1] == 1:
        grid = np.concatenate([grid, grid], axis=1)
    if grid.shape[2] == 1:
        grid = np.concatenate([grid, grid], axis=2)
    return grid


#: _prepare: channels per block are chosen so one float64 block is about this many bytes.
_PREP_BLOCK_BYTES = 1 << 20

#: _prepare: image rows of the (H, W) norm map computed per float64 block.
_PREP_ROWS = 64


def _prepare(fm: FeatureMap) -> PreparedTarget:
    """Gram terms and the (H, W) inverse norm map, in channel and row blocks.

    Peak memory stays small next to the grid itself: each channel block is converted to float64 on
    its own (about :data:`_PREP_BLOCK_BYTES`) and its corner dot products are accumulated into the
    (Hg, Wg) float64 terms, so the sums are as exact as a full float64 copy without holding one; the
    norm map is then built :data:`_PREP_ROWS` image rows at a time.
    """
    if fm.grid.ndim != 3 or fm.grid.size == 0:
        raise BackboneError(f"feature map from '{fm.backbone}' must be a non-empty (C, Hg, Wg) grid")
    h, w = fm.image_size
    hg0, wg0 = fm.grid_size
    grid = _pad_grid(np.asarray(fm.grid, dtype=np.float32))
    c, hg, wg = grid.shape
    ax = _axis(w, fm.offset[0], fm.scale[0], wg0)
    ay = _axis(h, fm.offset[1], fm.scale[1], hg0)
    # Corner dot products on the grid: self, right, down, diagonal (down-right), anti-diagonal (right . down).
    a = np.zeros((hg, wg))
    bx = np.zeros((hg, wg - 1))
    by = np.zeros((hg - 1, wg))
    cd = np.zeros((hg - 1, wg - 1))
    ca = np.zeros((hg - 1, wg - 1))
    step = max(1, _PREP_BLOCK_BYTES // (8 * hg * wg))
    for c0 in range(0, c, step):
        g = grid[c0 : c0 + step].astype(np.float64)
        if not np.isfinite(g).all():
            raise BackboneError(f"feature map from '{fm.backbone}' contains NaN or inf")
        a += np.einsum("cyx,cyx->yx", g, g)
        bx += np.einsum("cyx,cyx->yx", g[:, :, :-1], g[:, :, 1:])
        by += np.einsum("cyx,cyx->yx", g[:, :-1, :], g[:, 1:, :])
        cd += np.einsum("cyx,cyx->yx", g[:, :-1, :-1], g[:, 1:, 1:])
        ca += np.einsum("cyx,cyx->yx", g[:, :-1, 1:], g[:, 1:, :-1])
        del g
    x0, tx = ax.i0, ax.t
    sx = 1.0 - tx
    # Interpolate along u first: R = |row interpolation|^2 per grid row, S = cross terms of rows y, y+1.
    r = sx**2 * a[:, x0] + tx**2 * a[:, x0 + 1] + 2 * sx * tx * bx[:, x0]  # (hg, W)
    s = sx**2 * by[:, x0] + tx**2 * by[:, x0 + 1] + sx * tx * (cd[:, x0] + ca[:, x0])  # (hg-1, W)
    scale = float(np.sqrt(a.max())) if a.size else 0.0
    floor = 1e-6 * max(scale, 1e-30)
    inv = np.empty((h, w), dtype=np.float32)
    y0_all, ty_all = ay.i0, ay.t
    for v0 in range(0, h, _PREP_ROWS):
        y0 = y0_all[v0 : v0 + _PREP_ROWS]
        tyc = ty_all[v0 : v0 + _PREP_ROWS, None]
        sy = 1.0 - tyc
        n2 = sy**2 * r[y0] + tyc**2 * r[y0 + 1] + 2 * sy * tyc * s[y0]  # (rows, W)
        n = np.sqrt(np.maximum(n2, 0.0))
        inv[v0 : v0 + _PREP_ROWS] = np.where(n > floor, 1.0 / np.maximum(n, 1e-300), 0.0)
    return PreparedTarget(grid.reshape(c, -1), (hg, wg), ax, ay, inv)


_CACHE: dict[int, tuple[weakref.ref[FeatureMap], int, PreparedTarget]] = {}
_CACHE_SIZE = 8


def prepare_target(fm: FeatureMap) -> PreparedTarget:
    """The cached per-map precomputation (Gram terms and the (H, W) norm map) of a target map.

    The cache holds the last few maps, keyed by identity (map object and its grid array); a map
    whose grid is changed in place must be re-prepared with :func:`clear_cache`.
    """
    key = id(fm)
    hit = _CACHE.get(key)
    if hit is not None and hit[0]() is fm and hit[1] == id(fm.grid):
        return hit[2]
    prep = _prepare(fm)
    if len(_CACHE) >= _CACHE_SIZE:
        _CACHE.pop(next(iter(_CACHE)))
    _CACHE[key] = (weakref.ref(fm), id(fm.grid), prep)
    return prep


def clear_cache() -> None:
    """Forget every cached target precomputation (:func:`prepare_target` and :func:`prepare_search`)."""
    _CACHE.clear()
    with _SEARCH_LOCK:
        _SEARCH_CACHE.clear()


def _upsample(prep: PreparedTarget, d: np.ndarray) -> np.ndarray:
    """Bilinear upsampling (N, Hg2*Wg2) -> (N, H, W), separable, float32."""
    hg, wg = prep.grid_hw
    d = d.reshape(-1, hg, wg)
    x0, tx = prep.ax.i0, prep.ax.t.astype(np.float32)
    rows = d[:, :, x0] * (1 - tx) + d[:, :, x0 + 1] * tx  # (N, hg, W)
    y0, ty = prep.ay.i0, prep.ay.t.astype(np.float32)[:, None]
    return rows[:, y0, :] * (1 - ty) + rows[:, y0 + 1, :] * ty


def _check_desc(fm: FeatureMap, descriptors: np.ndarray) -> np.ndarray:
    desc = np.asarray(descriptors, dtype=np.float32)
    if desc.ndim == 1:
        desc = desc[None]
    if desc.ndim != 2 or desc.shape[1] != fm.channels:
        raise BackboneError(
            f"descriptors must be (N, {fm.channels}) to match the target's '{fm.backbone}' features, "
            f"got {list(desc.shape)} (reference and target from different backbones?)"
        )
    if not np.isfinite(desc).all():
        raise GroundingError("reference descriptors contain NaN or inf")
    return desc


def _check_mask(fm: FeatureMap, mask: np.ndarray | None) -> np.ndarray | None:
    if mask is None:
        return None
    m = np.asarray(mask, dtype=bool)
    if m.shape != tuple(fm.image_size):
        raise GroundingError(f"mask is {list(m.shape)} but the target image is {list(fm.image_size)} (H, W)")
    return m


def cosine_heatmap(fm: FeatureMap, descriptors: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Exact cosine similarity of each descriptor with the upsampled target feature at every pixel.

    Args:
        fm: the target feature map.
        descriptors: (N, C) or (C,) reference descriptors.
        mask: optional (H, W) bool; pixels outside it get :data:`MASKED_VALUE`.

    Returns:
        (N, H, W) float32 cosine similarities in [-1, 1]. Equal (to float32 rounding) to
        :func:`naive_cosine_heatmap`, without ever building the (C, H, W) upsampled features: the
        absolute error is about ``1e-7 max|F| / |f|`` (``F`` the grid cells, ``f`` the interpolated
        feature), so below 1e-5 wherever ``|f|`` is at least 1% of the largest cell; where ``|f|`` is
        below 1e-6 of it the cosine is reported as 0.

    Raises:
        GroundingError: when a descriptor is all zeros (cosine undefined).
    """
    desc = _check_desc(fm, descriptors)
    m = _check_mask(fm, mask)
    dn = np.linalg.norm(desc.astype(np.float64), axis=1)
    if (dn <= 0).any():
        raise GroundingError(
            f"reference descriptor {int(np.argmin(dn))} is all zeros, so its cosine similarity is undefined "
            "(is the keypoint on a featureless background?)"
        )
    prep = prepare_target(fm)
    dots = (desc / dn[:, None].astype(np.float32)) @ prep.flat  # (N, Hg*Wg)
    out = _upsample(prep, dots)
    out *= prep.inv_norm[None]
    np.clip(out, -1.0, 1.0, out=out)
    if m is not None:
        out[:, ~m] = MASKED_VALUE
    return out


def naive_cosine_heatmap(fm: FeatureMap, descriptors: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """The naive way (tests, benchmarks): upsample the features to (C, H, W), then take cosines."""
    desc = _check_desc(fm, descriptors).astype(np.float64)
    m = _check_mask(fm, mask)
    up = fm.upsample().astype(np.float64)  # (C, H, W)
    c, h, w = up.shape
    flat = up.reshape(c, -1)
    norms = np.linalg.norm(flat, axis=0)
    dn = np.linalg.norm(desc, axis=1)
    if (dn <= 0).any():
        raise GroundingError("a reference descriptor is all zeros, so its cosine similarity is undefined")
    with np.errstate(divide="ignore", invalid="ignore"):
        cos = (desc @ flat) / dn[:, None] / norms[None]
    cos = np.where(norms[None] > 0, cos, 0.0)
    out = np.clip(cos, -1.0, 1.0).reshape(len(desc), h, w).astype(np.float32)
    if m is not None:
        out[:, ~m] = MASKED_VALUE
    return out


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


#: Former private name of :class:`SearchSpace`.
_Searched = SearchSpace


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
        if not mask.any():
            raise GroundingError(f"{frame.name}: the target has no valid depth pixel to match against")
        v, u = np.nonzero(mask)
        v, u = v.astype(np.int32), u.astype(np.int32)
        np.logical_not(mask, out=mask)
        return SearchSpace(v * np.int32(w) + u, np.stack([u, v], axis=1), frame.depth[v, u], frame, mask, (h, w))
    v, u = np.mgrid[0:h, 0:w].astype(np.int32)
    uv = np.stack([u.ravel(), v.ravel()], axis=1)
    return SearchSpace(np.arange(h * w, dtype=np.int32), uv, None, None, None, (h, w))


_SEARCH_CACHE: dict[tuple[int, int, int, int], tuple[Frame | None, np.ndarray | None, SearchSpace]] = {}
_SEARCH_CACHE_SIZE = 8
_SEARCH_LOCK = threading.Lock()


def prepare_search(frame: Frame | None, fm: FeatureMap) -> SearchSpace:
    """The cached search space of a target: its valid-depth pixels, their depths and the outside mask.

    Args:
        frame: the target frame (its valid depth is the search), or None (every pixel is searched).
        fm: the target feature map (only its image size is used).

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
    key = (id(frame), id(depth), h, w)
    with _SEARCH_LOCK:
        hit = _SEARCH_CACHE.get(key)
        if hit is not None and hit[0] is frame and hit[1] is depth:
            return hit[2]
    space = _searched_pixels(frame, fm)
    for arr in (space.idx, space.uv, space.z, space.outside):
        if arr is not None:
            arr.setflags(write=False)  # shared by every caller of this target
    with _SEARCH_LOCK:
        _SEARCH_CACHE.pop(key, None)
        while len(_SEARCH_CACHE) >= _SEARCH_CACHE_SIZE:
            _SEARCH_CACHE.pop(next(iter(_SEARCH_CACHE)))
        _SEARCH_CACHE[key] = (frame, depth, space)
    return space


# --------------------------------------------------------------------------- matching


def _combined_heatmaps(
    fms: list[FeatureMap],
    kpss: list[Mapping[str, np.ndarray]],
    tgt_fms: list[FeatureMap],
    names: list[str],
    combine: str,
    descriptor_window: int,
    snap_px: float = 0.0,
    snaps: dict[str, list[tuple[np.ndarray, np.ndarray, float]]] | None = None,
) -> np.ndarray:
    """(K, H, W) cosine maps, one per name, combining the references that have it.

    A reference keypoint whose descriptor is all zeros is moved to the nearest reference cell with a
    descriptor within ``snap_px`` pixels (:func:`snap_to_valid`), recorded in ``snaps`` as
    ``{name: [(original uv, snapped uv, distance px), ...]}``.
    """
    shared = all(t is tgt_fms[0] for t in tgt_fms)
    per_ref: list[tuple[FeatureMap, list[str], np.ndarray]] = []  # (target map, names, unit descriptors)
    for fm, kps, tfm in zip(fms, kpss, tgt_fms, strict=True):
        if fm.channels != tfm.channels:
            raise BackboneError(f"reference features have {fm.channels} channels but the target's have {tfm.channels}")
        present = [n for n in names if n in kps]
        if not present:
            continue
        uv = np.stack([np.asarray(kps[n], dtype=np.float64).reshape(2) for n in present])
        desc = reference_descriptors(fm, uv, descriptor_window).astype(np.float64)
        dn = np.linalg.norm(desc, axis=1)
        for i, (n, nn) in enumerate(zip(present, dn, strict=True)):
            if nn > 0:
                continue
            snapped = snap_to_valid(fm, uv[i], snap_px)
            if snapped is None:
                raise GroundingError(
                    f"reference keypoint '{n}' at {np.round(uv[i], 1).tolist()} has an all-zero descriptor and no "
                    f"reference cell with a descriptor lies within {snap_px:g} px (a featureless pixel, off the "
                    "object?); move it onto the object"
                )
            desc[i] = reference_descriptors(fm, snapped[None], descriptor_window)[0]
            dn[i] = np.linalg.norm(desc[i])
            if not dn[i] > 0:  # pragma: no cover - a valid cell has a non-zero descriptor
                raise GroundingError(f"reference keypoint '{n}': snapped descriptor is still all zeros")
            if snaps is not None:
                snaps.setdefault(n, []).append((uv[i].copy(), snapped, float(np.linalg.norm(snapped - uv[i]))))
        per_ref.append((tfm, present, desc / dn[:, None]))
    if combine == "mean" and shared:
        descs = np.stack([np.mean([d[r.index(name)] for _, r, d in per_ref if name in r], axis=0) for name in names])
        return cosine_heatmap(tgt_fms[0], descs.astype(np.float32))
    acc: dict[str, list[np.ndarray]] = {n: [] for n in names}
    for tfm, present, d in per_ref:
        for n, m in zip(present, cosine_heatmap(tfm, d.astype(np.float32)), strict=True):
            acc[n].append(m)
    reduce = np.mean if combine == "mean" else np.max
    return np.stack([reduce(np.stack(acc[n]), axis=0).astype(np.float32) for n in names])


#: match(lift_openings=True): radius (m) of the surface ring around a pixel that looks through a hole ...
OPENING_RADIUS = 0.02

#: ... and the height (m) above the world table z = 0 below which the pixel's own point is the table ...
OPENING_SUPPORT_HEIGHT = 0.003

#: ... or how far (m, along the ray) behind the surrounding surface a point above the table may lie and
#: still be lifted: the wall of a shallow through-hole (a plate is 1-2 cm thick), never a container's inside.
OPENING_WALL_GAP = 0.025

#: How far (pixels) a reference keypoint with an all-zero descriptor is moved to the nearest cell with one.
SNAP_PX = 8.0


def snap_to_valid(fm: FeatureMap, uv: np.ndarray, max_px: float = SNAP_PX) -> np.ndarray | None:
    """The centre pixel (2,) ``[u, v]`` of the reference cell nearest to ``uv`` whose descriptor is non-zero.

    A cell counts when it is marked valid (``fm.valid``, when the map has one) and its feature is not all
    zeros. Distances are measured in pixels from ``uv`` to the cell centres; ties go to the first cell in
    row-major order. Returns None when no such cell lies within ``max_px`` pixels.
    """
    if not max_px > 0:
        return None
    g = np.asarray(fm.grid)
    ok = np.any(g != 0, axis=0)
    if fm.valid is not None and np.shape(fm.valid) == ok.shape:
        ok &= np.asarray(fm.valid, dtype=bool)
    gy, gx = np.nonzero(ok)
    if not len(gy):
        return None
    centres = fm.grid_to_pixel(np.stack([gx, gy], axis=1).astype(np.float64))
    d = np.linalg.norm(centres - np.asarray(uv, dtype=np.float64).reshape(1, 2), axis=1)
    k = int(np.argmin(d))
    if d[k] > max_px:
        return None
    h, w = fm.image_size
    return np.array([np.clip(centres[k, 0], 0, w - 1), np.clip(centres[k, 1], 0, h - 1)])


KeypointSet = Mapping[str, np.ndarray]


def match(
    ref_fm: FeatureMap | Sequence[FeatureMap],
    ref_keypoints: KeypointSet | Sequence[KeypointSet],
    tgt_fm: FeatureMap | Sequence[FeatureMap],
    tgt_frame: Frame | None = None,
    estimator: str = "soft-argmax",
    temperature: float = TEMPERATURE,
    window: int = 5,
    return_heatmaps: bool = False,
    combine: str = "mean",
    descriptor_window: int = 3,
    min_score: float = LOW_CONFIDENCE_SCORE,
    max_spread: float = LOW_CONFIDENCE_SPREAD,
    snap_px: float = SNAP_PX,
    lift_openings: bool = True,
) -> dict[str, Match]:
    """Match many keypoints in one call (one batched descriptor-grid product).

    Args:
        ref_fm: the reference feature map, or several (one per reference image).
        ref_keypoints: ``{name: (2,) [u, v]}`` in the reference, or one dict per reference map.
            With several references a keypoint may be present in only some of them.
        tgt_fm: the target feature map, or one per reference (backbones that fit jointly on each
            reference-target pair, e.g. co-PCA, give a different target map per pair).
        tgt_frame: the target frame; its valid depth is the search mask and its 3D points feed the
            estimators. Without it (or without depth) every pixel is searched and points are None.
        estimator: one of :data:`ESTIMATORS`.
        temperature: soft-argmax temperature (cosine units; the paper's 0.01).
        window: windowed estimators search +-``window`` grid cells around the argmax.
        return_heatmaps: attach each (H, W) cosine map to its match.
        combine: with several references, ``"mean"`` averages the unit-normalised descriptors
            (each reference weighs the same) into one when all references share one target map, and
            averages the references' cosine maps when each has its own; ``"max"`` takes the per-pixel
            maximum of the references' cosine maps.
        descriptor_window: the reference averaging window in pixels (3 = 3x3).
        min_score, max_spread: low-confidence thresholds (cosine; metres).
        snap_px: a reference keypoint whose descriptor is all zeros (just off the segmented object) is moved
            to the nearest reference cell with a descriptor within this many pixels (recorded in
            ``Match.snapped_px``); 0 disables the snap. Only when no such cell is near is it an error.
        lift_openings: a matched pixel whose own point lies on the table (z < :data:`OPENING_SUPPORT_HEIGHT`),
            or on a hole's wall at most :data:`OPENING_WALL_GAP` behind the surrounding surface, while that
            surface surrounds it nearer the camera, looks *through a hole* of the object (a plate's
            hole): its point becomes the pixel's ray cut with that surface's plane
            (:func:`gta_core.grounding.lift_off_surface`, radius :data:`OPENING_RADIUS`) and ``Match.lift``
            says ``"surface-ring"``. Openings whose inside is a surface (a mug's inner bottom) are kept.

    Raises:
        GroundingError: a reference keypoint has an all-zero descriptor and nothing valid within ``snap_px``.

    Returns:
        ``{name: Match}`` in the order of first appearance.
    """
    if estimator not in ESTIMATORS:
        raise GroundingError(f"unknown estimator '{estimator}': choose one of {', '.join(ESTIMATORS)}")
    if not (np.isfinite(temperature) and temperature > 0):
        raise GroundingError(f"temperature must be a positive number, got {temperature}")
    if window < 0:
        raise GroundingError(f"window must be a non-negative number of grid cells, got {window}")
    if combine not in ("mean", "max"):
        raise GroundingError(f"combine must be 'mean' or 'max', got '{combine}'")
    fms = [ref_fm] if isinstance(ref_fm, FeatureMap) else list(ref_fm)
    kpss = [ref_keypoints] if isinstance(ref_keypoints, Mapping) else list(ref_keypoints)
    if len(fms) != len(kpss) or not fms:
        raise GroundingError(f"got {len(fms)} reference feature maps but {len(kpss)} keypoint sets")
    tgt_fms = [tgt_fm] * len(fms) if isinstance(tgt_fm, FeatureMap) else list(tgt_fm)
    if len(tgt_fms) != len(fms):
        raise GroundingError(f"got {len(fms)} reference feature maps but {len(tgt_fms)} target feature maps")
    if any(t.image_size != tgt_fms[0].image_size for t in tgt_fms):
        raise GroundingError("the target feature maps describe images of different sizes")
    tgt_fm = tgt_fms[0]
    if tgt_frame is not None and (tgt_frame.height, tgt_frame.width) != tuple(tgt_fm.image_size):
        raise GroundingError(
            f"target feature map is for a {tgt_fm.image_size[1]}x{tgt_fm.image_size[0]} image but the target "
            f"frame is {tgt_frame.width}x{tgt_frame.height}"
        )
    names: list[str] = []
    for kps in kpss:
        names.extend(n for n in kps if n not in names)
    if not names:
        raise KeypointsError("no reference keypoints to match")

    snaps: dict[str, list[tuple[np.ndarray, np.ndarray, float]]] = {}
    maps = _combined_heatmaps(fms, kpss, tgt_fms, names, combine, descriptor_window, float(snap_px), snaps)

    searched = prepare_search(tgt_frame, tgt_fm)
    has_depth = searched.has_depth
    win_px = (window * tgt_fm.scale[0] + 0.5, window * tgt_fm.scale[1] + 0.5)
    results: dict[str, Match] = {}
    to_lift: list[tuple[str, np.ndarray]] = []
    for i, name in enumerate(names):
        pix, pt, score, spread, needs_lift = estimate(maps[i], searched, estimator, temperature, win_px)
        if pt is not None and tgt_frame is not None and not estimator == "argmax":
            proj, z = tgt_frame.camera.project(pt.reshape(1, 3))
            if np.isfinite(proj).all() and z[0] > 0:
                pix = proj[0]
        heat = None
        if return_heatmaps:
            heat = maps[i]  # a fresh map of this call: masked in place, after the estimator read it
            if searched.outside is not None:
                heat[searched.outside] = MASKED_VALUE
        low = score < min_score or (has_depth and not estimator.endswith("-2d") and spread > max_spread)
        moved = max((d for _, _, d in snaps.get(name, [])), default=0.0)
        results[name] = Match(
            name, np.asarray(pix, dtype=np.float64), pt, score, bool(low), estimator, spread, heat, moved
        )
        results[name].lift = estimator if pt is not None else ""
        if needs_lift is not None and has_depth:
            to_lift.append((name, needs_lift))
    if to_lift and tgt_frame is not None:
        pts, _ = lift_pixels(tgt_frame, np.stack([p for _, p in to_lift]))
        for (name, _), p in zip(to_lift, pts, strict=True):
            results[name].point = p
            results[name].lift = "depth"
    if lift_openings and has_depth and tgt_frame is not None:
        for m in results.values():
            if m.point is None:
                continue
            cut = lift_off_surface(
                tgt_frame,
                m.pixel,
                OPENING_RADIUS,
                support_height=OPENING_SUPPORT_HEIGHT,
                max_wall_gap=OPENING_WALL_GAP,
            )
            if cut is not None:
                m.point, m.lift = cut.point, "surface-ring"
    return results


# --------------------------------------------------------------------------- transfer


@dataclass
class Transfer:
    """Result of :func:`transfer`: the grounded keypoints and how they were obtained."""

    keypoints: dict[str, GroundedKeypoint]
    matches: dict[str, Match]
    backbone: str
    backbone_reason: str
    estimator: str


def resolve_backbone(backbone: str | Backbone, **options: Any) -> tuple[Backbone, str, str]:
    """A backbone instance, its registry name, and why it was chosen (``auto`` explains itself)."""
    from gta_core.features.registry import get_backbone_with_reason

    if not isinstance(backbone, str):
        return backbone, str(getattr(backbone, "name", type(backbone).__name__)), "given"
    # The registry drops the neural-only options (weights_dir, device, ...) when auto falls back to geometry.
    bb, reason = get_backbone_with_reason(backbone, **options)
    name = str(getattr(bb, "registry_name", getattr(bb, "name", backbone))) if backbone == "auto" else backbone
    return bb, name, reason if backbone == "auto" else "asked for"


def transfer(
    reference: Frame | Sequence[Frame],
    keypoints: KeypointSet | Sequence[KeypointSet],
    target: Frame,
    backbone: str | Backbone = "auto",
    backbone_options: dict[str, Any] | None = None,
    **kw: Any,
) -> Transfer:
    """Extract features (``extract_pair`` per reference), :func:`match`, and lift to 3D.

    ``kw`` goes to :func:`match` (estimator, temperature, window, combine, ...). Points from the
    3-D soft-argmax estimators are the expectation itself; the others are lifted at their pixel,
    holes taking the nearest valid depth.

    Raises:
        GroundingError: the target has no depth; KeypointsError: a keypoint is outside its reference.
    """
    if target.depth is None:
        raise GroundingError(f"{target.name}: the target needs depth to ground keypoints in 3D")
    refs = [reference] if isinstance(reference, Frame) else list(reference)
    kpss = [keypoints] if isinstance(keypoints, Mapping) else list(keypoints)
    if len(refs) != len(kpss):
        raise GroundingError(f"got {len(refs)} reference frames but {len(kpss)} keypoint sets")
    for ref, kps in zip(refs, kpss, strict=True):
        for n, uv in kps.items():
            if not ref.camera.in_image(np.asarray(uv, dtype=np.float64))[0]:
                raise KeypointsError(
                    f"{ref.name}: keypoint '{n}' at {np.asarray(uv).tolist()} is outside the "
                    f"{ref.width}x{ref.height} reference image"
                )
    bb, name, reason = resolve_backbone(backbone, **(backbone_options or {}))
    if not refs:
        raise GroundingError("transfer needs at least one reference frame")
    ref_fms: list[FeatureMap] = []
    tgt_fms: list[FeatureMap] = []
    for ref in refs:
        rfm, tfm = bb.extract_pair(ref, target)
        ref_fms.append(rfm)
        tgt_fms.append(tfm)
    matches = match(ref_fms, kpss, tgt_fms if len(tgt_fms) > 1 else tgt_fms[0], target, **kw)
    grounded = {n: m.to_grounded() for n, m in matches.items()}
    return Transfer(grounded, matches, name, reason, str(kw.get("estimator", "soft-argmax")))


def transfer_keypoints(
    reference: Frame | Sequence[Frame],
    keypoints: KeypointSet | Sequence[KeypointSet],
    target: Frame,
    backbone: str | Backbone = "auto",
    **kw: Any,
) -> dict[str, GroundedKeypoint]:
    """Reference keypoints ``{name: (2,) [u, v]}`` -> grounded target keypoints (see :func:`transfer`)."""
    return transfer(reference, keypoints, target, backbone, **kw).keypoints


__all__ = [
    "ESTIMATORS",
    "MASKED_VALUE",
    "Match",
    "SearchSpace",
    "Transfer",
    "clear_cache",
    "cosine_heatmap",
    "estimate",
    "match",
    "naive_cosine_heatmap",
    "prepare_search",
    "prepare_target",
    "reference_descriptors",
    "resolve_backbone",
    "snap_to_valid",
    "transfer",
    "transfer_keypoints",
]
