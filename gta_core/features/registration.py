"""Rigid registration of the reference object onto the target object (Open3D ICP), for real RGB-D pairs.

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


__all__ = ["DEFAULT_REGISTRATION", "Registration", "register_objects"]
