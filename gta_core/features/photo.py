"""Photo references in the weights-free ``geometry`` backbone: an image-plane silhouette frame, no pose.

A photo (:mod:`gta_core.photos`: an internet image, no depth, no camera) cannot be lifted onto a table, so the
geometry backbone's canonical frame (footprint on the support plane) does not exist for it. This module describes
both frames of a pair *in their image planes* instead:

1. **Segment** the photo's object (:func:`segment_photo`). On a plain background (the border band's robust
   colour spread below ``plain_border``) the background colour model of the backbone's RGB-only path
   (:func:`~gta_core.features.geometry_segment.color_candidates`) decides; on a busy one GrabCut, with the border
   as background and the keypoints as object seeds, run with several sizes of the probable-object box around
   them (of the cuts holding the most clicks, the first that the next larger box keeps). The connected part under most keypoints is kept
   (without keypoints, the best one: large and central), with its interior holes. The object holds every click: when the
   colour model's part leaves one out, GrabCut's parts under the clicks and the colour model's compete, and the
   silhouette that holds the most clicks wins.

   In :func:`gta_core.correspondence.transfer` the photo is focused on that object (:func:`photo_focus`), and the
   transfer's object choice (:mod:`gta_core.correspondence.objects`: the target object pointed at, or the best
   colour match) gives the target's focus, which this path follows. Without a focus, the target's object is the
   backbone's own RGB-D segmentation
   (:func:`~gta_core.features.geometry_segment.segment_depth`) when ``choose_object`` is off. With it on (the
   default) every object standing on the support plane is a candidate (:func:`target_candidates`: the objects of
   :func:`gta_core.parsing.parse_scene` and the backbone's own segmentation), and the one that looks most like the
   photo's object wins: the Bhattacharyya coefficient of their Lab colour histograms, plus the mean over sampled
   photo pixels of the best appearance similarity (dense SIFT and colour) on the candidate, minus the difference
   of the silhouettes' elongations; ties go to size.
2. **Image-plane frame** (:func:`silhouette_frame`) from the silhouette's pixels: the principal axis ``e1`` of
   the mask, pointing to the *thin* end (the end whose outer ``end_fraction`` of the length holds less area),
   refined to point from the centroid to that end's centroid; when both ends hold similar area the skewness
   decides, and failing that image right (+u). ``e2`` is ``e1`` turned 90 degrees in the image (both images are
   projections seen from the front, so no mirror is involved). Coordinates are normalised by the silhouette's
   robust extent along each axis (``u1, u2`` in [-1, 1]), so objects of different image sizes align.
3. **Descriptor** of each grid cell on the silhouette (holes included), concatenated, each block unit-norm
   before its weight:

   - ``planar``: random Fourier features of ``(u1, u2) / sigma_planar`` (a Gaussian kernel of the position
     difference), weight ``w_planar``;
   - ``appearance``: :func:`gta_core.features.appearance.describe_cells`, dense SIFT plus colour, on a crop of
     the silhouette resized to a fixed diagonal (``appearance_diag_px``), with a patch that is a fixed fraction
     of that diagonal in *both* frames (the target's depth is not used, so the photo's and the target's
     patches cover the same share of the object), weight ``w_appearance``.

   The grid stride grows with the silhouette so that its longer side spans at most ``max_cells`` cells (a
   4000-pixel photo costs the same as a 400-pixel one). Reference descriptors reach ``fill_px`` pixels off the
   silhouette, so a keypoint clicked on its edge still has one. Cells off the objects are zero and invalid.

Every setting is in :data:`PHOTO_CONFIG` and is recorded in the feature maps' config (``photo``), so caches key
on it; the target map also records ``paired_with`` (a hash of the photo).

Measured on the 24 development real pairs with the default backbone: the ``photo`` row of docs/results/realpairs
(``gta eval --pairs docs/realdata/dev_pairs.json --photo-references``); with each target object pointed at
(``--point-targets``) the photo rows reach 1.35 cm and 67% of keypoints within 3 cm, so most of the remaining
real error is the wrong target object, chosen by colour alone.

Where it fails:

- **target choice**: in a cluttered scene another object that looks alike (colour, texture, elongation) wins;
  the target must have depth, a support plane and the object standing on it;
- **viewpoint**: the image-plane frame assumes the photo and the target show the object from similar directions.
  For a compact silhouette (a mug, a bowl, a can) the target is seen instead from the direction that best
  explains the photo's silhouette (:mod:`gta_core.features.photo_views`, with its own failure modes); an
  elongated one (a tool) keeps the image-plane frame, and a tool turned far out of the image plane distorts it;
- **symmetric silhouettes**: when both ends hold similar area and the skewness is small, the sign of ``e1`` is a
  guess (image right) and a flip moves every keypoint to its mirror image; round silhouettes (a bowl from above,
  a can) take ``e1`` = image right, so keypoints defined in the object's own frame do not transfer;
- **segmentation**: GrabCut takes the table with the object when the object's own cut does not hold over two
  reaches (a mug on a board that fills the photo), or a clicked part alone (a can's lid, from one click), and a photo cropped
  into the object (no background at the border) has nothing to model the background on;
- **parts**: the transfer is by normalised silhouette position, helped by appearance: classes whose parts vary in
  proportion between instances transfer to the wrong part, and textureless objects get no help from SIFT.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from gta_core.errors import BackboneError, FrameError
from gta_core.features.appearance import DEFAULT_APPEARANCE, describe_cells
from gta_core.features.base import FeatureMap
from gta_core.features.geometry_segment import (
    color_candidates,
    fill_holes,
    points_map,
    segment_color,
    segment_depth,
    support_plane,
)
from gta_core.features.photo_segment import (
    clicks_held,
    component_under,
    first_stable,
    flood_under,
    grabcut_cuts,
    n_clicks,
    plain_border,
)
from gta_core.features.photo_views import best_view, elongation, upright_frame
from gta_core.scene import Camera, Frame

#: Every setting of the photo path (recorded in the feature maps' config under ``photo``).
PHOTO_CONFIG: dict[str, Any] = {
    "max_cells": 128,  # the silhouette's longer side spans at most this many grid cells
    "min_stride": 2,  # pixels per grid cell, at least
    "end_fraction": 0.2,  # thin end: area in this outer fraction of the length at each end ...
    "end_ratio": 0.75,  # ... e1 points to the end with less area when smaller/larger is below this
    "min_skew": 0.15,  # otherwise the skewness decides when larger than this, else image right
    "extent_quantile": 0.01,  # robust extent along each axis: this quantile and its complement
    "sigma_planar": 0.1,  # kernel width in normalised silhouette units
    "n_frequencies": 32,
    "seed": 0,
    "w_planar": 1.0,
    "w_appearance": 0.6,
    "patch_frac": 0.15,  # appearance patch: this fraction of the silhouette's diagonal
    "appearance_diag_px": 192,  # appearance runs on a crop resized to this silhouette diagonal (pixels) ...
    "appearance_stride": 3,  # ... on a grid of this many of its pixels
    "fill_px": 6,  # reference descriptors reach this many pixels off the silhouette
    # A click lies on a segmentation within this many pixels (about a click's noise), where segmentations compete
    # for the clicks; the descriptors' fill_px reach would count a plate's shaded half as holding the hole clicked
    # beside it on the lit half
    "on_region_px": 3,
    "grabcut_side": 256,  # photo segmentation: GrabCut on a copy this many pixels on its longer side ...
    "grabcut_border": 0.04,  # ... with this fraction of the shorter side along the border as background ...
    "grabcut_iterations": 4,
    "seed_radius": 0.02,  # with keypoints: object disks of this fraction of the shorter side at each ...
    # ... and probable object within each of these fractions of it around the keypoints' box: the first cut that
    # the next reach keeps (IoU at least stable_iou), else the most stable one. Development real pairs, photo rows
    # (automatic choice; target pointed): the most stable cut 4.2 cm, 38% within 3 cm; 1.7 cm, 60%. First kept,
    # at 0.7, 0.8, 0.9 or 0.95: 3.4 cm, 45%; 1.4 cm, 67%. Development seeds' photo rows: 61.1% -> 60.6%, 58.3% -> 59.7%
    "seed_reaches": (0.03, 0.06, 0.1, 0.15, 0.22, 0.3),
    "stable_iou": 0.9,
    "flood_delta": 12.0,  # Lab units: no cut holds a click: the pixels this close to a click's colour are object
    "snap_frac": 0.05,  # a keypoint this close (fraction of the shorter side) to a component is on it
    "plain_border": 6.0,  # Lab units: a border band this uniform is a plain background (colour model, no GrabCut)
    "choose_object": True,  # target: pick the object on the table whose colours match the photo's
    "max_candidates": 12,
    "choose_samples": 300,  # pixels per silhouette compared when choosing the target object ...
    "w_choose_appearance": 2.0,  # ... weight of their appearance similarity against the colour histogram's ...
    "w_choose_shape": 0.3,  # ... and of the difference of their elongations (log principal-axis ratio)
    "hist_bins": 8,
    # A compact photo silhouette (elongation, log principal-axis ratio, at most view_max_elongation) is matched to
    # the target seen from the direction that explains it best (gta_core.features.photo_views), in upright frames;
    # an elongated one keeps its principal axis, which fixes its turn in the image
    "view_search": True,
    "view_max_elongation": 0.75,
    "view_elevations": (0, 20, 40, 60, 80),  # degrees above the table
    "view_azimuths": 24,  # directions around the table's normal at each elevation (15 degrees apart)
    "view_raster_px": 96,
    "view_grid": 48,
}


@dataclass
class SilhouetteFrame:
    """An object's frame in its image plane.

    Attributes:
        centre: (2,) pixel [u, v] at the middle of the silhouette's extent.
        R: (2, 2) columns e1, e2 (unit image directions, [du, dv]).
        half: (2,) half extents along e1, e2 in pixels.
        sign_source: how the sign of e1 was chosen ("thin-end", "skew", "image-x").
    """

    centre: np.ndarray
    R: np.ndarray
    half: np.ndarray
    sign_source: str

    def normalise(self, uv: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) -> normalised silhouette coordinates (N, 2) [u1, u2]."""
        return ((np.asarray(uv, dtype=np.float64).reshape(-1, 2) - self.centre) @ self.R) / self.half


