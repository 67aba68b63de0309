"""Object segmentation for the weights-free ``geometry`` backbone.

Two paths, one result (:class:`Segment`):

- **RGB-D frames** (:func:`segment_depth`): every pixel is lifted to the world; its signed height above the
  support plane is taken; pixels between ``min_height`` and ``max_height`` are object candidates; the best
  8-connected component is kept (largest area, discounted by distance from the image centre). In a frame
  focused on one object of a parsed scene (a real capture), the table that the sensor's smoothed depth raises
  around the object's foot is then cut by colour (:func:`cut_halo`, OpenCV's GrabCut).
- **RGB-only frames** (:func:`segment_color`): the table colour is modelled from a band along the image
  border (robust mean, chroma covariance in Lab); a pixel is object when its chroma is far from the table's,
  when it is clearly brighter, or when it is darker than ``shadow_ratio`` of the table (cast shadows are
  lighter than that); the same component selection follows. Each object pixel's ray is then intersected
  with the support plane, which gives its *shadow point*: where the pixel's ray meets the table.

Thin structures (wires, a shaft) are removed by the opening that picks the component, then given back
whole: every connected component of the raw candidates that comes within ``attach_px`` of the chosen one
(a whisk's wires in a depth frame, where each wire has depth but is 1-2 px wide). RGB-only frames also take
*thin-contrast* candidates (:func:`thin_contrast`): pixels that differ from a median-filtered local
background, for steel wires and shafts whose colour is close to a white or grey backdrop. The interior
holes of the silhouette are kept as :attr:`Segment.holes`.

Support plane: the world convention puts the table top at ``z = 0`` (``T_world_camera`` is given). With
``plane="auto"`` a plane is fitted with open3d RANSAC (seeded) and replaced by the exact world plane when it
is within ``plane_max_tilt_deg`` and ``plane_max_shift`` of z = 0; a fitted plane elsewhere (a camera
without a world pose, a table not at z = 0) is used as it is, oriented toward the camera. RGB-only frames
always use the world plane z = 0: without depth there is nothing to fit.

Assumptions and failure modes (measured in the report of the backbone):

- one object of interest lies on a planar support; other objects are ignored when smaller or off-centre;
- RGB-only: the table is close to one colour (or a texture whose colour spread is small next to the object's
  contrast); an object of the table's colour, strong cast shadows or a cluttered background break it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from gta_core.errors import BackboneError
from gta_core.features.canonical import CanonicalFrame
from gta_core.parsing import nearest_pixels
from gta_core.scene import Frame

#: World support plane: unit normal n and offset d with n . p + d = 0 (the table top z = 0).
WORLD_PLANE = (np.array([0.0, 0.0, 1.0]), 0.0)


@dataclass
class Segment:
    """The object found in one frame.

    Attributes:
        mask: (H, W) bool object pixels.
        points: (H, W, 3) float64 world points of object pixels (NaN elsewhere). For RGB-only frames these are
            the shadow points on the support plane (height 0).
        height: (H, W) float64 height above the support plane in metres (NaN off the object; 0 for RGB-only).
        normal: (3,) unit support-plane normal (world), pointing toward the camera.
        offset: support-plane offset d (n . p + d = 0), metres.
        plane_source: "world" (z = 0) or "ransac".
        has_depth: whether the points are measured (True) or shadow points (False).
        holes: (H, W) bool interior holes of the object's silhouette (a plate's hole, the gap of a mug's
            handle, between a whisk's wires); their pixels also have points and heights.
        opening: (H, W) bool the pixels that look into the object's one *opening* (a hole or depression in a
            flat top, see :func:`find_opening`), or None when there is none; a subset of the image, not
            necessarily of ``region`` (pixels without depth belong to it too).
        opening_height: height of the top surface around the opening above the support plane (metres; 0 for
            RGB-only frames, whose opening is described by its shadow on the support plane).
    """

    mask: np.ndarray
    points: np.ndarray
    height: np.ndarray
    normal: np.ndarray
    offset: float
    plane_source: str
    has_depth: bool
    holes: np.ndarray
    opening: np.ndarray | None = None
    opening_height: float = 0.0

    @property
    def region(self) -> np.ndarray:
        """(H, W) bool: object pixels and its interior holes (the pixels that get a descriptor)."""
        return self.mask | self.holes


def _select_component(
    cand: np.ndarray,
    min_pixels: int,
    open_px: int,
    where: str,
    why: str,
    attach_px: int = 3,
    frame_window: tuple[tuple[int, int], tuple[int, int]] | None = None,
) -> np.ndarray:
    """Best 8-connected component of a candidate mask (area discounted by distance from the image centre).

    The opening (radius ``open_px``) only picks the component; thin candidate structures (wires, a
    shaft) within ``attach_px`` of it are then given back, and interior holes are filled. ``frame_window``
    ((frame height, width), (row, column) of ``cand``'s first pixel) places a window's candidates in their
    frame, whose centre the distance is measured from.
    """
    m = cand.astype(np.uint8)
    if open_px > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * open_px + 1, 2 * open_px + 1))
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, k)
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(m, connectivity=8)
    (h, w), (oy, ox) = frame_window if frame_window is not None else (cand.shape, (0, 0))
    centroids = centroids + [ox, oy]
    best, best_score = -1, 0.0
    diag = float(np.hypot(h, w))
    for i in range(1, n):
        area = int(stats[i, cv2.CC_STAT_AREA])
        if area < min_pixels:
            continue
        dc = float(np.hypot(centroids[i, 0] - (w - 1) / 2, centroids[i, 1] - (h - 1) / 2)) / diag
        score = area * float(np.exp(-0.5 * (dc / 0.3) ** 2))
        if score > best_score:
            best, best_score = i, score
    if best < 0:
        raise BackboneError(
            f"{where}: geometry backbone found no object ({why}; no connected region of at least {min_pixels} "
            "pixels); the frame must show one object on the table"
        )
    sel = (labels == best).astype(np.uint8)
    if attach_px > 0:
        # Thin structures removed by the opening come back whole: every 8-connected component of the raw
        # candidates that comes within attach_px of the chosen one (a whisk's wires, a screwdriver's shaft).
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * attach_px + 1, 2 * attach_px + 1))
        near = cv2.dilate(sel, k).astype(bool)
        n2, lab2 = cv2.connectedComponents(cand.astype(np.uint8), connectivity=8)
        keep = np.unique(lab2[near & cand])
        sel = np.isin(lab2, keep[keep > 0]).astype(np.uint8) | sel
    return sel.astype(bool)


def fill_holes(mask: np.ndarray) -> np.ndarray:
    """(H, W) bool: the mask with its interior holes (regions not connected to the border) filled."""
    inv = (~mask).astype(np.uint8)
    n, lab = cv2.connectedComponents(inv, connectivity=4)
    border = np.unique(np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]]))
    outside = np.isin(lab, border[border > 0]) | mask
    return mask | ~outside


def support_plane(frame: Frame, points: np.ndarray, cfg: dict[str, Any]) -> tuple[np.ndarray, float, str]:
    """The support plane (normal, offset, source) of an RGB-D frame; see the module docstring."""
    mode = cfg["plane"]
    n0, d0 = WORLD_PLANE
    ok = np.isfinite(points[..., 0])
    if not ok.any():
        raise BackboneError(f"{frame.name}: the depth map has no valid pixel; the geometry backbone needs depth or RGB")
    pts = points[ok]
    if mode == "world":
        return n0.copy(), d0, "world"
    frac = float(np.mean(np.abs(pts @ n0 + d0) < cfg["plane_tolerance"]))
    import open3d as o3d

    sub = pts[:: max(1, len(pts) // 20000)]
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(sub))
    try:
        o3d.utility.random.seed(0)
    except AttributeError:  # pragma: no cover - older open3d
        pass
    model, inliers = pc.segment_plane(distance_threshold=cfg["plane_tolerance"] / 3, ransac_n=3, num_iterations=200)
    if len(inliers) < 0.1 * len(sub):
        if mode == "auto" and frac >= cfg["plane_inlier_min"]:
            return n0.copy(), d0, "world"
        raise BackboneError(
            f"{frame.name}: no support plane found (the world plane z = 0 holds {frac:.0%} of the points and the "
            "best fitted plane under 10%); the geometry backbone needs the object on a table"
        )
    n = np.asarray(model[:3], dtype=np.float64)
    d = float(model[3])
    s = float(np.linalg.norm(n))
    n, d = n / s, d / s
    if n @ frame.camera.position + d < 0:
        n, d = -n, -d
    # The fitted plane agrees with the world convention: use the exact world plane.
    if (
        mode == "auto"
        and n @ n0 > np.cos(np.radians(cfg["plane_max_tilt_deg"]))
        and abs(d - d0) < cfg["plane_max_shift"]
    ):
        return n0.copy(), d0, "world"
    return n, d, "ransac"


def points_map(frame: Frame, window: tuple[slice, slice] | None = None) -> np.ndarray:
    """(H, W, 3) float32 world points of every pixel (NaN where there is no depth); a fast Frame.points_map.

    With ``window`` (row and column slices), the points of that window of the frame only.
    """
    d = frame.require_depth()
    cam = frame.camera
    ys, xs = window if window is not None else (slice(0, d.shape[0]), slice(0, d.shape[1]))
    d = d[ys, xs]
    h, w = d.shape
    u = ((np.arange(xs.start, xs.start + w, dtype=np.float32) - cam.cx) / cam.fx)[None, :]
    v = ((np.arange(ys.start, ys.start + h, dtype=np.float32) - cam.cy) / cam.fy)[:, None]
    T = cam.T_world_camera.astype(np.float32)
    x, y = u * d, v * d
    out = np.empty((h, w, 3), dtype=np.float32)
    for i in range(3):
        out[..., i] = T[i, 0] * x + T[i, 1] * y + T[i, 2] * d + T[i, 3]
    out[d <= 0] = np.nan
    return out


def crop(seg: Segment, box: tuple[int, int, int, int]) -> Segment:
    """The segment restricted to the window ``box = (y0, y1, x0, x1)`` (arrays become window-sized)."""
    y0, y1, x0, x1 = box
    return Segment(
        seg.mask[y0:y1, x0:x1],
        seg.points[y0:y1, x0:x1],
        seg.height[y0:y1, x0:x1],
        seg.normal,
        seg.offset,
        seg.plane_source,
        seg.has_depth,
        seg.holes[y0:y1, x0:x1],
        None if seg.opening is None else seg.opening[y0:y1, x0:x1],
        seg.opening_height,
    )


def _snap_to_world(frame: Frame, n: np.ndarray, d: float, cfg: dict[str, Any]) -> tuple[np.ndarray, float, str]:
    """A given plane, replaced by the exact world plane z = 0 when it agrees with it (``plane="auto"``)."""
    n0, d0 = WORLD_PLANE
    if cfg["plane"] == "world":
        return n0.copy(), d0, "world"
    if n @ frame.camera.position + d < 0:
        n, d = -n, -d
    if (
        cfg["plane"] == "auto"
        and n @ n0 > np.cos(np.radians(cfg["plane_max_tilt_deg"]))
        and abs(d - d0) < cfg["plane_max_shift"]
    ):
        return n0.copy(), d0, "world"
    return np.asarray(n, dtype=np.float64), float(d), "parsed"


def plane_heights(frame: Frame, normal: np.ndarray, offset: float) -> np.ndarray:
    """(H, W) metres each pixel stands above the plane ``normal . p + offset = 0`` (world), NaN without depth.

    No point cloud: with the plane in camera coordinates (n_c, d_c), a pixel's height is its depth times its ray's
    factor ``n_c . ((u - cx) / fx, (v - cy) / fy, 1)``, plus d_c.
    """
    cam, depth = frame.camera, frame.require_depth()
    R, t = cam.T_world_camera[:3, :3], cam.T_world_camera[:3, 3]
    n_w = np.asarray(normal, dtype=np.float64)
    n_c, d_c = R.T @ n_w, float(offset) + float(n_w @ t)
    au = n_c[0] * (np.arange(frame.width) - cam.K[0, 2]) / cam.K[0, 0]
    av = n_c[1] * (np.arange(frame.height) - cam.K[1, 2]) / cam.K[1, 1] + n_c[2]
    h = depth.astype(np.float64) * (av[:, None] + au[None, :]) + d_c
    h[depth <= 0] = np.nan
    return h


def off_depth(region: np.ndarray, depth: np.ndarray, gap: float) -> np.ndarray:
    """(H, W) bool pixels with depth that lie more than ``gap`` (m) in depth from the nearest ``region`` pixel
    with depth: the background seen past a region's outline, or what stands in front of it. All False when the
    region has no depth."""
    on = region & (depth > 0)
    if not on.any():
        return np.zeros(depth.shape, dtype=bool)
    _, ny, nx = nearest_pixels(on)
    return (depth > 0) & (np.abs(depth - depth[ny, nx]) > gap)


def segment_depth(frame: Frame, cfg: dict[str, Any], whole_frame: bool = False) -> Segment:
    """Segment the object of an RGB-D frame by height above the support plane.

    A frame with a :attr:`~gta_core.scene.Frame.focus` (the object of interest of a scene of several, from
    :mod:`gta_core.parsing`) keeps its candidates in that object's region (dilated by ``focus_px``, less the
    pixels ``focus_depth_gap_m`` off the depth of the region's nearest pixel: the background past its
    outline, another object in front of it), and uses
    the frame's :attr:`~gta_core.scene.Frame.support` plane when it has one.

    A frame with both is segmented in the focus's box, whose results equal the whole frame's;
    ``whole_frame=True`` segments the whole frame regardless (the reference the box is checked against).
    """
    H, W = frame.height, frame.width
    attach_px = 3
    win = (slice(0, H), slice(0, W))
    if not whole_frame and frame.focus is not None and frame.support is not None and frame.focus.any():
        # Every candidate lies within focus_px of the focus: work in its box, with room for the opening, the
        # attachment and the halo cut's box around the candidates (all as on the whole frame; the results are
        # pasted back).
        pad = int(cfg["focus_px"]) + int(cfg["open_px"]) + attach_px + 2 + int(cfg.get("halo_pad_px", 0))
        rows, cols = np.nonzero(frame.focus.any(axis=1))[0], np.nonzero(frame.focus.any(axis=0))[0]
        win = (
            slice(max(int(rows[0]) - pad, 0), min(int(rows[-1]) + pad + 1, H)),
            slice(max(int(cols[0]) - pad, 0), min(int(cols[-1]) + pad + 1, W)),
        )
    points = points_map(frame, win)
    if frame.support is not None:
        n, d, src = _snap_to_world(frame, np.asarray(frame.support[0], dtype=np.float64), frame.support[1], cfg)
    else:
        n, d, src = support_plane(frame, points, cfg)
    h = points @ n + d
    with np.errstate(invalid="ignore"):
        cand = np.isfinite(h) & (h > cfg["min_height"]) & (h < cfg["max_height"])
    why = f"no pixel between {cfg['min_height'] * 1000:.0f} mm and {cfg['max_height'] * 1000:.0f} mm above the table"
    if frame.focus is not None:
        focus = frame.focus[win]
        r = int(cfg["focus_px"])
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        near = cv2.dilate(focus.astype(np.uint8), k).astype(bool)
        if "focus_depth_gap_m" in cfg:
            near &= focus | ~off_depth(focus, frame.require_depth()[win], float(cfg["focus_depth_gap_m"]))
        cand &= near
        why += " near the chosen object"
    origin = (win[0].start, win[1].start)
    mask = _select_component(cand, cfg["min_pixels"], cfg["open_px"], frame.name, why, attach_px, ((H, W), origin))
    if frame.focus is not None:
        mask = cut_halo(frame.color[win], mask, h, cfg)
    holes = fill_holes(mask) & ~mask & np.isfinite(h)
    region = mask | holes
    pts = np.where(region[..., None], points, np.nan).astype(np.float64)
    hh = np.where(region, h, np.nan).astype(np.float64)
    opening, top_h = depth_opening(mask, hh, cfg)
    if mask.shape != (H, W):
        mask, holes, pts, hh = (_paste(a, win, (H, W)) for a in (mask, holes, pts, hh))
        opening = None if opening is None else _paste(opening, win, (H, W))
    return Segment(mask, pts, hh, n, d, src, True, holes, opening, top_h)


def cut_halo(color: np.ndarray, mask: np.ndarray, height: np.ndarray, cfg: dict[str, Any]) -> np.ndarray:
    """An object mask less its *depth halo*: the table around its foot that a real sensor's smoothed depth
    raises a few millimetres to a few centimetres, which the height test alone takes for object.

    Real RGB-D cameras blur depth across an object's outline, so the table within about 20 px of it stands
    above ``min_height`` while keeping the table's colour (measured on the development frames: up to 19 mm
    beside a mug in uoc_7, whose footprint it stretched from 11 to 23 cm). OpenCV's GrabCut
    (:func:`cv2.grabCut`, ``halo_iterations`` rounds, seeded) separates them by colour: the object's pixels
    that stand tall (at least ``halo_sure_fraction`` of its height, or ``halo_sure_m``) and lie at least
    ``halo_erode_px`` inside its outline are sure object; the rest of the mask is probably object, a 3 px ring
    around it probably table, and the other pixels of its box (``halo_pad_px`` around it) table. The mask keeps
    what GrabCut calls object among its own pixels (it never grows), in the parts that hold sure pixels. A box of
    more than ``halo_max_pixels`` is cut at the scale that brings it to that many (GrabCut's cost grows with the
    pixels), the sure pixels staying at full resolution. A mask with no sure pixel, or one the cut would leave
    under ``min_pixels``, is kept whole. Off with ``halo_iterations`` 0.

    Args:
        color: (H, W, 3) RGB of the mask's window; ``mask`` (H, W) bool the object; ``height`` (H, W) metres
            above the support plane (NaN without depth).
    """
    iters = int(cfg.get("halo_iterations", 0))
    if iters <= 0 or not mask.any():
        return mask
    ys, xs = np.nonzero(mask)
    pad = int(cfg["halo_pad_px"])
    win = (
        slice(max(int(ys.min()) - pad, 0), min(int(ys.max()) + pad + 1, mask.shape[0])),
        slice(max(int(xs.min()) - pad, 0), min(int(xs.max()) + pad + 1, mask.shape[1])),
    )
    m, h = mask[win], height[win]
    tall = h[m][np.isfinite(h[m])]
    if len(tall) == 0:
        return mask
    top = float(np.quantile(tall, 0.98))
    with np.errstate(invalid="ignore"):
        sure = m & (h >= min(float(cfg["halo_sure_fraction"]) * top, float(cfg["halo_sure_m"])))
    r = int(cfg["halo_erode_px"])
    if r > 0:
        sure &= cv2.erode(m.view(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))) > 0
    if not sure.any():
        return mask
    labels = np.full(m.shape, cv2.GC_BGD, dtype=np.uint8)
    labels[cv2.dilate(m.view(np.uint8), np.ones((7, 7), np.uint8)) > 0] = cv2.GC_PR_BGD
    labels[m] = cv2.GC_PR_FGD
    labels[sure] = cv2.GC_FGD
    bgr = np.ascontiguousarray(color[win][..., ::-1])
    shape = labels.shape
    scale = min(1.0, float(np.sqrt(float(cfg["halo_max_pixels"]) / labels.size)))
    if scale < 1.0:  # a large object: the cut on a smaller image (its cost grows with the pixels)
        small = (max(1, round(shape[1] * scale)), max(1, round(shape[0] * scale)))
        bgr = cv2.resize(bgr, small, interpolation=cv2.INTER_AREA)
        cut = cv2.resize(labels, small, interpolation=cv2.INTER_NEAREST)
    else:
        cut = labels
    cv2.setRNGSeed(0)  # GrabCut's colour models start from k-means: the same cut every time
    try:
        cv2.grabCut(bgr, cut, None, np.zeros((1, 65)), np.zeros((1, 65)), iters, cv2.GC_INIT_WITH_MASK)
    except cv2.error:  # pragma: no cover - a degenerate colour model; the height test's mask stands
        return mask
    if scale < 1.0:
        up = cv2.resize(cut, (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST)
        labels = np.where((labels == cv2.GC_FGD) | (labels == cv2.GC_BGD), labels, up)
    else:
        labels = cut
    keep = m & ((labels == cv2.GC_FGD) | (labels == cv2.GC_PR_FGD))
    _, comp = cv2.connectedComponents(keep.view(np.uint8), connectivity=8)
    held = np.unique(comp[sure & keep])
    keep = np.isin(comp, held[held > 0])
    if int(keep.sum()) < int(cfg["min_pixels"]):
        return mask
    out = np.zeros_like(mask)
    out[win] = keep
    return out


def _paste(a: np.ndarray, win: tuple[slice, slice], shape: tuple[int, int]) -> np.ndarray:
    """A window's array in a frame-sized one: False (bool) or NaN elsewhere."""
    out = np.zeros(shape + a.shape[2:], dtype=bool) if a.dtype == bool else np.full(shape + a.shape[2:], np.nan)
    out[win] = a
    return out


