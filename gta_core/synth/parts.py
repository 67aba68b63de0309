"""Shared pieces of the procedural builders: colours, materials, resting on the table, snapping keypoints."""

from __future__ import annotations

import colorsys
from typing import Any

import numpy as np
import open3d as o3d

from gta_core.errors import SynthError
from gta_core.synth.classes import KEYPOINT_NAMES, SynthObject
from gta_core.synth.mesh import Material, Part, rigid, rot_y


def hsv(h: float, s: float, v: float) -> tuple[float, float, float]:
    r, g, b = colorsys.hsv_to_rgb(h % 1.0, min(max(s, 0.0), 1.0), min(max(v, 0.0), 1.0))
    return (float(r), float(g), float(b))


def pick(rng: np.random.Generator, options: list[Any]) -> Any:
    return options[int(rng.integers(len(options)))]


def uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


STEEL = Material((0.62, 0.63, 0.66), "brushed", (0.5, 0.5, 0.52), 300.0, specular=0.6, shininess=60.0)


def plastic(rng: np.random.Generator, dark_ok: bool = True) -> Material:
    choices = ["bright", "pastel"] + (["black"] if dark_ok else [])
    kind = pick(rng, choices)
    h = uniform(rng, 0, 1)
    if kind == "black":
        c = hsv(h, 0.1, 0.12)
    elif kind == "pastel":
        c = hsv(h, uniform(rng, 0.25, 0.45), uniform(rng, 0.8, 0.95))
    else:
        c = hsv(h, uniform(rng, 0.6, 0.9), uniform(rng, 0.55, 0.85))
    return Material(c, "plain", specular=0.25, shininess=30.0, params={"kind": kind})


def wood(rng: np.random.Generator) -> Material:
    c = hsv(uniform(rng, 0.06, 0.1), uniform(rng, 0.45, 0.65), uniform(rng, 0.45, 0.75))
    c2 = tuple(float(x) * 0.7 for x in c)
    return Material(c, "wood", c2, uniform(rng, 150, 300), specular=0.08, shininess=10.0)


def handle_material(rng: np.random.Generator) -> Material:
    return pick(rng, [wood, plastic, plastic])(rng)


def rest_on_table(parts: list[Part], anchors: dict[str, np.ndarray]) -> tuple[list[Part], dict[str, np.ndarray]]:
    """Tip a long object (along x) about y until it rests on the plane z = 0 stably.

    Finds the lower convex-hull edge of the x-z silhouette under the centre of mass
    (area-weighted) and rotates that edge flat.
    """
    from scipy.spatial import ConvexHull

    v = np.concatenate([p.vertices for p in parts])
    cents, areas = [], []
    for p in parts:
        a, b, c = (p.vertices[p.triangles[:, i]] for i in range(3))
        cents.append((a + b + c) / 3)
        areas.append(0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1))
    com = (np.concatenate(cents) * np.concatenate(areas)[:, None]).sum(0) / np.concatenate(areas).sum()
    xz = v[:, [0, 2]]
    hull = ConvexHull(xz)
    best, best_angle = None, 0.0
    for simplex in hull.simplices:
        p, q = xz[simplex[0]], xz[simplex[1]]
        d = q - p
        if abs(d[0]) < 1e-9:
            continue
        a = float(np.arctan2(d[1], d[0]))
        if a > np.pi / 2:
            a -= np.pi
        if a < -np.pi / 2:
            a += np.pi
        R = rot_y(a)
        zz = xz @ R[[0, 2]][:, [0, 2]].T
        pr = np.stack([p, q]) @ R[[0, 2]][:, [0, 2]].T
        if pr[:, 1].mean() > zz[:, 1].min() + 1e-6:
            continue  # not a bottom edge in this orientation
        cx = (R @ com)[0]
        if pr[:, 0].min() - 1e-6 <= cx <= pr[:, 0].max() + 1e-6 and (best is None or abs(a) < abs(best_angle)):
            best, best_angle = simplex, a
    T = rigid(rot_y(best_angle)) if best is not None else np.eye(4)
    return [p.transformed(T) for p in parts], {k: T[:3, :3] @ a for k, a in anchors.items()}


def finish(
    cls: str,
    seed: int,
    parts: list[Part],
    anchors: dict[str, tuple[np.ndarray, str]],
    params: dict[str, Any],
    rest: bool,
) -> SynthObject:
    pts = {k: np.asarray(a, dtype=np.float64) for k, (a, _) in anchors.items()}
    if rest:
        parts, pts = rest_on_table(parts, pts)
    v = np.concatenate([p.vertices for p in parts])
    lo, hi = v.min(axis=0), v.max(axis=0)
    shift = np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    T = rigid(None, shift)
    parts = [p.transformed(T) for p in parts]
    pts = {k: a + shift for k, a in pts.items()}
    # Snap keypoints onto the surface.
    verts = np.concatenate([p.vertices for p in parts]).astype(np.float32)
    tris, off = [], 0
    for p in parts:
        tris.append(p.triangles + off)
        off += len(p.vertices)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(verts), o3d.core.Tensor(np.concatenate(tris).astype(np.uint32)))
    keypoints: dict[str, np.ndarray] = {}
    on_surface: dict[str, bool] = {}
    for name, (_, how) in anchors.items():
        a = pts[name]
        if how == "down":
            ray = np.array([[a[0], a[1], 1.0, 0.0, 0.0, -1.0]], dtype=np.float32)
            t = float(scene.cast_rays(o3d.core.Tensor(ray))["t_hit"].numpy()[0])
            if not np.isfinite(t):
                raise SynthError(f"{cls} (seed {seed}): keypoint '{name}' anchor misses the mesh")
            keypoints[name] = np.array([a[0], a[1], 1.0 - t])
            on_surface[name] = True
        elif how == "closest":
            q = o3d.core.Tensor(a[None].astype(np.float32))
            keypoints[name] = scene.compute_closest_points(q)["points"].numpy()[0].astype(np.float64)
            on_surface[name] = True
        elif how.startswith("closest:"):
            keypoints[name] = _closest_on_part(parts, how.split(":", 1)[1], a, cls, seed)
            on_surface[name] = True
        else:
            keypoints[name] = a
            on_surface[name] = False
    order = KEYPOINT_NAMES[cls]
    return SynthObject(
        cls,
        seed,
        parts,
        {k: keypoints[k] for k in order},
        {k: on_surface[k] for k in order},
        params,
        {k: pts[k] for k in order},
    )


def _closest_on_part(parts: list[Part], part: str, a: np.ndarray, cls: str, seed: int) -> np.ndarray:
    """The closest surface point to ``a`` on the parts named ``part`` (``closest:<part>``)."""
    mine = [p for p in parts if p.name == part]
    if not mine:
        raise SynthError(f"{cls} (seed {seed}): no part named '{part}' to snap a keypoint onto")
    scene = o3d.t.geometry.RaycastingScene()
    for p in mine:
        scene.add_triangles(
            o3d.core.Tensor(p.vertices.astype(np.float32)), o3d.core.Tensor(p.triangles.astype(np.uint32))
        )
    q = o3d.core.Tensor(a[None].astype(np.float32))
    return scene.compute_closest_points(q)["points"].numpy()[0].astype(np.float64)


def make_part(v: np.ndarray, f: np.ndarray, m: Material, name: str, R: np.ndarray | None = None) -> Part:
    """A part built in its own frame (lathe axis z), optionally rotated into the object frame by ``R``."""
    p = Part(np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int32), m, name)
    return p if R is None else p.transformed(rigid(R))