def silhouette_frame(mask: np.ndarray, cfg: dict[str, Any] = PHOTO_CONFIG) -> SilhouetteFrame:
    """The image-plane frame of a silhouette ((H, W) bool); see the module docstring.

    Raises:
        BackboneError: fewer than 3 pixels.
    """
    v, u = np.nonzero(mask)
    if len(u) < 3:
        raise BackboneError(f"photo: a silhouette needs at least 3 pixels for a frame, got {len(u)}")
    xy = np.column_stack([u, v]).astype(np.float64)
    mu = xy.mean(axis=0)
    evals, evecs = np.linalg.eigh(np.cov((xy - mu).T))
    d = evecs[:, 1]
    s = (xy - mu) @ d
    lo, hi = float(s.min()), float(s.max())
    f = float(cfg["end_fraction"]) * (hi - lo)
    a_hi, a_lo = int(np.sum(s > hi - f)), int(np.sum(s < lo + f))
    skew = float(np.mean(s**3) / max(np.std(s) ** 3, 1e-12))
    if evals[1] < 1.1 * max(evals[0], 1e-12):
        d, source = np.array([1.0, 0.0]), "image-x"
    elif min(a_hi, a_lo) < float(cfg["end_ratio"]) * max(a_hi, a_lo):
        source = "thin-end"
        if a_hi > a_lo:
            d, s = -d, -s
        end = xy[s > s.max() - f]
        w = end.mean(axis=0) - mu
        if np.linalg.norm(w) > 1e-6:
            d = w / np.linalg.norm(w)
    elif abs(skew) > float(cfg["min_skew"]):
        source = "skew"
        d = d if skew > 0 else -d
    else:
        source = "image-x"
        d = d if d[0] >= 0 else -d
    R = np.column_stack([d, [-d[1], d[0]]])
    loc = (xy - mu) @ R
    q = float(cfg["extent_quantile"])
    lo2, hi2 = np.quantile(loc, q, axis=0), np.quantile(loc, 1 - q, axis=0)
    centre = mu + R @ ((lo2 + hi2) / 2)
    half = np.maximum((hi2 - lo2) / 2, 1.0)
    return SilhouetteFrame(centre, R, half, source)