def _lab(color: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(color, cv2.COLOR_RGB2LAB).astype(np.float64)


def color_candidates(frame: Frame, cfg: dict[str, Any]) -> np.ndarray:
    """(H, W) bool pixels whose colour differs from the table model learnt on the border band.

    A pixel is a candidate when its chroma (Lab a, b) is far from the table's in Mahalanobis distance, when it
    is clearly brighter than the table, or when it is darker than ``shadow_ratio`` times the table's lightness
    (a cast shadow darkens the table less than that, so shadows are not taken for the object).
    """
    lab = _lab(frame.color)
    h, w = lab.shape[:2]
    b = int(cfg["border_px"])
    band = np.zeros((h, w), dtype=bool)
    band[:b], band[-b:], band[:, :b], band[:, -b:] = True, True, True, True
    x = lab[band]
    mu = np.median(x, axis=0)
    r = np.linalg.norm(x - mu, axis=1)
    x = x[r <= np.quantile(r, 0.8)]  # trim what of the object (or a marker) touches the border
    mu = x.mean(axis=0)
    cov = np.cov(x[:, 1:].T) + np.eye(2) * cfg["color_noise"] ** 2
    diff = lab[..., 1:].reshape(-1, 2) - mu[1:]
    dist = np.sqrt(np.einsum("ij,jk,ik->i", diff, np.linalg.inv(cov), diff)).reshape(h, w)
    L = lab[..., 0]
    l_sd = float(np.std(x[:, 0])) + cfg["color_noise"]
    cand = (
        (dist > cfg["color_threshold"])
        | (L > mu[0] + cfg["color_threshold"] * l_sd)
        | (L < cfg["shadow_ratio"] * mu[0])
    )
    return cand | thin_contrast(lab, band, cfg)


def thin_contrast(lab: np.ndarray, band: np.ndarray, cfg: dict[str, Any]) -> np.ndarray:
    """(H, W) bool thin structures (wires, a shaft) that stand out from a *smooth* local background.

    The background at each pixel is the median lightness over a ``thin_window_px`` window (a median removes
    structures narrower than half the window); a pixel is a candidate when it differs from it by more than
    ``thin_contrast`` times the border band's robust spread of that difference (at least ``thin_min_delta``
    Lab units). On a textured table the border spread is large and the test stays quiet. Off when
    ``thin_window_px`` is 0.
    """
    win = int(cfg.get("thin_window_px", 0))
    if win <= 1:
        return np.zeros(lab.shape[:2], dtype=bool)
    win += 1 - win % 2
    L8 = np.clip(lab[..., 0], 0, 255).astype(np.uint8)
    diff = np.abs(lab[..., 0] - cv2.medianBlur(L8, win).astype(np.float64))
    db = diff[band]
    spread = 1.4826 * float(np.median(np.abs(db - np.median(db)))) + float(np.median(db))
    return diff > max(float(cfg["thin_min_delta"]), float(cfg["thin_contrast"]) * spread)


def segment_color(frame: Frame, cfg: dict[str, Any]) -> Segment:
    """Segment the object of an RGB-only frame by colour; lift its pixels to shadow points on z = 0.

    A frame with a :attr:`~gta_core.scene.Frame.focus` (a reference's object under its clicks, from
    :func:`gta_core.features.photo.photo_focus`, where the colour model missed a click) takes the focus as
    the object.
    """
    if frame.focus is not None and frame.focus.sum() >= cfg["min_pixels"]:
        mask = frame.focus.copy()
    else:
        cand = color_candidates(frame, cfg)
        mask = _select_component(
            cand, cfg["min_pixels"], cfg["open_px"], frame.name, "no pixel whose colour differs from the table's"
        )
        mask = fill_outline(mask, float(cfg.get("outline_fill", 0.0)))
    n, d = WORLD_PLANE
    cam = frame.camera
    if n @ cam.position + d <= 0.01:
        raise BackboneError(
            f"{frame.name}: RGB-only frame whose camera is not above the table (camera height "
            f"{n @ cam.position + d:.3f} m); T_world_camera must put the table at z = 0 below the camera"
        )
    holes = fill_holes(mask) & ~mask
    region = mask | holes
    v, u = np.nonzero(region)
    origin, dirs = cam.ray(np.stack([u, v], axis=1).astype(np.float64))
    denom = dirs @ n
    t = -(origin @ n + d) / np.where(np.abs(denom) < 1e-9, -1e-9, denom)
    hit = t > 0
    mask[v[~hit], u[~hit]] = False
    holes[v[~hit], u[~hit]] = False
    pts = np.full((frame.height, frame.width, 3), np.nan)
    pts[v[hit], u[hit]] = origin + t[hit, None] * dirs[hit]
    height = np.where(mask | holes, 0.0, np.nan)
    if mask.sum() < cfg["min_pixels"]:
        raise BackboneError(f"{frame.name}: the object's pixel rays do not meet the table plane z = 0")
    opening = color_opening(frame, mask, cfg)
    return Segment(mask, pts, height, n.copy(), d, "world", False, holes, opening, 0.0)


def fill_outline(mask: np.ndarray, ratio: float) -> np.ndarray:
    """The mask and its convex hull when the mask is only an outline (its area below ``ratio`` of the hull's).

    An RGB-only object whose top has the table's hue and a shadow's lightness (a grey plate on a white table)
    segments as its lit or dark edges alone; what those edges enclose is the object, not its shadow. A solid
    object fills most of its hull (dev frames: 0.7 to 0.99 of it), an outline a small part (0.12).
    """
    if ratio <= 0 or not mask.any():
        return mask
    cnts, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    hull = np.zeros(mask.shape, dtype=np.uint8)
    cv2.fillPoly(hull, [cv2.convexHull(np.concatenate(cnts))], 1)
    if mask.sum() >= ratio * hull.sum():
        return mask
    return mask | hull.astype(bool)


def find_opening(surround: np.ndarray, outline: np.ndarray, cfg: dict[str, Any]) -> np.ndarray | None:
    """The one opening enclosed by a ``surround`` mask (a flat top's pixels), or None.

    Candidates are the regions enclosed by ``surround`` (not connected to the image border). One counts
    as an opening (a plate's hole, a drilled depression) when it is

    - at least ``opening_min_pixels`` pixels and at most ``opening_max_fraction`` of the filled outline;
    - round: its area is at least ``opening_roundness`` of its enclosing circle's (slots, the gaps between a
      whisk's wires and the gap of a mug's handle are elongated or crescent-shaped);
    - well inside the object: the distance from its centroid to the outside of ``outline`` is at least
      ``opening_margin`` times its equivalent radius (a mug handle's gap touches the outline).

    The largest such region is returned.
    """
    if not surround.any():
        return None
    filled = fill_holes(outline)
    enclosed = (fill_holes(surround) & ~surround).astype(np.uint8)
    n, lab, stats, cent = cv2.connectedComponentsWithStats(enclosed, connectivity=8)
    if n <= 1:
        return None
    total = float(filled.sum())
    dist = None
    best, best_area = -1, 0
    for i in range(1, n):
        area = int(stats[i, cv2.CC_STAT_AREA])
        if area < int(cfg["opening_min_pixels"]) or area > float(cfg["opening_max_fraction"]) * total:
            continue
        x, y, w, h = (int(stats[i, k]) for k in (0, 1, 2, 3))
        sub = (lab[y : y + h, x : x + w] == i).astype(np.uint8)
        cnts, _ = cv2.findContours(sub, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        _, r_enc = cv2.minEnclosingCircle(np.concatenate(cnts))
        if area < float(cfg["opening_roundness"]) * np.pi * max(r_enc, 0.5) ** 2:
            continue
        if dist is None:
            dist = cv2.distanceTransform(filled.astype(np.uint8), cv2.DIST_L2, 3)
        cx, cy = (int(round(c)) for c in cent[i])
        r_eq = float(np.sqrt(area / np.pi))
        if dist[min(max(cy, 0), dist.shape[0] - 1), min(max(cx, 0), dist.shape[1] - 1)] < cfg["opening_margin"] * r_eq:
            continue
        if area > best_area:
            best, best_area = i, area
    return None if best < 0 else lab == best


def depth_opening(mask: np.ndarray, height: np.ndarray, cfg: dict[str, Any]) -> tuple[np.ndarray | None, float]:
    """An RGB-D frame's opening in a flat top (:func:`find_opening`) and the top's height (metres).

    The *top* is the object pixels within ``max(opening_top_tol, 0.15 top)`` of the top height (the 75th
    percentile of the object's heights); it must hold at least half of the object's pixels (a plate, a
    board: not a mug, a pan or a bowl, whose insides are their larger part). The opening is a region the
    top encloses whose pixels lie lower (the inner wall of a hole, the table through it) or have no depth.
    """
    hm = height[mask]
    if hm.size < int(cfg["min_pixels"]):
        return None, 0.0
    top_h = float(np.quantile(hm, 0.75))
    tol = max(float(cfg["opening_top_tol"]), 0.15 * top_h)
    with np.errstate(invalid="ignore"):
        top = mask & (height > top_h - tol)
    if top.sum() < 0.5 * mask.sum():
        return None, top_h
    return find_opening(top, mask, cfg), top_h


def color_opening(frame: Frame, mask: np.ndarray, cfg: dict[str, Any]) -> np.ndarray | None:
    """An RGB-only frame's opening (:func:`find_opening`): a round region, enclosed by the object, that is
    much darker or lighter than the object (beyond ``opening_dark`` of its median lightness, or its inverse:
    the shaded inner wall of a hole, a bright table seen through it) or not object at all."""
    L = _lab(frame.color)[..., 0]
    lm = float(np.median(L[mask]))
    k = float(cfg["opening_dark"])
    surround = mask & (L > k * lm) & (L < lm / k)
    return find_opening(surround, mask, cfg)


@dataclass
class Cells:
    """A frame's descriptors, one row per valid grid cell.

    Attributes:
        desc: (N, C) float32 descriptors of the valid cells, in the grid's row-major order.
        valid: (Hg, Wg) bool, the cells that carry a descriptor (N of them).
        pixel_mask: optional (H, W) bool, the pixels described (see :class:`~gta_core.features.base.FeatureMap`).
    """

    desc: np.ndarray
    valid: np.ndarray
    pixel_mask: np.ndarray | None = None


def pack_cells(desc: np.ndarray, valid: np.ndarray, extra: int = 0) -> np.ndarray:
    """(C + extra, Hg, Wg) float32 grid, zero off the valid cells (and in the ``extra`` last channels).

    The cells are written through the valid cells' bounding box, cell-major, then turned channel-major in one
    block copy (a scatter into the channel-major grid strides across all of it, several times slower).
    """
    grid = np.zeros((desc.shape[1] + extra, *valid.shape), dtype=np.float32)
    if not valid.any():
        return grid
    ys, xs = np.nonzero(valid.any(axis=1))[0], np.nonzero(valid.any(axis=0))[0]
    y0, y1, x0, x1 = int(ys[0]), int(ys[-1]) + 1, int(xs[0]), int(xs[-1]) + 1
    box = np.zeros((y1 - y0, x1 - x0, desc.shape[1]), dtype=np.float32)
    box[valid[y0:y1, x0:x1]] = desc
    grid[: desc.shape[1], y0:y1, x0:x1] = box.transpose(2, 0, 1)
    return grid


def fill_cells(desc: np.ndarray, valid: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Copy each valid cell's descriptor to the invalid cells within ``radius`` cells of it (nearest first).

    Returns the descriptors of the grown set of cells, in row-major order, and that set."""
    from scipy.ndimage import distance_transform_edt

    if valid.all() or not valid.any():
        return desc, valid
    dist, (iy, ix) = distance_transform_edt(~valid, return_indices=True)
    grown = valid | (dist <= radius)
    row = np.full(valid.shape, -1, dtype=np.int64)
    row[valid] = np.arange(int(valid.sum()))
    return desc[row[iy, ix][grown]], grown


@dataclass
class ObjectGeometry:
    """What the backbone learnt about a frame's object (diagnostics and pair handling).

    Attributes:
        segment: the segmentation (mask, world points, heights, support plane).
        frame: the canonical frame.
        local: (h, w, 3) metric canonical coordinates [s1, s2, h] of object pixels (NaN elsewhere).
        box: (y0, y1, x0, x1) the window of the image, aligned to the stride, that holds the object; the
            segment's arrays and ``local`` cover this window only.
        part_top: the height (m) of the top of a round body's protrusion in a depth frame
            (:func:`~gta_core.features.canonical.protrusion_top`), or None.
    """

    segment: Segment
    frame: CanonicalFrame
    local: np.ndarray
    box: tuple[int, int, int, int]
    part_top: float | None = None


def relift_holes(frame: Frame, seg: Segment, box: tuple[int, int, int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Object points (N, 3) and heights (N,) of a depth frame with its interior holes moved onto the object.

    A hole pixel's depth is what the camera sees *through* the object (the table behind a whisk's cage), far
    beyond the object's outline when the camera looks across it. Each hole pixel is placed instead where its
    ray reaches the height of the nearest object pixel, so the footprint covers the object's own outline.
    """
    from scipy.ndimage import distance_transform_edt

    mask, holes = seg.mask, seg.holes
    _, (iy, ix) = distance_transform_edt(~mask, return_indices=True)
    v, u = np.nonzero(holes)
    hh = seg.height[iy[v, u], ix[v, u]]
    y0, _, x0, _ = box
    o, dirs = frame.camera.ray(np.stack([u + x0, v + y0], axis=1).astype(np.float64))
    o = np.asarray(o, dtype=np.float64).reshape(3)
    n = seg.normal
    denom = dirs @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (hh - seg.offset - o @ n) / denom
    ok = np.isfinite(t) & (t > 0) & np.isfinite(hh)
    q = o + t[ok, None] * dirs[ok]
    pts = np.concatenate([seg.points[mask], q])
    heights = np.concatenate([seg.height[mask], hh[ok]])
    return pts, heights
