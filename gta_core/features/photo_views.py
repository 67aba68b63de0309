"""Photo references: the target seen from the direction that best explains the photo's silhouette.

The image-plane frames of :mod:`gta_core.features.photo` assume that the photo and the target show their object
from similar directions. A photo taken from the side, matched to a target seen from above, puts the mug's rim
where the target's handle is. The target has depth, so it can be looked at from elsewhere. This module does
that (the ``view_search`` setting of :data:`~gta_core.features.photo.PHOTO_CONFIG`):

1. **Candidate views.** The target object's points (its depth, holes filled by the scene parser) are projected
   orthographically along ``view_azimuths`` directions around the support plane's normal, at each of the
   ``view_elevations`` (degrees above the table: 0 from the side, 90 from straight above), plus the target
   camera's own view. Every candidate is *upright*: the table's normal points up in its image, as it does in
   a photo of an object on a table.
2. **Silhouette match.** Each candidate's points are rasterised (``view_raster_px`` on the longer side, small
   gaps closed, holes filled) into a silhouette. The photo's silhouette and the candidate's are compared on a
   ``view_grid`` x ``view_grid`` grid around their box centres, each scaled by the geometric mean of its half
   extents (so that a tall view and a flat one differ): their IoU. The best candidate wins; ties go to the
   first, the target camera's own view.
3. **Upright frames.** Both silhouettes are then described in an upright frame (:class:`UprightFrame`): their
   robust box centre and half extents along the image axes, no principal axis and no sign to guess. A target
   pixel takes the normalised position of its 3-D point in the chosen view (:class:`ViewFrame`), so the photo's
   keypoint on a mug's rim seen from the side matches the rim wherever the target camera saw it.

Measured on the 24 development real pairs (``gta eval --pairs docs/realdata/dev_pairs.json --photo-references``
with ``--point-targets``, each target object pointed at, to score the match alone): the photo rows went from
3.9 cm and 38% of keypoints within 3 cm (image-plane frames) to 2.2 cm and 52%; with the object chosen
automatically, from 8.2 cm and 36% to 7.1 cm and 38% (half the photos still pick the wrong object by colour).
On the development seeds' pose-free photo rows (``gta eval --data``) the success went from 55.6% to 60.2% (seed
0) and 53.7% to 57.9% (seed 3), the bowls, mugs and pans gaining. Elongated silhouettes keep the image-plane
frame: in upright frames the tools lying on the table lost (a principal axis fixes their turn in the image), so
``view_max_elongation`` (0.75) sits between the compact classes' photos (elongation up to 0.47 on seed 0) and
the tools' (1.04 and above). With 8 azimuths instead of 24, the pans lost 10 of 27 on seed 0.

Where it fails:

- **upright photos only**: a photo rotated in its image plane (a tool photographed diagonally) is compared to
  upright views, and its frame is the image's axes;
- **one side of the target**: only the visible surface is projected; from behind, the far side's points land
  where the near side's would, so a view search can choose a mirror-like direction for objects whose
  silhouette is symmetric (a can, a bowl), and the photo's point then matches either side;
- **silhouettes that say little**: a box and a can from the side are both rectangles; a wrong segmentation of
  the photo (table taken with the object) chooses the view that explains the wrong silhouette;
- **orthographic**: the projection ignores perspective; close-up photos of long objects differ a little.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from gta_core.errors import FrameError
from gta_core.features.geometry_segment import fill_holes
from gta_core.features.photo_segment import mask_iou
from gta_core.parsing import parse_scene
from gta_core.scene import Frame


@dataclass
class UprightFrame:
    """An upright silhouette frame: robust box centre and half extents along the image axes.

    Attributes:
        centre: (2,) the middle of the box, in the silhouette's coordinates (pixels or view metres).
        half: (2,) half extents along its two axes (at least ``1e-6``).
    """

    centre: np.ndarray
    half: np.ndarray

    @staticmethod
    def of(xy: np.ndarray, quantile: float) -> UprightFrame:
        """The frame of points ``xy`` (N, 2): their ``quantile`` and ``1 - quantile`` box."""
        lo, hi = np.quantile(xy, quantile, axis=0), np.quantile(xy, 1 - quantile, axis=0)
        return UprightFrame((lo + hi) / 2, np.maximum((hi - lo) / 2, 1e-6))

    @staticmethod
    def of_mask(mask: np.ndarray, quantile: float) -> UprightFrame:
        v, u = np.nonzero(mask)
        return UprightFrame.of(np.column_stack([u, v]).astype(np.float64), quantile)

    def normalise(self, xy: np.ndarray) -> np.ndarray:
        """Points (N, 2) -> normalised coordinates (N, 2), the box in [-1, 1]."""
        return (np.asarray(xy, dtype=np.float64).reshape(-1, 2) - self.centre) / self.half

    def inside(self, mask: np.ndarray, grid: np.ndarray) -> np.ndarray:
        """(N,) bool: which grid points (N, 2), in units of the geometric-mean half extent, fall on ``mask``."""
        s = float(np.sqrt(self.half[0] * self.half[1]))
        uv = np.round(self.centre + grid * s).astype(int)
        h, w = mask.shape
        ok = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        out = np.zeros(len(grid), dtype=bool)
        out[ok] = mask[uv[ok, 1], uv[ok, 0]]
        return out


@dataclass
class ViewFrame:
    """A target's upright frame in a virtual view: a pixel's normalised position is its 3-D point's.

    Attributes:
        name: the view (``"camera"``, or ``"el<deg>az<deg>"``).
        basis: (2, 3) the view's image axes (right, down) in target camera coordinates.
        frame: the upright frame of the object's projected points (view metres).
        iou: the silhouette match that chose it.
    """

    name: str
    basis: np.ndarray
    frame: UprightFrame
    iou: float
    _points: Any = None  # (uv (N, 2)) -> camera points (N, 3), nearest object pixel with depth

    def normalise(self, uv: np.ndarray) -> np.ndarray:
        return self.frame.normalise(self._points(uv) @ self.basis.T)


def elongation(mask: np.ndarray) -> float:
    """log of the silhouette's major/minor principal standard deviation ratio (0 for a disc)."""
    v, u = np.nonzero(mask)
    if len(u) < 3:
        return 0.0
    ev = np.linalg.eigvalsh(np.cov(np.column_stack([u, v]).T.astype(np.float64)))
    return 0.5 * float(np.log(max(ev[1], 1e-9) / max(ev[0], 1e-9)))