# --------------------------------------------------------------------------- segmentation


def segment_photo(
    photo: Frame,
    geometry_cfg: dict[str, Any],
    cfg: dict[str, Any] = PHOTO_CONFIG,
    keypoints: np.ndarray | None = None,
) -> np.ndarray:
    """(H, W) bool: the photo's object and its interior holes.

    GrabCut (:func:`cv2.grabCut`, on a copy whose longer side is ``grabcut_side`` pixels) splits the image into
    object and background; the ``grabcut_border`` band along the border is background. Without ``keypoints``
    ((K, 2) pixels [u, v]) everything inside the band starts as probable object and the best connected component
    (large and central) is kept. With them, disks of ``seed_radius`` (fraction of the shorter side) at the
    keypoints are object, their surroundings (the keypoints' box grown by a seed reach) probable object, the
    rest probable background, and the parts under the keypoints are kept: the object under the clicks. GrabCut
    runs at each of the ``seed_reaches``; of the cuts that hold the most clicks, the first that the next reach
    keeps wins (:func:`~gta_core.features.photo_segment.first_stable`), else the most stable one. When no cut
    holds a click (an object that fills the photo runs into the border band), the pixels of the clicks' colour
    are the object (:func:`~gta_core.features.photo_segment.flood_under`).
    When GrabCut finds nothing, the border-band colour model
    (:func:`~gta_core.features.geometry_segment.color_candidates`) decides instead. On a plain background that
    colour model decides first, unless the part it keeps leaves a keypoint out.
    """
    key = (_digest(photo), None if keypoints is None else np.asarray(keypoints, float).tobytes())
    key += (repr(sorted(cfg.items())), repr(sorted(geometry_cfg.items())))
    if key in _SEGMENTS:  # one photo is segmented once for all the targets it is matched to
        _SEGMENTS.move_to_end(key)
    else:
        _SEGMENTS[key] = _segment(photo, geometry_cfg, cfg, keypoints)
        while len(_SEGMENTS) > 32:
            _SEGMENTS.popitem(last=False)
    return _SEGMENTS[key].copy()


