"""Registration of the reference object onto the target object: rigid (Open3D ICP) for RGB-D pairs, and in the
image plane (SIFT and a homography, :func:`register_images`) for photo references.

Normalised object coordinates (the geometry backbone) are only as good as the two canonical frames agree: a
can, a box or a bowl has no thin end, and a frame built from each view's footprint turns freely. When both
frames have depth and a focus object, their point clouds can be aligned directly:

1. both clouds are voxelised (``voxel`` metres) and their normals estimated;
2. the clouds' centroids are aligned with their support planes' normals (up onto up), and ``yaw_steps``
   rotations about up are tried as starting points;
3. each start is refined by point-to-point ICP (``coarse_distance``) and then by Open3D's *coloured* ICP
   (``fine_distance``), which uses the colour as well as the geometry, so texture decides what shape alone
   leaves open (a can's label);
4. the start with the best ``fitness - rmse_weight x inlier RMSE`` wins.

:func:`register_objects` returns the transform and its fitness and RMSE; the ``geometry-sift`` backbone turns
it into a descriptor block (each target point, carried back into the reference's frame, against each reference
point), so the exact heatmap and the estimators are unchanged.

Where it fails: views from very different directions (top and side) overlap too little to align; different
instances of a class align only as far as their shapes agree; the yaw of a textureless rotationally symmetric
object (a white bowl) is arbitrary, which moves keypoints defined off its axis.

A photo has no depth, so :func:`register_images` aligns images instead: OpenCV's SIFT keypoints on both objects,
Lowe's ratio test, and a MAGSAC homography, kept only when it is a plausible change of view (see there). It
registers the same object or one printed alike (a cracker box, a drill, a labelled can seen from the same side);
it does not register different instances, textureless objects, or sides the photo does not show. On the
development real pairs with photo references and the target pointed at, it registers 4 of the 24 pairs, all
correctly (pixel errors 1 to 8 px), and none wrongly (stop 23).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from gta_core.scene import Frame

#: Registration settings.
DEFAULT_REGISTRATION: dict[str, Any] = {
    "voxel": 0.004,  # m
    "yaw_steps": 12,
    "coarse_distance": 0.05,  # m: point-to-point ICP correspondence distance
    "fine_distance": 0.015,  # m: coloured ICP correspondence distance
    "iterations": 25,
    "rmse_weight": 10.0,  # 1/m: score = fitness - rmse_weight * RMSE
}


@dataclass
class Registration:
    """A rigid transform from the reference object's world frame to the target's.

    Attributes:
        T: (4, 4) maps reference world points onto the target's world points.
        fitness: the share of reference points with a target point within ``fine_distance``.
        rmse: metres, the RMSE of those correspondences.
    """

    T: np.ndarray
    fitness: float
    rmse: float

    @property
    def quality(self) -> float:
        """In [0, 1]: fitness, discounted by the RMSE (1 cm halves it)."""
        return float(np.clip(self.fitness, 0.0, 1.0) * np.exp(-self.rmse / 0.0144))


def _cloud(frame: Frame, voxel: float) -> Any:
    import open3d as o3d

    mask = frame.focus if frame.focus is not None else frame.valid
    pts, col, _ = frame.point_cloud(mask=mask)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pc.colors = o3d.utility.Vector3dVector(col.astype(np.float64) / 255.0)
    pc = pc.voxel_down_sample(voxel)
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=4 * voxel, max_nn=30))
    return pc


def _up(frame: Frame) -> np.ndarray:
    if frame.support is not None:
        return np.asarray(frame.support[0], dtype=np.float64)
    return frame.camera.T_world_camera[:3, :3] @ np.array([0.0, 0.0, -1.0])


def _frame(up: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """(4, 4) local -> world with local z = up."""
    a = np.cross(up, [1.0, 0.0, 0.0])
    if np.linalg.norm(a) < 0.1:
        a = np.cross(up, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    T = np.eye(4)
    T[:3, :3] = np.stack([a, np.cross(up, a), up], axis=1)
    T[:3, 3] = origin
    return T


def _rot_z(t: float) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


def register_objects(reference: Frame, target: Frame, **config: Any) -> Registration | None:
    """Align the reference frame's focus object onto the target's (see the module docstring).

    Returns None when either frame lacks depth, or a cloud has too few points to align.
    """
    import open3d as o3d

    cfg = {**DEFAULT_REGISTRATION, **config}
    if reference.depth is None or target.depth is None:
        return None
    src, dst = _cloud(reference, float(cfg["voxel"])), _cloud(target, float(cfg["voxel"]))
    if len(src.points) < 30 or len(dst.points) < 30:
        return None
    ps, pd = np.asarray(src.points), np.asarray(dst.points)
    Ts, Td = _frame(_up(reference), ps.mean(axis=0)), _frame(_up(target), pd.mean(axis=0))
    reg = o3d.pipelines.registration
    crit = reg.ICPConvergenceCriteria(max_iteration=int(cfg["iterations"]))
    best: tuple[float, Registration] | None = None
    n = int(cfg["yaw_steps"])
    for k in range(n):
        init = Td @ _rot_z(2 * np.pi * k / n) @ np.linalg.inv(Ts)
        r = reg.registration_icp(
            src, dst, float(cfg["coarse_distance"]), init, reg.TransformationEstimationPointToPoint(), crit
        )
        try:
            r = reg.registration_colored_icp(
                src,
                dst,
                float(cfg["fine_distance"]),
                r.transformation,
                reg.TransformationEstimationForColoredICP(),
                crit,
            )
        except RuntimeError:  # no correspondence within the fine distance: keep the coarse result
            pass
        score = float(r.fitness) - float(cfg["rmse_weight"]) * float(r.inlier_rmse)
        if best is None or score > best[0]:
            best = (score, Registration(np.asarray(r.transformation).copy(), float(r.fitness), float(r.inlier_rmse)))
    return None if best is None else best[1]


#: Image registration settings (:func:`register_images`).
DEFAULT_IMAGE_REGISTRATION: dict[str, Any] = {
    "features": 4000,  # SIFT keypoints per image, at most
    "ratio": 0.8,  # Lowe's ratio test
    "margin_px": 8,  # keypoints within this many pixels of the object masks count
    "reprojection": 0.03,  # RANSAC inlier threshold, as a fraction of the target object's box diagonal ...
    "min_reprojection_px": 3.0,  # ... and at least this many pixels
    "min_inliers": 10,
    "max_anisotropy": 2.0,  # a plausible view change: at the object's centre the homography stretches no more ...
    "max_scale_change": 3.0,  # ... and scales within this factor of the two objects' size ratio
    "inlier_scale": 10.0,  # quality = 1 - exp(-inliers / inlier_scale)
}


@dataclass
class ImageRegistration:
    """A homography from the reference image's object onto the target image's.

    Attributes:
        H: (3, 3) maps reference pixels [u, v, 1] onto target pixels.
        inliers: matches consistent with ``H``; ``matches``: matches that passed the ratio test.
        quality: in [0, 1], from the inlier count (``inlier_scale``).
    """

    H: np.ndarray
    inliers: int
    matches: int
    quality: float

    def apply(self, uv: np.ndarray) -> np.ndarray:
        """Reference pixels (N, 2) -> target pixels (N, 2)."""
        p = np.column_stack([np.asarray(uv, dtype=np.float64).reshape(-1, 2), np.ones(len(uv))]) @ self.H.T
        return p[:, :2] / np.where(np.abs(p[:, 2:]) > 1e-12, p[:, 2:], 1e-12)


@dataclass
class ImageFeatures:
    """SIFT keypoints of an image: ``points`` (N, 2) pixels [u, v] and ``descriptors`` (N, 128) float32."""

    points: np.ndarray
    descriptors: np.ndarray

    def within(self, mask: np.ndarray, margin_px: int) -> ImageFeatures:
        """The keypoints within ``margin_px`` pixels of a (H, W) mask."""
        import cv2

        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * margin_px + 1, 2 * margin_px + 1))
        m = cv2.dilate(mask.astype(np.uint8), k) > 0
        uv = np.rint(self.points).astype(int)
        h, w = m.shape
        keep = m[np.clip(uv[:, 1], 0, h - 1), np.clip(uv[:, 0], 0, w - 1)]
        return ImageFeatures(self.points[keep], self.descriptors[keep])


def image_features(frame: Frame, mask: np.ndarray | None = None, **config: Any) -> ImageFeatures:
    """SIFT keypoints (``cv2.SIFT``) of a frame's colour image; those within ``margin_px`` of ``mask`` if given."""
    import cv2

    cfg = {**DEFAULT_IMAGE_REGISTRATION, **config}
    gray = cv2.cvtColor(frame.color, cv2.COLOR_RGB2GRAY)
    kp, desc = cv2.SIFT_create(nfeatures=int(cfg["features"])).detectAndCompute(gray, None)
    feats = ImageFeatures(
        np.array([k.pt for k in kp], dtype=np.float64).reshape(-1, 2),
        np.zeros((0, 128), np.float32) if desc is None else desc,
    )
    return feats if mask is None else feats.within(mask, int(cfg["margin_px"]))


