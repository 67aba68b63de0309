"""``sift``: a weights-free appearance descriptor, dense SIFT at a metric scale (OpenCV).

The geometry backbone says *where on the object* a pixel lies; it cannot tell two places that sit at the
same normalised position on objects that look different, nor read texture, print or colour. This branch
does, in the way SD-DINO's second feature family complements the first:

- **Dense SIFT** (:func:`dense_sift`: 4 x 4 cells x 8 gradient orientations around every ``stride``-th
  pixel, the dense formulation built from OpenCV's Sobel and box filters). The patch is a fixed *metric*
  size, ``patch_m`` metres across at the described region's median depth, converted to pixels through the
  focal length, so that the same part of an object seen from 40 cm and from 1 m gets the same descriptor.
  RGB-only frames (no depth) use ``patch_frac`` of the described region's diagonal. The orientation is the
  image's up (no rotation invariance: real captures are taken upright). Descriptors are RootSIFT, so the dot
  product is the Hellinger kernel.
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
from gta_core.features.geometry_segment import plane_heights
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


def dense_sift(gray: np.ndarray, u: np.ndarray, v: np.ndarray, patch_px: float) -> np.ndarray:
    """Dense SIFT descriptors (N, 128) at pixels ``(u, v)``: 4 x 4 cells x 8 orientations over a square patch.

    The dense formulation (as in vlfeat's ``dsift``): gradient magnitudes are soft-binned into 8 orientation
    maps, each map is box-filtered over one cell (``patch_px / 4`` pixels), and every descriptor reads the 16
    cell sums around its pixel. Descriptors are L2-normalised, clipped at 0.2 and renormalised (Lowe's
    normalisation), then made RootSIFT (square root of the L1-normalised values), unit-norm.
    """
    c = max(2, int(round(patch_px / 4.0)))
    h, w = gray.shape
    if len(u):  # only the window the patches read (with the filters' reach), not the whole image
        r = 2 * c + 3
        x0, x1 = max(int(u.min()) - r, 0), min(int(u.max()) + r + 1, w)
        y0, y1 = max(int(v.min()) - r, 0), min(int(v.max()) + r + 1, h)
        gray, u, v = gray[y0:y1, x0:x1], u - x0, v - y0
    g = gray.astype(np.float32)
    dx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3)
    dy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)
    mag, ang = cv2.cartToPolar(dx, dy)
    pos = ang * (8.0 / (2 * np.pi))
    b0 = np.floor(pos).astype(np.int32) % 8
    w1 = (pos - np.floor(pos)).astype(np.float32)
    a0, a1 = mag * (1 - w1), mag * w1
    b1 = (b0 + 1) % 8
    # Orientation-last, so that each descriptor cell reads its 8 bins as one contiguous run.
    maps = np.empty((*g.shape, 8), dtype=np.float32)
    for b in range(8):
        m = np.where(b0 == b, a0, 0) + np.where(b1 == b, a1, 0)
        maps[..., b] = cv2.boxFilter(m.astype(np.float32), -1, (c, c), normalize=False)
    h, w = g.shape  # the window's: a patch reaching past the window reaches past the image, clipped alike
    desc = np.empty((len(u), 16, 8), dtype=np.float64)
    k = 0
    for j in range(4):
        for i in range(4):
            uu = np.clip(u + int(round((i - 1.5) * c)), 0, w - 1)
            vv = np.clip(v + int(round((j - 1.5) * c)), 0, h - 1)
            desc[:, k] = maps[vv, uu]
            k += 1
    d = desc.reshape(len(u), 128)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    d = np.minimum(d, 0.2)
    # Lowe's renormalisation after the clip and RootSIFT's L1 normalisation divide by one positive factor
    # between them, and the square root of L1-normalised values is unit-norm: one division does for all three.
    return np.sqrt(d / np.maximum(d.sum(axis=1, keepdims=True), 1e-12))


#: Dense SIFT's channels: 4 x 4 cells x 8 orientations (the colour block follows them).
SIFT_CHANNELS = 128


def appearance_channels(n_frequencies: int) -> int:
    """How many channels :func:`describe_cells` gives: dense SIFT's, then the colour block's ``2 x n_frequencies``."""
    return SIFT_CHANNELS + 2 * int(n_frequencies)


def describe_cells(frame: Frame, cells: np.ndarray, config: dict[str, Any]) -> np.ndarray:
    """Appearance descriptors of the grid cells ``cells`` ((Hg, Wg) bool, stride ``config['stride']``).

    Args:
        frame: the frame (its colour; its depth sets the metric patch size).
        cells: which cells to describe.
        config: a full appearance configuration (:data:`DEFAULT_APPEARANCE` keys).

    Returns:
        (N, D) float32 descriptors of the True cells in row-major order, each block unit-norm then weighted;
        D = :func:`appearance_channels` of ``n_frequencies``.
    """
    s = int(config["stride"])
    gy, gx = np.nonzero(cells)
    n = len(gy)
    nf = int(config["n_frequencies"])
    out = np.zeros((n, appearance_channels(nf)), dtype=np.float32)
    if n == 0:
        return out
    u = np.minimum(gx * s + (s - 1) // 2, frame.width - 1).astype(np.int64)
    v = np.minimum(gy * s + (s - 1) // 2, frame.height - 1).astype(np.int64)
    z = frame.depth
    f = 0.5 * (frame.camera.fx + frame.camera.fy)
    if z is not None:
        zz = z[v, u].astype(np.float64)
        good = zz > 0
        size = f * float(config["patch_m"]) / float(np.median(zz[good])) if good.any() else 24.0
    else:
        size = float(config["patch_frac"]) * float(np.hypot(np.ptp(u) + s, np.ptp(v) + s))
    size = float(np.clip(size, float(config["min_patch_px"]), float(config["max_patch_px"])))
    desc = dense_sift(cv2.cvtColor(frame.color, cv2.COLOR_RGB2GRAY), u, v, size)
    out[:, :SIFT_CHANNELS] = float(config["w_sift"]) * desc
    if float(config["w_color"]) > 0:
        k = int(np.clip(size / 2, 3, 31)) | 1
        # Only the window the blur reads around the cells (the blur's border is the image's where they meet).
        r = k + 1
        y0, y1 = max(int(v.min()) - r, 0), min(int(v.max()) + r + 1, frame.height)
        x0, x1 = max(int(u.min()) - r, 0), min(int(u.max()) + r + 1, frame.width)
        lab = cv2.cvtColor(frame.color[y0:y1, x0:x1], cv2.COLOR_RGB2LAB).astype(np.float32)
        lab = cv2.blur(lab, (k, k))
        c = lab[v - y0, u - x0].astype(np.float64) / float(config["color_sigma"])
        rng = np.random.default_rng(int(config["seed"]) + 101)
        W = rng.normal(size=(3, nf))
        ph = (c @ W).astype(np.float32)  # the descriptor is float32: so are its (several times faster) sines
        emb = np.concatenate([np.cos(ph), np.sin(ph)], axis=1) / np.float32(np.sqrt(nf))
        out[:, SIFT_CHANNELS:] = float(config["w_color"]) * emb
    return out


#: An object's colour signature counts its focus pixels at least this high (m) above the support plane.
STANDING_MIN_HEIGHT = 0.005


def colour_histogram(lab: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(256,) the unit, square-rooted Lab histogram (4 x 8 x 8 bins) of the ``mask`` pixels of ``lab`` (an (H, W, 3)
    8-bit Lab image): the dot product of two is the Bhattacharyya coefficient (a Hellinger kernel) of their
    colour distributions, 1 for the same colours and 0 for colours that share no bin."""
    hist = np.histogramdd(lab[mask].astype(np.float64), bins=(4, 8, 8), range=((0, 256), (64, 192), (64, 192)))[
        0
    ].ravel()
    return np.sqrt(hist / max(hist.sum(), 1.0))


def standing_pixels(frame: Frame) -> np.ndarray:
    """(H, W) bool a focused frame's focus pixels that stand at least :data:`STANDING_MIN_HEIGHT` above its
    support plane: the object's own pixels, as a target object's parse mask holds them, without the table
    around its foot that the focus margin adds (that table would count in its colour; on the development
    pairs it made a moved mustard bottle's colour closer to a soup can's). The whole focus when it has no
    support plane or depth, or when too few of its pixels stand."""
    focus = frame.focus
    if frame.support is None or frame.depth is None:
        return focus
    with np.errstate(invalid="ignore"):
        up = plane_heights(frame, *frame.support) >= STANDING_MIN_HEIGHT
    mask = focus & up & frame.valid
    return mask if int(mask.sum()) >= 0.2 * int(focus.sum()) else focus


def colour_agreement(a: Frame, b: Frame) -> float:
    """How alike the colours of two focused frames' objects are, in [0, 1]: the dot product of their
    :func:`colour_histogram` over their :func:`standing_pixels` (0 when either has no such pixel).

    On the development real pairs (target objects pointed at) it is 0.85 to 0.99 for 6 of the 7 same-instance
    pairs (0.53 for the moved mustard bottle), 0.14 for a teal bowl against a white one, 0.16 for a white mug
    against a dark blue one and 0.25 against a pale green one.
    """
    hists = []
    for f in (a, b):
        mask = standing_pixels(f)
        if mask is None or not mask.any():
            return 0.0
        hists.append(colour_histogram(cv2.cvtColor(f.color, cv2.COLOR_RGB2LAB), mask))
    return float(np.clip(hists[0] @ hists[1], 0.0, 1.0))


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


__all__ = [
    "DEFAULT_APPEARANCE",
    "SIFT_CHANNELS",
    "STANDING_MIN_HEIGHT",
    "AppearanceBackbone",
    "appearance_channels",
    "colour_agreement",
    "colour_histogram",
    "describe_cells",
    "grid_shape",
    "standing_pixels",
]
