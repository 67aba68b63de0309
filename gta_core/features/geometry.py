"""``geometry``: a weights-free descriptor from object-centric canonical coordinates.

The offline default backbone. It needs no model weights and runs on any CPU. A descriptor says *where on
the object* a pixel lies, in coordinates that line up between different instances of one class in
different poses:

1. **Segment** the object (:mod:`gta_core.features.geometry_segment`): height above the table plane for
   RGB-D frames; colour against the table for RGB-only frames, whose pixels are lifted to their *shadow
   points* (the pixel's ray meets the table plane z = 0).
2. **Canonical frame** (:func:`canonical_frame`) from the object's *footprint* on the table: the object's
   points are dropped onto the plane, rasterised into ``footprint_cell`` cells and closed (``close_m``), so
   the statistics do not depend on the camera's pixel density and a whisk's wires become one blob. The up
   axis is the table normal; ``e1`` is the footprint's major principal axis, pointing to the *thin* end (the
   end whose outer ``end_fraction`` of the length holds less area: a spatula's, pan's or mug's handle, a
   screwdriver's shaft) and then refined to point from the footprint centroid to that end's centroid; when
   both ends hold similar area the skewness decides, and failing that world +x. ``e2 = up x e1``. A nearly
   isotropic footprint (eigenvalue ratio below ``isotropy_ratio``: bowls, square plates) takes ``e1`` =
   world x. In depth frames the interior-hole pixels (what is seen *through* a whisk's cage: the table
   behind it, up to 10 cm past the tip when the camera looks along the whisk) enter the footprint where their
   rays reach the height of the nearest object pixel (``frame_without_holes``), not at their measured depth.
   Coordinates are normalised by the footprint's extent (``u1`` in [-1, 1]) and the height by the object's height
   (``uh`` in [0, 1]), so instances of different size align; ``u2`` is normalised by at least ``minor_floor`` =
   0.75 times the e1 extent, since a slender object's width is a small part of its length and differs between
   instances (a screw's hex head against a flat one): normalised by the width, a click 1 mm off the axis would
   lie several kernel widths away.
3. **Descriptor**: each feature group is embedded so that a dot product is a kernel of the coordinate
   difference, then scaled by its weight; the groups are concatenated:

   - ``planar`` (all frames): random Fourier features of ``(u1, u2) / sigma_planar`` -- the dot product of two
     descriptors approximates ``exp(-|du|^2 / (2 sigma^2))``;
   - ``spatial`` (depth frames): the same for ``(u1, u2, uh) / sigma_spatial``;
   - ``coarse`` (``w_coarse`` = 0.6): both again with kernels ``coarse_scale`` = 3 times wider
     (:func:`~gta_core.features.kernels.position_blocks`). A random-feature kernel is under the features' noise
     beyond about 2.5 widths, where which place wins is chance; the coarse copy still ranks those places by
     distance (a mug's rim clicked on the inner edge of its lip matched the inner wall 6 cm below the target's
     lip, rather than the lip a few widths further out);
   - ``normal`` (depth frames): the unit surface normal in the canonical frame;
   - ``hole`` (all frames): for pixels in an interior hole of the silhouette (a plate's hole, a mug
     handle's gap), the position relative to that hole's centre in hole radii; zero elsewhere;
   - ``opening`` (all frames): for an object with one round opening in a flat top (a plate's hole, found by
     :func:`~gta_core.features.geometry_segment.find_opening`), every pixel's distance from the opening's
     centre, in opening radii, measured where the pixel's ray crosses the top's plane (the support plane for
     RGB-only frames); weight ``w_opening`` = 2 makes the centre of the opening the best match of a keypoint
     there whatever the opening's place on the object. A zero block for objects without one;
   - ``part`` (pairs of depth frames that both show a round body's protrusion, a mug's or pan's handle): for
     points on the protrusion, a kernel of their height below its top
     (:func:`~gta_core.features.canonical.protrusion_coords`), weight ``w_part`` = 3; zero off it. A mug's handle
     keypoint lies at the handle's top whatever its style, while the top of a square handle reaches 1.5 body
     radii out and an ear handle's stays within 1.1, so position alone matched a point lower down the loop.
     Both frames or neither: a group on one side alone would scale every cosine and so the soft-argmax's spread;
   - ``protrusion`` (a posed RGB-only mug's pair, :mod:`gta_core.features.round_body`): 1 on the reference's
     handle (its pixels off the body fitted to its picture) and the target's protrusion membership in depth,
     weight ``w_protrusion`` = 0.5; zero elsewhere. Its shadows alone put the handle's top and the rim beside
     it in one place;
   - ``color`` (all frames): normalised Lab chroma (off by default: instances differ in colour).

   Each group has unit norm before weighting, so every object cell of a depth frame has the same norm (but for
   the ``part`` and ``protrusion`` groups, on a protrusion only), and
   a group absent from a frame (an RGB-only frame has no ``spatial`` or ``normal``) is a zero block: the
   cosine against it is the remaining groups' similarity times a constant, so the argmax is unchanged.
   Cells off the object are zero vectors with ``valid = False``: they never win a match.

RGB-only frames (no depth) make a documented *support-plane prior*: the table is the world plane z = 0,
the object's pixels are lifted to where their rays meet it, and only the planar coordinates of these shadow
points are used. A point at height h seen at a horizontal distance r from the camera, at camera height H, is
shifted by h r / (H - h) away from the camera: small for flat tools lying on the table, centimetres for the
rim of a mug seen from the side. :meth:`GeometryBackbone.extract_pair` removes most of that bias when the
reference is RGB-only and the target has depth: it computes the target's planar coordinates from the
shadows cast from a *virtual camera* placed relative to the target object as the reference camera was
relative to the reference object (at the distance of a scaled copy of the reference scene), so both frames are
described the same way (:mod:`gta_core.features.virtual_view`). A mug's reference then takes its handle's azimuth,
from a body of revolution fitted to its picture, as its axis (:mod:`gta_core.features.round_body`).

Where it fails: keypoints in the air or hidden from the reference camera (the mug's opening ``center``, its inner
``bottom`` seen from the side), keypoints on rotationally symmetric objects that are defined in the object's own frame
(a bowl's ``rim`` point, a square plate's ``corner``), objects whose footprint is symmetric both ways (the sign of
``e1`` is a guess, a flip moves every keypoint to its mirror image), mirror-symmetric parts with keypoints on one side
only, classes whose keypoint positions vary in proportion between instances (the transfer is by normalised position, not
by part), and RGB-only frames whose table is not one colour. Photos (no camera): :mod:`gta_core.features.photo`.
"""

