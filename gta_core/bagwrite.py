"""Writing ROS 1 / ROS 2 bags with ``rosbags``: messages, and RGB-D frames as a camera driver records them.

:class:`BagWriter` serializes plain field values into ``rosbags`` message classes for either ROS version
(ROS 1 headers carry a ``seq``; ROS 2 ones do not). :func:`write_frames_bag` records frame directories the
way the RealSense ROS driver publishes them (colour, depth aligned to colour, camera info, TF), which is what
the tests and the shipped sample recording use; ``gta import`` reads them back.

Run ``python -m gta_core.bagwrite FRAME_DIR OUT.bag`` to record one frame directory into a small ROS 1 bag.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from gta_core.errors import RecordingError
from gta_core.scene import Frame, load_frame

TF_MESSAGE_MSG = "geometry_msgs/TransformStamped[] transforms\n"
#: ROS camera frames: ``camera_link`` is x forward, z up; the optical frame is x right, y down, z forward.
T_LINK_OPTICAL = np.array([[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def ros_version_of(path: str | Path) -> int:
    """1 for a ``.bag`` file name, 2 for anything else (a ROS 2 bag folder)."""
    return 1 if Path(path).suffix == ".bag" else 2


class BagWriter:
    """A bag being written: ``add`` topics, then ``write`` messages given as nested field dicts.

    ``path`` ending in ``.bag`` is a ROS 1 bag (chunks compressed with ``compression``: ``"bz2"``, ``"lz4"``
    or ``"none"``); anything else a ROS 2 bag folder (sqlite3, or MCAP with ``storage="mcap"``). Use as a
    context manager.
    """

    def __init__(self, path: str | Path, storage: str = "sqlite3", compression: str = "bz2") -> None:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        self.path = Path(path)
        self.ros = ros_version_of(self.path)
        if self.ros == 1:
            from rosbags.rosbag1 import Writer

            self.typestore = get_typestore(Stores.ROS1_NOETIC)
            self.typestore.register(get_types_from_msg(TF_MESSAGE_MSG, "tf2_msgs/msg/TFMessage"))
            self._writer: Any = Writer(self.path)
            if compression != "none":
                self._writer.set_compression(Writer.CompressionFormat[compression.upper()])
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer

            self.typestore = get_typestore(Stores.ROS2_HUMBLE)
            plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
            self._writer = Writer(self.path, version=9, storage_plugin=plugin)
        self._conns: dict[str, Any] = {}
        self._seq = 0

    def __enter__(self) -> BagWriter:
        self._writer.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self._writer.close()

    def add(self, topic: str, msgtype: str) -> None:
        self._conns[topic] = self._writer.add_connection(topic, msgtype, typestore=self.typestore)

    def header(self, stamp_ns: int, frame_id: str) -> dict[str, Any]:
        h: dict[str, Any] = {"stamp": time_msg(stamp_ns), "frame_id": frame_id}
        if self.ros == 1:
            self._seq += 1
            h["seq"] = self._seq
        return h

    def build(self, msgtype: str, fields: dict[str, Any]) -> Any:
        """A ``rosbags`` message object from nested dicts (sub-message types from the type's definition)."""
        cls = self.typestore.types[msgtype]
        kwargs: dict[str, Any] = {}
        for name, (kind, spec) in self.typestore.fielddefs[msgtype][1]:
            value = fields[name]
            if int(kind) == 2 and isinstance(value, dict):  # a nested message
                value = self.build(spec, value)
            elif int(kind) in (3, 4) and int(spec[0][0]) == 2:  # an array of messages
                value = [self.build(spec[0][1], v) if isinstance(v, dict) else v for v in value]
            kwargs[name] = value
        return cls(**kwargs)

    def write(self, topic: str, log_ns: int, fields: dict[str, Any]) -> None:
        conn = self._conns[topic]
        msg = self.build(conn.msgtype, fields)
        data = (
            self.typestore.serialize_ros1(msg, conn.msgtype)
            if self.ros == 1
            else self.typestore.serialize_cdr(msg, conn.msgtype)
        )
        self._writer.write(conn, log_ns, data)


def time_msg(ns: int) -> dict[str, int]:
    return {"sec": int(ns // 1_000_000_000), "nanosec": int(ns % 1_000_000_000)}


def image_fields(header: dict[str, Any], img: np.ndarray, encoding: str) -> dict[str, Any]:
    """sensor_msgs/Image fields for an (H, W) or (H, W, C) array, little-endian, tightly packed."""
    img = np.ascontiguousarray(img)
    h, w = img.shape[:2]
    row = img[0].nbytes if h else 0
    return {
        "header": header,
        "height": h,
        "width": w,
        "encoding": encoding,
        "is_bigendian": 0,
        "step": row,
        "data": np.frombuffer(img.astype(img.dtype.newbyteorder("<")).tobytes(), dtype=np.uint8),
    }


def compressed_fields(header: dict[str, Any], rgb: np.ndarray, fmt: str = "jpeg") -> dict[str, Any]:
    """sensor_msgs/CompressedImage fields: JPEG (quality 95) or PNG of an RGB image."""
    ext = ".jpg" if fmt == "jpeg" else ".png"
    params = [cv2.IMWRITE_JPEG_QUALITY, 95] if fmt == "jpeg" else []
    ok, buf = cv2.imencode(ext, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), params)
    if not ok:  # pragma: no cover
        raise RecordingError(f"could not encode colour as {fmt}")
    return {"header": header, "format": f"rgb8; {fmt} compressed bgr8", "data": buf.reshape(-1)}


def info_fields(header: dict[str, Any], width: int, height: int, K: np.ndarray) -> dict[str, Any]:
    """sensor_msgs/CameraInfo fields of an undistorted pinhole camera."""
    K = np.asarray(K, dtype=np.float64)
    P = np.zeros((3, 4))
    P[:, :3] = K
    roi = {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}
    return {
        "header": header,
        "height": height,
        "width": width,
        "distortion_model": "plumb_bob",
        "d": np.zeros(5),
        "k": K.reshape(-1),
        "r": np.eye(3).reshape(-1),
        "p": P.reshape(-1),
        "binning_x": 0,
        "binning_y": 0,
        "roi": roi,
    }


def transform_fields(header: dict[str, Any], child: str, T: np.ndarray) -> dict[str, Any]:
    """geometry_msgs/TransformStamped fields of the 4x4 ``T_parent_child``."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(np.asarray(T)[:3, :3]).as_quat()
    t = np.asarray(T)[:3, 3]
    return {
        "header": header,
        "child_frame_id": child,
        "transform": {
            "translation": {"x": float(t[0]), "y": float(t[1]), "z": float(t[2])},
            "rotation": {"x": float(x), "y": float(y), "z": float(z), "w": float(w)},
        },
    }


def _ros1_fields(fields: dict[str, Any], ros: int) -> dict[str, Any]:
    """ROS 1 spells CameraInfo's matrices in capitals (D, K, R, P)."""
    if ros != 1 or "k" not in fields:
        return fields
    return {({"d": "D", "k": "K", "r": "R", "p": "P"}.get(k, k)): v for k, v in fields.items()}


def write_frames_bag(
    frames: Sequence[Frame],
    path: str | Path,
    *,
    depth_encoding: str = "16UC1",
    color: str = "rgb8",
    tf: bool = True,
    period_s: float = 1 / 15,
    start_ns: int = 1_700_000_000_000_000_000,
    storage: str = "sqlite3",
    namespace: str = "/camera",
) -> Path:
    """Record RGB-D frames into a bag laid out like the RealSense ROS driver's.

    Topics: ``{ns}/color/image_raw`` (``color``: ``rgb8``, ``bgr8``, ``mono8``) or
    ``{ns}/color/image_raw/compressed`` (``color``: ``jpeg``, ``png``), ``{ns}/color/camera_info``,
    ``{ns}/aligned_depth_to_color/image_raw`` (``16UC1`` millimetres or ``32FC1`` metres, REP 118) with its
    camera info, and with ``tf`` the camera pose: ``world -> camera_link`` on ``/tf`` at every frame and
    ``camera_link -> camera_color_optical_frame`` on ``/tf_static``. Frame ``i`` is stamped
    ``start_ns + i * period_s``.
    """
    path = Path(path)
    optical = "camera_color_optical_frame"
    raw_color = color in ("rgb8", "bgr8", "mono8")
    ctopic = f"{namespace}/color/image_raw" + ("" if raw_color else "/compressed")
    dtopic = f"{namespace}/aligned_depth_to_color/image_raw"
    with BagWriter(path, storage=storage) as bw:
        bw.add(ctopic, "sensor_msgs/msg/Image" if raw_color else "sensor_msgs/msg/CompressedImage")
        bw.add(f"{namespace}/color/camera_info", "sensor_msgs/msg/CameraInfo")
        bw.add(dtopic, "sensor_msgs/msg/Image")
        bw.add(f"{namespace}/aligned_depth_to_color/camera_info", "sensor_msgs/msg/CameraInfo")
        if tf:
            bw.add("/tf", "tf2_msgs/msg/TFMessage")
            bw.add("/tf_static", "tf2_msgs/msg/TFMessage")
            hdr = bw.header(start_ns, "camera_link")
            bw.write("/tf_static", start_ns, {"transforms": [transform_fields(hdr, optical, T_LINK_OPTICAL)]})
        for i, fr in enumerate(frames):
            t = start_ns + int(round(i * period_s * 1e9))
            cam = fr.camera
            if tf:
                T_world_link = cam.T_world_camera @ np.linalg.inv(T_LINK_OPTICAL)
                hdr = bw.header(t, "world")
                bw.write("/tf", t, {"transforms": [transform_fields(hdr, "camera_link", T_world_link)]})
            for topic in (f"{namespace}/color/camera_info", f"{namespace}/aligned_depth_to_color/camera_info"):
                bw.write(
                    topic, t, _ros1_fields(info_fields(bw.header(t, optical), cam.width, cam.height, cam.K), bw.ros)
                )
            hdr = bw.header(t, optical)
            if color == "mono8":
                gray = cv2.cvtColor(fr.color, cv2.COLOR_RGB2GRAY)
                bw.write(ctopic, t + 1000, image_fields(hdr, gray, "mono8"))
            elif raw_color:
                img = fr.color if color == "rgb8" else fr.color[:, :, ::-1]
                bw.write(ctopic, t + 1000, image_fields(hdr, img, color))
            else:
                bw.write(ctopic, t + 1000, compressed_fields(hdr, fr.color, color))
            if fr.depth is None:
                raise RecordingError(f"{fr.name}: has no depth to record")
            if depth_encoding == "16UC1":
                depth = np.clip(np.round(fr.depth * 1000.0), 0, 65535).astype(np.uint16)
            elif depth_encoding == "32FC1":
                depth = fr.depth.astype(np.float32)
            else:
                raise RecordingError(f"depth encoding {depth_encoding}: expected 16UC1 or 32FC1")
            bw.write(dtopic, t + 2000, image_fields(bw.header(t, optical), depth, depth_encoding))
    return path


def main(argv: Iterable[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Record frame directories into a small ROS 1 (.bag) or ROS 2 bag.")
    p.add_argument("frames", nargs="+", help="frame directories (colour, depth, camera.json)")
    p.add_argument("out", help="OUT.bag (ROS 1) or a folder name (ROS 2)")
    p.add_argument("--color", default="jpeg", choices=["rgb8", "bgr8", "mono8", "jpeg", "png"])
    p.add_argument("--depth-encoding", default="16UC1", choices=["16UC1", "32FC1"])
    a = p.parse_args(list(argv) if argv is not None else None)
    out = Path(a.out)
    if out.exists():
        raise SystemExit(f"error: {out}: exists already")
    write_frames_bag([load_frame(f) for f in a.frames], out, color=a.color, depth_encoding=a.depth_encoding)
    print(f"wrote {out} ({sum(f.stat().st_size for f in ([out] if out.is_file() else out.iterdir()))} bytes)")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
