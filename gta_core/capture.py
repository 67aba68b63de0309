"""Live capture: one RGB-D frame from a connected Intel RealSense (``pyrealsense2``, the ``realsense`` extra).

Depth is aligned to the colour stream on the device side (``rs.align``), so the frame's ``K`` is the colour
stream's intrinsics and ``depth_scale`` the depth sensor's own (0.001 m on most models, 0.0001 m on a D405).
Install with ``pip install -e '.[realsense]'``. Without the package, or without a camera, :class:`CameraError`
says so in one line.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np

from gta_core.errors import CameraError
from gta_core.scene import Camera, Frame


@dataclass(frozen=True)
class CaptureConfig:
    """Stream settings: colour and depth at ``width`` x ``height`` pixels, ``fps`` frames per second.

    ``warmup`` frames are dropped first, so auto-exposure settles; ``timeout_ms`` bounds each wait.
    ``serial`` picks one camera when several are connected.
    """

    width: int = 640
    height: int = 480
    fps: int = 30
    warmup: int = 15
    timeout_ms: int = 5000
    serial: str | None = None


def load_driver() -> ModuleType:
    """``pyrealsense2``, or :class:`CameraError` saying how to install it."""
    try:
        return importlib.import_module("pyrealsense2")
    except ImportError:
        raise CameraError(
            "no RealSense driver: pyrealsense2 is not installed (pip install -e '.[realsense]')"
        ) from None


def list_devices(rs: ModuleType | None = None) -> list[dict[str, str]]:
    """Connected RealSense cameras: ``[{"name", "serial"}]`` (empty when none)."""
    rs = rs or load_driver()
    out = []
    for dev in rs.context().query_devices():
        out.append(
            {
                "name": str(dev.get_info(rs.camera_info.name)),
                "serial": str(dev.get_info(rs.camera_info.serial_number)),
            }
        )
    return out


def capture_frame(config: CaptureConfig | None = None, rs: ModuleType | None = None) -> Frame:
    """Capture one frame: (H, W, 3) RGB colour, depth in metres aligned to it, the colour camera's K.

    Raises:
        CameraError: the driver is not installed, no camera is connected, the serial is unknown, or the
            camera gave no frames.
    """
    cfg = config or CaptureConfig()
    rs = rs or load_driver()
    devices = list_devices(rs)
    if not devices:
        raise CameraError("no RealSense camera connected (pyrealsense2 found no device; check the USB 3 cable)")
    if cfg.serial is not None and cfg.serial not in {d["serial"] for d in devices}:
        found = ", ".join(f"{d['name']} {d['serial']}" for d in devices)
        raise CameraError(f"no RealSense camera with serial {cfg.serial} (connected: {found})")
    pipe = rs.pipeline()
    rcfg = rs.config()
    if cfg.serial is not None:
        rcfg.enable_device(cfg.serial)
    rcfg.enable_stream(rs.stream.depth, cfg.width, cfg.height, rs.format.z16, cfg.fps)
    rcfg.enable_stream(rs.stream.color, cfg.width, cfg.height, rs.format.rgb8, cfg.fps)
    try:
        profile = pipe.start(rcfg)
    except RuntimeError as e:
        raise CameraError(f"RealSense: could not start {cfg.width}x{cfg.height} @ {cfg.fps} fps: {e}") from None
    try:
        depth_scale = float(profile.get_device().first_depth_sensor().get_depth_scale())
        align = rs.align(rs.stream.color)
        frames: Any = None
        for _ in range(max(cfg.warmup, 0) + 1):
            frames = pipe.wait_for_frames(cfg.timeout_ms)
        aligned = align.process(frames)
        color_f, depth_f = aligned.get_color_frame(), aligned.get_depth_frame()
        if not color_f or not depth_f:
            raise CameraError("RealSense: the camera gave no colour or no depth frame")
        intr = color_f.get_profile().as_video_stream_profile().get_intrinsics()
        color = np.array(np.asanyarray(color_f.get_data()), dtype=np.uint8, copy=True)
        raw = np.array(np.asanyarray(depth_f.get_data()), dtype=np.uint16, copy=True)
    except RuntimeError as e:  # pyrealsense2 raises RuntimeError on timeouts and unplugging
        raise CameraError(f"RealSense: {e}") from None
    finally:
        pipe.stop()
    K = np.array([[intr.fx, 0.0, intr.ppx], [0.0, intr.fy, intr.ppy], [0.0, 0.0, 1.0]])
    camera = Camera(int(intr.width), int(intr.height), K, depth_scale=depth_scale)
    depth = raw.astype(np.float32) * np.float32(depth_scale)
    return Frame(color=color, camera=camera, depth=depth, name="capture")
