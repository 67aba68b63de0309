"""Ray-cast renderer for synthetic RGB-D frames (open3d ``RaycastingScene``).

One ray per pixel centre hits the table plane (z = 0) or an object. Colour is
Lambert plus ambient plus a Blinn-Phong highlight, with cast shadows (a second ray
cast toward the light) and procedural patterns. Depth models an Intel RealSense
D405:

- noise with standard deviation ``sigma0 + k * z**2`` (z the camera depth, metres),
  plus a smooth spatially-correlated part;
- holes where the surface is seen at a grazing angle;
- holes in the stereo occlusion shadow beside foreground edges (left imager is the
  reference, 18 mm baseline), and some on the far side of depth edges;
- a few random speckle holes; quantised to ``depth_scale`` (0.1 mm) uint16.

Intrinsics (:func:`d405_intrinsics`): the D405's 848x480 mode has fx = fy = 426.6
and cx = 434.6. The 640x480 mode keeps the 480 rows, so it is modelled as a
horizontal crop with the same focal length: fx = fy = 426.6, cx = 330.6 (the native
principal-point offset of +11.1 px from the image centre is kept), cy = 239.5. Other
sizes scale the focal length and the offset by ``height / 480``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
import open3d as o3d

from gta_core.errors import SynthError
from gta_core.scene import Camera, Frame
from gta_core.synth.mesh import Material, vertex_normals
from gta_core.synth.objects import SynthObject

#: metres per depth unit in the written depth.png (the D405 default of 0.1 mm).
DEPTH_SCALE = 1e-4
#: keypoint visibility tolerance: the camera ray must hit within this distance (m).
VISIBILITY_TOL = 0.002
_INVALID = 4294967295


def d405_intrinsics(width: int = 640, height: int = 480, fx_scale: float = 1.0) -> np.ndarray:
    """(3, 3) D405-like intrinsics for ``width`` x ``height`` (see the module docstring)."""
    s = height / 480.0
    f = 426.6 * s * fx_scale
    return np.array([[f, 0.0, (width - 1) / 2 + 11.1 * s], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


def look_at(eye: np.ndarray, target: np.ndarray, roll: float = 0.0) -> np.ndarray:
    """(4, 4) OpenCV camera pose (x right, y down, z forward) at ``eye`` looking at ``target``.

    Image "up" is world +z as far as possible; ``roll`` (radians) turns about the view axis.
    """
    eye = np.asarray(eye, dtype=np.float64)
    f = np.asarray(target, dtype=np.float64) - eye
    n = np.linalg.norm(f)
    if n < 1e-9:
        raise SynthError("camera: eye and target coincide")
    f /= n
    r = np.cross(f, [0.0, 0.0, 1.0])
    if np.linalg.norm(r) < 1e-6:
        r = np.array([0.0, -1.0, 0.0])
    r /= np.linalg.norm(r)
    d = np.cross(f, r)
    c, s = np.cos(roll), np.sin(roll)
    r, d = c * r + s * d, -s * r + c * d
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = r, d, f, eye
    return T


def orbit_camera(
    target: np.ndarray,
    distance: float,
    elevation: float,
    azimuth: float,
    roll: float = 0.0,
    width: int = 640,
    height: int = 480,
    fx_scale: float = 1.0,
) -> Camera:
    """A D405-like camera ``distance`` metres from ``target`` at ``elevation`` above the table.

    ``azimuth`` (radians) 0 puts the camera on the robot's side (-x of the target) looking toward +x.
    """
    target = np.asarray(target, dtype=np.float64)
    off = np.array([-np.cos(azimuth) * np.cos(elevation), -np.sin(azimuth) * np.cos(elevation), np.sin(elevation)])
    T = look_at(target + distance * off, target, roll)
    return Camera(width, height, d405_intrinsics(width, height, fx_scale), DEPTH_SCALE, T)


@dataclass
class SceneObject:
    """An object placed in the world: ``pose`` is the (4, 4) T_world_object."""

    obj: SynthObject
    pose: np.ndarray


@dataclass
class Look:
    """Lighting, table and sensor appearance of a frame.

    Attributes:
        light_dir: (3,) unit vector toward the (directional) light, world frame.
        light: diffuse intensity; ambient: ambient intensity.
        shadows: cast shadows from the light.
        table: "wood", "tiles", "cloth" or "plain"; table_color / table_color2: its colours (0..1).
        background: colour of rays that miss everything.
        exposure: overall gain; color_noise: std of the per-pixel colour noise (0..255 units);
        blur: std (pixels) of the lens blur.
        noise_k: depth noise std growth (1/m), std = noise_sigma0 + noise_k * z**2 (m).
    """

    light_dir: tuple[float, float, float] = (-0.3, 0.2, 0.93)
    light: float = 0.8
    ambient: float = 0.35
    shadows: bool = True
    table: str = "wood"
    table_color: tuple[float, float, float] = (0.55, 0.42, 0.3)
    table_color2: tuple[float, float, float] = (0.4, 0.3, 0.2)
    background: tuple[float, float, float] = (0.25, 0.25, 0.27)
    exposure: float = 1.0
    color_noise: float = 0.5
    blur: float = 0.0
    noise_sigma0: float = 0.0002
    noise_k: float = 0.004
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass
class KeypointGT:
    """Ground truth of one keypoint in one frame: pixel [u, v], world point (3,), camera depth z (m)."""

    pixel: np.ndarray
    point: np.ndarray
    visible: bool
    on_surface: bool
    z: float


@dataclass
class Render:
    """The output of :func:`render`.

    Attributes:
        frame: the colour (and, when asked, noisy depth) frame.
        instance: (H, W) int16: -1 nothing, 0 table, i + 1 the i-th scene object.
        depth_true: (H, W) float32 noise-free camera depth in metres (0 where nothing is hit).
        keypoints: per scene object, name -> :class:`KeypointGT`.
    """

    frame: Frame
    instance: np.ndarray
    depth_true: np.ndarray
    keypoints: list[dict[str, KeypointGT]]


# --------------------------------------------------------------------------- noise


class _Noise:
    """Smooth periodic value noise, sampled from a seeded 2D texture (deterministic and fast).

    3D points are projected onto two oblique axes before the lookup, which is enough
    for surface textures. One lattice cell is ``1 / freq`` metres.
    """

    CELLS = 32
    TEXELS = 8  # texels per lattice cell

    def __init__(self, seed: int) -> None:
        g = np.random.default_rng(seed).random((self.CELLS, self.CELLS)).astype(np.float32)
        n = self.CELLS * self.TEXELS
        big = cv2.resize(np.tile(g, (3, 3)), (3 * n, 3 * n), interpolation=cv2.INTER_CUBIC)
        self.tex = np.ascontiguousarray(big[n : 2 * n, n : 2 * n])

    def sample2(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Noise at lattice coordinates (u, v) (N,) -> (N,) in about [0, 1]."""
        n = len(u)
        if n == 0:
            return np.zeros(0)
        cols = 1024
        rows = -(-n // cols)
        mu = np.zeros(rows * cols, np.float32)
        mv = np.zeros(rows * cols, np.float32)
        size = self.CELLS * self.TEXELS
        mu[:n] = np.mod(u * self.TEXELS, size)
        mv[:n] = np.mod(v * self.TEXELS, size)
        out = cv2.remap(
            self.tex, mu.reshape(rows, cols), mv.reshape(rows, cols), cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP
        )
        return out.reshape(-1)[:n].astype(np.float64)

    def __call__(self, p: np.ndarray, freq: float) -> np.ndarray:
        q = np.asarray(p, dtype=np.float64).reshape(-1, 3) * freq
        return self.sample2(q[:, 0] + 0.577 * q[:, 2], q[:, 1] - 0.577 * q[:, 2] + 0.31 * q[:, 0])

    def fbm(self, p: np.ndarray, freq: float, octaves: int = 3) -> np.ndarray:
        out, amp, tot = np.zeros(len(p)), 1.0, 0.0
        for o in range(octaves):
            out += amp * self(p + 7.31 * o, freq * 2**o)
            tot += amp
            amp *= 0.5
        return out / tot


_NOISE = _Noise(12345)


def _pattern(m: Material, p: np.ndarray) -> np.ndarray:
    """(N, 3) albedo of material ``m`` at part-local points ``p`` (N, 3) metres."""
    c1 = np.asarray(m.color, dtype=np.float64)
    c2 = np.asarray(m.color2, dtype=np.float64)
    n = len(p)
    if m.pattern == "wood":
        ring = np.sqrt(p[:, 1] ** 2 + p[:, 2] ** 2) * m.scale + 3.0 * _NOISE.fbm(p * [0.2, 1, 1], 40.0)
        w = 0.5 + 0.5 * np.sin(2 * np.pi * ring)
        return c1 * (1 - w[:, None] * 0.35) + c2 * (w[:, None] * 0.35)
    if m.pattern == "stripes":
        w = (np.floor(p[:, 2] * m.scale) % 2 == 0).astype(np.float64)
        return np.where(w[:, None] > 0, c1, c2)
    if m.pattern == "rings":
        w = (np.sin(p[:, 2] * m.scale * 2 * np.pi) > 0.7).astype(np.float64)
        return np.where(w[:, None] > 0, c2, c1)
    if m.pattern == "dots":
        phi = np.arctan2(p[:, 1], p[:, 0])
        r = np.sqrt(p[:, 0] ** 2 + p[:, 1] ** 2)
        a = phi * r.mean() * m.scale / (2 * np.pi)
        b = p[:, 2] * m.scale
        da, db = a - np.round(a), b - np.round(b)
        w = (da**2 + db**2) < 0.09
        return np.where(w[:, None], c2, c1)
    if m.pattern == "brushed":
        g = _NOISE(p * [0.05, 1, 1], m.scale)
        return c1 * (0.88 + 0.2 * g[:, None])
    if m.pattern == "speckle":
        g = _NOISE(p, m.scale)
        return np.where((g > 0.72)[:, None], c2, c1)
    if m.pattern == "slot":
        # a drive recess painted on the end face (axis +z in the part frame)
        top = p[:, 2] > p[:, 2].max() - 0.0006 if n else np.zeros(0, bool)
        wdt, ln = m.params.get("width", 0.0012), m.params.get("length", 0.014)
        slot = (np.abs(p[:, 1]) < wdt / 2) & (np.abs(p[:, 0]) < ln / 2)
        if m.params.get("cross"):
            slot |= (np.abs(p[:, 0]) < wdt / 2) & (np.abs(p[:, 1]) < ln / 2)
        return np.where((slot & top)[:, None], c2, c1)
    return c1 * (0.97 + 0.06 * _NOISE(p, 80.0)[:, None])


def _table_albedo(look: Look, p: np.ndarray) -> np.ndarray:
    c1 = np.asarray(look.table_color, dtype=np.float64)
    c2 = np.asarray(look.table_color2, dtype=np.float64)
    if look.table == "wood":
        plank = np.floor(p[:, 1] / 0.12)
        grain = p[:, 1] * 90 + 4 * _NOISE.fbm(p * [0.15, 1, 1] + plank[:, None] * 3.1, 12.0) + plank * 0.37
        w = 0.5 + 0.5 * np.sin(2 * np.pi * grain)
        seam = (np.abs(p[:, 1] / 0.12 - np.round(p[:, 1] / 0.12)) < 0.012).astype(np.float64)
        tone = 0.9 + 0.2 * _NOISE(plank[:, None] * [0, 0, 1.7] + 0.5, 1.0)
        col = (c1 * (1 - 0.4 * w[:, None]) + c2 * 0.4 * w[:, None]) * tone[:, None]
        return col * (1 - 0.5 * seam[:, None])
    if look.table == "tiles":
        g = ((np.floor(p[:, 0] / 0.05) + np.floor(p[:, 1] / 0.05)) % 2).astype(np.float64)
        grout = (
            np.minimum(
                np.abs(p[:, 0] / 0.05 - np.round(p[:, 0] / 0.05)), np.abs(p[:, 1] / 0.05 - np.round(p[:, 1] / 0.05))
            )
            < 0.04
        )
        col = np.where(g[:, None] > 0, c1, c2) * (0.95 + 0.1 * _NOISE(p, 40.0)[:, None])
        return np.where(grout[:, None], col * 0.6, col)
    if look.table == "cloth":
        weave = 0.5 + 0.25 * (np.sin(p[:, 0] * 1300) + np.sin(p[:, 1] * 1300))
        return (c1 * (0.85 + 0.15 * weave[:, None])) * (0.9 + 0.2 * _NOISE.fbm(p, 8.0)[:, None])
    # plain: a studio backdrop with a soft gradient and mottling
    return (c1 * (0.9 + 0.15 * _NOISE.fbm(p, 3.0)[:, None])) * (1 + 0.15 * np.tanh(p[:, 0:1] - 0.4))


# --------------------------------------------------------------------------- render


def _table_mesh() -> tuple[np.ndarray, np.ndarray]:
    v = np.array([[-1.5, -2.5, 0.0], [3.0, -2.5, 0.0], [3.0, 2.5, 0.0], [-1.5, 2.5, 0.0]], dtype=np.float32)
    return v, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32)


