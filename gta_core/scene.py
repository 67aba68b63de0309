"""Frames and cameras: the frame-directory contract.

A frame directory holds:

- ``color.png``: 8-bit RGB (grey and RGBA are converted; 16-bit colour is refused);
- ``depth.png`` (uint16, optional) or ``depth.npy`` (float or integer, optional);
  raw values times ``depth_scale`` give metres; 0, NaN and inf are holes;
- ``camera.json``: ``{"width", "height", "K", "depth_scale", "T_world_camera"}``
  with ``T_world_camera`` a 4x4 row-major matrix (absent means identity).

A *photo* (an internet image: a PNG, JPEG or WebP file, or a frame directory holding only a colour image) is a
reference too (:mod:`gta_core.photos`). It has no depth and no camera: its :class:`Camera` is a nominal pinhole of
its size with ``posed=False``, and everything that needs a pose or metric intrinsics (rays, projection, lifting)
raises :class:`FrameError` on it. Its keypoints are pixels of the image as shown (EXIF orientation applied).

Pixels are ``[u, v]``: column and row, origin top-left, pixel centres at integers
(OpenCV convention). Camera frame: x right, y down, z forward (OpenCV).
All distances are metres.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from gta_core.errors import FrameError, KeypointsError
from gta_core.io import atomic_write_bytes, write_json

#: Refuse images larger than this many pixels (decompression bombs).
MAX_PIXELS = 40_000_000


# --------------------------------------------------------------------------- camera


@dataclass(frozen=True)
class Camera:
    """A pinhole camera.

    Attributes:
        width, height: image size in pixels.
        K: (3, 3) intrinsics ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` in pixels.
        depth_scale: metres per raw depth unit (e.g. 0.001 for millimetres).
        T_world_camera: (4, 4) pose of the camera in the world frame.
        posed: False for a photo's nominal camera (:meth:`nominal`): its K is a guess and its pose unknown, so
            the methods that need either (rays, projection, back-projection) raise :class:`FrameError`.
    """

    width: int
    height: int
    K: np.ndarray
    depth_scale: float = 0.001
    T_world_camera: np.ndarray = field(default_factory=lambda: np.eye(4))
    posed: bool = True

    @staticmethod
    def nominal(width: int, height: int) -> Camera:
        """The stand-in camera of a photo: centred principal point, f = the longer side (53 deg), unposed."""
        f = float(max(width, height))
        K = np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])
        return Camera(int(width), int(height), K, posed=False)

    def require_pose(self, what: str = "this") -> None:
        """Raise :class:`FrameError` when the camera is a photo's nominal one (``what`` names the need)."""
        if not self.posed:
            raise FrameError(
                f"{what} needs a camera pose and intrinsics, but this frame is a photo without a camera "
                "(no camera.json); give an RGB-D or posed frame, or use a photo only as a reference"
            )

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64)
        T = np.asarray(self.T_world_camera, dtype=np.float64)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "T_world_camera", T)
        _validate_camera(self.width, self.height, K, self.depth_scale, T, where="camera")

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def position(self) -> np.ndarray:
        """(3,) camera centre in world metres."""
        self.require_pose("the camera position")
        return self.T_world_camera[:3, 3].copy()

    def backproject(self, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) ``[u, v]`` with depths (N,) in metres -> camera points (N, 3)."""
        self.require_pose("back-projecting pixels")
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        z = np.asarray(z, dtype=np.float64).reshape(-1)
        x = (uv[:, 0] - self.cx) / self.fx * z
        y = (uv[:, 1] - self.cy) / self.fy * z
        return np.stack([x, y, z], axis=1)

    def camera_to_world(self, p: np.ndarray) -> np.ndarray:
        """Camera-frame points (N, 3) -> world points (N, 3)."""
        self.require_pose("camera-to-world transforms")
        p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
        return p @ self.T_world_camera[:3, :3].T + self.T_world_camera[:3, 3]

    def world_to_camera(self, p: np.ndarray) -> np.ndarray:
        """World points (N, 3) -> camera-frame points (N, 3)."""
        self.require_pose("world-to-camera transforms")
        p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
        T = np.linalg.inv(self.T_world_camera)  # exact inverse: stored rotations are rarely exactly orthonormal
        return p @ T[:3, :3].T + T[:3, 3]

    def pixel_to_world(self, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) and depths (N,) in metres -> world points (N, 3)."""
        return self.camera_to_world(self.backproject(uv, z))

    def project(self, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points (N, 3) -> pixels (N, 2) ``[u, v]`` and depths z (N,) in metres."""
        pc = self.world_to_camera(points_world)
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.fx * pc[:, 0] / z + self.cx
            v = self.fy * pc[:, 1] / z + self.cy
        return np.stack([u, v], axis=1), z

    def ray(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World-frame ray origin (3,) and unit directions (N, 3) through pixels (N, 2)."""
        d = self.camera_to_world(self.backproject(uv, np.ones(len(np.atleast_2d(uv)))))
        d = d - self.position
        return self.position, d / np.linalg.norm(d, axis=1, keepdims=True)

    def in_image(self, uv: np.ndarray) -> np.ndarray:
        """(N,) bool: which pixels lie inside the image (within half a pixel of the border)."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        return (
            np.isfinite(uv).all(axis=1)
            & (uv[:, 0] >= -0.5)
            & (uv[:, 0] <= self.width - 0.5)
            & (uv[:, 1] >= -0.5)
            & (uv[:, 1] <= self.height - 0.5)
        )

    def to_json(self) -> dict[str, Any]:
        """The camera.json dict (a photo's nominal camera adds ``"posed": false``; it is never saved)."""
        out: dict[str, Any] = {
            "width": int(self.width),
            "height": int(self.height),
            "K": self.K.tolist(),
            "depth_scale": float(self.depth_scale),
            "T_world_camera": self.T_world_camera.tolist(),
        }
        if not self.posed:
            out["posed"] = False
        return out

    @staticmethod
    def from_json(data: Any, where: str = "camera.json") -> Camera:
        """Parse a camera.json dict, raising :class:`FrameError` naming ``where``."""
        if not isinstance(data, dict):
            raise FrameError(f"{where}: expected a JSON object, got {type(data).__name__}")
        for key in ("width", "height", "K", "depth_scale"):
            if key not in data:
                raise FrameError(f"{where}: missing field '{key}'")
        try:
            width = int(data["width"])
            height = int(data["height"])
        except (TypeError, ValueError):
            raise FrameError(f"{where}: 'width' and 'height' must be integers") from None
        if width != data["width"] or height != data["height"]:
            raise FrameError(f"{where}: 'width' and 'height' must be integers")
        K = _as_matrix(data["K"], (3, 3), "K", where)
        try:
            if isinstance(data["depth_scale"], bool):
                raise TypeError("a boolean is not a scale")
            depth_scale = float(data["depth_scale"])
        except (TypeError, ValueError):
            raise FrameError(f"{where}: 'depth_scale' must be a number (metres per depth unit)") from None
        T_raw = data.get("T_world_camera")
        T = np.eye(4) if T_raw is None else _as_matrix(T_raw, (4, 4), "T_world_camera", where)
        _validate_camera(width, height, K, depth_scale, T, where)
        return Camera(width, height, K, depth_scale, T)


def _as_matrix(value: Any, shape: tuple[int, int], name: str, where: str) -> np.ndarray:
    try:
        m = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise FrameError(f"{where}: '{name}' must be a {shape[0]}x{shape[1]} list of numbers") from None
    if m.shape != shape:
        raise FrameError(f"{where}: '{name}' must be {shape[0]}x{shape[1]}, got shape {list(m.shape)}")
    return m


def _validate_camera(width: int, height: int, K: np.ndarray, depth_scale: float, T: np.ndarray, where: str) -> None:
    if not (isinstance(width, (int, np.integer)) and isinstance(height, (int, np.integer))):
        raise FrameError(f"{where}: 'width' and 'height' must be integers")
    if width <= 0 or height <= 0 or width * height > MAX_PIXELS:
        raise FrameError(f"{where}: image size {width}x{height} is not valid")
    if K.shape != (3, 3):
        raise FrameError(f"{where}: 'K' must be 3x3, got shape {list(K.shape)}")
    if not np.isfinite(K).all():
        raise FrameError(f"{where}: 'K' contains NaN or inf")
    if K[0, 0] <= 0 or K[1, 1] <= 0 or abs(np.linalg.det(K)) < 1e-12:
        raise FrameError(f"{where}: 'K' is singular: fx and fy must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
    if not math.isfinite(depth_scale) or depth_scale <= 0:
        raise FrameError(
            f"{where}: 'depth_scale' must be a positive number of metres per depth unit, got {depth_scale}"
        )
    if T.shape != (4, 4):
        raise FrameError(f"{where}: 'T_world_camera' must be 4x4, got shape {list(T.shape)}")
    if not np.isfinite(T).all():
        raise FrameError(f"{where}: 'T_world_camera' contains NaN or inf")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-3) or np.linalg.det(R) < 0 or not np.allclose(T[3], [0, 0, 0, 1]):
        raise FrameError(
            f"{where}: 'T_world_camera' is not a rigid transform (rotation must be orthonormal, last row 0 0 0 1)"
        )


# --------------------------------------------------------------------------- frame


@dataclass
class Frame:
    """One RGB or RGB-D observation.

    Attributes:
        color: (H, W, 3) uint8 RGB.
        camera: the camera that took it.
        depth: (H, W) float32 metres, 0 where there is no depth; None for RGB-only frames.
        name: a short label (the folder name when loaded).
        path: where it was loaded from, if anywhere.
        focus: optional (H, W) bool mask of the object of interest in a scene of several (the reference object
            under the clicked keypoints, or the chosen target object; :mod:`gta_core.parsing`). Backbones that
            segment (``geometry``) describe this object, and matching searches only in it. None: the frame's
            own single object.
        support: optional support plane ``(normal (3,), offset)`` in world coordinates, ``normal . p + offset
            = 0``, normal pointing up (toward the camera), found by the scene parser; None: the backbone's own.
    """

    color: np.ndarray
    camera: Camera
    depth: np.ndarray | None = None
    name: str = "frame"
    path: Path | None = None
    focus: np.ndarray | None = None
    support: tuple[np.ndarray, float] | None = None

    def __post_init__(self) -> None:
        c = np.asarray(self.color)
        if c.ndim != 3 or c.shape[2] != 3 or c.dtype != np.uint8:
            raise FrameError(f"{self.name}: colour must be (H, W, 3) uint8, got {c.shape} {c.dtype}")
        if c.shape[:2] != (self.camera.height, self.camera.width):
            raise FrameError(
                f"{self.name}: colour is {c.shape[1]}x{c.shape[0]} but camera.json says "
                f"{self.camera.width}x{self.camera.height}"
            )
        self.color = c
        if self.depth is not None:
            if not self.camera.posed:
                raise FrameError(f"{self.name}: a frame with depth needs a real camera (camera.json), not a photo's")
            d = np.asarray(self.depth, dtype=np.float32)
            if d.shape != c.shape[:2]:
                raise FrameError(
                    f"{self.name}: depth is {d.shape[1]}x{d.shape[0]} but colour is {c.shape[1]}x{c.shape[0]}"
                )
            d = np.where(np.isfinite(d) & (d > 0), d, 0).astype(np.float32)
            self.depth = d
        if self.focus is not None:
            f = np.asarray(self.focus, dtype=bool)
            if f.shape != c.shape[:2]:
                raise FrameError(
                    f"{self.name}: focus mask is {f.shape[::-1]} but the image is {c.shape[1]}x{c.shape[0]}"
                )
            self.focus = f

    @property
    def width(self) -> int:
        return self.camera.width

    @property
    def height(self) -> int:
        return self.camera.height

    @property
    def has_depth(self) -> bool:
        return self.depth is not None

    @property
    def has_camera(self) -> bool:
        """False for a photo (no camera.json): its camera is a nominal, unposed stand-in."""
        return bool(self.camera.posed)

    @property
    def is_photo(self) -> bool:
        """A photo reference: no depth and no camera."""
        return self.depth is None and not self.camera.posed

    @property
    def valid(self) -> np.ndarray:
        """(H, W) bool mask of pixels with depth (all False for RGB-only frames)."""
        if self.depth is None:
            return np.zeros((self.height, self.width), dtype=bool)
        return self.depth > 0

    def require_depth(self) -> np.ndarray:
        if self.depth is None:
            raise FrameError(f"{self.name}: this frame has no depth, but 3D points were asked for")
        return self.depth

    def pixel_grid(self) -> np.ndarray:
        """(H, W, 2) float pixel coordinates [u, v]."""
        v, u = np.mgrid[0 : self.height, 0 : self.width]
        return np.stack([u, v], axis=-1).astype(np.float64)

    def points_map(self) -> np.ndarray:
        """(H, W, 3) world points of every pixel (NaN where there is no depth)."""
        d = self.require_depth().astype(np.float64)
        uv = self.pixel_grid().reshape(-1, 2)
        p = self.camera.pixel_to_world(uv, d.reshape(-1)).reshape(self.height, self.width, 3)
        p[d <= 0] = np.nan
        return p

    def point_cloud(
        self, stride: int = 1, max_points: int | None = None, mask: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Coloured cloud of valid pixels.

        Args:
            stride: take every ``stride``-th pixel in u and v.
            max_points: if set, subsample evenly to at most this many points.
            mask: optional (H, W) bool mask of pixels to keep.

        Returns:
            points (N, 3) float64 world metres, colors (N, 3) uint8, pixels (N, 2) int [u, v].
        """
        d = self.require_depth()
        keep = d > 0
        if mask is not None:
            keep &= mask
        if stride > 1:
            sub = np.zeros_like(keep)
            sub[::stride, ::stride] = True
            keep &= sub
        v, u = np.nonzero(keep)
        if max_points is not None and len(u) > max_points:
            idx = np.linspace(0, len(u) - 1, max_points).astype(int)
            u, v = u[idx], v[idx]
        uv = np.stack([u, v], axis=1)
        pts = self.camera.pixel_to_world(uv, d[v, u])
        return pts, self.color[v, u], uv

    def nearest_valid_pixel(self, uv: np.ndarray, max_radius: int = 25) -> np.ndarray:
        """For each pixel (N, 2), the nearest pixel (N, 2) int that has depth.

        Raises:
            FrameError: if the frame has no depth, or a pixel has no valid depth
                within ``max_radius`` pixels.
        """
        d = self.require_depth()
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        out = np.zeros((len(uv), 2), dtype=int)
        for i, (u, v) in enumerate(uv):
            ui = int(np.clip(round(u), 0, self.width - 1))
            vi = int(np.clip(round(v), 0, self.height - 1))
            if d[vi, ui] > 0:
                out[i] = (ui, vi)
                continue
            u0, u1 = max(0, ui - max_radius), min(self.width, ui + max_radius + 1)
            v0, v1 = max(0, vi - max_radius), min(self.height, vi + max_radius + 1)
            win = d[v0:v1, u0:u1] > 0
            if not win.any():
                raise FrameError(f"{self.name}: no valid depth within {max_radius} px of pixel [{u:.1f}, {v:.1f}]")
            vv, uu = np.nonzero(win)
            k = np.argmin((uu + u0 - u) ** 2 + (vv + v0 - v) ** 2)
            out[i] = (uu[k] + u0, vv[k] + v0)
        return out

    def depth_at(self, uv: np.ndarray, max_radius: int = 25) -> np.ndarray:
        """Depth (N,) in metres at pixels (N, 2), taken from the nearest valid pixel in a hole."""
        d = self.require_depth()
        nv = self.nearest_valid_pixel(uv, max_radius)
        return d[nv[:, 1], nv[:, 0]].astype(np.float64)

    def lift(self, uv: np.ndarray, max_radius: int = 25) -> np.ndarray:
        """World points (N, 3) of pixels (N, 2); holes take the nearest valid depth."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        return self.camera.pixel_to_world(uv, self.depth_at(uv, max_radius))


# --------------------------------------------------------------------------- loading


def _jpeg_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a JPEG's SOF header, or None when there is none before the scan."""
    i = 2
    while i + 9 <= len(data) and data[i] == 0xFF:
        marker = data[i + 1]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            return int.from_bytes(data[i + 7 : i + 9], "big"), int.from_bytes(data[i + 5 : i + 7], "big")
        if marker == 0xDA:
            return None
        i += 2 + int.from_bytes(data[i + 2 : i + 4], "big")
    return None


def _decode_image(data: bytes, where: str) -> np.ndarray:
    if len(data) == 0:
        raise FrameError(f"{where}: file is empty")
    buf = np.frombuffer(data, dtype=np.uint8)
    # Check the header size before decoding (decompression bombs).
    if data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) >= 24 and data[12:16] == b"IHDR":
        w = int.from_bytes(data[16:20], "big")
        h = int.from_bytes(data[20:24], "big")
        if w * h > MAX_PIXELS:
            raise FrameError(f"{where}: image is {w}x{h}, larger than the {MAX_PIXELS}-pixel limit")
    if data[:3] == b"\xff\xd8\xff":
        size = _jpeg_size(data)
        if size is not None and size[0] * size[1] > MAX_PIXELS:
            raise FrameError(f"{where}: image is {size[0]}x{size[1]}, larger than the {MAX_PIXELS}-pixel limit")
    try:
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    except cv2.error:
        img = None
    if img is None:
        raise FrameError(f"{where}: not a readable image (truncated or not PNG/JPEG)")
    if img.size > 4 * MAX_PIXELS:
        raise FrameError(f"{where}: image is larger than the {MAX_PIXELS}-pixel limit")
    return img


def decode_color(data: bytes, where: str = "color.png") -> np.ndarray:
    """Decode colour image bytes to (H, W, 3) uint8 RGB."""
    img = _decode_image(data, where)
    if img.dtype != np.uint8:
        raise FrameError(f"{where}: colour must be 8-bit, got {img.dtype}")
    if img.ndim == 2:
        return np.repeat(img[:, :, None], 3, axis=2)
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    if img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    raise FrameError(f"{where}: unsupported channel count {img.shape[2]}")


def decode_depth_png(data: bytes, where: str = "depth.png") -> np.ndarray:
    """Decode a uint16 depth PNG to raw (H, W) uint16 values."""
    img = _decode_image(data, where)
    if img.ndim != 2:
        raise FrameError(f"{where}: depth must be single-channel uint16, got {img.shape[2]} channels")
    if img.dtype != np.uint16:
        raise FrameError(
            f"{where}: depth must be uint16 (raw units times depth_scale = metres), got {img.dtype}; "
            "save float depth as depth.npy instead"
        )
    return img


def decode_depth_npy(data: bytes, where: str = "depth.npy") -> np.ndarray:
    """Decode a depth .npy (float or integer, never pickled) to (H, W) float64 raw units."""
    import io

    try:
        arr = np.load(io.BytesIO(data), allow_pickle=False)
    except Exception as e:  # noqa: BLE001 - numpy raises many types on corrupt input
        raise FrameError(f"{where}: not a readable .npy array ({type(e).__name__})") from None
    if not isinstance(arr, np.ndarray) or arr.ndim not in (2, 3):
        raise FrameError(f"{where}: depth must be a 2-D array")
    if arr.ndim == 3:
        if arr.shape[2] != 1:
            raise FrameError(f"{where}: depth must be (H, W), got shape {list(arr.shape)}")
        arr = arr[:, :, 0]
    if arr.dtype.kind not in "fiu":
        raise FrameError(f"{where}: depth must be numeric, got dtype {arr.dtype}")
    if arr.size > MAX_PIXELS:
        raise FrameError(f"{where}: depth is larger than the {MAX_PIXELS}-pixel limit")
    return arr.astype(np.float64)


def _read(path: Path, limit: int = 512 * 1024 * 1024) -> bytes:
    try:
        size = path.stat().st_size
        if size > limit:
            raise FrameError(f"{path}: file is {size} bytes, over the {limit}-byte limit")
        return path.read_bytes()
    except OSError as e:
        raise FrameError(f"{path}: cannot read ({e.strerror})") from None


def photo_from_bytes(data: bytes, name: str = "photo", where: str = "photo") -> Frame:
    """A photo frame (no depth, nominal unposed camera) from PNG, JPEG or WebP bytes (see :mod:`gta_core.photos`)."""
    from gta_core.photos import decode_photo

    rgb = decode_photo(data, where, MAX_PIXELS)
    return Frame(rgb, Camera.nominal(rgb.shape[1], rgb.shape[0]), None, name=name)


def frame_from_bytes(
    color: bytes,
    camera: bytes | None,
    depth: bytes | None = None,
    depth_kind: str = "png",
    name: str = "frame",
    where: str = "",
) -> Frame:
    """Build a frame from file contents (used by the loader and by uploads).

    ``camera`` None without depth makes a photo (:func:`photo_from_bytes`); depth needs a camera.
    """
    prefix = f"{where}/" if where else ""
    if camera is None:
        if depth is not None:
            raise FrameError(f"{prefix}camera.json: missing (a frame with depth needs camera.json)")
        return photo_from_bytes(color, name=name, where=f"{prefix}color image")
    try:
        cam_data = json.loads(camera.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise FrameError(f"{prefix}camera.json: not valid JSON ({e})") from None
    cam = Camera.from_json(cam_data, where=f"{prefix}camera.json")
    rgb = decode_color(color, f"{prefix}color.png")
    if rgb.shape[:2] != (cam.height, cam.width):
        raise FrameError(
            f"{prefix}color.png is {rgb.shape[1]}x{rgb.shape[0]} but camera.json says {cam.width}x{cam.height}"
        )
    depth_m = None
    if depth is not None:
        dname = f"{prefix}depth.{depth_kind}"
        raw = decode_depth_png(depth, dname) if depth_kind == "png" else decode_depth_npy(depth, dname)
        if raw.shape != rgb.shape[:2]:
            raise FrameError(f"{dname} is {raw.shape[1]}x{raw.shape[0]} but color.png is {rgb.shape[1]}x{rgb.shape[0]}")
        with np.errstate(invalid="ignore"):
            depth_m = (raw.astype(np.float64) * cam.depth_scale).astype(np.float32)
        good = np.isfinite(depth_m) & (depth_m > 0)
        if not good.any():
            raise FrameError(
                f"{dname}: no valid depth (all zero, NaN or negative); drop the file for an RGB-only frame"
            )
    return Frame(rgb, cam, depth_m, name=name)


#: Colour files of a photo directory (one holding no camera.json), in order of preference.
PHOTO_COLOR_FILES = ("color.png", "color.jpg", "color.jpeg", "color.webp")


def load_frame(path: str | Path) -> Frame:
    """Load a frame directory, or a photo (see the module docstring for the contract).

    ``path`` may be a frame directory, a directory holding only a colour image (a photo), or an image file
    (PNG, JPEG or WebP: a photo).

    Raises:
        FrameError: naming the file and the problem.
    """
    from gta_core.photos import PHOTO_SUFFIXES

    path = Path(path)
    if path.is_file():
        if path.suffix.lower() not in PHOTO_SUFFIXES:
            raise FrameError(
                f"{path}: not a frame directory or a photo (expected a folder with color.png and camera.json, or "
                f"an image file: {', '.join(PHOTO_SUFFIXES)})"
            )
        frame = photo_from_bytes(_read(path), name=path.stem, where=str(path))
        frame.path = path
        return frame
    if not path.is_dir():
        raise FrameError(
            f"{path}: not a frame directory or an image file (expected color.png and camera.json inside, or a photo)"
        )
    color_p, cam_p = path / "color.png", path / "camera.json"
    depth_bytes, kind = None, "png"
    if (path / "depth.png").is_file():
        depth_bytes = _read(path / "depth.png")
    elif (path / "depth.npy").is_file():
        depth_bytes, kind = _read(path / "depth.npy"), "npy"
    if not cam_p.is_file() and depth_bytes is None:
        photo = next((path / n for n in PHOTO_COLOR_FILES if (path / n).is_file()), None)
        if photo is None:
            raise FrameError(f"{color_p}: missing (a frame directory needs color.png; a photo directory color.jpg)")
        frame = photo_from_bytes(_read(photo), name=path.name, where=str(photo))
        frame.path = path
        return frame
    if not color_p.is_file():
        raise FrameError(f"{color_p}: missing (a frame directory needs color.png)")
    if not cam_p.is_file():
        raise FrameError(f"{cam_p}: missing (a frame with depth needs camera.json)")
    frame = frame_from_bytes(_read(color_p), _read(cam_p), depth_bytes, kind, name=path.name, where=str(path))
    frame.path = path
    return frame


def save_frame(frame: Frame, path: str | Path) -> Path:
    """Write ``frame`` as a frame directory (depth as uint16 PNG in camera.depth_scale units)."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    ok, png = cv2.imencode(".png", cv2.cvtColor(frame.color, cv2.COLOR_RGB2BGR))
    if not ok:  # pragma: no cover
        raise FrameError(f"{path}: could not encode colour")
    atomic_write_bytes(path / "color.png", png.tobytes())
    if frame.depth is not None:
        raw = np.round(frame.depth / frame.camera.depth_scale)
        if raw.max() > 65535:
            raise FrameError(f"{path}: depth exceeds uint16 range at depth_scale {frame.camera.depth_scale}")
        ok, dpng = cv2.imencode(".png", raw.astype(np.uint16))
        atomic_write_bytes(path / "depth.png", dpng.tobytes())
    if frame.camera.posed:  # a photo's nominal camera is never written: it would read back as a real one
        write_json(path / "camera.json", frame.camera.to_json())
    return path


# --------------------------------------------------------------------------- keypoints


def parse_keypoints(data: Any, where: str = "keypoints", camera: Camera | None = None) -> dict[str, np.ndarray]:
    """Parse a keypoints dict ``{"keypoints": {name: {"pixel": [u, v]}}}`` -> {name: (2,) float}.

    Raises:
        KeypointsError: on a malformed file, a non-numeric or non-finite pixel, an empty
            list, or (when ``camera`` is given) a pixel outside the image.
    """
    if not isinstance(data, dict) or "keypoints" not in data:
        raise KeypointsError(f"{where}: expected an object with a 'keypoints' field")
    kps = data["keypoints"]
    if not isinstance(kps, dict):
        raise KeypointsError(f"{where}: 'keypoints' must map names to {{\"pixel\": [u, v]}}")
    if not kps:
        raise KeypointsError(f"{where}: 'keypoints' is empty")
    out: dict[str, np.ndarray] = {}
    for name, entry in kps.items():
        if not isinstance(name, str) or not name:
            raise KeypointsError(f"{where}: keypoint names must be non-empty strings")
        if not isinstance(entry, dict) or "pixel" not in entry:
            raise KeypointsError(f"{where}: keypoints.{name} must be an object with a 'pixel' field")
        px = entry["pixel"]
        if (
            not isinstance(px, (list, tuple))
            or len(px) != 2
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in px)
        ):
            raise KeypointsError(f"{where}: keypoints.{name}.pixel must be two numbers [u, v], got {px!r}")
        uv = np.asarray(px, dtype=np.float64)
        if not np.isfinite(uv).all():
            raise KeypointsError(f"{where}: keypoints.{name}.pixel is not finite: {px!r}")
        if camera is not None and not camera.in_image(uv)[0]:
            raise KeypointsError(
                f"{where}: keypoints.{name}.pixel [{uv[0]:g}, {uv[1]:g}] is outside the "
                f"{camera.width}x{camera.height} image"
            )
        out[name] = uv
    return out


def load_keypoints(path: str | Path, camera: Camera | None = None) -> dict[str, np.ndarray]:
    """Load a keypoints file (or a ``gt.json``) -> {name: (2,) pixel [u, v]}."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise KeypointsError(f"{path}: cannot read ({e.strerror})") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise KeypointsError(f"{path}: not valid JSON ({e})") from None
    return parse_keypoints(data, str(path), camera)


def save_keypoints(path: str | Path, keypoints: dict[str, Any], extra: dict[str, Any] | None = None) -> Path:
    """Atomically write a keypoints file; values are pixels [u, v] or dicts with a 'pixel'."""
    body: dict[str, Any] = {}
    for name, v in keypoints.items():
        entry = dict(v) if isinstance(v, dict) else {"pixel": [float(x) for x in np.asarray(v).reshape(2)]}
        body[name] = entry
    doc: dict[str, Any] = {"keypoints": body}
    if extra:
        doc.update(extra)
    return write_json(path, doc)