def object_centre_and_diagonal(frame: Frame) -> tuple[np.ndarray, float]:
    """The focus object's mean pixel and its pixel box's diagonal (the whole image without a focus)."""
    if frame.focus is not None and frame.focus.any():
        vs, us = np.nonzero(frame.focus)
        return np.array([us.mean(), vs.mean()]), float(np.hypot(np.ptp(us), np.ptp(vs)))
    return np.array([frame.width / 2, frame.height / 2]), float(np.hypot(frame.width, frame.height))


def register_images(
    reference: Frame,
    target: Frame,
    reference_features: ImageFeatures | None = None,
    target_features: ImageFeatures | None = None,
    **config: Any,
) -> ImageRegistration | None:
    """Align the reference image's object onto the target image's: SIFT, the ratio test, and a RANSAC homography.

    For the same object, or one printed alike (a cracker box, a can's label), in another place or pose: a
    plane's two views are related by a homography, and a compact object's visible side nearly so. The objects
    are the frames' :attr:`~gta_core.scene.Frame.focus` masks (the whole image without one); features computed
    beforehand (:func:`image_features`, once per image for several candidate objects) are restricted to them.

    Returns None with fewer than ``min_inliers`` consistent matches (different instances, textureless objects,
    views too far apart), or when the homography is not a plausible change of view: matches that happen to agree
    on a degenerate map (every point onto a line, a mirror image, a far stretch) are not one object seen twice,
    so the map's Jacobian at the reference object's centre must keep orientation, stretch no more than
    ``max_anisotropy`` and scale within ``max_scale_change`` of the two objects' size ratio.
    """
    import cv2

    cfg = {**DEFAULT_IMAGE_REGISTRATION, **config}
    feats = []
    for frame, f in ((reference, reference_features), (target, target_features)):
        if f is None:
            f = image_features(frame, frame.focus, **cfg)
        elif frame.focus is not None:
            f = f.within(frame.focus, int(cfg["margin_px"]))
        feats.append(f)
    ref_f, tgt_f = feats
    n_min = int(cfg["min_inliers"])
    if len(ref_f.points) < n_min or len(tgt_f.points) < 2:
        return None
    pairs = cv2.BFMatcher(cv2.NORM_L2).knnMatch(ref_f.descriptors, tgt_f.descriptors, k=2)
    good = [m[0] for m in pairs if len(m) == 2 and m[0].distance < float(cfg["ratio"]) * m[1].distance]
    if len(good) < n_min:
        return None
    src = ref_f.points[[m.queryIdx for m in good]]
    dst = tgt_f.points[[m.trainIdx for m in good]]
    c_ref, d_ref = object_centre_and_diagonal(reference)
    _, diag = object_centre_and_diagonal(target)
    thr = max(float(cfg["min_reprojection_px"]), float(cfg["reprojection"]) * diag)
    H, keep = cv2.findHomography(src, dst, cv2.USAC_MAGSAC, thr, maxIters=2000, confidence=0.999)
    if H is None or keep is None or int(keep.sum()) < n_min:
        return None
    n_in = int(keep.sum())
    p = H @ np.array([c_ref[0], c_ref[1], 1.0])
    if abs(p[2]) < 1e-12:
        return None
    J = (H[:2, :2] - np.outer(p[:2] / p[2], H[2, :2])) / p[2]
    s1, s2 = np.linalg.svd(J, compute_uv=False)
    scale, expected, k = float(np.sqrt(s1 * s2)), diag / max(d_ref, 1.0), float(cfg["max_scale_change"])
    if np.linalg.det(J) <= 0 or s1 > float(cfg["max_anisotropy"]) * s2 or not expected / k <= scale <= expected * k:
        return None
    q = float(1.0 - np.exp(-n_in / float(cfg["inlier_scale"])))
    return ImageRegistration(np.asarray(H, dtype=np.float64), n_in, len(good), q)


__all__ = [
    "DEFAULT_IMAGE_REGISTRATION",
    "DEFAULT_REGISTRATION",
    "ImageFeatures",
    "ImageRegistration",
    "Registration",
    "image_features",
    "object_centre_and_diagonal",
    "register_images",
    "register_objects",
]