# segment_photo's memo, least recently used dropped first (as gta_core.parsing memoises its parses)
_SEGMENTS: OrderedDict[tuple[Any, ...], np.ndarray] = OrderedDict()


def _segment(
    photo: Frame, geometry_cfg: dict[str, Any], cfg: dict[str, Any], keypoints: np.ndarray | None
) -> np.ndarray:
    cand = color_candidates(photo, geometry_cfg)
    tried: list[np.ndarray] = []  # candidate silhouettes, best first: of those holding the most clicks, the first wins
    if plain_border(photo, geometry_cfg, float(cfg["plain_border"])):
        picked = component_under(cand, keypoints, cfg, geometry_cfg)
        # a part that leaves a click out is not the object under the clicks (a grey top taken for the
        # background's shadow, its coloured side kept): GrabCut, seeded at every click, decides instead
        if picked is not None and clicks_held(picked, keypoints, cfg) == n_clicks(keypoints):
            return picked
        tried += [] if picked is None else [picked]
    reaches = tuple(cfg["seed_reaches"]) if n_clicks(keypoints) else (0.0,)  # no clicks: no box to grow
    cuts = grabcut_cuts(photo, geometry_cfg, cfg, keypoints, cand, tried, reaches)
    most = max(n for _, n in cuts)
    if n_clicks(keypoints) and most == 0:  # every cut left the clicks out: their colour decides
        flood = flood_under(photo, keypoints, cfg)
        if flood is not None:
            return flood
        if not any(c.any() for c, _ in cuts):  # nothing under the clicks at any reach, nor by their colour
            raise BackboneError(
                f"{photo.name}: geometry backbone found no object (no pixel unlike the background under the "
                "clicks); the frame must show one object on the table"
            )
    return first_stable([c for c, n in cuts if n == most], cfg["stable_iou"])


