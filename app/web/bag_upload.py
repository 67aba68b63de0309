"""Recordings uploaded from the browser: a ROS 1 / RealSense ``.bag`` file, or a zip of a ROS 2 bag folder.

A bag is much larger than one frame, so it has its own limit (:data:`MAX_BAG_BYTES`); the bytes are
checked before anything is written (a ``.bag`` must start with the ROS 1 header, a zip must hold a
``metadata.yaml`` and its ``.db3`` / ``.mcap`` files, with the frame uploads' zip safety rules:
no traversal, no links, bounded members, size and compression ratio). The bag is stored in a fresh,
server-named folder under ``workspace/uploads/bags/``; :mod:`gta_core.recordings` reads it from there.
"""

from __future__ import annotations

import io
import stat
import uuid
import zipfile
from pathlib import Path, PurePosixPath

from app.web.uploads import check_member_name
from gta_core.errors import UploadError
from gta_core.io import atomic_write_bytes

#: Largest recording accepted from a browser (the browser sends it whole; the server holds it in memory once).
MAX_BAG_BYTES = 512 * 1024 * 1024
#: Largest unpacked ROS 2 bag folder.
MAX_BAG_UNPACKED = 2 * MAX_BAG_BYTES
MAX_BAG_MEMBERS = 64
MAX_BAG_RATIO = 200.0
ROS1_MAGIC = b"#ROSBAG V2.0\n"
BAG_FILES = (".db3", ".mcap", ".yaml")


def looks_like_bag(name: str, content: bytes) -> bool:
    """True for a ``.bag`` upload, or a zip that holds a ROS 2 bag folder (a ``metadata.yaml`` inside)."""
    suffix = PurePosixPath(name.replace("\\", "/")).suffix.lower()
    if suffix == ".bag":
        return True
    if suffix != ".zip" or not content.startswith(b"PK"):
        return False
    try:
        with zipfile.ZipFile(io.BytesIO(content)) as zf:
            return any(PurePosixPath(n).name == "metadata.yaml" for n in zf.namelist())
    except (zipfile.BadZipFile, OSError, ValueError):
        return False


def store_bag(name: str, content: bytes, workspace: Path) -> Path:
    """Check and store an uploaded recording; returns the path to read it from (a .bag file or a bag folder).

    Raises:
        UploadError: over the limit, not a ROS 1 bag, an unsafe or bag-less zip.
    """
    if len(content) > MAX_BAG_BYTES:
        raise UploadError(f"{name[:80]}: {len(content)} bytes is over the {MAX_BAG_BYTES // 2**20} MiB recording limit")
    root = (Path(workspace) / "uploads" / "bags" / uuid.uuid4().hex).resolve()
    if Path(workspace).resolve() not in root.parents:
        raise UploadError("upload folder escaped the workspace; refusing")
    if PurePosixPath(name.replace("\\", "/")).suffix.lower() == ".bag":
        if not content.startswith(ROS1_MAGIC):
            raise UploadError(f"{name[:80]}: not a ROS 1 bag (no '#ROSBAG V2.0' header)")
        path = root / "recording.bag"
        atomic_write_bytes(path, content)
        return path
    return _unzip_bag(content, root)


def _unzip_bag(content: bytes, root: Path) -> Path:
    try:
        zf = zipfile.ZipFile(io.BytesIO(content))
    except (zipfile.BadZipFile, OSError, ValueError) as e:
        raise UploadError(f"zip: not a readable zip archive ({e})") from None
    with zf:
        infos = [i for i in zf.infolist() if not i.is_dir()]
        if len(infos) > MAX_BAG_MEMBERS:
            raise UploadError(f"zip: {len(infos)} members, more than the {MAX_BAG_MEMBERS} allowed for one bag")
        total = 0
        for info in infos:
            check_member_name(info.filename)
            if stat.S_ISLNK(info.external_attr >> 16):
                raise UploadError(f"zip: member {info.filename[:80]!r} is a symbolic link; refusing")
            total += info.file_size
            if total > MAX_BAG_UNPACKED:
                raise UploadError(f"zip: unpacks to more than {MAX_BAG_UNPACKED // 2**20} MiB; refusing")
            if info.compress_size > 0 and info.file_size / info.compress_size > MAX_BAG_RATIO:
                raise UploadError(f"zip: member {info.filename[:80]!r} is compressed too well; refusing (zip bomb?)")
        meta = [i for i in infos if PurePosixPath(i.filename).name == "metadata.yaml"]
        if len(meta) != 1:
            raise UploadError("zip: a ROS 2 bag zip holds exactly one bag folder (one metadata.yaml)")
        folder = PurePosixPath(meta[0].filename).parent
        bag_dir = root / "bag"
        for info in infos:
            p = PurePosixPath(info.filename)
            if p.parent != folder or p.suffix.lower() not in BAG_FILES:
                continue  # only the bag's own files, from its own folder, are written
            with zf.open(info) as fh:
                data = fh.read(MAX_BAG_UNPACKED + 1)
            if len(data) != info.file_size:
                raise UploadError(f"zip: member {info.filename[:80]!r} inflates to another size than it says")
            atomic_write_bytes(bag_dir / p.name, data)
    return bag_dir
