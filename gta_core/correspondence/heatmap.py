"""Exact full-resolution cosine heatmaps from grid features, and the reference descriptors.

Why the exact heatmap is cheap. Bilinear upsampling is linear: the feature at a pixel is
``f = sum_k w_k F_k`` over the 4 surrounding grid cells ``F_k`` with weights ``w`` (4,). So

- ``<d, f> = sum_k w_k <d, F_k>``: the dot product map is the bilinear upsampling of the grid dot
  products ``D = desc @ grid`` (N, Hg*Wg);
- ``|f|^2 = w^T G w`` with ``G`` the 4x4 Gram matrix of the corner cells: only the dot products
  of each cell with itself and its right, lower, lower-right neighbours (and the right cell with the
  lower one) are needed. They are computed once per target feature map and cached, so the norm map
  (H, W) is computed once and every further query costs one (N, C) x (C, Hg*Wg) product plus an
  O(N H W) upsampling.

**Masked pixels.** Pixels outside the search mask (no valid depth) get :data:`MASKED_VALUE` (-1,
the lowest cosine) in returned heatmaps, never NaN. A target pixel whose interpolated feature is zero
has cosine 0.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from gta_core.errors import BackboneError, GroundingError, KeypointsError
from gta_core.features.base import FeatureMap

#: Heatmap value written at pixels outside the search mask.
MASKED_VALUE = -1.0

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


def clear_target_cache() -> None:
    """Forget every cached :func:`prepare_target` precomputation (``clear_cache`` clears the search spaces too)."""
    _CACHE.clear()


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