def _colour_hist(color: np.ndarray, mask: np.ndarray, bins: int) -> np.ndarray:
    lab = cv2.cvtColor(color, cv2.COLOR_RGB2LAB)
    h = cv2.calcHist([lab], [0, 1, 2], mask.astype(np.uint8), [bins, bins, bins], [0, 256, 0, 256, 0, 256])
    h = h.ravel().astype(np.float64)
    return h / max(h.sum(), 1e-9)


def target_candidates(target: Frame, geometry_cfg: dict[str, Any], max_candidates: int) -> list[np.ndarray]:
    """Masks ((H, W) bool, holes filled) of the objects standing on the target's support plane, largest first.

    The objects of :func:`gta_core.parsing.parse_scene` (support plane by RANSAC, objects split where depth jumps);
    when it finds none, the connected parts of the height mask above the backbone's own support plane.
    """
    from gta_core.parsing import parse_scene

    try:  # no crease cuts here: a candidate is a whole object seen alone (a pan's body and handle are one)
        objs = [
            fill_holes(o.mask)
            for o in parse_scene(target, crease_concavity=0.0).objects
            if o.n_pixels >= int(geometry_cfg["min_pixels"])
        ]
    except FrameError:
        objs = []
    if objs:
        try:  # the backbone's own segmentation competes too (whole flat tools that the parser's seeds miss)
            seg = segment_depth(target, geometry_cfg)
            objs = [seg.mask | seg.holes, *objs[: max_candidates - 1]]
        except BackboneError:
            pass
        return objs[:max_candidates]
    cfg = geometry_cfg
    pts = points_map(target)
    n, d, _ = support_plane(target, pts, cfg)
    with np.errstate(invalid="ignore"):
        h = pts @ n + d
        cand = np.isfinite(h) & (h > cfg["min_height"]) & (h < cfg["max_height"])
    m = cand.astype(np.uint8)
    r = int(cfg["open_px"])
    if r > 0:
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
    k, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    order = sorted(range(1, k), key=lambda i: -int(stats[i, cv2.CC_STAT_AREA]))
    out = [fill_holes(labels == i) for i in order if stats[i, cv2.CC_STAT_AREA] >= int(cfg["min_pixels"])]
    return out[:max_candidates]


def choose_target_object(
    photo: Frame, photo_mask: np.ndarray, target: Frame, geometry_cfg: dict[str, Any], cfg: dict[str, Any]
) -> np.ndarray:
    """The target object's mask ((H, W) bool): its focus (the object the transfer chose or was pointed at), else
    the backbone's own segmentation, or the best-looking candidate (see the module docstring)."""
    if target.focus is not None:
        # What stands on the table in the focus: its margin of low, unclaimed pixels is mostly table, which
        # would widen the silhouette the photo is matched to.
        try:
            seg = segment_depth(target, geometry_cfg)
            return fill_holes(seg.mask | seg.holes)
        except BackboneError:
            return fill_holes(target.focus)
    if not cfg["choose_object"]:
        seg = segment_depth(target, geometry_cfg)
        return seg.mask | seg.holes
    cands = target_candidates(target, geometry_cfg, int(cfg["max_candidates"]))
    if not cands:
        seg = segment_depth(target, geometry_cfg)  # raises the backbone's own clear error
        return seg.mask | seg.holes
    bins = int(cfg["hist_bins"])
    ref_h = _colour_hist(photo.color, photo_mask, bins)
    ref_a = _appearance(photo, photo_mask, _sample_pixels(photo_mask, int(cfg["choose_samples"])), cfg)
    ref_shape = elongation(photo_mask)
    biggest = float(max(c.sum() for c in cands))
    best, best_score = cands[0], -np.inf
    for m in cands:
        colour = float(np.sum(np.sqrt(ref_h * _colour_hist(target.color, m, bins))))
        app = _appearance(target, m, _sample_pixels(m, int(cfg["choose_samples"])), cfg)
        look = float(np.mean(np.max(ref_a @ app.T, axis=1)))  # each photo patch's best match on the candidate
        shape = abs(ref_shape - elongation(m))
        score = colour + float(cfg["w_choose_appearance"]) * look - float(cfg["w_choose_shape"]) * shape
        score += 0.05 * float(np.sqrt(m.sum() / biggest))
        if score > best_score:
            best, best_score = m, score
    return best


