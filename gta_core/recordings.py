"""Recordings in: one RGB-D frame out of a ROS 1 / ROS 2 bag or a RealSense ``.bag``.

Bags are read with the pure-Python ``rosbags`` library, so no ROS install is needed:

- a ROS 1 bag is a ``.bag`` file (a RealSense viewer recording is one too);
- a ROS 2 bag is a folder with ``metadata.yaml`` (sqlite3 ``.db3`` or ``.mcap`` storage); the path of
  its ``.db3`` / ``.mcap`` file is accepted as well.

Topics are picked automatically (see :func:`find_topics`), or named by the caller:

- colour: ``sensor_msgs/Image`` (``rgb8``, ``bgr8``, ``rgba8``, ``bgra8``, ``mono8``) or
  ``sensor_msgs/CompressedImage`` (JPEG / PNG);
- depth: ``sensor_msgs/Image`` aligned to the colour image, preferring topics named ``aligned``. REP 118:
  ``16UC1`` (and ``mono16``) are millimetres, ``32FC1`` metres; a RealSense recording's ``Depth Units``
  option overrides the millimetre scale of its 16-bit depth;
- intrinsics: ``sensor_msgs/CameraInfo`` (``K``), preferring the one next to the colour topic.

A frame is chosen by its index among the colour messages, or by a time in seconds **from the start of the
bag** (the earliest message's log time, as ``ros2 bag info`` and ``rosbag info`` report it). Depth and
camera info are the messages nearest to the colour image's header stamp. ``T_world_camera`` comes from TF
(``/tf`` and ``/tf_static``): the chain from the root of the TF tree to the colour image's ``frame_id``;
without TF it is left out of ``camera.json`` (identity).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gta_core.errors import FrameError, GTAError, RecordingError
from gta_core.io import write_json
from gta_core.scene import MAX_PIXELS, Camera, Frame, decode_color, save_frame

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
COLOR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8")
DEPTH_ENCODINGS = ("16uc1", "mono16", "32fc1")
#: Largest gap (s) between the colour stamp and the depth / camera-info stamp before a warning.
SYNC_WARN_S = 0.05
#: Half-width (s) of the log-time window searched for the depth nearest to the colour stamp.
SEARCH_WINDOW_S = 1.0
REALSENSE_DEPTH_UNITS = "Depth Units"


@dataclass(frozen=True)
class Topics:
    """The topics one frame is read from (``info`` is the colour camera's CameraInfo)."""

    color: str
    depth: str | None
    info: str


@dataclass(frozen=True)
class FrameStamp:
    """One colour message of a bag.

    Attributes:
        index: position among the colour topic's messages (0-based).
        t: seconds from the start of the bag (log time).
        log_time_ns: the bag's log (receive) time in nanoseconds.
    """

    index: int
    t: float
    log_time_ns: int


@dataclass
class ImportedFrame:
    """A frame read out of a bag.

    Attributes:
        frame: colour, depth (metres) and camera (``K`` from CameraInfo, pose from TF or identity).
        has_pose: whether ``T_world_camera`` came from TF (otherwise it is identity and is not written).
        world_frame: the TF root the pose is expressed in ("" without TF).
        depth_scale: metres per unit of the written ``depth.png``.
        topics, index, stamp_ns: where in the bag the frame came from (stamp: the colour header's).
        warnings: things the user should know (a large colour-depth time gap...).
    """

    frame: Frame
    has_pose: bool
    world_frame: str
    depth_scale: float
    topics: Topics
    index: int
    stamp_ns: int
    warnings: list[str] = field(default_factory=list)


# --------------------------------------------------------------------------- opening


def bag_paths(path: str | Path) -> list[Path]:
    """The path(s) ``rosbags`` opens for ``path``; raises :class:`RecordingError` for anything not a bag."""
    p = Path(path)
    if not p.exists():
        raise RecordingError(f"{p}: no such bag (expected a ROS 1 .bag file or a ROS 2 bag folder)")
    if p.is_file() and p.suffix in (".db3", ".mcap") and (p.parent / "metadata.yaml").is_file():
        p = p.parent
    if p.is_dir():
        if not (p / "metadata.yaml").is_file():
            raise RecordingError(f"{p}: not a ROS 2 bag folder (no metadata.yaml inside)")
        return [p]
    if p.suffix != ".bag":
        raise RecordingError(
            f"{p}: not a bag: expected a ROS 1 / RealSense .bag file or a ROS 2 bag folder with metadata.yaml"
        )
    with open(p, "rb") as f:
        head = f.read(13)
    if head != b"#ROSBAG V2.0\n":
        raise RecordingError(f"{p}: not a ROS 1 bag (no '#ROSBAG V2.0' header; truncated or another format)")
    return [p]


@contextmanager
def _reading(bag: Path) -> Iterator[None]:
    """Turn anything ``rosbags`` raises on a damaged bag into one :class:`RecordingError` naming it."""
    try:
        yield
    except GTAError:
        raise
    except Exception as e:  # rosbags raises many kinds on truncated bytes (struct, lz4, KeyError...)
        detail = " ".join(str(e).split())
        detail = f"{type(e).__name__}: {detail}" if detail else type(e).__name__
        raise RecordingError(f"{bag}: unreadable bag ({detail[:200]}); truncated or damaged?") from None


@contextmanager
def open_bag(path: str | Path) -> Iterator[Any]:
    """An open ``rosbags.highlevel.AnyReader`` on ``path``; errors become :class:`RecordingError`."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    paths = bag_paths(path)
    with _reading(paths[0]):
        reader = AnyReader(paths, default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    try:
        yield reader
    finally:
        try:
            reader.close()
        except Exception:  # pragma: no cover - closing a damaged bag
            pass


# --------------------------------------------------------------------------- topics


def _namespace_score(a: str, b: str) -> int:
    """How many leading path parts two topic names share."""
    n = 0
    for x, y in zip(a.strip("/").split("/"), b.strip("/").split("/"), strict=False):
        if x != y:
            break
        n += 1
    return n


def _first_encoding(reader: Any, conn: Any) -> str:
    for c, _, raw in reader.messages(connections=[conn]):
        return str(reader.deserialize(raw, c.msgtype).encoding).lower()
    return ""


def _color_rank(topic: str, msgtype: str) -> int:
    name = topic.lower()
    rank = 0
    if any(k in name for k in ("color", "rgb", "colour")):
        rank += 4
    if "image_raw" in name or "image_rect_color" in name or name.endswith("/data"):
        rank += 1
    if msgtype == IMAGE:
        rank += 2  # raw colour is lossless; prefer it to the compressed republish
    if "depth" in name or "infra" in name or "compresseddepth" in name:
        rank -= 10
    return rank


def _depth_rank(topic: str) -> int:
    name = topic.lower()
    rank = 0
    if "aligned" in name or "registered" in name:
        rank += 4
    if "depth" in name:
        rank += 2
    return rank


def find_topics(
    reader: Any, color: str | None = None, depth: str | None = None, info: str | None = None, where: str = "bag"
) -> Topics:
    """Pick the colour, aligned-depth and camera-info topics, or check the given ones.

    Colour: an Image with a colour encoding or a CompressedImage, preferring names with ``color``/``rgb``.
    Depth: an Image with a depth encoding, preferring ``aligned_depth_to_color`` / ``depth_registered``.
    Info: the CameraInfo whose topic shares the most leading path parts with the colour topic.
    """
    conns = {c.topic: c for c in reader.connections}
    listing = ", ".join(f"{t} ({c.msgtype})" for t, c in sorted(conns.items())) or "none"

    def check(topic: str, kinds: tuple[str, ...], flag: str) -> None:
        if topic not in conns:
            raise RecordingError(f"{where}: {flag} {topic}: no such topic; the bag has {listing}")
        if conns[topic].msgtype not in kinds:
            raise RecordingError(f"{where}: {flag} {topic}: is {conns[topic].msgtype}, expected {' or '.join(kinds)}")

    encodings: dict[str, str] = {}
    for t, c in conns.items():
        if c.msgtype == IMAGE and t not in (color, depth):
            encodings[t] = _first_encoding(reader, c)
    if color is not None:
        check(color, (IMAGE, COMPRESSED), "--color-topic")
    else:
        cands = [
            t
            for t, c in conns.items()
            if (c.msgtype == IMAGE and encodings.get(t) in COLOR_ENCODINGS)
            or (c.msgtype == COMPRESSED and "depth" not in t.lower())
        ]
        if not cands:  # an image in an encoding we cannot read: name the encoding rather than "no colour"
            cands = [t for t in encodings if encodings[t] not in DEPTH_ENCODINGS and "depth" not in t.lower()]
        if not cands:
            raise RecordingError(
                f"{where}: no colour topic (sensor_msgs/Image rgb8/bgr8/mono8 or CompressedImage); "
                f"the bag has {listing}; name one with --color-topic"
            )
        color = max(sorted(cands), key=lambda t: _color_rank(t, conns[t].msgtype))
    if depth is not None:
        check(depth, (IMAGE,), "--depth-topic")
    else:
        cands = [t for t, c in conns.items() if c.msgtype == IMAGE and encodings.get(t) in DEPTH_ENCODINGS]
        if not cands:  # a depth-named topic in an encoding we cannot read: say so rather than go RGB-only
            cands = [t for t in encodings if "depth" in t.lower() and encodings[t] not in COLOR_ENCODINGS]
        depth = max(sorted(cands), key=_depth_rank) if cands else None
    if info is not None:
        check(info, (CAMERA_INFO,), "--info-topic")
    else:
        cands = [t for t, c in conns.items() if c.msgtype == CAMERA_INFO]
        if not cands:
            raise RecordingError(
                f"{where}: no sensor_msgs/CameraInfo topic for the intrinsics; the bag has {listing}; "
                "name one with --info-topic"
            )
        info = max(sorted(cands), key=lambda t: (_namespace_score(t, color), "depth" not in t.lower()))
    return Topics(color=color, depth=depth, info=info)


# --------------------------------------------------------------------------- decoding


def _stamp_ns(msg: Any) -> int:
    s = msg.header.stamp
    return int(s.sec) * 1_000_000_000 + int(getattr(s, "nanosec", getattr(s, "nsec", 0)))


def _raw_rows(msg: Any, channels: int, itemsize: int, where: str) -> np.ndarray:
    """(H, W*channels*itemsize) uint8 rows of a raw Image, checked against its step and data length."""
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if h <= 0 or w <= 0 or h * w > MAX_PIXELS:
        raise RecordingError(f"{where}: image size {w}x{h} is not valid")
    row = w * channels * itemsize
    if step < row:
        raise RecordingError(f"{where}: step {step} is shorter than a {w}-pixel {msg.encoding} row ({row} bytes)")
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if data.size < step * (h - 1) + row:
        raise RecordingError(
            f"{where}: image data is {data.size} bytes, a {w}x{h} {msg.encoding} image needs {step * h} (truncated)"
        )
    data = np.pad(data, (0, max(0, step * h - data.size)))
    return data[: step * h].reshape(h, step)[:, :row]


def decode_color_msg(msg: Any, msgtype: str, where: str) -> np.ndarray:
    """(H, W, 3) uint8 RGB from a sensor_msgs Image (rgb8/bgr8/rgba8/bgra8/mono8) or CompressedImage."""
    if msgtype == COMPRESSED:
        fmt = str(msg.format).lower()
        if "depth" in fmt:
            raise RecordingError(f"{where}: compressed format '{msg.format}' is depth, not colour")
        return decode_color(bytes(np.asarray(msg.data, dtype=np.uint8)), where)
    enc = str(msg.encoding).lower()
    channels = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}.get(enc)
    if channels is None:
        raise RecordingError(
            f"{where}: unknown colour encoding '{msg.encoding}' (expected one of {', '.join(COLOR_ENCODINGS)})"
        )
    img = _raw_rows(msg, channels, 1, where).reshape(int(msg.height), int(msg.width), channels)
    if enc == "mono8":
        return np.ascontiguousarray(np.repeat(img, 3, axis=2))
    if enc.startswith("bgr"):
        img = img[:, :, 2::-1]
    return np.ascontiguousarray(img[:, :, :3])


def decode_depth_msg(msg: Any, where: str, mm_scale: float = 0.001) -> tuple[np.ndarray, float, np.ndarray | None]:
    """Depth Image -> (metres (H, W) float32, metres per raw unit, raw uint16 or None).

    REP 118: ``16UC1`` / ``mono16`` are millimetres (``mm_scale`` metres per unit: a RealSense recording's
    ``Depth Units``), ``32FC1`` metres; 0 and NaN are holes.
    """
    enc = str(msg.encoding).lower()
    big = bool(msg.is_bigendian)
    h, w = int(msg.height), int(msg.width)
    if enc in ("16uc1", "mono16"):
        raw = _raw_rows(msg, 1, 2, where).copy().view(">u2" if big else "<u2").reshape(h, w).astype(np.uint16)
        return raw.astype(np.float32) * np.float32(mm_scale), mm_scale, raw
    if enc == "32fc1":
        m = _raw_rows(msg, 1, 4, where).copy().view(">f4" if big else "<f4").reshape(h, w).astype(np.float32)
        m = np.where(np.isfinite(m) & (m > 0), m, 0).astype(np.float32)
        return m, 0.0, None
    raise RecordingError(
        f"{where}: unknown depth encoding '{msg.encoding}' (expected 16UC1 or mono16 millimetres, 32FC1 metres)"
    )


def camera_from_info(msg: Any, where: str) -> tuple[int, int, np.ndarray]:
    """(width, height, K (3, 3)) from a sensor_msgs CameraInfo."""
    k = getattr(msg, "k", None)
    if k is None:
        k = getattr(msg, "K", None)
    K = np.asarray(k, dtype=np.float64).reshape(-1)
    if K.size != 9 or not np.isfinite(K).all() or K[0] <= 0 or K[4] <= 0:
        raise RecordingError(f"{where}: CameraInfo K is not a valid intrinsic matrix ({K.tolist()})")
    return int(msg.width), int(msg.height), K.reshape(3, 3)


# --------------------------------------------------------------------------- TF


def _quat_matrix(q: Any, t: Any) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    quat = np.array([q.x, q.y, q.z, q.w], dtype=np.float64)
    n = np.linalg.norm(quat)
    if not np.isfinite(quat).all() or n < 1e-9:
        raise RecordingError(f"TF: invalid rotation quaternion {quat.tolist()}")
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(quat / n).as_matrix()
    T[:3, 3] = [t.x, t.y, t.z]
    return T


def tf_tree(reader: Any, stamp_ns: int) -> dict[str, tuple[str, np.ndarray]]:
    """``{child: (parent, T_parent_child)}`` from ``/tf_static`` and the ``/tf`` messages nearest ``stamp_ns``."""
    edges: dict[str, tuple[str, np.ndarray, int]] = {}
    conns = [c for c in reader.connections if c.msgtype.endswith(("/TFMessage", "/tfMessage"))]
    if not conns:  # (an empty connection list means every message to rosbags)
        return {}
    for c, _, raw in reader.messages(connections=conns):
        static = "static" in c.topic
        for tr in reader.deserialize(raw, c.msgtype).transforms:
            child, parent = tr.child_frame_id.lstrip("/"), tr.header.frame_id.lstrip("/")
            gap = 0 if static else abs(_stamp_ns(tr) - stamp_ns)
            if child not in edges or gap <= edges[child][2]:
                edges[child] = (parent, _quat_matrix(tr.transform.rotation, tr.transform.translation), gap)
    return {k: (p, T) for k, (p, T, _) in edges.items()}


def chain_to_root(tree: dict[str, tuple[str, np.ndarray]], frame_id: str) -> tuple[str, np.ndarray] | None:
    """(root frame, T_root_frame) by walking parents from ``frame_id``; None when the frame is not in TF."""
    frame = frame_id.lstrip("/")
    if frame not in tree:  # the root of a tree, or not in TF at all
        return (frame, np.eye(4)) if any(parent == frame for parent, _ in tree.values()) else None
    T = np.eye(4)
    seen = {frame}
    while frame in tree:
        parent, T_pc = tree[frame]
        T = T_pc @ T
        if parent in seen:
            raise RecordingError(f"TF: the transforms form a cycle at '{parent}'")
        seen.add(parent)
        frame = parent
    return frame, T


# --------------------------------------------------------------------------- frames


def _connection(reader: Any, topic: str) -> Any:
    return next(c for c in reader.connections if c.topic == topic)


def _color_log_times(reader: Any, conn: Any) -> list[int]:
    return [t for _, t, _ in reader.messages(connections=[conn])]


def list_frames(bag: str | Path, color_topic: str | None = None) -> list[FrameStamp]:
    """The colour messages of ``bag`` (index and seconds from the bag's start), for a frame picker."""
    with open_bag(bag) as reader, _reading(Path(bag)):
        topics = find_topics(reader, color=color_topic, where=str(bag))
        start = int(reader.start_time)
        times = _color_log_times(reader, _connection(reader, topics.color))
    return [FrameStamp(i, (t - start) / 1e9, t) for i, t in enumerate(times)]


def _nearest(reader: Any, conn: Any, log_ns: int, stamp_ns: int) -> tuple[Any, int] | None:
    """The message of ``conn`` whose header stamp is nearest ``stamp_ns`` (searched around ``log_ns``)."""
    win = int(SEARCH_WINDOW_S * 1e9)
    best: tuple[Any, int] | None = None
    for window in ((log_ns - win, log_ns + win + 1), (None, None)):
        for c, _, raw in reader.messages(connections=[conn], start=window[0], stop=window[1]):
            msg = reader.deserialize(raw, c.msgtype)
            gap = abs(_stamp_ns(msg) - stamp_ns)
            if best is None or gap < best[1]:
                best = (msg, gap)
        if best is not None:
            return best
    return None


def _realsense_depth_units(reader: Any, depth_topic: str) -> float | None:
    """A RealSense recording's ``Depth Units`` option (metres per unit) for the sensor of ``depth_topic``."""
    sensor = "/".join(depth_topic.split("/")[:3])  # /device_0/sensor_0
    for c in reader.connections:
        if c.topic.startswith(sensor + "/option/" + REALSENSE_DEPTH_UNITS) and c.topic.endswith("/value"):
            for cc, _, raw in reader.messages(connections=[c]):
                v = float(reader.deserialize(raw, cc.msgtype).data)
                if np.isfinite(v) and v > 0:
                    return v
    return None


def register_depth(
    depth: np.ndarray, K_depth: np.ndarray, K_color: np.ndarray, T_color_depth: np.ndarray, size: tuple[int, int]
) -> np.ndarray:
    """Depth (H_d, W_d) metres from the depth camera -> (H, W) metres in the colour image (``size`` = W, H).

    Each valid depth pixel is back-projected, moved into the colour camera by ``T_color_depth`` and splatted
    onto its nearest colour pixel, keeping the nearest surface; colour pixels nothing lands on are holes (0).
    """
    w, h = size
    v, u = np.nonzero(depth > 0)
    z = depth[v, u].astype(np.float64)
    p = np.stack([(u - K_depth[0, 2]) / K_depth[0, 0] * z, (v - K_depth[1, 2]) / K_depth[1, 1] * z, z], axis=1)
    p = p @ T_color_depth[:3, :3].T + T_color_depth[:3, 3]
    front = p[:, 2] > 1e-6
    p = p[front]
    uc = np.rint(K_color[0, 0] * p[:, 0] / p[:, 2] + K_color[0, 2]).astype(np.int64)
    vc = np.rint(K_color[1, 1] * p[:, 1] / p[:, 2] + K_color[1, 2]).astype(np.int64)
    inside = (uc >= 0) & (uc < w) & (vc >= 0) & (vc < h)
    out = np.full(h * w, np.inf)
    np.minimum.at(out, vc[inside] * w + uc[inside], p[inside, 2])
    out[~np.isfinite(out)] = 0.0
    return out.reshape(h, w).astype(np.float32)


def _depth_info_topic(reader: Any, topics: Topics) -> str | None:
    """The depth camera's own CameraInfo (nearer the depth topic than the colour one), if the bag has one."""
    assert topics.depth is not None
    best, best_score = None, 0
    for c in reader.connections:
        if c.msgtype != CAMERA_INFO or c.topic == topics.info:
            continue
        score = _namespace_score(c.topic, topics.depth)
        if score > max(best_score, _namespace_score(c.topic, topics.color)):
            best, best_score = c.topic, score
    return best


def _realsense_extrinsic(reader: Any, stream_topic: str) -> np.ndarray | None:
    """``T_stream_reference`` of a RealSense recording's stream (``<stream>/tf/<reference id>``)."""
    prefix = stream_topic.rsplit("/image/", 1)[0] + "/tf/"
    for c in reader.connections:
        if c.topic.startswith(prefix) and c.msgtype == "geometry_msgs/msg/Transform":
            for cc, _, raw in reader.messages(connections=[c]):
                tr = reader.deserialize(raw, cc.msgtype)
                return _quat_matrix(tr.rotation, tr.translation)
    return None


def _register_if_needed(
    reader: Any,
    topics: Topics,
    dinfo: str,
    dmsg: Any,
    depth_m: np.ndarray,
    color_cam: tuple[int, int, np.ndarray],
    color_frame: str,
    tree: dict[str, tuple[str, np.ndarray]],
    where: str,
) -> tuple[np.ndarray, str] | None:
    """Depth registered to colour when the depth topic has its own camera; None when it is already aligned."""
    assert topics.depth is not None
    width, height, K = color_cam
    hit = _nearest(reader, _connection(reader, dinfo), 0, _stamp_ns(dmsg))
    if hit is None:
        return None
    wd, hd, Kd = camera_from_info(hit[0], f"{where}: {dinfo}")
    if (wd, hd) != (depth_m.shape[1], depth_m.shape[0]):
        raise RecordingError(
            f"{where}: {dinfo} is for {wd}x{hd} images but depth {topics.depth} is {depth_m.shape[1]}x{depth_m.shape[0]}"
        )
    T_cd, source = None, ""
    dframe = str(dmsg.header.frame_id)
    a, b = chain_to_root(tree, color_frame), chain_to_root(tree, dframe)
    if dframe and color_frame and a is not None and b is not None and a[0] == b[0]:
        T_cd, source = np.linalg.inv(a[1]) @ b[1], f"TF {dframe} -> {color_frame}"
    else:
        T_c, T_d = _realsense_extrinsic(reader, topics.color), _realsense_extrinsic(reader, topics.depth)
        if T_c is not None and T_d is not None:
            T_cd, source = T_c @ np.linalg.inv(T_d), "the recording's stream extrinsics"
    same = (wd, hd) == (width, height) and np.allclose(Kd, K) and (T_cd is None or np.allclose(T_cd, np.eye(4)))
    if same:
        return None
    if T_cd is None:
        if (wd, hd) != (width, height):
            raise RecordingError(
                f"{where}: depth {topics.depth} ({wd}x{hd}) is not aligned to colour {topics.color} "
                f"({width}x{height}) and the bag has no depth-to-colour transform (TF or stream extrinsics); "
                "record the aligned depth (e.g. aligned_depth_to_color) or pick one with --depth-topic"
            )
        T_cd, source = np.eye(4), "the two intrinsics only (no extrinsics in the bag)"
    reg = register_depth(depth_m, Kd, K, T_cd, (width, height))
    return reg, f"depth registered to colour with {dinfo} and {source}"


def read_frame(
    bag: str | Path,
    index: int | None = None,
    time: float | None = None,
    color_topic: str | None = None,
    depth_topic: str | None = None,
    info_topic: str | None = None,
) -> ImportedFrame:
    """Read one frame of ``bag``: colour message ``index`` (default 0), or the one nearest ``time``.

    Args:
        index: 0-based index among the colour topic's messages.
        time: seconds from the start of the bag (log time); not with ``index``.

    Raises:
        RecordingError: not a bag, damaged bytes, missing topics, unknown encodings, colour and depth of
            different sizes, an index or time outside the recording.
    """
    if index is not None and time is not None:
        raise RecordingError("choose a frame by index or by time, not both")
    where = str(bag)
    with open_bag(bag) as reader, _reading(Path(bag)):
        topics = find_topics(reader, color_topic, depth_topic, info_topic, where)
        start, end = int(reader.start_time), int(reader.end_time)
        cconn = _connection(reader, topics.color)
        times = _color_log_times(reader, cconn)
        if not times:
            raise RecordingError(f"{where}: colour topic {topics.color} has no messages")
        if time is not None:
            if not np.isfinite(time) or time < 0 or time > (end - start) / 1e9 + 1.0:
                raise RecordingError(
                    f"{where}: --time {time}: outside the recording (0 to {(end - start) / 1e9:.3f} s from its start)"
                )
            target = start + int(time * 1e9)
            index = int(np.argmin([abs(t - target) for t in times]))
        index = 0 if index is None else index
        if not 0 <= index < len(times):
            raise RecordingError(
                f"{where}: --index {index}: the colour topic has {len(times)} frames (0 to {len(times) - 1})"
            )
        log_ns = times[index]
        raw = next(r for i, (_, _, r) in enumerate(reader.messages(connections=[cconn])) if i == index)
        msg = reader.deserialize(raw, cconn.msgtype)
        color = decode_color_msg(msg, cconn.msgtype, f"{where}: {topics.color}")
        stamp = _stamp_ns(msg) or log_ns
        frame_id = str(msg.header.frame_id)
        warnings: list[str] = []

        info_hit = _nearest(reader, _connection(reader, topics.info), log_ns, stamp)
        if info_hit is None:
            raise RecordingError(f"{where}: camera-info topic {topics.info} has no messages")
        width, height, K = camera_from_info(info_hit[0], f"{where}: {topics.info}")
        if (width, height) != (color.shape[1], color.shape[0]):
            raise RecordingError(
                f"{where}: {topics.info} is for {width}x{height} images but colour {topics.color} is "
                f"{color.shape[1]}x{color.shape[0]}; pass the colour camera's --info-topic"
            )
        depth_m, scale = None, 0.001
        tree = tf_tree(reader, stamp)
        if topics.depth is not None:
            hit = _nearest(reader, _connection(reader, topics.depth), log_ns, stamp)
            if hit is None:
                raise RecordingError(f"{where}: depth topic {topics.depth} has no messages")
            dmsg, gap = hit
            mm = _realsense_depth_units(reader, topics.depth) or 0.001
            depth_m, raw_scale, _ = decode_depth_msg(dmsg, f"{where}: {topics.depth}", mm)
            aligned = any(k in topics.depth.lower() for k in ("aligned", "registered"))
            dinfo = None if aligned else _depth_info_topic(reader, topics)
            if dinfo is not None:
                registered = _register_if_needed(
                    reader, topics, dinfo, dmsg, depth_m, (width, height, K), str(msg.header.frame_id), tree, where
                )
                if registered is not None:
                    depth_m, raw_scale, note = registered[0], 0.0, registered[1]
                    warnings.append(note)
            if depth_m.shape != color.shape[:2]:
                raise RecordingError(
                    f"{where}: depth {topics.depth} is {depth_m.shape[1]}x{depth_m.shape[0]} but colour "
                    f"{topics.color} is {color.shape[1]}x{color.shape[0]}; the depth must be aligned to the "
                    "colour image (e.g. aligned_depth_to_color); pick one with --depth-topic"
                )
            scale = raw_scale or (0.0001 if float(depth_m.max(initial=0)) < 6.5 else 0.001)
            if gap > SYNC_WARN_S * 1e9:
                warnings.append(f"depth is {gap / 1e9:.3f} s away from the colour image")
        else:
            warnings.append("the bag has no depth topic: the frame is RGB-only")
        found = chain_to_root(tree, frame_id) if frame_id else None
    T = np.eye(4) if found is None else found[1]
    camera = Camera(width, height, K, depth_scale=scale, T_world_camera=T)
    frame = Frame(color=color, camera=camera, depth=depth_m, name=Path(bag).stem)
    return ImportedFrame(
        frame=frame,
        has_pose=found is not None,
        world_frame=found[0] if found else "",
        depth_scale=scale,
        topics=topics,
        index=index,
        stamp_ns=stamp,
        warnings=warnings,
    )


def write_frame(imported: ImportedFrame, out: str | Path) -> Path:
    """Write an imported frame as a frame directory; ``T_world_camera`` only where TF gave it."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise FrameError(f"--out {out}: exists and is not a folder")
    save_frame(imported.frame, out)
    cam = imported.frame.camera.to_json()
    if not imported.has_pose:
        cam.pop("T_world_camera")
    write_json(out / "camera.json", cam)
    return out