def upright_frame(mask: np.ndarray, cfg: dict[str, Any]) -> UprightFrame | None:
    """A photo silhouette's upright frame when the view search takes it (``view_search`` on, elongation at most
    ``view_max_elongation``), else None (it keeps its image-plane frame); ``cfg``:
    :data:`~gta_core.features.photo.PHOTO_CONFIG`."""
    if not cfg["view_search"] or elongation(mask) > float(cfg["view_max_elongation"]):
        return None
    return UprightFrame.of_mask(mask, float(cfg["extent_quantile"]))


def view_bases(up: np.ndarray, elevations: Any, n_azimuths: int) -> list[tuple[str, np.ndarray]]:
    """Upright orthographic views ``(name, (2, 3) basis)`` around ``up`` (unit, camera coordinates): the
    camera's own first, then ``n_azimuths`` directions around ``up`` at each elevation (degrees above the
    table), azimuth 0 facing the way the camera faces."""
    up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    z = np.array([0.0, 0.0, 1.0])
    h0 = z - (z @ up) * up
    if np.linalg.norm(h0) < 1e-6:  # the camera looks straight down: its image's up is the forward direction
        h0 = np.array([0.0, -1.0, 0.0]) - (np.array([0.0, -1.0, 0.0]) @ up) * up
    h0 /= np.linalg.norm(h0)
    out = [("camera", np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))]
    for el in elevations:
        e = np.radians(float(el))
        for a in range(int(n_azimuths)):
            az = 2 * np.pi * a / int(n_azimuths)
            h = np.cos(az) * h0 + np.sin(az) * np.cross(up, h0)
            forward = np.cos(e) * h - np.sin(e) * up
            down = -(np.cos(e) * up + np.sin(e) * h)
            out.append((f"el{float(el):.0f}az{np.degrees(az):.0f}", np.stack([np.cross(down, forward), down])))
    return out