def _sample_pixels(mask: np.ndarray, n: int) -> np.ndarray:
    """About ``n`` pixels (N, 2) [u, v] on a regular grid over ``mask``."""
    v, u = np.nonzero(mask)
    step = max(1, int(np.sqrt(len(u) / max(n, 1))))
    keep = (u % step == 0) & (v % step == 0)
    if not keep.any():
        keep[:] = True
    return np.column_stack([u[keep], v[keep]]).astype(np.float64)


# --------------------------------------------------------------------------- descriptors


def _fourier(x: np.ndarray, sigma: float, nf: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed + 17)
    W = rng.normal(size=(x.shape[1], nf)) / sigma
    ph = x @ W
    return np.concatenate([np.cos(ph), np.sin(ph)], axis=1) / np.sqrt(nf)


def describe_silhouette(
    frame: Frame,
    mask: np.ndarray,
    cfg: dict[str, Any],
    fill_px: int = 0,
    config: dict[str, Any] | None = None,
    sil_frame: Any = None,
) -> FeatureMap:
    """The feature map of ``frame`` over the silhouette ``mask`` ((H, W) bool); see the module docstring.

    ``sil_frame``: what normalises the cells' pixels (anything with ``normalise((N, 2) uv) -> (N, 2)``, an
    upright frame or a virtual view of :mod:`gta_core.features.photo_views`); default the silhouette's own
    image-plane frame (:func:`silhouette_frame`).
    """
    ys, xs = np.nonzero(mask)
    if len(ys) == 0:
        raise BackboneError(f"{frame.name}: photo path: empty silhouette")
    extent = max(int(ys.max() - ys.min()), int(xs.max() - xs.min())) + 1
    s = max(int(cfg["min_stride"]), int(np.ceil(extent / float(cfg["max_cells"]))))
    hg, wg = -(-frame.height // s), -(-frame.width // s)
    pad = np.zeros((hg * s, wg * s), dtype=np.float32)
    pad[: frame.height, : frame.width] = mask
    frac = pad.reshape(hg, s, wg, s).mean(axis=(1, 3))
    cells = frac >= 0.25
    if not cells.any():
        cells = frac > 0
    sf = silhouette_frame(mask, cfg) if sil_frame is None else sil_frame
    gy, gx = np.nonzero(cells)
    uv = np.column_stack([gx * s + (s - 1) / 2.0, gy * s + (s - 1) / 2.0])
    planar = _fourier(sf.normalise(uv), float(cfg["sigma_planar"]), int(cfg["n_frequencies"]), int(cfg["seed"]))
    app = _appearance(frame, mask, uv, cfg)
    desc = np.concatenate([float(cfg["w_planar"]) * planar, float(cfg["w_appearance"]) * app], axis=1)
    grid = np.zeros((hg, wg, desc.shape[1]), dtype=np.float32)
    grid[cells] = desc
    valid = cells
    if fill_px > 0 and not valid.all():
        from scipy.ndimage import distance_transform_edt

        dist, (iy, ix) = distance_transform_edt(~valid, return_indices=True)
        near = (~valid) & (dist <= fill_px / s)
        grid[near] = grid[iy[near], ix[near]]
        valid = valid | near
    return FeatureMap(
        np.ascontiguousarray(grid.transpose(2, 0, 1)),
        (frame.height, frame.width),
        (float(s), float(s)),
        ((s - 1) / 2, (s - 1) / 2),
        "geometry",
        dict(config or {}),
        valid,
    )


def _appearance(frame: Frame, mask: np.ndarray, uv: np.ndarray, cfg: dict[str, Any]) -> np.ndarray:
    """(N, D) unit appearance descriptors at pixels ``uv`` (N, 2), computed on a scale-normalised crop.

    The silhouette's bounding box (grown by a patch) is cut out and resized so that its diagonal is
    ``appearance_diag_px``; :func:`describe_cells` runs on that crop's grid (stride ``appearance_stride``) with a
    patch of ``patch_frac`` of the diagonal, so both frames of a pair see their object at one scale. Each pixel
    takes the descriptor of the nearest described cell of the crop.
    """
    from scipy.ndimage import distance_transform_edt

    ys, xs = np.nonzero(mask)
    diag = float(np.hypot(np.ptp(xs) + 1, np.ptp(ys) + 1))
    k = float(cfg["appearance_diag_px"]) / diag
    pad = int(np.ceil(0.5 * float(cfg["patch_frac"]) * diag)) + 2
    x0, y0 = max(0, int(xs.min()) - pad), max(0, int(ys.min()) - pad)
    x1, y1 = min(frame.width, int(xs.max()) + pad + 1), min(frame.height, int(ys.max()) + pad + 1)
    w, h = max(8, round((x1 - x0) * k)), max(8, round((y1 - y0) * k))
    interp = cv2.INTER_AREA if k < 1 else cv2.INTER_LINEAR
    color = cv2.resize(frame.color[y0:y1, x0:x1], (w, h), interpolation=interp)
    sub = cv2.resize(mask[y0:y1, x0:x1].astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
    crop = Frame(color, Camera.nominal(w, h), None, name=frame.name)
    sr = int(cfg["appearance_stride"])
    hg, wg = -(-h // sr), -(-w // sr)
    padm = np.zeros((hg * sr, wg * sr), dtype=bool)
    padm[:h, :w] = sub
    cells = padm.reshape(hg, sr, wg, sr).any(axis=(1, 3))
    if not cells.any():
        cells[hg // 2, wg // 2] = True
    patch = float(cfg["patch_frac"]) * float(cfg["appearance_diag_px"])
    app_cfg = {**DEFAULT_APPEARANCE, "stride": sr, "patch_frac": patch / max(np.hypot(w, h), 1.0)}
    app_cfg["min_patch_px"], app_cfg["max_patch_px"] = patch, patch
    desc = np.zeros((hg, wg, 128 + 2 * int(app_cfg["n_frequencies"])), dtype=np.float64)
    desc[cells] = describe_cells(crop, cells, app_cfg)
    desc /= np.maximum(np.linalg.norm(desc, axis=2, keepdims=True), 1e-9)
    _, (iy, ix) = distance_transform_edt(~cells, return_indices=True)
    cu = np.clip(np.round(((uv[:, 0] - x0 + 0.5) * k - 0.5 - (sr - 1) / 2) / sr).astype(int), 0, wg - 1)
    cv = np.clip(np.round(((uv[:, 1] - y0 + 0.5) * k - 0.5 - (sr - 1) / 2) / sr).astype(int), 0, hg - 1)
    return desc[iy[cv, cu], ix[cv, cu]]


def _digest(frame: Frame) -> str:
    return hashlib.sha1(np.ascontiguousarray(frame.color).tobytes()).hexdigest()[:16]


def photo_features(photo: Frame, geometry_cfg: dict[str, Any]) -> FeatureMap:
    """The feature map of a photo on its own (its silhouette's image-plane frame)."""
    cfg = dict(PHOTO_CONFIG)
    mask = photo.focus if photo.focus is not None else segment_photo(photo, geometry_cfg, cfg)
    conf = {**geometry_cfg, "photo": cfg}
    return describe_silhouette(photo, mask, cfg, int(cfg["fill_px"]), conf, upright_frame(mask, cfg))


def photo_pair(
    photo: Frame, target: Frame, geometry_cfg: dict[str, Any], keypoints: np.ndarray | None = None
) -> tuple[FeatureMap, FeatureMap]:
    """Feature maps of a photo reference and an RGB-D target, both in their image planes.

    ``keypoints`` ((K, 2) reference pixels), when given, pick the photo's object (:func:`segment_photo`).

    Raises:
        BackboneError: no object in the photo or on the target's table, or a target without depth.
    """
    if target.depth is None:
        raise BackboneError(f"{target.name}: the geometry backbone matches a photo only to an RGB-D target")
    cfg = dict(PHOTO_CONFIG)
    conf = {**geometry_cfg, "photo": cfg}
    mask = photo.focus if photo.focus is not None else segment_photo(photo, geometry_cfg, cfg, keypoints)
    upright = upright_frame(mask, cfg)
    ref = describe_silhouette(photo, mask, cfg, int(cfg["fill_px"]), conf, upright)
    tmask = choose_target_object(photo, mask, target, geometry_cfg, cfg)
    view = None if upright is None else best_view(mask, target, tmask, cfg)
    tgt = describe_silhouette(target, tmask, cfg, 0, {**conf, "paired_with": _digest(photo)}, view)
    return ref, tgt


def photo_focus(
    photo: Frame, keypoints: Mapping[str, Any], geometry_cfg: dict[str, Any], region: np.ndarray | None = None
) -> Frame:
    """A copy of an RGB-only reference ``photo`` focused (:attr:`Frame.focus`) on its object under
    ``keypoints`` (:func:`segment_photo`, with the geometry backbone's configuration ``geometry_cfg``).

    A photo is always focused; the transfer then chooses the target object that best matches it, for every
    backbone. A *posed* RGB-only reference keeps the colour segmentation of the geometry backbone
    (:func:`~gta_core.features.geometry_segment.segment_color`, no focus) while every click lies on its region
    (within ``on_region_px``); when it leaves one out (a grey pan on a pale table segments as its handle, a grey
    plate as its hole or as its shaded front), the object under the clicks is the focus, which
    :func:`segment_color` then takes as the object. ``region``: that colour segmentation's (H, W) region where the
    caller has it already (the geometry backbone's analysis).
    """
    uv = np.array([np.asarray(v, float).reshape(2) for v in keypoints.values()]) if keypoints else None
    if photo.is_photo:
        return dataclasses.replace(photo, focus=segment_photo(photo, geometry_cfg, PHOTO_CONFIG, uv))
    if uv is None:
        return photo
    try:
        if region is None:
            region = segment_color(photo, geometry_cfg).region
        if clicks_held(region, uv, PHOTO_CONFIG) == n_clicks(uv):
            return photo
    except BackboneError:
        pass  # no object by colour: the clicks decide
    try:
        return dataclasses.replace(photo, focus=segment_photo(photo, geometry_cfg, PHOTO_CONFIG, uv))
    except BackboneError:
        return photo  # no object under the clicks either: the backbone sees the frame whole, as before


def photo_dispatch(
    method: Callable[..., tuple[FeatureMap, FeatureMap]],
) -> Callable[..., tuple[FeatureMap, FeatureMap]]:
    """Decorate a geometry backbone's ``extract_pair``: a photo reference takes :func:`photo_pair` instead, and
    a posed RGB-only reference is focused on its object under the clicks where colour misses one
    (:func:`photo_focus`).

    The decorated method also takes ``keypoints`` (the reference's ``{name: (2,) [u, v]}``, used for photos to
    segment the object under them); its attribute ``accepts_keypoints`` tells
    :func:`gta_core.correspondence.transfer` so.
    """

    @functools.wraps(method)
    def extract_pair(
        self: Any, reference: Frame, target: Frame, keypoints: Mapping[str, Any] | None = None
    ) -> tuple[FeatureMap, FeatureMap]:
        if reference.is_photo:
            uv = None if not keypoints else np.array([np.asarray(v, float).reshape(2) for v in keypoints.values()])
            return photo_pair(reference, target, self.config, uv)
        if reference.depth is None and reference.focus is None and keypoints:
            region = None
            try:  # the colour segmentation from the backbone's memoised analysis, which the extraction reuses
                geo = self.analyze(reference)
                y0, y1, x0, x1 = geo.box
                region = np.zeros((reference.height, reference.width), dtype=bool)
                region[y0:y1, x0:x1] = geo.segment.region
            except BackboneError:
                pass
            reference = photo_focus(reference, keypoints, self.config, region)  # unchanged while it holds the clicks
        return method(self, reference, target)

    extract_pair.accepts_keypoints = True  # type: ignore[attr-defined]
    return extract_pair


__all__ = [
    "PHOTO_CONFIG",
    "photo_dispatch",
    "SilhouetteFrame",
    "choose_target_object",
    "describe_silhouette",
    "photo_features",
    "photo_pair",
    "segment_photo",
    "silhouette_frame",
    "target_candidates",
]
