"""Procedural objects for the eight classes, with keypoints and axes in the object frame.

``make_object(cls, variant_seed)`` builds one instance: a list of :class:`Part` s
(triangles plus material), named keypoints on the surface, and the ground-truth
axes. The object frame has z up and the object resting on the plane z = 0 (the
table), with the footprint centred on the origin. Sizes are metres and realistic:
a spatula is about 28 cm long, a mug about 9 cm tall.

Keypoints are defined by an anchor and a snapping rule, then snapped onto the mesh:

- ``down``: the first surface hit by a ray straight down through the anchor (top surfaces);
- ``closest``: the closest surface point to the anchor;
- ``air``: left where it is; for the two keypoints that are not on a surface by
  definition (the mug's ``center`` of the opening and the plate's ``hole`` centre).

Keypoint names and axes per class (``KEYPOINT_NAMES``, ``AXIS_NAMES``):

- spatula, whisk: handle, neck, tip; tip_dir = unit(tip - neck), handle_dir = unit(neck - handle)
- pan: center, handle, rim; surface_normal (up), scrape_dir = unit(center - handle) in the bottom plane
- mug: handle, rim, center, bottom; up, pour_axis = unit(cross(up, rim - center))
- bowl: center, rim; up
- screw: head, tip; screw_axis = the shaft centreline's direction, head to tip
- screwdriver: handle, tip; shaft_dir = the centreline's direction, handle to tip
- plate_hole: hole, corner; hole_axis (up)
"""

from __future__ import annotations

import colorsys
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import open3d as o3d

from gta_core.errors import SynthError
from gta_core.synth.mesh import (
    Z_TO_X,
    Material,
    Part,
    extrude,
    grid_surface,
    lathe,
    rigid,
    rot_y,
    tube,
)

CLASSES: tuple[str, ...] = ("spatula", "pan", "mug", "bowl", "whisk", "screw", "screwdriver", "plate_hole")

KEYPOINT_NAMES: dict[str, tuple[str, ...]] = {
    "spatula": ("handle", "neck", "tip"),
    "whisk": ("handle", "neck", "tip"),
    "pan": ("center", "handle", "rim"),
    "mug": ("handle", "rim", "center", "bottom"),
    "bowl": ("center", "rim"),
    "screw": ("head", "tip"),
    "screwdriver": ("handle", "tip"),
    "plate_hole": ("hole", "corner"),
}

AXIS_NAMES: dict[str, tuple[str, ...]] = {
    "spatula": ("tip_dir", "handle_dir"),
    "whisk": ("tip_dir", "handle_dir"),
    "pan": ("surface_normal", "scrape_dir"),
    "mug": ("up", "pour_axis"),
    "bowl": ("up",),
    "screw": ("screw_axis",),
    "screwdriver": ("shaft_dir",),
    "plate_hole": ("hole_axis",),
}

#: Tool-like classes lie at y in [+0.12, +0.25]; receiving classes at y in [-0.15, +0.02].
TOOL_CLASSES = frozenset({"spatula", "whisk", "mug", "screw", "screwdriver"})