class _Built:
    def __init__(self, objects: Sequence[SceneObject]) -> None:
        self.scene = o3d.t.geometry.RaycastingScene()
        tv, tf = _table_mesh()
        self.scene.add_triangles(o3d.core.Tensor(tv), o3d.core.Tensor(tf))
        self.objs = []
        for so in objects:
            v, f, part = so.obj.mesh()
            T = np.asarray(so.pose, dtype=np.float64)
            vw = v @ T[:3, :3].T + T[:3, 3]
            vn = np.concatenate([vertex_normals(p.vertices, p.triangles) for p in so.obj.parts]) @ T[:3, :3].T
            self.scene.add_triangles(o3d.core.Tensor(vw.astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32)))
            self.objs.append((so, f, part, vn, np.linalg.inv(T)))

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> dict[str, np.ndarray]:
        rays = np.concatenate([origins, dirs], axis=-1).astype(np.float32)
        out = self.scene.cast_rays(o3d.core.Tensor(rays))
        return {k: v.numpy() for k, v in out.items()}

    def occluded(self, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        rays = np.concatenate([origins, dirs], axis=-1).astype(np.float32)
        return self.scene.test_occlusions(o3d.core.Tensor(rays)).numpy()


def _pixel_rays(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """(H*W, 3) world origins and directions whose camera-z component is 1 (so t_hit = depth)."""
    v, u = np.mgrid[0 : camera.height, 0 : camera.width]
    d = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u, float)], -1).reshape(-1, 3)
    R = camera.T_world_camera[:3, :3]
    dw = d @ R.T
    return np.broadcast_to(camera.position, dw.shape), dw