from __future__ import annotations

import hashlib
import weakref
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

import numpy as np

from gta_core.errors import BackboneError
from gta_core.features.base import BaseBackbone, FeatureMap
from gta_core.features.canonical import canonical_frame, protrusion_features, protrusion_top
from gta_core.features.geometry_segment import (
    Cells,
    ObjectGeometry,
    Segment,
    crop,
    fill_cells,
    pack_cells,
    relift_holes,
    segment_color,
    segment_depth,
)
from gta_core.features.kernels import fourier_features, position_blocks
from gta_core.features.photo import photo_dispatch, photo_features
from gta_core.features.round_body import ROUND_BODY_CONFIG
from gta_core.scene import Frame

#: Every setting that changes the output (it all goes into FeatureMap.config, so caches key on it).
DEFAULT_CONFIG: dict[str, Any] = {
    # grid
    "stride": 2,  # pixels per grid cell
    # segmentation
    "plane": "auto",  # "auto" | "world" (z = 0) | "ransac"
    "plane_tolerance": 0.01,  # m: points this close to the world plane count as table
    "plane_inlier_min": 0.15,  # fraction of valid points on z = 0 for "auto" to fall back on the world plane
    "plane_max_tilt_deg": 2.0,  # "auto": a fitted plane this close to z = 0 (angle and offset) is taken as z = 0
    "plane_max_shift": 0.003,  # m
    "min_height": 0.003,  # m above the table for a depth pixel to be object
    "max_height": 0.40,  # m
    "min_pixels": 150,  # smallest object region (pixels)
    "focus_px": 6,  # frames with a focus object: candidates this close to it (its low, thin parts) ...
    "focus_depth_gap_m": 0.05,  # ... unless this far in depth from its nearest pixel
    "open_px": 1,  # morphological opening radius (pixels)
    "halo_iterations": 1,  # frames with a focus object: GrabCut rounds that cut its depth halo (0 = off) ...
    "halo_sure_fraction": 0.5,  # ... its pixels this high (fraction of its height) ...
    "halo_sure_m": 0.04,  # ... or this high (m) ...
    "halo_erode_px": 8,  # ... and this far inside its outline are sure object
    "halo_pad_px": 15,  # ... in its box grown by this many pixels, ...
    "halo_max_pixels": 40000,  # ... scaled down to at most this many pixels (GrabCut's cost grows with them)
    "border_px": 12,  # RGB-only: width of the border band that models the table colour
    "shadow_ratio": 0.45,  # RGB-only: darker than this fraction of the table's lightness is object, not shadow
    "color_noise": 2.0,  # RGB-only: Lab units added to the table colour spread
    "color_threshold": 6.0,  # RGB-only: Mahalanobis distance beyond which a pixel is object
    "outline_fill": 0.3,  # RGB-only: a mask under this fraction of its convex hull is an outline; the hull is object
    "thin_window_px": 15,  # RGB-only: median window of the local background for thin parts (0 = off)
    "thin_contrast": 6.0,  # ... a thin part differs from it by this many border spreads ...
    "thin_min_delta": 10.0,  # ... and at least this many Lab lightness units
    # canonical frame
    "footprint_cell": 0.0025,  # m: raster cell of the footprint
    "isotropy_ratio": 1.1,  # major/minor eigenvalue ratio below which e1 = world x
    "close_m": 0.005,  # m: closing radius of the footprint raster (bridges a whisk's wires)
    "end_fraction": 0.2,  # sign of e1: footprint area in this outer fraction of the length at each end ...
    "end_ratio": 0.75,  # ... e1 points to the end with less area when the smaller/larger ratio is below this
    "end_height_ratio": 0.75,  # ... else e1 points to the end standing lower, when its height is below this ratio
    "min_skew": 0.15,  # otherwise the footprint skewness decides when larger than this, else world x
    "skew_veto": 0.3,  # a thin end that the skewness contradicts by more than this gives way to it
    "round_tolerance": 0.08,  # a round body (see canonical.round_body_protrusion): outline within this many radii
    "round_min_fit": 0.6,  # ... of at least this fraction of the outline
    "protrusion_margin": 0.1,  # ... and a protrusion beyond the circle by this many radii
    "protrusion_min_area": 2e-4,  # m^2 (2 cm^2): e1 points to it; 0 turns the rule off
    "round_body_frame": True,  # ... and coordinates are in body radii from the body's centre
    "min_height_scale": 0.02,  # m: heights are divided by max(object height, this)
    "extent_quantile": 0.005,  # robust footprint extent: this quantile and its complement
    # The e2 extent that normalises u2 is at least this times the e1 extent (canonical.py). Development seeds 0 and 3
    # (main pairs, of 432 each) and the development real pairs (within 3 cm, of 42): 0 (off) 402, 372, 30;
    # 0.35: 395, 378; 0.5: 399, 379, 30; 0.75: 402, 380, 30; 1: 404, 380, 29.
    "minor_floor": 0.75,
    "frame_without_holes": True,  # depth frames: the canonical frame ignores interior-hole pixels (see-through)
    # descriptor
    # Random Fourier frequencies per group (2 dims each). The features' cross-talk between distant positions
    # falls as 1/sqrt(n): at 16 it reached 0.3 of a perfect match, and outscored the right place when that place
    # was off by a few sigma across a thin footprint (seed 0: 378 of 432 pairs at 16, 387 at 32, 391 at 64;
    # 64 takes about 1.4x the evaluation time of 32, past the protocol's 15-minute budget).
    "n_frequencies": 32,
    "seed": 0,
    "sigma_planar": 0.08,  # kernel width in normalised footprint units
    "sigma_spatial": [0.08, 0.12, 0.15],  # (u1, u2, uh)
    "w_planar": 1.0,
    "w_spatial": 1.0,
    "w_normal": 0.3,
    # Coarse copies of the planar and spatial kernels, coarse_scale times wider, weighted w_coarse (kernels.py):
    # they rank places by distance where the fine kernels have fallen under the features' noise. Development
    # seeds 0 and 3 (main pairs, of 432) and real pairs (within 3 cm, of 42): 0 (off) 402, 380, 30;
    # 0.3: mug pairs alone 28, 25 of 54 (from 28, 24); 0.6: 403, 384, 30; 0.8: real 29; 1: 405, 387, 29.
    "w_coarse": 0.6,
    "coarse_scale": 3.0,
    "w_color": 0.0,
    "w_hole": 1.0,  # interior holes: position relative to the hole's centre, in hole radii
    "sigma_hole": 0.35,
    "hole_min_pixels": 20,
    "w_opening": 2.0,  # an opening in a flat top (a plate's hole): radial distance from its centre, in its radii
    "sigma_opening": 0.35,
    # An opening holds at least this many pixels ... (seed 3's plate target_v2_c1 shows its hole in 37: 40 missed
    # it. Development seeds 0 and 3, main pairs of 432: 40: 403, 384; 30: 404, 388; real pairs 30 of 42 kept.)
    "opening_min_pixels": 30,
    "opening_max_fraction": 0.1,  # an opening holds at most this fraction of the object's filled outline ...
    "opening_roundness": 0.35,  # ... covers at least this fraction of its enclosing circle ...
    "opening_margin": 2.5,  # ... and its centre lies this many of its radii inside the outline
    "opening_top_tol": 0.003,  # m: depth frames: the flat top is within max(this, 0.15 top height) of the top
    "opening_dark": 0.7,  # RGB-only: an opening's pixels are darker than this fraction of the object's lightness
    # A round body's protrusion (canonical.protrusion_coords): in a pair of depth frames that both have one, its
    # points are described by their height below its top (zero off it). Development seeds 0 and 3, mug pairs of
    # 54: 0 (off) 29, 28; 1: 29 (seed 0); 2, 3 and 4: 32, 30; no other class moved.
    "w_part": 3.0,
    "sigma_part": 0.08,  # kernel width in object heights
    "part_ramp": 0.1,  # body radii beyond the body's radius over which a point joins the protrusion
    "part_min_points": 40,  # pixels on the protrusion for it to count
    "part_top_quantile": 0.98,
    "ref_fill_px": 6,  # extract_pair: reference descriptors reach this many pixels off the object
    "match_on_object": True,  # extract_pair: a depth target's matches on its object's own pixels (pixel_mask)
    "virtual_view": True,  # extract_pair: virtual-camera shadows for RGB-only references
    # ... its distance refined this many times (extract_pair). Development seeds 0 and 3, main pairs of 432: 0: 404,
    # 388; 3 (within 1% of convergence on the frames checked): 405, 389 (mug +1 each).
    "virtual_scale_iterations": 3,
    # A tall round body's target points this far (m) behind another as the virtual camera sees them (a z-buffer
    # in bins virtual_hidden_bin_m wide at the object) take no match (virtual_view). Development seeds 0 and 3,
    # mug pairs of 54 (with the part group): off 32, 30; 0.01 m in bins of 5, 7.5 and 10 mm: 32, 33 each. Bins
    # of 5 mm let a virtual ray past a handle's 1 cm tube between its points (seed 3 reference_3 ->
    # target_v2_c0 from exact clicks: 6.3 cm off, against 0.9 cm with 7.5 mm).
    "virtual_hidden_m": 0.01,
    "virtual_hidden_bin_m": 0.0075,
    **ROUND_BODY_CONFIG,  # a posed RGB-only mug's handle axis (round_body.py)
}