@dataclass
class SynthObject:
    """One procedural object instance.

    Attributes:
        cls: the class name (one of ``CLASSES``).
        variant_seed: the seed that made it (same seed, same object).
        parts: the meshes with their materials, in the object frame (metres, z up, resting on z = 0).
        keypoints: name -> (3,) object-frame point in metres.
        on_surface: name -> whether the keypoint lies on the mesh surface (False only for
            the mug ``center`` and the plate ``hole``, which are centres of openings).
        params: the shape and colour parameters drawn for this instance (JSON-friendly).
        anchors: name -> (3,) object-frame anchor of each keypoint before it was snapped onto the
            surface. For the screw and the screwdriver these lie on the shaft's centreline, so the
            true shaft axes come from them (the snapped keypoints sit on the top surface, and a
            thick head or handle would tilt an axis through them by a few degrees).
    """

    cls: str
    variant_seed: int
    parts: list[Part]
    keypoints: dict[str, np.ndarray]
    on_surface: dict[str, bool]
    params: dict[str, Any] = field(default_factory=dict)
    anchors: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def vertices(self) -> np.ndarray:
        """(N, 3) all vertices, metres, object frame."""
        return np.concatenate([p.vertices for p in self.parts])

    def mesh(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All parts merged: vertices (N, 3), triangles (M, 3) int32, part index (M,) int32."""
        vs, fs, ids, off = [], [], [], 0
        for i, p in enumerate(self.parts):
            vs.append(p.vertices)
            fs.append(p.triangles + off)
            ids.append(np.full(len(p.triangles), i, dtype=np.int32))
            off += len(p.vertices)
        return np.concatenate(vs), np.concatenate(fs).astype(np.int32), np.concatenate(ids)

    def axes(self, T_world_object: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Ground-truth axes (unit (3,) vectors) from the keypoints, in the world frame of ``T_world_object``."""
        T = np.eye(4) if T_world_object is None else np.asarray(T_world_object, dtype=np.float64)
        kp = {n: T[:3, :3] @ p + T[:3, 3] for n, p in self.keypoints.items()}
        centre = {n: T[:3, :3] @ p + T[:3, 3] for n, p in self.anchors.items()} or None
        return axes_from_keypoints(self.cls, kp, up=T[:3, :3] @ np.array([0.0, 0.0, 1.0]), centreline=centre)

    def keypoints_world(self, T_world_object: np.ndarray) -> dict[str, np.ndarray]:
        T = np.asarray(T_world_object, dtype=np.float64)
        return {n: T[:3, :3] @ p + T[:3, 3] for n, p in self.keypoints.items()}

    def extent(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds (min (3,), max (3,)) in the object frame."""
        v = self.vertices
        return v.min(axis=0), v.max(axis=0)


def _unit(v: np.ndarray, what: str) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if not np.isfinite(n) or n < 1e-9:
        raise SynthError(f"synthetic ground truth: axis '{what}' is degenerate (zero length)")
    return v / n


def axes_from_keypoints(
    cls: str,
    kp: dict[str, np.ndarray],
    up: np.ndarray | None = None,
    centreline: dict[str, np.ndarray] | None = None,
) -> dict[str, np.ndarray]:
    """The class's ground-truth axes from its (world or object frame) keypoints; ``up`` is the object's up.

    ``centreline``: the keypoints' anchors on the shaft's centreline (:attr:`SynthObject.anchors`); when
    given, the screw's and the screwdriver's shaft axes are the centreline's direction (the physical
    axis), not the direction between the top-surface keypoints.
    """
    up = np.array([0.0, 0.0, 1.0]) if up is None else _unit(np.asarray(up, dtype=np.float64), "up")
    if centreline is not None and cls in ("screw", "screwdriver"):
        kp = {**kp, **centreline}
    if cls in ("spatula", "whisk"):
        return {
            "tip_dir": _unit(kp["tip"] - kp["neck"], "tip_dir"),
            "handle_dir": _unit(kp["neck"] - kp["handle"], "h"),
        }
    if cls == "pan":
        d = kp["center"] - kp["handle"]
        return {"surface_normal": up, "scrape_dir": _unit(d - np.dot(d, up) * up, "scrape_dir")}
    if cls == "mug":
        return {"up": up, "pour_axis": _unit(np.cross(up, kp["rim"] - kp["center"]), "pour_axis")}
    if cls == "bowl":
        return {"up": up}
    if cls == "screw":
        return {"screw_axis": _unit(kp["tip"] - kp["head"], "screw_axis")}
    if cls == "screwdriver":
        return {"shaft_dir": _unit(kp["tip"] - kp["handle"], "shaft_dir")}
    if cls == "plate_hole":
        return {"hole_axis": up}
    raise SynthError(f"unknown class '{cls}'; expected one of {', '.join(CLASSES)}")


# --------------------------------------------------------------------------- helpers


def _hsv(h: float, s: float, v: float) -> tuple[float, float, float]:
    r, g, b = colorsys.hsv_to_rgb(h % 1.0, min(max(s, 0.0), 1.0), min(max(v, 0.0), 1.0))
    return (float(r), float(g), float(b))


def _pick(rng: np.random.Generator, options: list[Any]) -> Any:
    return options[int(rng.integers(len(options)))]


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


STEEL = Material((0.62, 0.63, 0.66), "brushed", (0.5, 0.5, 0.52), 300.0, specular=0.6, shininess=60.0)


def _plastic(rng: np.random.Generator, dark_ok: bool = True) -> Material:
    choices = ["bright", "pastel"] + (["black"] if dark_ok else [])
    kind = _pick(rng, choices)
    h = _u(rng, 0, 1)
    if kind == "black":
        c = _hsv(h, 0.1, 0.12)
    elif kind == "pastel":
        c = _hsv(h, _u(rng, 0.25, 0.45), _u(rng, 0.8, 0.95))
    else:
        c = _hsv(h, _u(rng, 0.6, 0.9), _u(rng, 0.55, 0.85))
    return Material(c, "plain", specular=0.25, shininess=30.0, params={"kind": kind})


def _wood(rng: np.random.Generator) -> Material:
    c = _hsv(_u(rng, 0.06, 0.1), _u(rng, 0.45, 0.65), _u(rng, 0.45, 0.75))
    c2 = tuple(float(x) * 0.7 for x in c)
    return Material(c, "wood", c2, _u(rng, 150, 300), specular=0.08, shininess=10.0)


def _handle_material(rng: np.random.Generator) -> Material:
    return _pick(rng, [_wood, _plastic, _plastic])(rng)


def _rest_on_table(parts: list[Part], anchors: dict[str, np.ndarray]) -> tuple[list[Part], dict[str, np.ndarray]]:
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


def _finish(
    cls: str,
    seed: int,
    parts: list[Part],
    anchors: dict[str, tuple[np.ndarray, str]],
    params: dict[str, Any],
    rest: bool,
) -> SynthObject:
    pts = {k: np.asarray(a, dtype=np.float64) for k, (a, _) in anchors.items()}
    if rest:
        parts, pts = _rest_on_table(parts, pts)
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


def _P(v: np.ndarray, f: np.ndarray, m: Material, name: str, R: np.ndarray | None = None) -> Part:
    """A part built in its own frame (lathe axis z), optionally rotated into the object frame by ``R``."""
    p = Part(np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int32), m, name)
    return p if R is None else p.transformed(rigid(R))


# --------------------------------------------------------------------------- classes


def _spatula(rng: np.random.Generator, seed: int) -> SynthObject:
    total = _u(rng, 0.26, 0.31)
    Lb = _u(rng, 0.085, 0.12)
    wt = _u(rng, 0.06, 0.09)
    wn = _u(rng, 0.02, 0.03)
    n_exp = _pick(rng, [2.0, 4.0, 8.0])  # round paddle .. square turner
    thick = _u(rng, 0.0025, 0.004)
    e = min(_u(rng, 0.2, 0.5) * Lb, 0.045)
    xs = np.linspace(0, Lb - e, 24)
    s = np.clip(xs / (0.45 * Lb), 0, 1)
    h = wn / 2 + (wt / 2 - wn / 2) * (3 * s**2 - 2 * s**3)
    th = np.linspace(-np.pi / 2, np.pi / 2, 33)[1:-1]
    cap_x = Lb - e + e * np.sign(np.cos(th)) * np.abs(np.cos(th)) ** (2 / n_exp)
    cap_y = (wt / 2) * np.sign(np.sin(th)) * np.abs(np.sin(th)) ** (2 / n_exp)
    outline = np.concatenate([np.c_[xs, -h], np.c_[cap_x, cap_y], np.c_[xs[::-1], h[::-1]]])
    blade_m = _pick(
        rng,
        [STEEL, _plastic(rng), Material(_hsv(_u(rng, 0, 1), 0.6, 0.7), "plain", specular=0.15, shininess=15)],
    )
    parts = [_P(v, f, blade_m, "blade") for v, f in extrude(outline, 0.0, thick)]
    # neck: bends up from the blade, then the handle continues at a shallow angle
    rise = _u(rng, 0.015, 0.03)
    Ln = _u(rng, 0.03, 0.045)
    t = np.linspace(0, 1, 12)
    neck = np.c_[-Ln * t + 0.01, np.zeros_like(t), thick / 2 + rise * (3 * t**2 - 2 * t**3)]
    parts.append(_P(*tube(neck, 0.003, 10, ry=_u(rng, 0.006, 0.009)), blade_m, "neck"))
    Lh = total - Lb - Ln + 0.01
    ang = np.radians(_u(rng, 1, 6))
    hs = np.linspace(0, 1, 24)
    start = neck[-1]
    hp = start + np.c_[-Lh * hs * np.cos(ang), np.zeros_like(hs), Lh * hs * np.sin(ang)]
    hr = _u(rng, 0.006, 0.009)
    hw = _u(rng, 0.009, 0.013)
    style = _pick(rng, ["straight", "bulb", "taper"])
    prof = np.ones_like(hs)
    if style == "bulb":
        prof = 0.8 + 0.35 * np.sin(np.pi * hs**1.5)
    elif style == "taper":
        prof = 0.7 + 0.4 * hs
    prof = prof * np.sqrt(np.clip(1 - ((hs - 0.5) / 0.5) ** 8, 0.05, 1))  # rounded ends
    handle_m = _handle_material(rng)
    parts.append(_P(*tube(hp, hr * prof, 14, ry=hw * prof), handle_m, "handle"))
    grip = hp[int(0.55 * (len(hp) - 1))]
    anchors = {
        "handle": (grip, "down"),
        "neck": (np.array([0.006, 0.0, 0.0]), "down"),
        "tip": (np.array([Lb - 0.008, 0.0, 0.0]), "down"),
    }
    params = {"length": total, "blade_length": Lb, "blade_width": wt, "blade_shape": n_exp, "handle_style": style}
    # the blade lies flat on the table; the handle rises from the bend
    return _finish("spatula", seed, parts, anchors, params, rest=False)


def _whisk(rng: np.random.Generator, seed: int) -> SynthObject:
    total = _u(rng, 0.25, 0.31)
    Lh = _u(rng, 0.10, 0.13)
    rh = _u(rng, 0.010, 0.014)
    Lw = total - Lh
    R = _u(rng, 0.025, 0.036)
    n_loops = int(rng.integers(4, 8))
    wr = _u(rng, 0.0009, 0.0013)
    rn = 0.55 * rh
    style = _pick(rng, ["cylinder", "bulb", "flared"])
    zs = np.linspace(0, 1, 20)
    if style == "cylinder":
        rr = np.ones_like(zs)
    elif style == "bulb":
        rr = 0.85 + 0.3 * np.sin(np.pi * zs)
    else:
        rr = 0.8 + 0.35 * zs
    rr = rr * np.sqrt(np.clip(1 - ((zs - 0.5) / 0.5) ** 10, 0.0, 1))
    prof = np.c_[np.r_[0, rh * rr[1:-1], 0.7 * rh, 0], np.r_[-Lh, -Lh + zs[1:-1] * (Lh - 0.02), -0.004, 0]]
    prof[0, 1] = -Lh
    handle_m = _handle_material(rng)
    v, f = lathe(prof, 32)
    parts = [_P(v, f, handle_m, "handle", R=Z_TO_X)]
    fv, ff = lathe(np.array([[0, -0.022], [rh * 0.75, -0.022], [rh * 0.7, -0.002], [rn, 0.004], [0, 0.004]]), 32)
    parts.append(_P(fv, ff, STEEL, "ferrule", R=Z_TO_X))
    c = 0.6
    xi = np.linspace(0, 1, 40)
    r = np.where(
        xi <= c,
        rn + (R - rn) * np.sin(np.pi / 2 * np.clip(xi / c, 0, 1)),
        R * np.sqrt(np.clip(1 - ((xi - c) / (1 - c)) ** 2, 0, 1)),
    )
    for k in range(n_loops):
        phi = np.pi / 2 + np.pi * k / n_loops  # loop 0 lies in the vertical plane
        x = np.r_[xi, xi[::-1][1:]] * Lw
        rr2 = np.r_[r, -r[::-1][1:]]
        path = np.c_[x, rr2 * np.cos(phi), rr2 * np.sin(phi)]
        parts.append(_P(*tube(path, wr, 6), STEEL, f"wire{k}"))
    anchors = {
        "handle": (np.array([-0.5 * Lh, 0, 0]), "down"),
        "neck": (np.array([-0.01, 0, 0]), "down"),
        "tip": (np.array([Lw, 0, 0]), "tip_closest"),
    }
    params = {"length": total, "handle_length": Lh, "balloon_radius": R, "loops": n_loops, "handle_style": style}
    pts = {k: a for k, (a, _) in anchors.items()}
    parts, pts = _rest_on_table(parts, pts)
    # the tip is snapped from just above the crossing of the wires (after resting)
    anchors2 = {k: (pts[k], h) for k, (_, h) in anchors.items()}
    # the tip: on top of the vertical wire loop, just short of its far end
    anchors2["tip"] = (
        pts["tip"] - 0.004 * (pts["tip"] - pts["neck"]) / np.linalg.norm(pts["tip"] - pts["neck"]),
        "down",
    )
    return _finish("whisk", seed, parts, anchors2, params, rest=False)


def _pan(rng: np.random.Generator, seed: int) -> SynthObject:
    D = _u(rng, 0.20, 0.28)
    Rt = D / 2
    Rb = Rt * _u(rng, 0.72, 0.84)
    H = _u(rng, 0.035, 0.06)
    t = _u(rng, 0.003, 0.0045)
    rc = min(0.015, 0.5 * H)
    # outer profile: bottom, rounded corner, flared wall
    corner = [(Rb - rc + rc * np.sin(a), rc - rc * np.cos(a)) for a in np.linspace(0, np.pi / 2 * 0.6, 5)]
    wall = [(Rb + (Rt - Rb) * s, rc * 0.5 + (H - rc * 0.5) * s) for s in np.linspace(0.15, 1, 6)]
    outer = [(0.0, 0.0)] + corner + wall
    lip = [(Rt - t * 0.5, H + t * 0.35)]
    inner = [(r - t, z + (t if z < H * 0.5 else 0.0)) for r, z in reversed(outer[1:])]
    inner = [(max(r, 0.0), max(z, t * 1.2)) for r, z in inner] + [(0.0, t * 1.2)]
    prof = np.array(outer + lip + inner)
    # split outside / inside so they can have different finishes
    n_out = len(outer) + 1
    out_m = _pick(
        rng,
        [
            Material(_hsv(_u(rng, 0.95, 1.05), 0.75, 0.65), "plain", specular=0.3, shininess=40),
            Material((0.12, 0.12, 0.13), "plain", specular=0.3, shininess=30),
            STEEL,
            Material(_hsv(_u(rng, 0.05, 0.08), 0.7, 0.7), "brushed", (0.5, 0.3, 0.2), 300, 0.5, 50),
            Material(_hsv(_u(rng, 0.5, 0.65), 0.6, 0.55), "plain", specular=0.3, shininess=40),
        ],
    )
    in_m = _pick(
        rng,
        [
            Material((0.16, 0.16, 0.17), "speckle", (0.3, 0.3, 0.32), 900, specular=0.2, shininess=20),
            STEEL,
            Material((0.22, 0.2, 0.19), "speckle", (0.35, 0.33, 0.3), 600, specular=0.15, shininess=15),
        ],
    )
    v, f = lathe(prof[:n_out], 72)
    parts = [_P(v, f, out_m, "outside")]
    v, f = lathe(prof[n_out - 1 :], 72)
    parts.append(_P(v, f, in_m, "inside"))
    Lh = _u(rng, 0.15, 0.20)
    tilt = np.radians(_u(rng, 8, 22))
    hs = np.linspace(0, 1, 24)
    z0 = H * 0.7
    x0 = Rb + (Rt - Rb) * (z0 / H) - 0.004
    hp = np.c_[x0 + Lh * hs * np.cos(tilt), np.zeros_like(hs), z0 + Lh * hs * np.sin(tilt)]
    hr = _u(rng, 0.005, 0.008)
    hw = _u(rng, 0.009, 0.013)
    prof_h = (0.75 + 0.35 * hs) * np.sqrt(np.clip(1 - ((hs - 0.5) / 0.5) ** 10, 0.05, 1))
    parts.append(_P(*tube(hp, hr * prof_h, 12, ry=hw * prof_h), _handle_material(rng), "handle"))
    grip = hp[int(0.6 * (len(hp) - 1))]
    anchors = {
        "center": (np.array([0.0, 0.0, 0.0]), "down"),
        "handle": (grip, "down"),
        "rim": (np.array([Rt - t * 0.5, 0.0, 0.0]), "down"),
    }
    params = {"diameter": D, "height": H, "handle_length": Lh, "handle_tilt_deg": float(np.degrees(tilt))}
    return _finish("pan", seed, parts, anchors, params, rest=False)


def _mug(rng: np.random.Generator, seed: int) -> SynthObject:
    Ro = _u(rng, 0.036, 0.046)
    H = _u(rng, 0.085, 0.105)
    t = _u(rng, 0.004, 0.0055)
    tb = _u(rng, 0.006, 0.009)
    shape = _pick(rng, ["straight", "tapered", "barrel"])

    def r_at(z: float | np.ndarray) -> Any:
        s = np.asarray(z) / H
        if shape == "tapered":
            return Ro * (0.84 + 0.16 * s)
        if shape == "barrel":
            return Ro * (0.9 + 0.14 * np.sin(np.pi * s))
        return Ro * np.ones_like(s)

    zs = np.linspace(0.004, H, 14)
    outer = [(0.0, 0.0), (float(r_at(0)) - 0.003, 0.0), (float(r_at(0)), 0.003)] + [(float(r_at(z)), z) for z in zs]
    lip = [(float(r_at(H)) - t / 2, H + t * 0.4)]
    inner = [(float(r_at(z)) - t, max(z, tb)) for z in zs[::-1]] + [(0.0, tb)]
    prof = np.array(outer + lip + inner)
    body_c = _pick(
        rng,
        [_hsv(_u(rng, 0, 1), _u(rng, 0.5, 0.85), _u(rng, 0.5, 0.9)), _hsv(_u(rng, 0, 1), 0.05, 0.93), (0.1, 0.1, 0.12)],
    )
    pattern = _pick(rng, ["plain", "plain", "stripes", "dots"])
    c2 = _hsv(_u(rng, 0, 1), 0.3, 0.95)
    body_m = Material(body_c, pattern, c2, _u(rng, 40, 80), specular=0.45, shininess=50)
    in_m = Material(_pick(rng, [body_c, (0.92, 0.92, 0.9)]), "plain", specular=0.45, shininess=50)
    n_out = len(outer) + 1
    v, f = lathe(prof[:n_out], 64)
    parts = [_P(v, f, body_m, "body")]
    v, f = lathe(prof[n_out - 1 :], 64)
    parts.append(_P(v, f, in_m, "inside"))
    hstyle = _pick(rng, ["round", "square", "ear"])
    w = _u(rng, 0.022, 0.034)
    z_top = H * _u(rng, 0.75, 0.88)
    z_bot = H * _u(rng, 0.15, 0.32)
    zc, hz = (z_top + z_bot) / 2, (z_top - z_bot) / 2
    th = np.linspace(-np.pi / 2, np.pi / 2, 30)
    ex = 2.0 if hstyle == "round" else (6.0 if hstyle == "square" else 2.0)
    cx = np.sign(np.cos(th)) * np.abs(np.cos(th)) ** (2 / ex)
    cz = np.sign(np.sin(th)) * np.abs(np.sin(th)) ** (2 / ex)
    if hstyle == "ear":
        cx = cx * (1 + 0.35 * np.sin(th))
    zp = zc - hz * cz[::-1]
    xp = r_at(zp) - 0.003 + w * cx[::-1]
    path = np.c_[xp, np.zeros_like(xp), zp][::-1]  # from top to bottom
    hr = _u(rng, 0.004, 0.0055)
    parts.append(_P(*tube(path, _u(rng, 0.005, 0.007), 12, up=np.array([0, 1.0, 0]), ry=hr), body_m, "handle"))
    top_k = int(0.22 * (len(path) - 1))
    anchors = {
        "handle": (path[top_k] + np.array([0.0, 0.0, 0.02]), "closest"),
        "rim": (np.array([-(float(r_at(H)) - t / 2), 0.0, 0.0]), "down"),
        "center": (np.array([0.0, 0.0, H + t * 0.4]), "air"),
        "bottom": (np.array([0.0, 0.0, 0.0]), "down"),
    }
    params = {"radius": Ro, "height": H, "shape": shape, "handle_style": hstyle, "pattern": pattern}
    obj = _finish("mug", seed, parts, anchors, params, rest=False)
    return obj


def _bowl(rng: np.random.Generator, seed: int) -> SynthObject:
    R = _u(rng, 0.07, 0.09)
    H = _u(rng, 0.05, 0.075)
    Rf = R * _u(rng, 0.33, 0.45)
    hf = _u(rng, 0.006, 0.01)
    t = _u(rng, 0.004, 0.0055)
    e = _u(rng, 0.7, 1.6)
    th0 = float(np.arcsin(Rf / R))
    ths = np.linspace(th0, np.pi / 2, 16)
    outer = [(0.0, 0.0), (Rf * 0.95, 0.0), (Rf, 0.003)]
    outer += [(R * np.sin(a), H - (H - hf) * np.cos(a) ** e) for a in ths]
    lip = [(R - t / 2, H + t * 0.35)]
    ths_i = np.linspace(np.pi / 2, 0, 18)
    inner = [((R - t) * np.sin(a), H - (H - hf - t) * np.cos(a) ** e) for a in ths_i]
    prof = np.array(outer + lip + inner)
    c = _hsv(_u(rng, 0, 1), _u(rng, 0.1, 0.8), _u(rng, 0.55, 0.95))
    pattern = _pick(rng, ["plain", "rings", "speckle"])
    c2 = _hsv(_u(rng, 0, 1), 0.6, 0.5)
    out_m = Material(c, pattern, c2, _u(rng, 30, 60), specular=0.35, shininess=40)
    in_m = Material(_pick(rng, [c, (0.93, 0.92, 0.88)]), "plain", specular=0.35, shininess=40)
    n_out = len(outer) + 1
    v, f = lathe(prof[:n_out], 72)
    parts = [_P(v, f, out_m, "outside")]
    v, f = lathe(prof[n_out - 1 :], 72)
    parts.append(_P(v, f, in_m, "inside"))
    anchors = {"center": (np.zeros(3), "down"), "rim": (np.array([R - t / 2, 0.0, 0.0]), "down")}
    params = {"radius": R, "height": H, "foot_radius": Rf, "curve": e, "pattern": pattern}
    return _finish("bowl", seed, parts, anchors, params, rest=False)


def _screw(rng: np.random.Generator, seed: int) -> SynthObject:
    L = _u(rng, 0.06, 0.08)
    rM = _u(rng, 0.0045, 0.0055)
    rm = rM * _u(rng, 0.75, 0.82)
    pitch = _u(rng, 0.0025, 0.0035)
    Lt = _u(rng, 0.006, 0.009)
    head = _pick(rng, ["pan", "hex", "flat"])
    hh = _u(rng, 0.005, 0.0065)
    rh = _u(rng, 0.0078, 0.0095)
    mat = _pick(
        rng,
        [
            STEEL,
            Material((0.78, 0.68, 0.35), "brushed", (0.6, 0.5, 0.2), 300, 0.6, 60),
            Material((0.16, 0.16, 0.17), "brushed", (0.1, 0.1, 0.1), 300, 0.5, 50),
            Material((0.8, 0.62, 0.35), "brushed", (0.6, 0.45, 0.25), 300, 0.6, 60),
        ],
    )
    Ls = L - hh
    zs = np.arange(0.0, Ls + 1e-9, pitch / 8)
    zs[-1] = Ls

    def rf(k: np.ndarray, phi: np.ndarray) -> np.ndarray:
        z = zs[np.clip(k, 0, len(zs) - 1)]
        frac = np.mod(z / pitch + phi / (2 * np.pi), 1.0)
        tri = 1 - np.abs(2 * frac - 1)
        r = rm + (rM - rm) * tri
        taper = np.clip(z / Lt, 0, 1)
        return r * (0.15 + 0.85 * taper) * np.where(z <= 1e-9, 0.0, 1.0)

    v, f = lathe(np.c_[np.ones_like(zs), zs], 32, rf)
    parts = [_P(v, f, mat, "shaft", R=Z_TO_X)]
    if head == "hex":
        ang = np.linspace(0, 2 * np.pi, 7)[:-1]
        for v, f in extrude(np.c_[rh * np.cos(ang), rh * np.sin(ang)], Ls, L):
            parts.append(_P(v, f, mat, "head", R=Z_TO_X))
    else:
        if head == "pan":
            hp = [(rm, Ls), (rh, Ls), (rh, Ls + hh * 0.45)]
            hp += [(rh * np.cos(a), Ls + hh * 0.45 + hh * 0.55 * np.sin(a)) for a in np.linspace(0.3, np.pi / 2, 6)]
        else:
            hp = [(rm, Ls), (rh, L - 0.0012), (rh, L), (0.0, L)]
        hp[-1] = (0.0, L)
        v, f = lathe(np.array(hp), 40)
        slot_m = Material(mat.color, "slot", tuple(0.25 * c for c in mat.color), 1.0, mat.specular, mat.shininess)
        slot_m.params = {"axis": "x", "width": 0.0012, "length": rh * 1.6, "cross": bool(rng.integers(2))}
        part = _P(v, f, slot_m, "head", R=Z_TO_X)
        parts.append(part)
    # head: centre of the head's end face (on the axis); tip: top of the point, 2.5 mm from its end
    anchors = {"head": (np.array([L + 0.003, 0, 0]), "closest"), "tip": (np.array([0.0025, 0, 0]), "down")}
    params = {"length": L, "diameter": 2 * rM, "pitch": pitch, "head": head}
    return _finish("screw", seed, parts, anchors, params, rest=True)


def _screwdriver(rng: np.random.Generator, seed: int) -> SynthObject:
    total = _u(rng, 0.18, 0.23)
    Lh = _u(rng, 0.085, 0.11)
    rh = _u(rng, 0.013, 0.017)
    Ls = total - Lh
    rs = _u(rng, 0.0025, 0.0035)
    tip = _pick(rng, ["slotted", "phillips"])
    zs = np.linspace(0, Ls, 40)

    def rf(k: np.ndarray, phi: np.ndarray) -> np.ndarray:
        z = zs[np.clip(k, 0, len(zs) - 1)]
        s = np.clip(z / 0.012, 0, 1)
        if tip == "slotted":
            a = 1.0 + 0.5 * (1 - s)
            b = 0.25 + 0.75 * s
            return 1 / np.sqrt((np.cos(phi) / a) ** 2 + (np.sin(phi) / b) ** 2)
        return (0.3 + 0.7 * s) * (1 - 0.35 * (1 - s) * np.abs(np.cos(2 * phi)) ** 4) + 0 * phi

    prof = np.c_[np.full_like(zs, rs), zs]
    prof[0, 0] = rs * (0.9 if tip == "slotted" else 0.15)
    v, f = lathe(prof, 24, rf)
    parts = [_P(v, f, STEEL, "shaft", R=Z_TO_X)]
    flutes = int(rng.integers(0, 2)) * int(rng.integers(5, 9))
    hz = np.linspace(0, 1, 30)
    style = _pick(rng, ["straight", "bulb"])
    rr = np.where(hz < 0.12, 0.55 + 0.45 * hz / 0.12, 1.0)
    if style == "bulb":
        rr = rr * (0.9 + 0.15 * np.sin(np.pi * hz))
    rr = rr * np.sqrt(np.clip(1 - ((hz - 0.5) / 0.5) ** 12, 0.0, 1))
    hprof = np.c_[rh * rr, Ls - 0.005 + hz * Lh]
    hprof[0, 0] = rs * 1.5

    def fl(k: np.ndarray, phi: np.ndarray) -> np.ndarray:
        return 1 - 0.09 * np.maximum(0, np.cos(flutes * phi)) ** 2 if flutes else np.ones(np.broadcast(k, phi).shape)

    v, f = lathe(hprof, 48, fl)
    hm = _plastic(rng, dark_ok=True)
    hm.pattern = _pick(rng, ["plain", "stripes"])
    hm.color2 = _hsv(_u(rng, 0, 1), 0.8, 0.3)
    hm.scale = _u(rng, 25, 45)
    parts.append(_P(v, f, hm, "handle", R=Z_TO_X))
    anchors = {
        "handle": (np.array([Ls + 0.5 * Lh, 0, 0]), "down_after_rest"),
        "tip": (np.array([0.003, 0, 0]), "down_after_rest"),  # top of the blade, 3 mm from its end
    }
    params = {"length": total, "handle_length": Lh, "handle_radius": rh, "tip": tip, "flutes": flutes}
    pts = {k: a for k, (a, _) in anchors.items()}
    parts, pts = _rest_on_table(parts, pts)
    anchors2 = {"handle": (pts["handle"], "down"), "tip": (pts["tip"], "down")}
    return _finish("screwdriver", seed, parts, anchors2, params, rest=False)


def _plate_hole(rng: np.random.Generator, seed: int) -> SynthObject:
    Sx = _u(rng, 0.13, 0.17)
    Sy = Sx * _u(rng, 0.9, 1.1)
    T = _u(rng, 0.012, 0.018)
    rhole = _u(rng, 0.0065, 0.009)
    hx = _u(rng, -1, 1) * max(Sx / 2 - 0.045, 0.0)
    hy = _u(rng, -1, 1) * max(Sy / 2 - 0.045, 0.0)
    c = np.array([hx, hy])
    base = np.linspace(-np.pi, np.pi, 72, endpoint=False)
    corners = np.arctan2(np.array([Sy, Sy, -Sy, -Sy]) / 2 - hy, np.array([Sx, -Sx, -Sx, Sx]) / 2 - hx)
    ang = np.unique(np.r_[base, corners])
    d = np.c_[np.cos(ang), np.sin(ang)]
    with np.errstate(divide="ignore"):
        tx = np.where(d[:, 0] > 0, (Sx / 2 - hx) / d[:, 0], (-Sx / 2 - hx) / d[:, 0])
        ty = np.where(d[:, 1] > 0, (Sy / 2 - hy) / d[:, 1], (-Sy / 2 - hy) / d[:, 1])
    tt = np.minimum(np.abs(tx), np.abs(ty))
    rect = c + d * tt[:, None]
    circ = c + d * rhole
    mat = _pick(
        rng,
        [
            _wood(rng),
            Material((0.75, 0.76, 0.78), "brushed", (0.6, 0.6, 0.62), 250, 0.5, 40),
            Material(_hsv(_u(rng, 0, 1), 0.7, 0.75), "plain", specular=0.35, shininess=50),
            Material((0.35, 0.36, 0.38), "speckle", (0.5, 0.5, 0.5), 500, 0.2, 20),
        ],
    )
    parts = []
    for z in (T, 0.0):
        rows = np.stack([circ + (rect - circ) * s for s in np.linspace(0, 1, 4)])
        pts = np.concatenate([rows, np.full(rows.shape[:2] + (1,), z)], axis=2)
        v, f = grid_surface(pts, wrap=True)
        parts.append(_P(v, f, mat, "top" if z > 0 else "bottom"))
    cornersxy = np.array([[Sx, Sy], [-Sx, Sy], [-Sx, -Sy], [Sx, -Sy]]) / 2
    for i in range(4):
        a, b = cornersxy[i], cornersxy[(i + 1) % 4]
        v = np.array([[*a, 0], [*b, 0], [*b, T], [*a, T]])
        parts.append(_P(v, np.array([[0, 1, 2], [0, 2, 3]]), mat, f"side{i}"))
    hole_m = Material(tuple(0.6 * x for x in mat.color), "plain", specular=0.1, shininess=10)
    v, f = lathe(np.array([[rhole, 0.0], [rhole, T]]), 48)
    parts.append(_P(v + np.r_[c, 0], f, hole_m, "hole"))
    anchors = {
        "hole": (np.array([hx, hy, T]), "air"),
        "corner": (np.array([Sx / 2 - 0.005, Sy / 2 - 0.005, 0.0]), "down"),
    }
    params = {"size": [Sx, Sy], "thickness": T, "hole_diameter": 2 * rhole, "hole_offset": [hx, hy]}
    return _finish("plate_hole", seed, parts, anchors, params, rest=False)


_BUILDERS: dict[str, Callable[[np.random.Generator, int], SynthObject]] = {
    "spatula": _spatula,
    "pan": _pan,
    "mug": _mug,
    "bowl": _bowl,
    "whisk": _whisk,
    "screw": _screw,
    "screwdriver": _screwdriver,
    "plate_hole": _plate_hole,
}


def check_class(cls: str) -> str:
    """Return ``cls`` if it is a known class, else raise :class:`SynthError` listing the classes."""
    if cls not in _BUILDERS:
        raise SynthError(f"unknown class '{cls}'; expected one of: {', '.join(CLASSES)}")
    return cls


def class_seed(cls: str) -> int:
    """A stable per-class integer (independent of which classes are generated together)."""
    return zlib.crc32(cls.encode("utf-8"))


def make_object(cls: str, variant_seed: int) -> SynthObject:
    """Build one instance of ``cls``; the same ``(cls, variant_seed)`` always gives the same object.

    Raises:
        SynthError: for an unknown class.
    """
    check_class(cls)
    rng = np.random.default_rng([class_seed(cls), int(variant_seed) & 0xFFFFFFFF])
    obj = _BUILDERS[cls](rng, int(variant_seed))
    obj.params = {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in obj.params.items()}
    return obj