def render(
    objects: Sequence[SceneObject],
    camera: Camera,
    look: Look | None = None,
    with_depth: bool = True,
    seed: int = 0,
    name: str = "synthetic",
) -> Render:
    """Render ``objects`` on the table from ``camera``.

    Args:
        objects: the placed objects.
        camera: a camera in the world frame.
        look: lighting, table and sensor appearance (default :class:`Look`).
        with_depth: also simulate the noisy D405 depth (False for RGB-only references).
        seed: seeds the sensor noise (same inputs and seed give identical output).
        name: the frame's name.

    Returns:
        A :class:`Render` with the frame, the instance mask, clean depth and keypoint ground truth.
    """
    look = look or Look()
    rng = np.random.default_rng(seed)
    H, W = camera.height, camera.width
    built = _Built(objects)
    org, dirs = _pixel_rays(camera)
    hit = built.cast(org, dirs)
    t = hit["t_hit"]
    gid = hit["geometry_ids"].astype(np.int64)
    gid[gid == _INVALID] = -1
    gid[~np.isfinite(t)] = -1
    ok = gid >= 0
    pts = org + dirs * np.where(ok, t, 0)[:, None]
    dn = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    normals = np.zeros_like(pts)
    normals[:, 2] = 1.0
    albedo = np.zeros_like(pts)
    spec = np.zeros(len(pts))
    shin = np.ones(len(pts))
    tab = gid == 0
    albedo[tab] = _table_albedo(look, pts[tab])
    spec[tab] = 0.05
    shin[tab] = 10.0
    prim = hit["primitive_ids"].astype(np.int64)
    uvs = hit["primitive_uvs"]
    geo_n = hit["primitive_normals"]
    for i, (so, f, part, vn, T_inv) in enumerate(built.objs):
        sel = np.nonzero(gid == i + 1)[0]
        if len(sel) == 0:
            continue
        tri = f[prim[sel]]
        a, b = uvs[sel, 0:1], uvs[sel, 1:2]
        n = (1 - a - b) * vn[tri[:, 0]] + a * vn[tri[:, 1]] + b * vn[tri[:, 2]]
        nn = np.linalg.norm(n, axis=1, keepdims=True)
        n = np.where(nn > 1e-9, n / np.maximum(nn, 1e-12), geo_n[sel])
        normals[sel] = n
        p_obj = pts[sel] @ T_inv[:3, :3].T + T_inv[:3, 3]
        pid = part[prim[sel]]
        for j in np.unique(pid):
            m = pid == j
            pr = so.obj.parts[j]
            pl = p_obj[m] @ pr.frame[:3, :3].T + pr.frame[:3, 3]
            albedo[sel[m]] = _pattern(pr.material, pl)
            spec[sel[m]] = pr.material.specular
            shin[sel[m]] = pr.material.shininess
    # face-forward normals
    flip = np.sum(normals * dn, axis=1) > 0
    normals[flip] *= -1
    L = np.asarray(look.light_dir, dtype=np.float64)
    L = L / np.linalg.norm(L)
    ndl = np.clip(normals @ L, 0, None)
    lit = np.ones(len(pts))
    if look.shadows:
        cand = ok & (ndl > 0)
        idx = np.nonzero(cand)[0]
        o = pts[idx] + normals[idx] * 1e-3
        occ = built.occluded(o, np.broadcast_to(L, o.shape))
        lit[idx[occ]] = 0.15
    hvec = L[None] - dn
    hvec /= np.maximum(np.linalg.norm(hvec, axis=1, keepdims=True), 1e-12)
    sp = spec * np.clip(np.sum(normals * hvec, axis=1), 0, 1) ** shin * (ndl > 0)
    shade = look.ambient + look.light * ndl * lit
    col = albedo * shade[:, None] + (look.light * sp * lit)[:, None]
    col = np.where(ok[:, None], col, np.asarray(look.background)[None])
    col = np.clip(col * look.exposure, 0, 1) ** (1 / 1.15)
    img = col.reshape(H, W, 3)
    inst = gid.reshape(H, W).astype(np.int16)
    img = _antialias_edges(img, inst, np.where(ok, t, 0).reshape(H, W))
    img = cv2.GaussianBlur(img.astype(np.float32), (3, 3), look.blur).astype(np.float64) if look.blur > 0 else img
    img = img * 255 + rng.normal(0, look.color_noise, img.shape)
    color = np.clip(np.round(img), 0, 255).astype(np.uint8)

    depth_true = np.where(ok, t, 0).reshape(H, W).astype(np.float32)
    depth = None
    if with_depth:
        cos_inc = np.abs(np.sum(normals * dn, axis=1)).reshape(H, W)
        depth = _sensor_depth(depth_true, cos_inc, camera, look, rng)
    frame = Frame(color, camera, depth, name=name)
    kps = [keypoint_truth(so, camera, built) for so in objects]
    return Render(frame, inst, depth_true, kps)


