"""``sift``: a weights-free appearance descriptor, dense SIFT at a metric scale (OpenCV).

The geometry backbone says *where on the object* a pixel lies; it cannot tell two places that sit at the
same normalised position on objects that look different, nor read texture, print or colour. This branch
does, in the way SD-DINO's second feature family complements the first:

- **Dense SIFT** (:func:`cv2.SIFT.compute` on a regular grid of keypoints, one per ``stride`` pixels).
  Each keypoint's size is a fixed *metric* patch, ``patch_m`` metres across, converted to pixels through
  the pixel's depth and the focal length, so that the same part of an object seen from 40 cm and from 1 m
  gets the same descriptor. RGB-only frames (no depth) use ``patch_frac`` of the described region's
  diagonal. The orientation is the image's up (no rotation invariance: real captures are taken upright).
  Descriptors are RootSIFT (L1-normalised, square-rooted), so the dot product is the Hellinger kernel.
- **Colour**: the Lab chroma and lightness of a ``patch_m`` patch, whitened by ``color_sigma`` and
  embedded with random Fourier features, so that the dot product is a Gaussian kernel of the colour
  difference.

The two blocks are weighted (``w_sift``, ``w_color``) and each has unit norm before weighting.

Where it fails: textureless objects (a white bowl) get near-identical descriptors everywhere, so the
branch is only a tie-breaker there; rotations of more than ~30 degrees in the image; large viewpoint
changes (SIFT's affine tolerance is limited); different instances of one class in different colours,
where it says less than geometry.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from gta_core.errors import BackboneError
from gta_core.features.base import BaseBackbone, FeatureMap
from gta_core.scene import Frame

#: Every setting that changes the output.
DEFAULT_APPEARANCE: dict[str, Any] = {
    "stride": 2,  # pixels per grid cell
    "patch_m": 0.03,  # metres: the SIFT patch on the object (depth frames)
    "patch_frac": 0.12,  # RGB-only frames: the patch as a fraction of the region's diagonal
    "min_patch_px": 8.0,
    "max_patch_px": 64.0,
    "color_sigma": 12.0,  # Lab units: colour kernel width
    "n_frequencies": 16,
    "seed": 0,
    "w_sift": 1.0,
    "w_color": 0.7,
}


def _check(cfg: dict[str, Any]) -> dict[str, Any]:
    unknown = sorted(set(cfg) - set(DEFAULT_APPEARANCE))
    if unknown:
        raise BackboneError(
            f"sift backbone: unknown option(s) {', '.join(unknown)}; valid options are {', '.join(DEFAULT_APPEARANCE)}"
        )
    out = {**DEFAULT_APPEARANCE, **cfg}
    if not (isinstance(out["stride"], int) and 1 <= out["stride"] <= 16):
        raise BackboneError(f"sift backbone: 'stride' must be an integer in 1..16, got {out['stride']!r}")
    for k in ("patch_m", "patch_frac", "min_patch_px", "max_patch_px", "color_sigma"):
        if not float(out[k]) > 0:
            raise BackboneError(f"sift backbone: '{k}' must be positive, got {out[k]!r}")
    for k in ("w_sift", "w_color"):
        if not float(out[k]) >= 0:
            raise BackboneError(f"sift backbone: '{k}' must be a non-negative weight, got {out[k]!r}")
    return out


def grid_shape(frame: Frame, stride: int) -> tuple[int, int]:
    """(Hg, Wg) of a grid with ``stride`` pixels per cell covering the frame."""
    return -(-frame.height // stride), -(-frame.width // stride)


def describe_cells(
    frame: Frame, cells: np.ndarray, config: dict[str, Any], depth: np.ndarray | None = None
) -> np.ndarray:
    """Appearance descriptors of the grid cells ``cells`` ((Hg, Wg) bool, stride ``config['stride']``).

    Args:
        frame: the frame (its colour; its depth sets the metric patch size unless ``depth`` is given).
        cells: which cells to describe.
        config: a full appearance configuration (:data:`DEFAULT_APPEARANCE` keys).
        depth: optional (H, W) metres to use instead of the frame's (e.g. with holes filled).

    Returns:
        (N, D) float32 descriptors of the True cells in row-major order, each block unit-norm then weighted;
        D = 128 + 2 * n_frequencies.
    """
    s = int(config["stride"])
    gy, gx = np.nonzero(cells)
    n = len(gy)
    nf = int(config["n_frequencies"])
    out = np.zeros((n, 128 + 2 * nf), dtype=np.float32)
    if n == 0:
        return out
    u = np.minimum(gx * s + (s - 1) / 2.0, frame.width - 1)
    v = np.minimum(gy * s + (s - 1) / 2.0, frame.height - 1)
    z = depth if depth is not None else frame.depth
    f = 0.5 * (frame.camera.fx + frame.camera.fy)
    if z is not None:
        zz = z[v.astype(int), u.astype(int)].astype(np.float64)
        good = zz > 0
        fill = float(np.median(zz[good])) if good.any() else 1.0
        zz = np.where(good, zz, fill)
        size = f * float(config["patch_m"]) / zz
    else:
        diag = float(np.hypot(np.ptp(u) + s, np.ptp(v) + s))
        size = np.full(n, float(config["patch_frac"]) * diag)
    size = np.clip(size, float(config["min_patch_px"]), float(config["max_patch_px"]))
    gray = cv2.cvtColor(frame.color, cv2.COLOR_RGB2GRAY)
    kps = [cv2.KeyPoint(float(a), float(b), float(c), 0.0) for a, b, c in zip(u, v, size, strict=True)]
    sift = cv2.SIFT_create()
    kept, desc = sift.compute(gray, kps)
    if desc is None or len(kept) != n:  # pragma: no cover - OpenCV keeps every in-image keypoint
        raise BackboneError(f"{frame.name}: dense SIFT dropped keypoints ({0 if desc is None else len(kept)} of {n})")
    d = desc.astype(np.float64)
    d /= np.maximum(d.sum(axis=1, keepdims=True), 1e-9)
    d = np.sqrt(d)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    out[:, :128] = float(config["w_sift"]) * d
    if float(config["w_color"]) > 0:
        lab = cv2.cvtColor(frame.color, cv2.COLOR_RGB2LAB).astype(np.float32)
        k = int(np.clip(np.median(size) / 2, 3, 31)) | 1
        lab = cv2.blur(lab, (k, k))
        c = lab[v.astype(int), u.astype(int)].astype(np.float64) / float(config["color_sigma"])
        rng = np.random.default_rng(int(config["seed"]) + 101)
        W = rng.normal(size=(3, nf))
        ph = c @ W
        emb = np.concatenate([np.cos(ph), np.sin(ph)], axis=1) / np.sqrt(nf)
        out[:, 128:] = float(config["w_color"]) * emb
    return out


class AppearanceBackbone(BaseBackbone):
    """Dense metric-scale SIFT plus colour on every pixel with depth (every pixel for RGB-only frames).

    Args:
        **config: overrides of :data:`DEFAULT_APPEARANCE` (unknown keys raise :class:`BackboneError`).
    """

    name = "sift"

    def __init__(self, **config: Any) -> None:
        config.pop("device", None)
        config.pop("dtype", None)
        super().__init__(**_check(config))

    def extract(self, frame: Frame) -> FeatureMap:
        s = int(self.config["stride"])
        hg, wg = grid_shape(frame, s)
        if frame.depth is not None:
            valid_px = np.zeros((hg * s, wg * s), dtype=bool)
            valid_px[: frame.height, : frame.width] = frame.depth > 0
            cells = valid_px.reshape(hg, s, wg, s).any(axis=(1, 3))
        else:
            cells = np.ones((hg, wg), dtype=bool)
        desc = describe_cells(frame, cells, self.config)
        grid = np.zeros((hg, wg, desc.shape[1]), dtype=np.float32)
        grid[cells] = desc
        return FeatureMap(
            np.ascontiguousarray(grid.transpose(2, 0, 1)),
            (frame.height, frame.width),
            (float(s), float(s)),
            ((s - 1) / 2, (s - 1) / 2),
            self.name,
            dict(self.config),
            cells,
        )


__all__ = ["DEFAULT_APPEARANCE", "AppearanceBackbone", "describe_cells", "grid_shape"]
