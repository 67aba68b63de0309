"""Safe uploads: frames sent from the browser, as single files or a zip of a frame directory.

Rules (the web surface never trusts a client):

- every upload has a size limit (:data:`MAX_UPLOAD_BYTES`) and a type check (the
  file's name *and* its magic bytes must agree: PNG, JPEG, ``.npy``, JSON, zip);
- ``.npy`` depth is decoded with ``np.load(allow_pickle=False)`` (in :mod:`gta_core.scene`);
- zips are checked member by member before anything is read: no absolute paths, no
  ``..``, no drive letters or backslashes, no links, at most :data:`MAX_ZIP_MEMBERS`
  members, at most :data:`MAX_UNCOMPRESSED_BYTES` in all, and a compression ratio of
  at most :data:`MAX_RATIO`; sizes are re-checked while inflating (headers can lie);
- client file names are never used as paths: the frame is written into a fresh,
  server-named folder under ``workspace/uploads/`` and the result is checked to lie
  inside the workspace.

Failures raise :class:`~gta_core.errors.UploadError` (or :class:`FrameError` for a
readable file that is not a valid frame); the app shows them as notifications.
"""

from __future__ import annotations

import io
import re
import stat
import uuid
import zipfile
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

from gta_core.errors import UploadError
from gta_core.io import atomic_write_bytes
from gta_core.scene import Frame, frame_from_bytes

MAX_UPLOAD_BYTES = 64 * 1024 * 1024
MAX_ZIP_MEMBERS = 32
MAX_UNCOMPRESSED_BYTES = 256 * 1024 * 1024
MAX_RATIO = 200.0

#: Frame-directory files an upload may carry, by canonical name.
ALLOWED = ("color.png", "color.jpg", "color.webp", "depth.png", "depth.npy", "camera.json", "keypoints.json", "gt.json")

_MAGIC = {
    "png": (b"\x89PNG\r\n\x1a\n",),
    "jpg": (b"\xff\xd8\xff",),
    "webp": (b"RIFF",),
    "npy": (b"\x93NUMPY",),
    "zip": (b"PK\x03\x04", b"PK\x05\x06"),
}


def _kind_of(name: str) -> str:
    suffix = PurePosixPath(name.replace("\\", "/")).suffix.lower()
    return {
        ".png": "png",
        ".jpg": "jpg",
        ".jpeg": "jpg",
        ".webp": "webp",
        ".npy": "npy",
        ".json": "json",
        ".zip": "zip",
    }.get(suffix, "")


def check_type(name: str, content: bytes) -> str:
    """The upload's kind (``png``, ``jpg``, ``npy``, ``json`` or ``zip``) when name and bytes agree.

    Raises:
        UploadError: too large, empty, an unknown extension, or bytes that do not match it.
    """
    if len(content) > MAX_UPLOAD_BYTES:
        raise UploadError(
            f"{_show(name)}: {len(content)} bytes is over the {MAX_UPLOAD_BYTES // 2**20} MiB upload limit"
        )
    if not content:
        raise UploadError(f"{_show(name)}: the file is empty")
    kind = _kind_of(name)
    if not kind:
        raise UploadError(
            f"{_show(name)}: unsupported file type; upload color.png/.jpg, depth.png, depth.npy, camera.json, "
            "keypoints.json or a .zip of a frame directory"
        )
    if kind == "json":
        head = content.lstrip()[:1]
        if head not in (b"{", b"["):
            raise UploadError(f"{_show(name)}: not a JSON document")
    elif not content.startswith(_MAGIC[kind]) or (kind == "webp" and content[8:12] != b"WEBP"):
        raise UploadError(f"{_show(name)}: the contents are not a {kind.upper()} file")
    return kind


def _show(name: str) -> str:
    """A client-supplied name made safe to print (no control characters, bounded)."""
    return re.sub(r"[^\x20-\x7e]", "?", str(name))[:80] or "upload"


def _canonical(name: str) -> str | None:
    """Map a member or file name to one of :data:`ALLOWED` (by its base name), or None."""
    base = PurePosixPath(name.replace("\\", "/")).name.lower()
    if base == "color.jpeg":
        base = "color.jpg"
    return base if base in ALLOWED else None


def check_member_name(name: str) -> None:
    """Refuse zip member names that could escape the extraction folder."""
    if not name or "\x00" in name:
        raise UploadError("zip: a member has an empty or NUL-containing name")
    if "\\" in name:
        raise UploadError(f"zip: member {_show(name)!r} uses backslashes; refusing (path traversal risk)")
    if name.startswith("/") or re.match(r"^[A-Za-z]:", name):
        raise UploadError(f"zip: member {_show(name)!r} is an absolute path; refusing")
    parts = PurePosixPath(name).parts
    if any(p == ".." for p in parts):
        raise UploadError(f"zip: member {_show(name)!r} contains '..'; refusing (path traversal)")
    if len(parts) > 3:
        raise UploadError(f"zip: member {_show(name)!r} is nested too deep; zip one frame directory")