def _antialias_edges(img: np.ndarray, inst: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Soften silhouette pixels (instance change or depth jump) with a 3x3 mean."""
    edge = np.zeros(inst.shape, bool)
    for ax in (0, 1):
        d_inst = np.diff(inst, axis=ax) != 0
        d_z = np.abs(np.diff(z, axis=ax)) > 0.01
        e = d_inst | d_z
        if ax == 0:
            edge[:-1] |= e
            edge[1:] |= e
        else:
            edge[:, :-1] |= e
            edge[:, 1:] |= e
    pad = np.pad(img, ((1, 1), (1, 1), (0, 0)), mode="edge")
    blur = sum(
        pad[1 + dy : 1 + dy + img.shape[0], 1 + dx : 1 + dx + img.shape[1]] for dy in (-1, 0, 1) for dx in (-1, 0, 1)
    )
    blur = blur / 9.0
    out = img.copy()
    out[edge] = 0.5 * img[edge] + 0.5 * blur[edge]
    return out


def _sensor_depth(
    z: np.ndarray, cos_inc: np.ndarray, camera: Camera, look: Look, rng: np.random.Generator
) -> np.ndarray:
    """D405-like noisy depth (H, W) float32 metres from clean depth ``z`` (0 = no hit)."""
    H, W = z.shape
    valid = (z > 0.07) & (z < 1.5)
    std = look.noise_sigma0 + look.noise_k * z.astype(np.float64) ** 2
    v, u = np.mgrid[0:H, 0:W]
    smooth = _NOISE.sample2(u.reshape(-1) / 24.0 + 3.3, v.reshape(-1) / 24.0).reshape(H, W)
    noisy = z + std * (rng.standard_normal((H, W)) + 0.8 * (smooth - 0.5) * 2)
    holes = np.zeros((H, W), bool)
    # grazing angles
    p_graze = np.clip((0.22 - cos_inc) / 0.14, 0, 1)
    holes |= rng.random((H, W)) < p_graze
    # stereo occlusion shadow: background pixel p is hidden from the right imager when a
    # pixel k columns to its right has at least k pixels more disparity
    disp = np.where(valid, camera.fx * 0.018 / np.maximum(z, 1e-6), 0.0)
    shadow = np.zeros((H, W), bool)
    for k in range(1, 12):
        shadow[:, :-k] |= (disp[:, k:] - disp[:, :-k]) >= k
    holes |= shadow
    # far side of depth edges, some of the time
    far = np.zeros((H, W), bool)
    for ax in (0, 1):
        dz = np.diff(z, axis=ax)
        if ax == 0:
            far[1:] |= dz > 0.008
            far[:-1] |= -dz > 0.008
        else:
            far[:, 1:] |= dz > 0.008
            far[:, :-1] |= -dz > 0.008
    holes |= far & (rng.random((H, W)) < 0.6)
    holes |= rng.random((H, W)) < 0.002
    out = np.where(valid & ~holes, noisy, 0.0)
    q = np.round(out / camera.depth_scale)
    return (np.clip(q, 0, 65535) * camera.depth_scale).astype(np.float32)


def keypoint_truth(so: SceneObject, camera: Camera, built: _Built | None = None) -> dict[str, KeypointGT]:
    """Pixels, world points and visibility of ``so``'s keypoints seen by ``camera``.

    A surface keypoint is visible when it projects inside the image and the ray from the
    camera centre hits within :data:`VISIBILITY_TOL` of it; a keypoint in the air (the
    centre of an opening) when nothing is hit before it.
    """
    built = built or _Built([so])
    kw = so.obj.keypoints_world(so.pose)
    names = list(kw)
    P = np.stack([kw[n] for n in names])
    uv, z = camera.project(P)
    C = camera.position
    d = P - C
    dist = np.linalg.norm(d, axis=1)
    hit = built.cast(np.broadcast_to(C, P.shape), d / dist[:, None])
    th = hit["t_hit"].astype(np.float64)
    inimg = camera.in_image(uv) & (z > 0)
    out = {}
    for i, n in enumerate(names):
        surf = so.obj.on_surface[n]
        if surf:
            vis = bool(inimg[i] and np.isfinite(th[i]) and abs(th[i] - dist[i]) < VISIBILITY_TOL)
        else:
            vis = bool(inimg[i] and (not np.isfinite(th[i]) or th[i] > dist[i] - VISIBILITY_TOL))
        out[n] = KeypointGT(uv[i], P[i], vis, surf, float(z[i]))
    return out