def _normals_map(points: np.ndarray, camera_pos: np.ndarray) -> np.ndarray:
    """(H, W, 3) unit normals from a world points map by central differences (NaN where undefined)."""
    P = points
    du = np.full_like(P, np.nan)
    dv = np.full_like(P, np.nan)
    du[:, 1:-1] = P[:, 2:] - P[:, :-2]
    dv[1:-1] = P[2:] - P[:-2]
    nrm = np.cross(du, dv)
    ln = np.linalg.norm(nrm, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        nrm = nrm / ln
        flip = np.einsum("hwc,hwc->hw", nrm, camera_pos - P) < 0
    nrm[flip] *= -1
    return nrm


#: A frame's map covers its valid cells' bounding box grown by this many (zero) cells, not the whole frame.
CROP_MARGIN_CELLS = 1


def cell_map(
    frame: Frame, desc: np.ndarray, cells: Cells, backbone: str, config: dict[str, Any], extra: int = 0
) -> FeatureMap:
    """The feature map of a frame's cells (``config["stride"]`` px square): ``desc`` (N, C) are the descriptors
    of ``cells.valid``'s N cells in row-major order, ``extra`` zero channels follow them.

    The grid covers the valid cells' bounding box and a :data:`CROP_MARGIN_CELLS` zero margin, its ``offset``
    placing it in the frame. Every pixel outside it reads the zero margin (:meth:`FeatureMap.sample` and the
    heatmaps clamp to the grid), as it read the zero cells of a whole-frame grid, so the descriptors and the
    heatmaps are the same. A whole-frame grid of the geometry-sift backbone's 675 channels at stride 2 is 207 MB
    for a 640x480 frame, whatever the object's size; uoc_0's largest object's box is 94 x 95 cells, 24 MB.
    """
    s = int(config["stride"])
    valid = cells.valid
    hg, wg = valid.shape
    if valid.any():
        ys, xs = np.nonzero(valid.any(axis=1))[0], np.nonzero(valid.any(axis=0))[0]
        m = CROP_MARGIN_CELLS
        y0, y1 = max(int(ys[0]) - m, 0), min(int(ys[-1]) + 1 + m, hg)
        x0, x1 = max(int(xs[0]) - m, 0), min(int(xs[-1]) + 1 + m, wg)
    else:
        y0, y1, x0, x1 = 0, hg, 0, wg
    valid = valid[y0:y1, x0:x1]
    grid = pack_cells(desc, valid, extra)
    step, off = (float(s), float(s)), ((s - 1) / 2 + x0 * s, (s - 1) / 2 + y0 * s)
    size = (frame.height, frame.width)
    return FeatureMap(grid, size, step, off, backbone, dict(config), valid, cells.pixel_mask)


def _block_mean(x: np.ndarray, s: int) -> np.ndarray:
    """(H, W, C) with NaN -> (ceil(H/s), ceil(W/s), C): per-channel nan-mean over s x s blocks."""
    if s == 1:
        return x
    h, w, c = x.shape
    hg, wg = -(-h // s), -(-w // s)
    pad = np.full((hg * s, wg * s, c), np.nan)
    pad[:h, :w] = x
    blocks = pad.reshape(hg, s, wg, s, c)
    ok = np.isfinite(blocks)
    cnt = ok.sum(axis=(1, 3))
    tot = np.where(ok, blocks, 0.0).sum(axis=(1, 3))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(cnt > 0, tot / np.maximum(cnt, 1), np.nan)


def _hole_coords(seg: Segment, local: np.ndarray, min_pixels: int) -> np.ndarray:
    """(H, W, 2) position of hole pixels relative to their hole's centre, in hole radii (NaN elsewhere)."""
    import cv2

    out = np.full(local.shape[:2] + (2,), np.nan)
    if not seg.holes.any():
        return out
    n, lab = cv2.connectedComponents(seg.holes.astype(np.uint8), connectivity=8)
    for i in range(1, n):
        sel = lab == i
        if sel.sum() < min_pixels:
            continue
        p = local[sel][:, :2]
        ok = np.isfinite(p).all(axis=1)
        if ok.sum() < 3:
            continue
        c = p[ok].mean(axis=0)
        r = float(np.sqrt(2 * np.mean(np.sum((p[ok] - c) ** 2, axis=1))))
        if r <= 1e-4:
            continue
        out[sel] = (p - c) / r
    return out


def _opening_radial(frame: Frame, seg: Segment, box: tuple[int, int, int, int], min_pixels: int) -> np.ndarray:
    """(h, w) distance of each region pixel from the centre of the segment's opening, in opening radii.

    Every pixel's ray is cut with the plane of the surface around the opening (``seg.opening_height`` above
    the support plane; the support plane itself for RGB-only frames, whose points are shadows). The opening's
    pixels then cover its outline on that plane, so their mean is its centre and their RMS distance from the
    centre is ``radius / sqrt(2)``, whatever the camera's viewpoint and whether the pixels have depth. NaN
    everywhere when there is no opening.
    """
    out = np.full(seg.region.shape, np.nan)
    if seg.opening is None or int(seg.opening.sum()) < min_pixels:
        return out
    y0, _, x0, _ = box
    cam = frame.camera
    n, d0 = seg.normal, seg.offset - float(seg.opening_height)
    sel = seg.opening | seg.region
    v, u = np.nonzero(sel)
    o, dirs = cam.ray(np.stack([u + x0, v + y0], axis=1).astype(np.float64))
    o = np.asarray(o, dtype=np.float64).reshape(3)
    denom = dirs @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -(o @ n + d0) / denom
    ok = np.isfinite(t) & (t > 0)
    q = np.full((len(v), 3), np.nan)
    q[ok] = o + t[ok, None] * dirs[ok]
    inside = seg.opening[v, u] & ok
    if inside.sum() < min_pixels:
        return out
    c = q[inside].mean(axis=0)
    r = float(np.sqrt(2 * np.mean(np.sum((q[inside] - c) ** 2, axis=1))))
    if not r > 1e-4:
        return out
    reg = seg.region[v, u] & ok
    out[v[reg], u[reg]] = np.linalg.norm(q[reg] - c, axis=1) / r
    return out


class FrameMemo:
    """Results per frame object, for :meth:`GeometryBackbone.memoize_frames`.

    Keyed by ``id(frame)`` (frames are not hashable), and an entry serves only the frame object it was made for,
    while it lives: a weak reference to the frame checks it, so a frame that CPython builds where a dropped one
    lived (and that inherits its id) never gets that frame's results. ``owner``: an object the result was made
    from (a frame's analysis, for its descriptor), checked the same way.
    """

    def __init__(self) -> None:
        self._entries: dict[tuple[Any, ...], tuple[weakref.ref[Frame], Any, Any]] = {}

    def get(self, frame: Frame, key: tuple[Any, ...], make: Callable[[], Any], owner: Any = None) -> Any:
        """The result for ``frame`` and ``key``, made by ``make()`` when it has none."""
        k = (id(frame), *key)
        hit = self._entries.get(k)
        if hit is None or hit[0]() is not frame or hit[1] is not owner:
            hit = (weakref.ref(frame), owner, make())
            self._entries[k] = hit
        return hit[2]

    def clear(self) -> None:
        self._entries.clear()


class GeometryBackbone(BaseBackbone):
    """Weights-free canonical-coordinate descriptor; see the module docstring for the method and its limits.

    Args:
        **config: overrides of :data:`DEFAULT_CONFIG` (unknown keys raise :class:`BackboneError`).
    """

    name = "geometry"
    #: A subclass's own option names, which it takes out of ``config`` before this check (listed in its error).
    extra_options: tuple[str, ...] = ()

    def __init__(self, **config: Any) -> None:
        config.pop("device", None)  # the registry may pass generic options; geometry runs on the CPU
        config.pop("dtype", None)
        unknown = sorted(set(config) - set(DEFAULT_CONFIG))
        if unknown:
            raise BackboneError(
                f"{self.name} backbone: unknown option(s) {', '.join(unknown)}; valid options are "
                f"{', '.join([*DEFAULT_CONFIG, *self.extra_options])}"
            )
        cfg = {**DEFAULT_CONFIG, **config}
        if not (isinstance(cfg["stride"], int) and 1 <= cfg["stride"] <= 16):
            raise BackboneError(f"geometry backbone: 'stride' must be an integer in 1..16, got {cfg['stride']!r}")
        if cfg["plane"] not in ("auto", "world", "ransac"):
            raise BackboneError(f"geometry backbone: 'plane' must be auto, world or ransac, got {cfg['plane']!r}")
        for k in ("w_planar", "w_spatial", "w_normal", "w_color", "w_coarse"):
            if not float(cfg[k]) >= 0:
                raise BackboneError(f"geometry backbone: '{k}' must be a non-negative weight, got {cfg[k]!r}")
        if not float(cfg["coarse_scale"]) > 0:
            raise BackboneError(f"geometry backbone: 'coarse_scale' must be > 0, got {cfg['coarse_scale']!r}")
        if float(cfg["sigma_planar"]) <= 0 or len(cfg["sigma_spatial"]) != 3 or min(cfg["sigma_spatial"]) <= 0:
            raise BackboneError("geometry backbone: 'sigma_planar' must be > 0 and 'sigma_spatial' three values > 0")
        cfg["sigma_spatial"] = [float(s) for s in cfg["sigma_spatial"]]
        super().__init__(**cfg)
        self._cache: OrderedDict[str, ObjectGeometry] = OrderedDict()
        self._frame_memo: tuple[FrameMemo, FrameMemo] | None = None  # analyses, descriptors

    def memoize_frames(self) -> None:
        """Public per-frame cache hook: keep each frame's analysis and pair-independent descriptor.

        For runs that pair few frames many times (the evaluation): :meth:`analyze` runs once per frame object
        and :meth:`describe` once per frame and fill, so :meth:`extract_pair` repeats only the pair's own work.
        Keyed by frame identity: an entry serves only the frame object it was made for, while it is alive (a
        weak reference checks it), so a frame that is dropped and another built in its memory never share one;
        :meth:`forget_frames` frees what the memo holds.
        """
        if self._frame_memo is None:
            self._frame_memo = (FrameMemo(), FrameMemo())

    def forget_frames(self) -> None:
        """Forget what :meth:`memoize_frames` kept (the memo stays on)."""
        for m in self._frame_memo or ():
            m.clear()

    def _memo(self, frame: Frame, key: tuple[Any, ...], make: Callable[[], Any]) -> Any:
        """``make()``, kept per frame object under ``key`` while :meth:`memoize_frames` is on."""
        return make() if self._frame_memo is None else self._frame_memo[0].get(frame, key, make)

    def analyze(self, frame: Frame) -> ObjectGeometry:
        """Segment the frame's object and compute its canonical frame and coordinates (memoised, 8 frames)."""
        return self._memo(frame, (), lambda: self._analyze_cached(frame))

    def _analyze_cached(self, frame: Frame) -> ObjectGeometry:
        key = _frame_digest(frame)
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        geo = self._analyze(frame)
        self._cache[key] = geo
        while len(self._cache) > 8:
            self._cache.popitem(last=False)
        return geo

    # ------------------------------------------------------------------ analysis

    def _analyze(self, frame: Frame) -> ObjectGeometry:
        cfg = self.config
        seg = segment_depth(frame, cfg) if frame.has_depth else segment_color(frame, cfg)
        st = int(cfg["stride"])
        margin = int(cfg["ref_fill_px"]) + 2 * st
        ys, xs = np.nonzero(seg.region)
        y0 = max(0, (int(ys.min()) - margin) // st * st)
        x0 = max(0, (int(xs.min()) - margin) // st * st)
        y1 = min(frame.height, int(ys.max()) + margin + 1)
        x1 = min(frame.width, int(xs.max()) + margin + 1)
        box = (y0, y1, x0, x1)
        seg = crop(seg, box)
        region = seg.region
        pts = seg.points[region]
        # Depth frames: the frame comes from the object's own points. Interior-hole pixels of a depth frame
        # hold what is seen *through* the object (the table behind a whisk's cage), which can lie far beyond
        # the object's outline when the camera looks across it.
        if seg.has_depth and cfg["frame_without_holes"] and seg.holes.any():
            fp, fh = relift_holes(frame, seg, box)
            cf = canonical_frame(fp, seg.normal, seg.offset, cfg, heights=fh)
        else:
            # RGB-only: a shadow footprint; body-radius coordinates need the body's own outline (depth frames)
            fcfg = cfg if seg.has_depth else {**cfg, "round_body_frame": False}
            cf = canonical_frame(pts, seg.normal, seg.offset, fcfg, heights=seg.height[region])
        local = np.full(seg.points.shape, np.nan)
        loc = cf.to_local(pts)
        if not seg.has_depth:
            loc[:, 2] = 0.0
        local[region] = loc
        part_top = None  # a round body's protrusion, for the descriptor's part group
        if seg.has_depth and float(cfg["w_part"]) > 0:
            part_top = protrusion_top(loc[np.isfinite(loc).all(axis=1)], cf, cfg)
        return ObjectGeometry(seg, cf, local, box, part_top)

    # ------------------------------------------------------------------ descriptor

    def describe(
        self,
        frame: Frame,
        geo: ObjectGeometry,
        planar_local: np.ndarray | None = None,
        fill_px: int = 0,
        on_object: bool = False,
        part: bool = True,
        protrusion: np.ndarray | None = None,
    ) -> FeatureMap:
        """The feature map of a frame analysed by :meth:`analyze`.

        Args:
            planar_local: (H, W, >=2) replacement planar coordinates (an RGB-only reference's virtual view),
                else the frame's own.
            fill_px: extend descriptors this many pixels off the object (references).
            on_object: a depth target's map gets a ``pixel_mask`` of the object's own pixels (and its opening),
                not the see-through holes, whose depth is the table behind the object.
            part: describe a round body's protrusion by its own coordinates (``w_part``), when the frame has
                one; a pair turns it on only when both frames have one (:meth:`extract_pair`).
            protrusion: (h, w) membership of a round body's protrusion over ``geo``'s window (NaN off the
                object) for the ``protrusion`` group (``w_protrusion``), else zero there.
        """
        if self._frame_memo is None or planar_local is not None or protrusion is not None:
            fmap = self._describe(frame, geo, planar_local, fill_px, on_object, part, protrusion)
        else:
            fmap = self._frame_memo[1].get(
                frame,
                (id(geo), int(fill_px), bool(on_object), bool(part)),
                lambda: self._describe(frame, geo, fill_px=fill_px, on_object=on_object, part=part),
                owner=geo,
            )
        if float(self.config["w_part"]) > 0:
            fmap.config["part"] = bool(part)
        return fmap

    def _describe(
        self,
        frame: Frame,
        geo: ObjectGeometry,
        planar_local: np.ndarray | None = None,
        fill_px: int = 0,
        on_object: bool = False,
        part: bool = True,
        protrusion: np.ndarray | None = None,
    ) -> FeatureMap:
        """The feature map of an analysed frame; the arguments are :meth:`describe`'s."""
        cells = self._cells(frame, geo, planar_local, fill_px, on_object, part, protrusion)
        return cell_map(frame, cells.desc, cells, self.name, self.config)

    def _cells(
        self,
        frame: Frame,
        geo: ObjectGeometry,
        planar_local: np.ndarray | None,
        fill_px: int,
        on_object: bool,
        part: bool = True,
        protrusion: np.ndarray | None = None,
    ) -> Cells:
        """The descriptor of every valid cell, in row-major order of the frame's grid (see :meth:`_describe`)."""
        cfg = self.config
        s = int(cfg["stride"])
        seg, cf = geo.segment, geo.frame
        region = seg.region
        planar = geo.local[..., :2] if planar_local is None else planar_local[..., :2]
        channels = [geo.local, planar]
        use_normal = seg.has_depth and cfg["w_normal"] > 0
        if use_normal:
            nm = _normals_map(seg.points, frame.camera.position)
            channels.append(np.where(seg.mask[..., None], nm @ cf.R, np.nan))
        if cfg["w_hole"] > 0:
            channels.append(
                _hole_coords(seg, planar_local if planar_local is not None else geo.local, int(cfg["hole_min_pixels"]))
            )
        use_opening = cfg["w_opening"] > 0
        if use_opening:
            channels.append(_opening_radial(frame, seg, geo.box, int(cfg["hole_min_pixels"]))[..., None])
        if cfg["w_color"] > 0:
            import cv2

            lab = cv2.cvtColor(frame.color, cv2.COLOR_RGB2LAB).astype(np.float64)
            channels.append(np.where(seg.mask[..., None], lab[..., 1:] - 128.0, np.nan))
        use_protrusion = float(cfg["w_protrusion"]) > 0 and protrusion is not None
        if use_protrusion:
            channels.append(protrusion[..., None])
        stacked = np.concatenate(channels, axis=-1)
        stacked[~region] = np.nan
        # A cell is on the object when any of its pixels is; each channel is the mean over those pixels.
        stacked = _block_mean(stacked, s)
        valid = np.isfinite(stacked[..., :5]).all(axis=-1)
        hg, wg = valid.shape
        x = stacked[valid]
        u_loc = cf.normalise(x[:, 0:3])
        u_pl = cf.normalise(np.column_stack([x[:, 3:5], np.zeros(len(x))]))[:, :2]
        c = 5
        nf, seed = int(cfg["n_frequencies"]), int(cfg["seed"])
        blocks = position_blocks(u_pl, u_loc, seg.has_depth, cfg)
        if cfg["w_normal"] > 0:
            nv = np.zeros((len(x), 3))
            if use_normal:
                nv = np.nan_to_num(x[:, c : c + 3])
                nv = nv / np.maximum(np.linalg.norm(nv, axis=1, keepdims=True), 1e-9)
                c += 3
            blocks.append(float(cfg["w_normal"]) * nv)
        if cfg["w_hole"] > 0:
            hc = x[:, c : c + 2]
            c += 2
            ok = np.isfinite(hc).all(axis=1)
            hb = fourier_features(np.nan_to_num(hc), np.full(2, float(cfg["sigma_hole"])), nf, seed, 3)
            blocks.append(float(cfg["w_hole"]) * hb * ok[:, None])
        if use_opening:
            rd = x[:, c : c + 1]
            c += 1
            ok = np.isfinite(rd[:, 0])
            ob = fourier_features(np.nan_to_num(rd), np.full(1, float(cfg["sigma_opening"])), nf, seed, 4)
            blocks.append(float(cfg["w_opening"]) * ob * ok[:, None])
        if cfg["w_part"] > 0:
            top = geo.part_top if part else None
            blocks.append(float(cfg["w_part"]) * protrusion_features(x[:, 0:3], cf, top, cfg))
        if cfg["w_color"] > 0:
            ab = np.nan_to_num(x[:, c : c + 2])
            ab = ab / np.maximum(np.linalg.norm(ab, axis=1, keepdims=True), 8.0)
            blocks.append(float(cfg["w_color"]) * ab)
        if cfg["w_protrusion"] > 0:  # the last channel
            blocks.append(
                float(cfg["w_protrusion"]) * (np.nan_to_num(x[:, -1:]) if use_protrusion else np.zeros((len(x), 1)))
            )
        desc = np.concatenate(blocks, axis=1).astype(np.float32)
        if not np.isfinite(desc).all():  # pragma: no cover - guarded above; never hand NaNs on
            raise BackboneError(f"{frame.name}: geometry descriptor contains NaN")
        Hg, Wg = -(-frame.height // s), -(-frame.width // s)
        gy, gx = geo.box[0] // s, geo.box[2] // s
        vfull = np.zeros((Hg, Wg), dtype=bool)
        vfull[gy : gy + hg, gx : gx + wg] = valid[: Hg - gy, : Wg - gx]
        # the window's valid cells that fall inside the grid, in the grid's row-major order
        keep = np.zeros_like(valid)
        keep[: Hg - gy, : Wg - gx] = True
        desc = desc[keep[valid]]
        pixel_mask = None
        if on_object and seg.has_depth and cfg["match_on_object"]:  # a target: see FeatureMap.pixel_mask
            pixel_mask = np.zeros((frame.height, frame.width), dtype=bool)
            y0, y1, x0, x1 = geo.box
            pixel_mask[y0:y1, x0:x1] = seg.mask if seg.opening is None else seg.mask | seg.opening
        if fill_px > 0:
            desc, vfull = fill_cells(desc, vfull, fill_px / s)
        return Cells(desc, vfull, pixel_mask)

    def extract(self, frame: Frame) -> FeatureMap:
        """Features of one frame: a (C, Hg, Wg) grid of stride-px cells over the object's box (:func:`cell_map`).

        Raises:
            BackboneError: no object found (e.g. a frame of bare table), or no support plane.
        """
        return photo_features(frame, self.config) if frame.is_photo else self.describe(frame, self.analyze(frame))

    @photo_dispatch  # a photo reference (no camera, no table) takes gta_core.features.photo.photo_pair
    def extract_pair(self, reference: Frame, target: Frame) -> tuple[FeatureMap, FeatureMap]:
        """Features of a reference and a target.

        When the reference is RGB-only and the target has depth (and ``virtual_view`` is on), the target's
        planar coordinates are those of the shadows its points would cast, onto the table, from a virtual
        camera placed relative to the target object as the reference camera was relative to the reference
        object (:mod:`gta_core.features.virtual_view`; a flat round body takes body-radius coordinates, a mug's
        reference its handle's axis: :func:`~gta_core.features.round_body.handle_pair`). The target map's config
        records ``paired_with`` (a hash of the reference's image and camera): caches never mix pairings."""
        ref_geo, tgt_geo = self.analyze(reference), self.analyze(target)
        fill = int(self.config["ref_fill_px"])
        if ref_geo.segment.has_depth or not tgt_geo.segment.has_depth or not self.config["virtual_view"]:
            # a protrusion's own coordinates only when both have one: a group on one side alone would change
            # the scale of every cosine, and so the soft-argmax's spread
            part = ref_geo.part_top is not None and tgt_geo.part_top is not None
            return (
                self.describe(reference, ref_geo, fill_px=fill, part=part),
                self.describe(target, tgt_geo, on_object=True, part=part),
            )
        from gta_core.features.round_body import handle_pair
        from gta_core.features.virtual_view import virtual_view

        ref_geo, ref_prot, tgt_prot = handle_pair(reference, ref_geo, tgt_geo, self.config, self._memo)
        view = virtual_view(self.config, reference, ref_geo, tgt_geo)
        fr = self.describe(reference, ref_geo, view.reference, fill_px=fill, protrusion=ref_prot)
        ft = self.describe(target, tgt_geo, planar_local=view.target, on_object=True, part=False, protrusion=tgt_prot)
        if view.hidden is not None and ft.pixel_mask is not None:  # matches only where the virtual camera sees
            y0, y1, x0, x1 = tgt_geo.box
            ft.pixel_mask[y0:y1, x0:x1] &= ~view.hidden
        ft.config["paired_with"] = _frame_digest(reference)
        return fr, ft


def _frame_digest(frame: Frame) -> str:
    """A short content hash of a frame (colour, depth, camera)."""
    h = hashlib.sha1(np.ascontiguousarray(frame.color).tobytes())
    if frame.depth is not None:
        h.update(np.ascontiguousarray(frame.depth).tobytes())
    h.update(np.ascontiguousarray(frame.camera.T_world_camera).tobytes())
    h.update(np.ascontiguousarray(frame.camera.K).tobytes())
    if frame.focus is not None:
        h.update(np.packbits(frame.focus).tobytes())
    if frame.support is not None:
        h.update(np.asarray([*frame.support[0], frame.support[1]], dtype=np.float64).tobytes())
    return h.hexdigest()[:16]
