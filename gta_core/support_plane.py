"""The support plane of an RGB-D frame's cloud: RANSAC planes (Open3D), refit on the pixels, and the choice among
them (:func:`fit_support_plane`), for :func:`gta_core.parsing.parse_scene`."""

from __future__ import annotations

from typing import Any

import numpy as np


def subsample(pcd: Any, n: int) -> Any:
    """Every k-th point of a cloud, for at most about ``n`` points (RANSAC needs no more)."""
    k = max(1, len(pcd.points) // n)
    return pcd.uniform_down_sample(k) if k > 1 else pcd


def _extent(points: np.ndarray, n: np.ndarray) -> float:
    """The smaller of the two in-plane extents (5th to 95th percentile, metres) of points on a plane."""
    if len(points) < 10:
        return 0.0
    a = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    q = points @ np.stack([a, b], axis=1)
    ext = np.percentile(q, 95, axis=0) - np.percentile(q, 5, axis=0)
    return float(ext.min())


def refine_plane(
    points: np.ndarray, n: np.ndarray, d: float, dist: float, rounds: int = 12
) -> tuple[np.ndarray, float]:
    """Least-squares refits of a RANSAC plane on its inliers among ``points``, until the inliers stop changing:
    first those within 3 ``dist``, then 2, then ``dist``.

    Open3D's RANSAC runs its iterations in parallel threads, so its plane varies a little from run to run. A
    refit within ``dist`` alone can rest on any of several planes a few tenths of a degree apart (points at the
    band's edge go in or out), depending on that start; the wide bands first pull every nearby start to one
    plane, so the parse is the same every time.
    """
    c0 = points.mean(axis=0)
    q = points - c0  # centred: the running second moments below keep their precision
    d = d + float(n @ c0)
    held = np.zeros(len(q), dtype=bool)  # the points the running sums hold
    s1, s2 = np.zeros(3), np.zeros((3, 3))
    for band in (3.0 * dist, 2.0 * dist, dist):
        last = None
        for _ in range(rounds):
            sel = np.abs(q @ n + d) < band
            k = int(sel.sum())
            if k < 3 or (last is not None and np.array_equal(sel, last)):
                break
            last = sel
            # Between rounds a few points cross the band's edge: update the sums by those alone.
            add, rem = q[sel & ~held], q[held & ~sel]
            s1 += add.sum(axis=0) - rem.sum(axis=0)
            s2 += add.T @ add - rem.T @ rem
            held = sel
            c = s1 / k
            m = np.linalg.eigh(s2 - k * np.outer(c, c))[1][:, 0]  # the least-variance direction
            m = m if float(m @ n) > 0 else -m
            n, d = m, -float(m @ c)
    return n, d - float(n @ c0)


def fit_support_plane(
    pcd: Any, pixels: np.ndarray, up_prior: np.ndarray | None, cfg: dict[str, Any]
) -> tuple[np.ndarray, float] | None:
    """The support plane (unit normal toward the camera, offset) in camera coordinates, or None.

    Up to ``plane_tries`` planes are found, largest first, each after removing the previous one's inliers.
    Of those that hold ``plane_min_fraction`` of the valid *pixels* (``pixels``: (N, 3) camera points of a
    subsample of them; voxel counts would favour far surfaces) and face the right way (the world-up prior, or
    the camera), the one with the most pixels wins, unless a plane parallel to it lies more than 25 cm nearer the
    camera: a table rather than the floor beyond it.
    """
    import open3d as o3d

    n_all = len(pcd.points)
    pixels = np.ascontiguousarray(pixels)  # a strided subsample: every refit round reads it whole
    rest = pcd
    found: list[tuple[float, float, np.ndarray]] = []
    for _ in range(int(cfg["plane_tries"])):
        if len(rest.points) < max(3, 0.02 * n_all):
            break
        try:
            o3d.utility.random.seed(0)
        except AttributeError:  # pragma: no cover - older open3d
            pass
        model, inl = rest.segment_plane(distance_threshold=cfg["plane_distance"], ransac_n=3, num_iterations=500)
        if len(inl) < 3:
            break
        n = np.asarray(model[:3], dtype=np.float64)
        d = float(model[3])
        s = float(np.linalg.norm(n))
        n, d = n / s, d / s
        if d < 0:  # the camera (origin) on the positive side
            n, d = -n, -d
        n, d = refine_plane(pixels, n, d, float(cfg["plane_distance"]))
        if up_prior is not None:
            ok = float(n @ up_prior) > np.cos(np.radians(cfg["max_tilt_deg"]))
        else:
            # Without a pose the table is seen from above: its normal points back along the optical axis.
            ok = float(n[2]) < -0.2
        on = np.abs(pixels @ n + d) < cfg["plane_distance"]
        frac = float(np.mean(on))
        if ok and frac >= cfg["plane_min_fraction"] and _extent(pixels[on], n) >= cfg["plane_min_extent"]:
            found.append((frac, d, n))
        rest = rest.select_by_index(inl, invert=True)
    if not found:
        return None
    _, _, n_big = max(found, key=lambda f: f[0])
    _, d_big, _ = max(found, key=lambda f: f[0])
    # A table above a floor: parallel, and at least a table's height nearer (not an object's flat top).
    parallel = [
        f for f in found if float(f[2] @ n_big) > np.cos(np.radians(10.0)) and (f[1] == d_big or f[1] < d_big - 0.25)
    ]
    _, d, n = min(parallel, key=lambda f: f[1])
    return n, d


__all__ = ["fit_support_plane", "refine_plane", "subsample"]
