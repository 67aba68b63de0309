"""Atomic file writes: nothing a user saved is ever left truncated (and one JSON reader with a clear error).

Every save goes to a temporary file in the destination's folder, is flushed and
``fsync``-ed, then renamed over the destination (``os.replace`` is atomic on
POSIX), and the folder is fsync-ed so the rename itself survives a crash.

``mkstemp`` creates its file with mode 0600 whatever the umask; the temporary file is
given the mode a plain ``open`` would give (``0666 & ~umask``: 0644 under the usual 022)
before any data goes in, so saved files can be shared and the rename stays the only step.
"""

from __future__ import annotations

import json
import os
import tempfile
import threading
from pathlib import Path
from typing import Any

from gta_core.errors import GTAError

_umask_lock = threading.Lock()


def current_umask() -> int:
    """The process umask, read without changing it (``/proc``), else by a locked set-and-restore."""
    try:
        with open("/proc/self/status", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):  # pragma: no cover - not Linux, or an old kernel
        pass
    with _umask_lock:  # pragma: no cover
        mask = os.umask(0o022)
        os.umask(mask)
        return mask


def file_mode() -> int:
    """The mode a newly created regular file gets: ``0o666 & ~umask``."""
    return 0o666 & ~current_umask()


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, file_mode())
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    try:
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:  # pragma: no cover - some filesystems refuse directory fsync
        pass
    return path


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def _default(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def to_json(obj: Any, indent: int | None = 2) -> str:
    """JSON text of ``obj``; numpy arrays and scalars become lists and numbers."""
    return json.dumps(obj, indent=indent, default=_default, allow_nan=False)


def write_json(path: str | os.PathLike[str], obj: Any, indent: int | None = 2) -> Path:
    """Serialize ``obj`` (numpy-aware, no NaN) and write it atomically."""
    return atomic_write_text(path, to_json(obj, indent) + "\n")


def read_json(path: str | os.PathLike[str]) -> Any:
    """The JSON document in a file.

    Raises:
        GTAError: the file cannot be read, or is not UTF-8 JSON (naming the file).
    """
    p = Path(path)
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise GTAError(f"{p}: not readable JSON ({e})") from None
