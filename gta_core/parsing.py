"""Scene parsing of RGB-D frames: the support plane and the objects standing on it.

Real captures break the synthetic scenes' assumptions: the table is not at world z = 0 (or there is no world
pose at all), handles rise off the table, thin steel and black plastic give no depth, and several objects
share the scene. :func:`parse_scene` handles them with Open3D's well-kept tools rather than hand-written
heuristics:

1. **Flying pixels** at depth edges (a pixel whose depth jumps away from its 3x3 median) are dropped, and the
   cloud is voxelised (``voxel`` metres; one voxel id per pixel, so labels map back to pixels).
2. **Support plane** by RANSAC (:meth:`~open3d.geometry.PointCloud.segment_plane`) on the voxels. The world
   frame is only a prior: with a ``T_world_camera`` the plane must be within ``max_tilt_deg`` of world up,
   without one it must face the camera; it must hold ``plane_min_fraction`` of the pixels and span
   ``plane_min_extent`` both ways. A plane that fails (a wall, a cabinet side) is removed and the next one is
   tried; of those that pass, the largest wins unless a parallel one lies a table's height nearer the camera
   (the table, not the floor beyond it). What stands on the plane is cleaned with
   :meth:`~open3d.geometry.PointCloud.remove_statistical_outlier`.
3. **Objects** are the points between ``min_height`` and ``max_height`` above the plane, split into the
   connected parts of the *organised* cloud (:func:`split_objects`): neighbouring pixels whose depths jump
   apart belong to different objects, so objects that touch in the image (one in front of the other) never
   merge, while a raised handle stays with the body it is attached to; and pixels across a *concave crease*
   (normals turning toward each other, :func:`concave_creases`) belong to different objects, so objects
   side by side at one depth (a can against a mug) come apart, while a single object's mostly convex surface
   does not. A part enclosed by another (a mug's inside, cut from its rim) joins it. Parts wider than
   ``max_extent`` (a wall, a shelf) are dropped.
4. **Parts without depth** (a whisk's wires, a black drill chuck) join the object they touch when their colour
   continues the object's: every depth-less pixel within ``join_px`` of the object whose Lab colour is within
   ``join_delta_e`` of the object's nearby colour. Their depth is *estimated* from the nearest valid pixel of
   the same object (:attr:`SceneParse.estimated`), so features and 3D points exist there.

A frame without a plane (a close-up) is parsed as one object made of the whole valid cloud, with one
warning in :attr:`SceneParse.warnings`; it is never an exception.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from gta_core.errors import FrameError
from gta_core.scene import Frame
from gta_core.support_plane import fit_support_plane, subsample

#: Every setting of the parser (metres, pixels, degrees).
DEFAULT_PARSE: dict[str, Any] = {
    "voxel": 0.004,  # m: voxel size of the cloud that RANSAC and DBSCAN see
    "flying_jump": 0.02,  # m (plus 3% of the depth): a pixel this far from its 3x3 median depth is flying
    "outlier_neighbours": 10,  # statistical outlier removal: neighbours ...
    "outlier_std": 2.5,  # ... and the standard-deviation ratio
    "plane_distance": 0.008,  # m: RANSAC inlier distance
    "plane_min_fraction": 0.06,  # a support plane holds at least this fraction of the cloud
    "plane_tries": 4,  # planes tried, largest first
    "plane_ransac_points": 3000,  # voxels RANSAC samples (a subsample; the plane is then refit on 20000 pixels)
    "plane_min_extent": 0.15,  # m: a support plane spans at least this much both ways (not a ball's rim)
    "max_tilt_deg": 35.0,  # with a world pose: the support plane's normal is this close to world up
    "min_height": 0.008,  # m above the plane for a point to belong to an object, at most ...
    "min_height_floor": 0.002,  # ... and at least: between the two, 3 sigmas of the table's own depth noise
    "max_height": 0.45,  # m
    "edge_jump": 0.006,  # m: neighbouring pixels whose depths differ by more than this ...
    "edge_jump_rel": 0.015,  # ... plus this fraction of the depth belong to different objects
    "crease_concavity": 0.35,  # neighbours whose normals turn toward each other by this much (0: off) ...
    "crease_step_px": 3,  # ... this many pixels apart lie on a concave crease between two objects ...
    "crease_min_px": 40,  # ... when the crease runs on for this many pixels (shorter ones are depth noise)
    "enclosed_fraction": 0.8,  # a part whose outline lies this much on one other part belongs to it
    "min_pixels": 150,  # smallest object (pixels)
    "max_extent": 0.6,  # m: wider clusters are background (walls, shelves), not objects
    "join_px": 24,  # depth-less pixels this close to an object may join it ...
    "join_delta_e": 28.0,  # ... when their Lab colour is this close to the object's nearby colour
}


@dataclass
class SceneObject:
    """One object standing on the support plane.

    Attributes:
        index: its label in :attr:`SceneParse.labels`.
        mask: (H, W) bool pixels of the object, the estimated ones included.
        estimated: (H, W) bool pixels that joined without depth (their depth is estimated).
        centroid: (3,) world metres, of the measured points.
        extent: (3,) metres, the sorted principal extents of its measured points (largest first).
        height: metres, the highest point above the support plane.
        bbox: (u0, v0, u1, v1) pixel box, inclusive-exclusive.
        lab: (3,) median Lab colour (OpenCV 8-bit scale).
        base: metres, how high its lowest points stand above the support plane (the 5th percentile of its
            measured points' heights): about 0 for an object on the table, more for a part that the parser cut
            from what holds it up (a handle in the air), 0 without a plane.
    """

    index: int
    mask: np.ndarray
    estimated: np.ndarray
    centroid: np.ndarray
    extent: np.ndarray
    height: float
    bbox: tuple[int, int, int, int]
    lab: np.ndarray
    base: float = 0.0

    @property
    def n_pixels(self) -> int:
        return int(self.mask.sum())

    @property
    def center_px(self) -> np.ndarray:
        """(2,) [u, v] the mean pixel of the object."""
        v, u = np.nonzero(self.mask)
        return np.array([u.mean(), v.mean()])

    def to_json(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "pixels": self.n_pixels,
            "estimated_pixels": int(self.estimated.sum()),
            "centroid": [round(float(x), 4) for x in self.centroid],
            "extent": [round(float(x), 4) for x in self.extent],
            "height": round(self.height, 4),
            "base": round(self.base, 4),
            "bbox": list(self.bbox),
        }


@dataclass
class SceneParse:
    """The parsed scene of one RGB-D frame.

    Attributes:
        labels: (H, W) int32 object index per pixel, -1 off every object.
        objects: the objects, largest first (``objects[k].index == k``).
        normal: (3,) unit support-plane normal in world coordinates, pointing toward the camera (the scene's
            up), or None when there is no plane.
        offset: plane offset d with ``normal . p + d = 0`` (world metres).
        depth: (H, W) float32 metres: the frame's depth with flying pixels removed and the estimated pixels
            of the objects filled in.
        estimated: (H, W) bool pixels whose depth is estimated.
        warnings: what the parser had to give up on, in words.
    """

    labels: np.ndarray
    objects: list[SceneObject]
    normal: np.ndarray | None
    offset: float
    depth: np.ndarray
    estimated: np.ndarray
    warnings: list[str] = field(default_factory=list)

    @property
    def has_plane(self) -> bool:
        return self.normal is not None

    def object_at(self, uv: np.ndarray | list[float], radius: int = 4) -> int | None:
        """The object under pixel ``[u, v]`` (or within ``radius`` pixels of it), else None."""
        h, w = self.labels.shape
        u, v = int(round(float(uv[0]))), int(round(float(uv[1])))
        if not (0 <= u < w and 0 <= v < h):
            return None
        if self.labels[v, u] >= 0:
            return int(self.labels[v, u])
        near = nearest_in_window(self.labels >= 0, (u, v), radius)
        return None if near is None else int(self.labels[near[1], near[0]])

    def nearest_object(self, uv: np.ndarray | list[float]) -> tuple[int | None, float]:
        """The nearest object to pixel ``[u, v]`` and its distance in pixels (None, inf without objects)."""
        best, dist = None, float("inf")
        for o in self.objects:
            v, u = np.nonzero(o.mask[::2, ::2])
            d = float(np.sqrt(np.min((2 * u - float(uv[0])) ** 2 + (2 * v - float(uv[1])) ** 2))) if len(u) else np.inf
            if d < dist:
                best, dist = o.index, d
        return best, dist

    def object_of_keypoints(self, keypoints: dict[str, np.ndarray]) -> int | None:
        """The object that holds most of the keypoints (ties: the one hit first), else None."""
        votes: dict[int, int] = {}
        for uv in keypoints.values():
            k = self.object_at(uv)
            if k is not None:
                votes[k] = votes.get(k, 0) + 1
        return max(votes, key=lambda k: votes[k]) if votes else None


_CACHE: OrderedDict[str, SceneParse] = OrderedDict()
_CACHE_SIZE = 16


def _digest(frame: Frame, cfg: dict[str, Any]) -> str:
    h = hashlib.blake2b(digest_size=16)
    h.update(np.ascontiguousarray(frame.depth).tobytes() if frame.depth is not None else b"-")
    h.update(frame.color[::7, ::7].tobytes())
    h.update(np.ascontiguousarray(frame.camera.K).tobytes())
    h.update(np.ascontiguousarray(frame.camera.T_world_camera).tobytes())
    h.update(repr(sorted(cfg.items())).encode())
    return h.hexdigest()


def parse_scene(frame: Frame, **config: Any) -> SceneParse:
    """Parse an RGB-D frame into its support plane and objects (memoised on the frame's content).

    Args:
        frame: an RGB-D frame.
        **config: overrides of :data:`DEFAULT_PARSE`.

    Raises:
        FrameError: the frame has no depth, or an unknown option was given.
    """
    unknown = sorted(set(config) - set(DEFAULT_PARSE))
    if unknown:
        raise FrameError(f"scene parser: unknown option(s) {', '.join(unknown)}; valid: {', '.join(DEFAULT_PARSE)}")
    if frame.depth is None:
        raise FrameError(f"{frame.name}: scene parsing needs depth (an RGB-D frame)")
    cfg = {**DEFAULT_PARSE, **config}
    key = _digest(frame, cfg)
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    out = _parse(frame, cfg)
    _CACHE[key] = out
    while len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return out


def clear_parse_cache() -> None:
    """Forget every memoised parse."""
    _CACHE.clear()


# --------------------------------------------------------------------------- steps


def remove_flying_pixels(depth: np.ndarray, jump: float) -> np.ndarray:
    """(H, W) float32 depth with the pixels that jump away from their 3x3 median depth set to 0."""
    d = depth.astype(np.float32)
    med = cv2.medianBlur(d, 3)
    valid = d > 0
    n_valid = cv2.blur(valid.astype(np.float32), (3, 3))
    flying = valid & ((np.abs(d - med) > jump + 0.03 * d) | (n_valid < 4.0 / 9.0))
    return np.where(flying, 0.0, d).astype(np.float32)


def nearest_in_window(mask: np.ndarray, uv: tuple[int, int], radius: int) -> tuple[int, int] | None:
    """The ``mask`` pixel ``(u, v)`` nearest to pixel ``uv`` in the square window of half-width ``radius`` around
    it (the first in row-major order among equals), or None when the window holds none."""
    u, v = uv
    v0, u0 = max(0, v - radius), max(0, u - radius)
    vv, uu = np.nonzero(mask[v0 : v + radius + 1, u0 : u + radius + 1])
    if len(vv) == 0:
        return None
    k = int(np.argmin((vv + v0 - v) ** 2 + (uu + u0 - u) ** 2))
    return int(uu[k]) + u0, int(vv[k]) + v0


def nearest_pixels(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For every pixel, the distance to the nearest ``mask`` pixel and that pixel's row and column."""
    dist, idx = cv2.distanceTransformWithLabels(
        (~mask).astype(np.uint8), cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL
    )
    ys, xs = np.nonzero(mask)  # OpenCV numbers the zero pixels in scan order, from 1
    k = np.clip(idx - 1, 0, max(len(ys) - 1, 0))
    return dist, ys[k], xs[k]


def split_objects(depth: np.ndarray, cand: np.ndarray, cfg: dict[str, Any], K: np.ndarray | None = None) -> np.ndarray:
    """(H, W) int32 labels of the objects among the ``cand`` pixels of the organised cloud (-1 elsewhere).

    Neighbouring pixels are connected unless

    - their depths jump by more than ``edge_jump`` + ``edge_jump_rel`` x depth: objects that only touch in the
      image (one in front of another) stay apart, while a handle stays with the body it is attached to; or
    - (with the intrinsics ``K``) they lie across a *concave crease*: their surface normals, ``crease_step_px``
      apart, turn toward each other by more than ``crease_concavity`` (:func:`concave_creases`), on a crease
      that runs on for ``crease_min_px`` pixels. Objects that touch side by side at one depth meet in such a
      crease; one object's surface is convex almost everywhere.

    Only cuts between two object pixels count (the step down to the table is every object's outline, and a
    thin shaft is all outline). The inside of a mug or a bowl is concave too: a part whose outline lies
    mostly (``enclosed_fraction``) on one other part is joined back to it. Cut pixels (and, with creases,
    parts smaller than ``min_pixels``) go to the nearest part within reach at a similar depth. Sensors that
    smooth depth leave ramps of in-between heights between objects that stand close together without a
    crease; those are not cut (a limitation: such objects come out as one).
    """
    z = depth.astype(np.float32)
    tol = float(cfg["edge_jump"]) + float(cfg["edge_jump_rel"]) * z
    jump = np.zeros(z.shape, dtype=bool)
    for (ys, xa), (yb, xb) in _neighbour_slices(z.shape, 1):
        a, b = z[ys, xa], z[yb, xb]
        # Only jumps between two object candidates cut: the step down to the table is every object's outline.
        j = cand[ys, xa] & cand[yb, xb] & (np.abs(a - b) > tol[ys, xa])
        jump[ys, xa] |= j
        jump[yb, xb] |= j
    creased = K is not None and float(cfg["crease_concavity"]) > 0
    if creased:
        crease = concave_creases(z, K, int(cfg["crease_step_px"]), float(cfg["crease_concavity"]), cand)
        k, cl, stats, _ = cv2.connectedComponentsWithStats(crease.astype(np.uint8), connectivity=8)
        long = np.zeros(k, dtype=bool)
        long[1:] = stats[1:, cv2.CC_STAT_AREA] >= int(cfg["crease_min_px"])
        jump |= cand & long[cl]
    core = cand & ~jump
    n, lab = cv2.connectedComponents(core.astype(np.uint8), connectivity=8)
    lab = lab.astype(np.int32) - 1
    lab = _join_enclosed(lab, cand, z, float(cfg["enclosed_fraction"]), 2 * int(cfg["crease_step_px"]) + 2)
    if creased:  # parts too small to be objects (bits between crease cuts) go to the part beside them
        sizes = np.bincount(lab[lab >= 0], minlength=1)
        lab[(lab >= 0) & (sizes[np.maximum(lab, 0)] < int(cfg["min_pixels"]))] = -1
    rest = cand & (lab < 0)
    if rest.any() and (lab >= 0).any():
        dist, ny, nx = nearest_pixels(lab >= 0)
        take = rest & (dist <= 3.0 + 2 * int(cfg["crease_step_px"])) & (np.abs(z - z[ny, nx]) <= 2 * tol)
        lab[take] = lab[ny[take], nx[take]]
    return lab


def _neighbour_slices(shape: tuple[int, int], step: int) -> list[tuple[tuple[slice, slice], tuple[slice, slice]]]:
    """Slice pairs (a, b) that pair every pixel with its neighbour ``step`` px right, down and on both diagonals."""
    hgt, wid = shape
    out = []
    for dy, dx in ((0, step), (step, 0), (step, step), (step, -step)):
        a = (slice(0, hgt - dy), slice(max(0, -dx), wid - max(0, dx)))
        b = (slice(dy, hgt), slice(max(0, dx), wid + min(0, dx)))
        out.append((a, b))
    return out


def concave_creases(depth: np.ndarray, K: np.ndarray, step: int, concavity: float, mask: np.ndarray) -> np.ndarray:
    """(H, W) bool pixels of ``mask`` on a concave crease of the organised cloud.

    Points are box-smoothed over 5x5 valid pixels and normals are the cross product of central differences
    ``step`` px wide, turned toward the camera. Two mask pixels ``step`` apart lie across a concave crease when
    ``(n_b - n_a) . (p_b - p_a) / |p_b - p_a| < -concavity``: their normals turn toward each other (on a
    convex surface they turn apart). Both pixels are marked.
    """
    crease = np.zeros(depth.shape, dtype=bool)
    rows, cols = np.nonzero(mask.any(axis=1))[0], np.nonzero(mask.any(axis=0))[0]
    if not len(rows):
        return crease
    pad = 2 * step + 3  # the smoothing and the differences reach this far
    y0, y1 = max(int(rows[0]) - pad, 0), int(rows[-1]) + pad + 1
    x0, x1 = max(int(cols[0]) - pad, 0), int(cols[-1]) + pad + 1
    z = depth[y0:y1, x0:x1].astype(np.float32)
    m = mask[y0:y1, x0:x1]
    valid = (z > 0).astype(np.float32)
    u, v = np.meshgrid(
        np.arange(x0, x0 + z.shape[1], dtype=np.float32), np.arange(y0, y0 + z.shape[0], dtype=np.float32)
    )
    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    cnt = np.maximum(cv2.boxFilter(valid, -1, (5, 5), normalize=False), 1.0)
    # One (h, w) float32 array per coordinate: numpy's strided (h, w, 3) reductions cost several times more.
    pts = [
        cv2.boxFilter(c * valid, -1, (5, 5), normalize=False) / cnt for c in ((u - cx) / fx * z, (v - cy) / fy * z, z)
    ]
    s = step
    dx = [np.zeros_like(c) for c in pts]
    dy = [np.zeros_like(c) for c in pts]
    for c, ddx, ddy in zip(pts, dx, dy, strict=True):
        ddx[:, s:-s] = c[:, 2 * s :] - c[:, : -2 * s]
        ddy[s:-s] = c[2 * s :] - c[: -2 * s]
    nrm = [dx[1] * dy[2] - dx[2] * dy[1], dx[2] * dy[0] - dx[0] * dy[2], dx[0] * dy[1] - dx[1] * dy[0]]
    inv = 1.0 / np.maximum(np.sqrt(nrm[0] ** 2 + nrm[1] ** 2 + nrm[2] ** 2), 1e-9)
    inv[nrm[0] * pts[0] + nrm[1] * pts[1] + nrm[2] * pts[2] > 0] *= -1.0  # toward the camera
    nrm = [c * inv for c in nrm]
    out = crease[y0:y1, x0:x1]
    for a, b in _neighbour_slices(z.shape, s):
        d = [c[b] - c[a] for c in pts]
        dot = (nrm[0][b] - nrm[0][a]) * d[0] + (nrm[1][b] - nrm[1][a]) * d[1] + (nrm[2][b] - nrm[2][a]) * d[2]
        j = m[a] & m[b] & (dot < -concavity * (np.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2) + 1e-9))
        out[a] |= j
        out[b] |= j
    return crease


def _join_enclosed(lab: np.ndarray, cand: np.ndarray, depth: np.ndarray, fraction: float, reach: int) -> np.ndarray:
    """Join each part whose outline lies at least ``fraction`` on one other part to that part: the inside of a
    mug or a bowl, cut from its rim by a crease or a jump.

    The outline is the ring up to ``reach`` px outside the part, less its cut pixels and pixels without depth.
    """
    n = int(lab.max()) + 1
    if n < 2:
        return lab
    sizes = np.bincount(lab[lab >= 0], minlength=n)
    k3 = np.ones((3, 3), np.uint8)
    from scipy import ndimage

    boxes = dict(enumerate(ndimage.find_objects(lab + 1, max_label=n)))
    for i in np.argsort(sizes):  # smallest first, so nested parts join outward
        if sizes[i] == 0 or boxes[int(i)] is None:
            continue
        ys, xs = boxes[int(i)]
        y0, y1, x0, x1 = (
            max(ys.start - reach - 1, 0),
            ys.stop + reach + 1,
            max(xs.start - reach - 1, 0),
            xs.stop + reach + 1,
        )
        crop = lab[y0:y1, x0:x1]
        sub = crop == i
        # Grow through the cut and depth-less pixels (up to ``reach``); the ring is what the growth meets.
        skip = ((cand[y0:y1, x0:x1] & (crop < 0)) | (depth[y0:y1, x0:x1] <= 0)).astype(np.uint8)
        grown = sub.astype(np.uint8)
        for _ in range(reach):
            grown = cv2.dilate(grown, k3) & (skip | sub)
        ring = cv2.dilate(grown, k3).astype(bool) & ~grown.astype(bool) & ~skip.astype(bool)
        around = crop[ring]
        if not len(around):
            continue
        others = around[around >= 0]
        if not len(others):
            continue
        j = int(np.bincount(others).argmax())
        if j != i and np.mean(around == j) >= fraction:
            lab[y0:y1, x0:x1][sub] = j
            jy, jx = boxes[j]
            boxes[j] = (
                slice(min(jy.start, ys.start), max(jy.stop, ys.stop)),
                slice(min(jx.start, xs.start), max(jx.stop, xs.stop)),
            )
            sizes[j] += sizes[i]
            sizes[i] = 0
    return lab


def _camera_cloud(frame: Frame, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points (N, 3) of the valid pixels, and their flat pixel indices (N,)."""
    cam = frame.camera
    v, u = np.nonzero(depth > 0)
    z = depth[v, u].astype(np.float64)
    pts = np.stack([(u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z], axis=1)
    return pts, v * frame.width + u


def _unique_inverse(key: np.ndarray, bound: int) -> np.ndarray:
    """``np.unique(key, return_inverse=True)[1]`` of non-negative int64 keys below ``bound``.

    Each key carries its index in its low bits, so one (vectorised) sort of the keys gives their order:
    numpy's argsort, which ``np.unique`` uses, is several times slower than its sort.
    """
    n = len(key)
    bits = max(1, (n - 1).bit_length())
    if n == 0 or bound >= 2 ** (63 - bits):
        return np.unique(key, return_inverse=True)[1].reshape(-1)
    packed = np.sort((key << bits) | np.arange(n, dtype=np.int64))
    ordered = packed >> bits
    new = np.empty(n, dtype=bool)
    new[0] = True
    np.not_equal(ordered[1:], ordered[:-1], out=new[1:])
    inverse = np.empty(n, dtype=np.int64)
    inverse[packed & ((1 << bits) - 1)] = np.cumsum(new) - 1
    return inverse


def _parse(frame: Frame, cfg: dict[str, Any]) -> SceneParse:
    import open3d as o3d

    h, w = frame.height, frame.width
    depth = remove_flying_pixels(frame.require_depth(), float(cfg["flying_jump"]))
    labels = np.full((h, w), -1, dtype=np.int32)
    warnings: list[str] = []
    pts, flat = _camera_cloud(frame, depth)
    if len(pts) < cfg["min_pixels"]:
        warnings.append(f"{frame.name}: only {len(pts)} pixels have depth; no object could be found")
        return SceneParse(labels, [], None, 0.0, depth, np.zeros((h, w), bool), warnings)
    # Voxelise by hand (one voxel id per pixel, for mapping labels back), then clean with Open3D.
    # Per coordinate column: numpy's axis-0 reductions of an (N, 3) array cost 20 times more.
    keys = [np.floor((c - c.min()) / float(cfg["voxel"])).astype(np.int64) for c in pts.T]
    span = [int(k.max()) + 1 for k in keys]
    inverse = _unique_inverse((keys[0] * span[1] + keys[1]) * span[2] + keys[2], span[0] * span[1] * span[2])
    n_vox = int(inverse.max()) + 1
    cnt = np.bincount(inverse, minlength=n_vox).astype(np.float64)
    centres = np.stack([np.bincount(inverse, pts[:, i], n_vox) for i in range(3)], axis=1) / cnt[:, None]
    down = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(centres))
    T = frame.camera.T_world_camera
    has_pose = not np.allclose(T, np.eye(4))
    up_prior = T[:3, :3].T @ np.array([0.0, 0.0, 1.0]) if has_pose else None
    plane = fit_support_plane(
        subsample(down, int(cfg["plane_ransac_points"])), pts[:: max(1, len(pts) // 20000)], up_prior, cfg
    )
    if plane is None:
        warnings.append(
            f"{frame.name}: no support plane found; the whole valid cloud is treated as one object "
            "(heights and the up axis are unknown)"
        )
        n_cam, d_cam = None, 0.0
        above = np.ones(n_vox, dtype=bool)
    else:
        n_cam, d_cam = plane
        hp = pts @ n_cam + d_cam
        hv = centres @ n_cam + d_cam
        # The table's own noise sets how low an object point may be: 3 robust sigmas of the plane's inliers,
        # within [min_height_floor, min_height].
        near = np.abs(hp[:: max(1, len(hp) // 20000)])
        near = near[near < cfg["plane_distance"]]
        noise = 3.0 * 1.4826 * float(np.median(near)) if len(near) else float(cfg["min_height"])
        min_h = float(np.clip(noise, cfg["min_height_floor"], cfg["min_height"]))
        above = (hv > min_h) & (hv < cfg["max_height"])
    # Statistical outliers among what stands on the table (speckle that flying-pixel removal left).
    ok_vox = np.zeros(n_vox, dtype=bool)
    idx = np.nonzero(above)[0]
    if len(idx) > int(cfg["outlier_neighbours"]):
        sub = down.select_by_index(idx)
        _, keep = sub.remove_statistical_outlier(int(cfg["outlier_neighbours"]), float(cfg["outlier_std"]))
        ok_vox[idx[np.asarray(keep, dtype=np.int64)]] = True
    ok = ok_vox[inverse]
    if plane is not None:
        ok &= (hp > min_h) & (hp < cfg["max_height"])
    cand = np.zeros(h * w, dtype=bool)
    cand[flat[ok]] = True
    cand = cand.reshape(h, w)
    if plane is None:
        labels[cand] = 0
    else:
        labels[:] = split_objects(depth, cand, cfg, frame.camera.K)
    lab = cv2.cvtColor(frame.color, cv2.COLOR_RGB2LAB)  # the objects' colours and the depth-less join's
    objects = _objects(frame, lab, labels, pts, flat, n_cam, d_cam, cfg)
    est = np.zeros((h, w), dtype=bool)
    depth_f = depth.copy()
    if objects:
        labels, est, depth_f = _join_depthless(lab, depth, labels, objects, cfg)
        for o in objects:
            o.mask = labels == o.index
            o.estimated = o.mask & est
    if not objects and plane is not None:
        warnings.append(f"{frame.name}: a support plane was found but nothing of at least {cfg['min_pixels']} px on it")
    n_w = d_w = None
    if n_cam is not None:
        R, t = T[:3, :3], T[:3, 3]
        n_w = R @ n_cam
        d_w = float(d_cam - n_w @ t)
    return SceneParse(labels, objects, n_w, float(d_w or 0.0), depth_f, est, warnings)


def _column_means(x: np.ndarray) -> np.ndarray:
    """(D,) the mean of each column of x (N, D), as ``x.mean(axis=0)``: numpy's axis-0 reduction of a narrow
    array is many times slower."""
    return np.array([c.mean() for c in x.T])


def _objects(
    frame: Frame,
    lab8: np.ndarray,
    labels: np.ndarray,
    pts: np.ndarray,
    flat: np.ndarray,
    n_cam: np.ndarray | None,
    d_cam: float,
    cfg: dict[str, Any],
) -> list[SceneObject]:
    """Relabel clusters as objects (largest first), dropping small and background-sized ones."""
    h, w = labels.shape
    lab_flat = labels.reshape(-1)
    found: list[tuple[int, np.ndarray, np.ndarray, float]] = []
    pix_lab = lab_flat[flat]
    counts = np.bincount(pix_lab[pix_lab >= 0], minlength=1)
    # Each cluster's points, in their order in ``pts``: one stable sort, not a full-length mask per cluster.
    # (numpy sorts 16-bit integers stably by radix, several times faster)
    order = np.argsort(pix_lab.astype(np.int16) if len(counts) < 2**15 else pix_lab, kind="stable")
    starts = np.searchsorted(pix_lab[order], np.arange(len(counts)))
    for c in np.flatnonzero(counts >= cfg["min_pixels"]):
        sel = order[starts[c] : starts[c] + counts[c]]
        p = pts[sel]
        q = p - _column_means(p)
        _, vt = np.linalg.svd(q[:: max(1, len(q) // 4000)], full_matrices=False)[1:]
        lo, hi = np.quantile(vt @ q.T, [0.01, 0.99], axis=1)  # (3, N): one contiguous row per axis
        ext = np.sort(hi - lo)[::-1]
        if ext[0] > cfg["max_extent"]:
            continue
        if n_cam is not None:
            hp = p @ n_cam + d_cam
            top, base = float(np.max(hp)), float(np.quantile(hp, 0.05))
        else:
            top, base = float(ext[-1]), 0.0
        found.append((int(c), sel, ext, top, base))
    found.sort(key=lambda f: -len(f[1]))
    lab_new = np.full(h * w, -1, dtype=np.int32)
    lab = lab8.reshape(-1, 3)
    T = frame.camera.T_world_camera
    objects: list[SceneObject] = []
    for k, (_, sel, ext, top, base) in enumerate(found):
        idx = flat[sel]
        lab_new[idx] = k
        mask = np.zeros(h * w, dtype=bool)
        mask[idx] = True  # the clusters are disjoint: this object's pixels are exactly these
        mask = mask.reshape(h, w)
        v, u = np.divmod(idx, w)
        cen = T[:3, :3] @ _column_means(pts[sel]) + T[:3, 3]
        objects.append(
            SceneObject(
                k,
                mask,
                np.zeros((h, w), bool),
                cen,
                ext,
                top,
                (int(u.min()), int(v.min()), int(u.max()) + 1, int(v.max()) + 1),
                np.median(lab[idx].T, axis=1).astype(np.float64),
                base,
            )
        )
    labels[:] = lab_new.reshape(h, w)
    return objects


def _join_depthless(
    lab8: np.ndarray, depth: np.ndarray, labels: np.ndarray, objects: list[SceneObject], cfg: dict[str, Any]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Depth-less pixels that continue an object's colour join it; their depth comes from its nearest pixel."""
    h, w = labels.shape
    nodepth = depth <= 0
    lab = lab8.astype(np.float32)
    on = (labels >= 0).astype(np.uint8)
    dist, ny, nx = nearest_pixels(on.astype(bool))
    near_label = labels[ny, nx]
    join = nodepth & (dist <= float(cfg["join_px"])) & (near_label >= 0)
    if join.any():
        # The object's colour near each candidate: a blurred colour of the object's own pixels.
        objm = on.astype(np.float32)
        k = 2 * int(cfg["join_px"]) + 1
        num = cv2.blur(lab * objm[..., None], (k, k))
        den = cv2.blur(objm, (k, k))
        cy, cx = np.nonzero(join)  # only the candidates' colour distances are needed
        py, px = ny[cy, cx], nx[cy, cx]
        local = num[py, px] / np.maximum(den[py, px], 1e-6)[:, None]
        de = np.linalg.norm(lab[cy, cx] - local, axis=-1)
        far = ~(de <= float(cfg["join_delta_e"]))
        join[cy[far], cx[far]] = False
        # Only pixels connected (through joined pixels) to the object they continue.
        grown = (labels >= 0) | join
        n, comp = cv2.connectedComponents(grown.astype(np.uint8), connectivity=8)
        touching = np.unique(comp[labels >= 0])
        join &= np.isin(comp, touching)
    out = labels.copy()
    out[join] = near_label[join]
    filled = depth.copy()
    filled[join] = depth[ny[join], nx[join]]
    return out, join, filled


__all__ = [
    "DEFAULT_PARSE",
    "SceneObject",
    "SceneParse",
    "clear_parse_cache",
    "concave_creases",
    "nearest_in_window",
    "nearest_pixels",
    "parse_scene",
    "remove_flying_pixels",
    "split_objects",
]