_PAD = 3  # raster margin (pixels); the closing kernel is 2 * _PAD - 1 wide


def _raster(xy: np.ndarray, side: int) -> np.ndarray:
    """(h, w) bool silhouette of points ``xy`` (N, 2), the longer side ``side`` pixels, gaps closed, holes
    filled."""
    lo = xy.min(axis=0)
    k = (side - 1) / max(float(np.max(xy.max(axis=0) - lo)), 1e-9)
    px = np.round((xy - lo) * k).astype(int) + _PAD  # a margin, so that closing sees no image border
    m = np.zeros((px[:, 1].max() + 1 + _PAD, px[:, 0].max() + 1 + _PAD), dtype=np.uint8)
    m[px[:, 1], px[:, 0]] = 1
    m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, np.ones((2 * _PAD - 1, 2 * _PAD - 1), np.uint8))
    return fill_holes(m > 0)


def best_view(photo_mask: np.ndarray, target: Frame, target_mask: np.ndarray, cfg: dict[str, Any]) -> ViewFrame:
    """The virtual view of the target object (``target_mask`` on the RGB-D ``target``) whose silhouette best
    matches ``photo_mask`` (see the module docstring); ``cfg``: :data:`~gta_core.features.photo.PHOTO_CONFIG`.

    A target without a support plane is looked at around its camera's up (image -v).
    """
    from scipy.ndimage import distance_transform_edt

    try:
        parse = parse_scene(target)
        depth, normal = parse.depth, parse.normal
    except FrameError:
        depth, normal = target.require_depth(), None
    valid = target_mask & (depth > 0)
    if valid.sum() < 3:
        valid = target_mask & (target.require_depth() > 0)
        depth = target.require_depth()
    cam = target.camera
    if normal is None:
        up = np.array([0.0, -1.0, 0.0])
    else:
        up = cam.T_world_camera[:3, :3].T @ np.asarray(normal, dtype=np.float64)
    _, (iy, ix) = distance_transform_edt(~valid, return_indices=True)

    def points(uv: np.ndarray) -> np.ndarray:
        uv = np.clip(
            np.round(np.asarray(uv, dtype=np.float64).reshape(-1, 2)).astype(int), 0, [cam.width - 1, cam.height - 1]
        )
        yy, xx = iy[uv[:, 1], uv[:, 0]], ix[uv[:, 1], uv[:, 0]]
        return cam.backproject(np.column_stack([xx, yy]).astype(np.float64), depth[yy, xx])

    v, u = np.nonzero(valid)
    pts = cam.backproject(np.column_stack([u, v]).astype(np.float64), depth[v, u])
    q = float(cfg["extent_quantile"])
    n = int(cfg["view_grid"])
    g = np.stack(np.meshgrid(np.linspace(-2, 2, n), np.linspace(-2, 2, n)), axis=-1).reshape(-1, 2)
    on_photo = UprightFrame.of_mask(photo_mask, q).inside(photo_mask, g)
    best: ViewFrame | None = None
    for name, basis in view_bases(up, cfg["view_elevations"], int(cfg["view_azimuths"])):
        xy = pts @ basis.T
        sil = _raster(xy, int(cfg["view_raster_px"]))
        on_view = UprightFrame.of_mask(sil, q).inside(sil, g)
        iou = mask_iou(on_photo, on_view)
        if best is None or iou > best.iou:  # ties keep the earlier: the camera's own view first
            best = ViewFrame(name, basis, UprightFrame.of(xy, q), iou, points)
    assert best is not None  # the camera's own view is always a candidate
    return best


__all__ = ["UprightFrame", "ViewFrame", "best_view", "elongation", "upright_frame", "view_bases"]
