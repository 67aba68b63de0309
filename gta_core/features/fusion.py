"""Fusion of Stable Diffusion decoder layers (and DINOv2 patch tokens) into one feature map.

Used by both ``sd`` (SD only) and ``sd-dino``. Two fusions (``fusion=``):

- ``"co-pca"`` (SD-DINO): each SD layer is reduced by PCA to ``min(pca_dims, channels)``
  dimensions (256 by default), the PCA being fitted *jointly* on the reference and the target
  features (all grid cells of both frames, one mean, one basis), so both frames land in the same
  subspace. The reduced layers are upsampled (bilinear) to the DINOv2 grid of each frame and
  concatenated; the SD branch and the DINOv2 branch are then each L2-normalised per cell and
  concatenated as ``[sd_weight * sd, dino_weight * dino]``, whose per-cell norm is
  ``sqrt(sd_weight**2 + dino_weight**2)`` (``sqrt(2)`` by default; not renormalised, as in the reference).
- ``"raw"`` (GeoAware-SC zero-shot): the raw SD channels (no PCA), upsampled and concatenated,
  L2-normalised, concatenated with the L2-normalised DINOv2 branch (weighted), and the result
  L2-normalised again (unit norm per cell).

All grids cover the whole image (see :meth:`FeatureMap.covering`), and resampling one covering
grid to another with bilinear ``align_corners=False`` keeps the pixel map exact.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from gta_core.errors import BackboneError
from gta_core.features.base import FeatureMap

EPS = 1e-12


@dataclass
class PCA:
    """A PCA basis.

    Attributes:
        mean: (C,) mean of the fitted samples.
        components: (C, k) orthonormal columns, by decreasing variance.
        explained: (k,) variance along each component.
    """

    mean: np.ndarray
    components: np.ndarray
    explained: np.ndarray

    def transform(self, x: np.ndarray) -> np.ndarray:
        """(N, C) samples -> (N, k) coordinates."""
        return ((x - self.mean) @ self.components).astype(np.float32)


def fit_pca(x: np.ndarray, dims: int) -> PCA:
    """PCA of (N, C) samples to ``k = min(dims, C)`` dims (exact: eigendecomposition of the covariance).

    The covariance is accumulated in float32 (torch BLAS) and decomposed in float64. The sign of each
    component is fixed (its largest-magnitude entry is positive), so the basis is deterministic.
    """
    import torch

    x = np.asarray(x)
    if x.ndim != 2 or x.shape[0] < 1:
        raise BackboneError(f"PCA needs (N, C) samples with N >= 1, got shape {x.shape}")
    if not np.isfinite(x).all():
        raise BackboneError("PCA: the features contain NaN or inf")
    k = int(min(dims, x.shape[1]))
    mean = x.mean(axis=0, dtype=np.float64)
    xc = torch.from_numpy(np.ascontiguousarray(x - mean, dtype=np.float32))
    cov = (xc.T @ xc).double() / max(1, x.shape[0] - 1)
    vals_t, vecs_t = torch.linalg.eigh(cov)
    vals, vecs = vals_t.numpy(), vecs_t.numpy()
    order = np.argsort(vals)[::-1][:k]
    comps = vecs[:, order]
    signs = np.sign(comps[np.abs(comps).argmax(axis=0), np.arange(k)])
    comps = comps * np.where(signs == 0, 1.0, signs)
    return PCA(mean, comps, np.clip(vals[order], 0, None))


def co_pca(grids: Sequence[np.ndarray], dims: int) -> tuple[list[np.ndarray], PCA]:
    """One PCA fitted jointly on every cell of every (C, h_i, w_i) grid; returns the (k, h_i, w_i) projections."""
    c = grids[0].shape[0]
    if any(g.shape[0] != c for g in grids):
        raise BackboneError(f"co-PCA needs equal channel counts, got {[g.shape[0] for g in grids]}")
    flat = [g.reshape(c, -1).T for g in grids]
    pca = fit_pca(np.concatenate(flat, axis=0), dims)
    return [pca.transform(f).T.reshape(-1, *g.shape[1:]) for f, g in zip(flat, grids, strict=True)], pca


def resize_grid(grid: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(C, h, w) -> (C, H, W) bilinear, ``align_corners=False`` (exact for grids that cover the whole image)."""
    if tuple(grid.shape[1:]) == tuple(size):
        return grid
    import torch
    import torch.nn.functional as F

    t = torch.from_numpy(np.ascontiguousarray(grid, dtype=np.float32))[None]
    return F.interpolate(t, size=size, mode="bilinear", align_corners=False)[0].numpy()


def l2_normalize(grid: np.ndarray) -> np.ndarray:
    """Per-cell unit norm of a (C, h, w) grid (cells of zero norm stay zero)."""
    n = np.linalg.norm(grid, axis=0, keepdims=True)
    return (grid / np.maximum(n, EPS)).astype(np.float32)


def fuse(
    sd_layers: Sequence[Sequence[FeatureMap]],
    dino: Sequence[FeatureMap] | None,
    config: dict[str, Any],
    name: str,
) -> list[FeatureMap]:
    """Fuse per-frame SD layers (and DINOv2 maps) as described in the module docstring.

    Args:
        sd_layers: per frame, the list of SD layer maps (same layers in the same order for every frame).
        dino: per frame, the DINOv2 map, or None for SD only.
        config: ``fusion`` ("co-pca" | "raw"), ``pca_dims``, and optionally ``sd_weight``, ``dino_weight``.
        name: the backbone name written into the result.

    Returns:
        One covering :class:`FeatureMap` per frame, on the DINOv2 grid (or the finest SD grid for SD only).
    """
    fusion = config.get("fusion", "co-pca")
    dims = int(config.get("pca_dims", 256))
    w_sd = float(config.get("sd_weight", 1.0))
    w_dino = float(config.get("dino_weight", 1.0))
    n_frames = len(sd_layers)
    n_layers = len(sd_layers[0])
    if dino is not None and len(dino) != n_frames:
        raise BackboneError(f"fusion: {n_frames} SD frames but {len(dino)} DINOv2 frames")
    targets = []
    for f in range(n_frames):
        if dino is not None:
            targets.append(dino[f].grid_size)
        else:
            targets.append(max((m.grid_size for m in sd_layers[f]), key=lambda s: s[0] * s[1]))
    branches: list[list[np.ndarray]] = [[] for _ in range(n_frames)]
    for li in range(n_layers):
        grids = [sd_layers[f][li].grid for f in range(n_frames)]
        if fusion == "co-pca":
            grids, _ = co_pca(grids, dims)
        for f in range(n_frames):
            branches[f].append(resize_grid(grids[f], targets[f]))
    out = []
    for f in range(n_frames):
        sd = l2_normalize(np.concatenate(branches[f], axis=0))
        if dino is not None:
            feat = np.concatenate([w_sd * sd, w_dino * l2_normalize(dino[f].grid)], axis=0)
            if fusion == "raw":
                feat = l2_normalize(feat)
        else:
            feat = sd
        ref = sd_layers[f][0]
        cfg = {**config, "pca_fit": "joint" if n_frames > 1 else "single"}
        out.append(FeatureMap.covering(feat.astype(np.float32), ref.image_size, name, cfg))
    return out
