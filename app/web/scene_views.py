"""Scene layout: where the reference and target clouds and their images sit.

The target is drawn at its true world position (so grounded axes and the robot
preview line up with it). The reference is shifted sideways by :func:`reference_offset`
so the two clouds sit side by side. Each image lies flat on the table in front of its
cloud (toward the default viewer at +x), readable from there; :class:`ImagePlane`
maps its pixels to scene points and back.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from app.web.annotate import ImagePlane

#: Sideways gap between the reference and the target, metres.
SIDE_GAP = 0.12

#: Image footprint width on the table, metres.
IMAGE_WIDTH_M = 0.22

#: Image plane orientation: local x (image right) -> world +y, local y (image down) -> world +x.
R_IMAGE = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def rot_to_wxyz(R: np.ndarray) -> tuple[float, float, float, float]:
    """Rotation matrix (3, 3) -> unit quaternion (w, x, y, z)."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R)
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        w, x, y, z = (R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        w, x, y, z = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s
    else:
        s = np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        w, x, y, z = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s
    q = np.array([w, x, y, z])
    q /= np.linalg.norm(q)
    return float(q[0]), float(q[1]), float(q[2]), float(q[3])


def bounds(points: np.ndarray | None, fallback: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) corners (3,) of a cloud, robust to outliers (1st/99th percentiles)."""
    if points is None or len(points) == 0:
        return fallback - 0.1, fallback + 0.1
    return np.percentile(points, 1, axis=0), np.percentile(points, 99, axis=0)


def reference_offset(ref_points: np.ndarray | None, tgt_points: np.ndarray | None) -> np.ndarray:
    """(3,) shift applied to the reference so it sits beside the target (+y side), on the table."""
    default = np.array([0.4, 0.0, 0.0])
    rlo, rhi = bounds(ref_points, default)
    tlo, thi = bounds(tgt_points, default)
    rc, tc = (rlo + rhi) / 2, (tlo + thi) / 2
    dy = (thi[1] - tc[1]) + (rc[1] - rlo[1]) + SIDE_GAP
    return np.array([tc[0] - rc[0], tc[1] + dy - rc[1], 0.0])


def image_plane(width: int, height: int, cloud_lo: np.ndarray, cloud_hi: np.ndarray) -> ImagePlane:
    """Flat image in front of a cloud (toward +x), centred on it in y, 2 mm above the table."""
    rw = IMAGE_WIDTH_M
    rh = rw * height / width
    centre = np.array([cloud_hi[0] + 0.03 + rh / 2, (cloud_lo[1] + cloud_hi[1]) / 2, 0.002])
    return ImagePlane(width, height, rw, rh, R_IMAGE, centre)


def project_to_screen(camera: Any, p: np.ndarray) -> list[float] | None:
    """Normalised screen position (0..1, OpenCV: origin top-left) of world point p (3,) for a viser camera.

    None when the point is behind the camera.
    """
    from scipy.spatial.transform import Rotation

    w, x, y, z = (float(a) for a in camera.wxyz)
    R = Rotation.from_quat([x, y, z, w]).as_matrix()
    pc = R.T @ (np.asarray(p, dtype=np.float64) - np.asarray(camera.position, dtype=np.float64))
    if pc[2] <= 0:
        return None
    t = np.tan(float(camera.fov) / 2)
    return [0.5 + pc[0] / pc[2] / (2 * t * float(camera.aspect)), 0.5 + pc[1] / pc[2] / (2 * t)]