def read_zip(content: bytes) -> dict[str, bytes]:
    """The frame files inside a zip, keyed by canonical name, after every safety check.

    Raises:
        UploadError: traversal, links, too many members, a zip bomb, or a corrupt archive.
    """
    try:
        zf = zipfile.ZipFile(io.BytesIO(content))
    except (zipfile.BadZipFile, OSError, ValueError) as e:
        raise UploadError(f"zip: not a readable zip archive ({e})") from None
    with zf:
        infos = zf.infolist()
        if len(infos) > MAX_ZIP_MEMBERS:
            raise UploadError(f"zip: {len(infos)} members, more than the {MAX_ZIP_MEMBERS} allowed for one frame")
        total = 0
        for info in infos:
            check_member_name(info.filename)
            mode = info.external_attr >> 16
            if stat.S_ISLNK(mode):
                raise UploadError(f"zip: member {_show(info.filename)!r} is a symbolic link; refusing")
            total += info.file_size
            if total > MAX_UNCOMPRESSED_BYTES:
                raise UploadError(
                    f"zip: uncompresses to more than {MAX_UNCOMPRESSED_BYTES // 2**20} MiB; refusing (zip bomb?)"
                )
            if info.compress_size > 0 and info.file_size / info.compress_size > MAX_RATIO:
                raise UploadError(
                    f"zip: member {_show(info.filename)!r} has compression ratio "
                    f"{info.file_size / info.compress_size:.0f}:1, over {MAX_RATIO:.0f}:1; refusing (zip bomb?)"
                )
        out: dict[str, bytes] = {}
        inflated = 0
        for info in infos:
            if info.is_dir():
                continue
            canon = _canonical(info.filename)
            if canon is None:
                continue  # unrelated files (README, thumbnails) are ignored, never written
            if canon in out:
                raise UploadError(f"zip: more than one {canon}; zip a single frame directory")
            chunks = []
            try:
                with zf.open(info) as fh:
                    while True:
                        chunk = fh.read(1 << 20)
                        if not chunk:
                            break
                        inflated += len(chunk)
                        if inflated > MAX_UNCOMPRESSED_BYTES or len(chunk) > MAX_UPLOAD_BYTES:
                            raise UploadError("zip: inflates past the size limit; refusing (zip bomb?)")
                        chunks.append(chunk)
            except (zipfile.BadZipFile, OSError, EOFError, RuntimeError, NotImplementedError, ValueError) as e:
                raise UploadError(f"zip: member {_show(info.filename)!r} is corrupt or encrypted ({e})") from None
            out[canon] = b"".join(chunks)
    return out


@dataclass
class PendingFrame:
    """Files of one frame uploaded one at a time by a client, until the frame is complete.

    A lone image whose name is not a frame file's (``mug.jpg``, not ``color.png``) uploaded as a reference is a
    *photo* (:meth:`complete_for`): complete at once, with no camera and no depth.
    """

    files: dict[str, bytes] = field(default_factory=dict)
    photo: bool = False

    def add(self, name: str, content: bytes) -> list[str]:
        """Add an uploaded file (or zip); returns the canonical names now held.

        Raises:
            UploadError: on a type or safety check failure.
        """
        kind = check_type(name, content)
        if kind == "zip":
            files = read_zip(content)
            if not files:
                raise UploadError(f"{_show(name)}: the zip holds no frame files ({', '.join(ALLOWED)})")
            for canon, data in files.items():
                check_type(canon, data)
            self.files = files
        else:
            canon = _canonical(name)
            self.photo = canon is None and kind in ("png", "jpg", "webp") and not self.files
            if canon is None:
                # A lone image or array is taken by its type: an image is the colour, an array the depth.
                canon = {"png": "color.png", "jpg": "color.jpg", "webp": "color.webp", "npy": "depth.npy"}.get(kind)
                if canon is None:
                    raise UploadError(
                        f"{_show(name)}: a JSON upload must be named camera.json, keypoints.json or gt.json"
                    )
            self.files[canon] = content
        return sorted(self.files)

    @property
    def complete(self) -> bool:
        return ("color.png" in self.files or "color.jpg" in self.files) and "camera.json" in self.files

    def complete_for(self, role: str) -> bool:
        """Complete as a frame, or (``role == "reference"``) a photo: one image file not named like a frame's."""
        return self.complete or (role == "reference" and self.photo and len(self.files) == 1)

    def missing(self) -> list[str]:
        out = []
        if "color.png" not in self.files and "color.jpg" not in self.files:
            out.append("color.png")
        if "camera.json" not in self.files:
            out.append("camera.json")
        return out


def build_frame(files: dict[str, bytes], name: str = "upload") -> Frame:
    """Decode and validate an uploaded frame (raises FrameError / UploadError)."""
    color = files.get("color.png", files.get("color.jpg", files.get("color.webp")))
    depth, kind = None, "png"
    if "depth.png" in files:
        depth = files["depth.png"]
    elif "depth.npy" in files:
        depth, kind = files["depth.npy"], "npy"
    if color is None or ("camera.json" not in files and (depth is not None or len(files) > 1)):
        raise UploadError(
            "upload: a frame needs color.png and camera.json (depth is optional); a photo reference is one image"
        )
    return frame_from_bytes(color, files.get("camera.json"), depth, kind, name=name, where=name)


def store_frame(files: dict[str, bytes], workspace: Path, label: str = "upload") -> tuple[Path, Frame]:
    """Validate the frame, then write it into a fresh folder under ``workspace/uploads``.

    The folder name is generated by the server; ``label`` is only sanitised into a prefix.

    Returns:
        (the frame directory, the loaded frame).
    """
    stem = re.sub(r"[^A-Za-z0-9_\-]+", "_", label)[:40].strip("_") or "upload"
    frame = build_frame(files, name=stem)
    root = (Path(workspace) / "uploads").resolve()
    dest = (root / f"{stem}-{uuid.uuid4().hex[:8]}").resolve()
    if root not in dest.parents:  # pragma: no cover - the name is ours, this is a belt-and-braces check
        raise UploadError("upload: refusing to write outside the workspace")
    dest.mkdir(parents=True, exist_ok=False)
    for canon, data in files.items():
        target = (dest / canon).resolve()
        if target.parent != dest:  # pragma: no cover - canon comes from ALLOWED
            raise UploadError("upload: refusing to write outside the workspace")
        atomic_write_bytes(target, data)
    frame.name = stem
    frame.path = dest
    return dest, frame
