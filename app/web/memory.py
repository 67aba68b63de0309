"""One byte budget for the app's in-memory caches (features, clouds, the robot), least recently used out first.

The server keeps three kinds of derived data that grow with use: feature pairs
(:class:`app.web.heatmap_view.FeatureStore`), loaded frames with their display clouds
(:class:`app.web.catalog.Catalog`) and the robot description drawn in the preview. They all live in
one :class:`ByteBudget` (``gta app --cache-mb``, default 2048): each entry is sized once when it is
stored (:func:`deep_nbytes`), and storing past the budget evicts the least recently used entries of
any kind. An evicted entry is rebuilt on its next use (a frame is reloaded from its directory,
features are extracted again), so eviction costs time, never correctness.

Key concepts:

- keys are tuples whose first item names the cache (``("features", ...)``, ``("frame", key)``,
  ``("robot", path)``), so :meth:`ByteBudget.stats` can report each kind;
- an entry larger than the whole budget is still returned to its caller, but not kept;
- a caller that still holds a value (a tab showing a frame) keeps it alive: the budget bounds what
  the caches hold, and the tabs' own frames are part of the fixed overhead per session;
- an evicted array's memory must go back to the system, not stay in the allocator's arenas: the app
  asks glibc to serve every large block with ``mmap`` (:func:`return_large_blocks`), so the
  process's resident memory follows the budget (tests/test_load_memory.py measures it).
"""

from __future__ import annotations

import ctypes
import dataclasses
import logging
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Any, TypeVar

import numpy as np

log = logging.getLogger("gta.app")

#: Default budget, MiB (``--cache-mb``).
DEFAULT_CACHE_MB = 2048
MIB = 1024 * 1024

T = TypeVar("T")

#: glibc's ``mallopt`` parameter for the mmap threshold.
_M_MMAP_THRESHOLD = -3


def return_large_blocks(threshold_bytes: int = MIB) -> bool:
    """Have glibc serve every allocation of ``threshold_bytes`` or more with ``mmap`` (returns whether it could).

    glibc otherwise raises its mmap threshold after the first large ``free`` (up to 32 MiB), so frames and
    feature maps end up in per-thread heap arenas whose freed memory stays resident: the process would
    grow past the budget although the caches keep to it. A fixed threshold turns that off; each freed
    large array is unmapped at once. Elsewhere than glibc this does nothing and returns False.
    """
    try:
        libc = ctypes.CDLL("libc.so.6")
        return bool(libc.mallopt(_M_MMAP_THRESHOLD, int(threshold_bytes)))
    except (OSError, AttributeError):
        return False


def deep_nbytes(obj: Any, _seen: set[int] | None = None, _depth: int = 0) -> int:
    """Bytes held by the arrays (numpy, torch) and byte strings inside ``obj``, each buffer counted once.

    Walks dataclasses, dicts, lists, tuples, sets and plain objects' ``__dict__`` (12 levels deep);
    an array view counts its base buffer once. Small Python objects are not counted: for the app's
    caches the arrays are nearly all of the memory.
    """
    seen = set() if _seen is None else _seen
    if _depth > 12 or obj is None or isinstance(obj, (int, float, bool, str)):
        return 0
    if isinstance(obj, np.ndarray):
        base = obj
        while isinstance(base.base, np.ndarray):
            base = base.base
        if id(base) in seen:
            return 0
        seen.add(id(base))
        return int(base.nbytes)
    if id(obj) in seen:
        return 0
    seen.add(id(obj))
    if isinstance(obj, (bytes, bytearray, memoryview)):
        return len(obj)
    nelement = getattr(obj, "nelement", None)
    if callable(nelement) and callable(getattr(obj, "element_size", None)):  # a torch tensor
        return int(obj.nelement() * obj.element_size())
    d = _depth + 1
    if isinstance(obj, dict):
        return sum(deep_nbytes(k, seen, d) + deep_nbytes(v, seen, d) for k, v in obj.items())
    if isinstance(obj, (list, tuple, set, frozenset)):
        return sum(deep_nbytes(v, seen, d) for v in obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return sum(deep_nbytes(getattr(obj, f.name, None), seen, d) for f in dataclasses.fields(obj))
    attrs = getattr(obj, "__dict__", None)
    if isinstance(attrs, dict):
        return sum(deep_nbytes(v, seen, d) for v in attrs.values())
    return 0


@dataclasses.dataclass
class _Entry:
    value: Any
    nbytes: int


class ByteBudget:
    """A thread-safe LRU of values sized in bytes; what is stored never exceeds ``max_bytes``.

    Args:
        max_bytes: the budget in bytes (> 0).
    """

    def __init__(self, max_bytes: int) -> None:
        if max_bytes <= 0:
            raise ValueError(f"a cache budget must be positive, got {max_bytes} bytes")
        self.max_bytes = int(max_bytes)
        self._items: OrderedDict[Hashable, _Entry] = OrderedDict()
        self._used = 0
        self._lock = threading.Lock()
        self.evictions = 0

    @property
    def used_bytes(self) -> int:
        return self._used

    def __contains__(self, key: Hashable) -> bool:
        with self._lock:
            return key in self._items

    def __len__(self) -> int:
        return len(self._items)

    def get(self, key: Hashable) -> Any:
        """The value stored under ``key`` (now the most recently used), or None."""
        with self._lock:
            e = self._items.get(key)
            if e is None:
                return None
            self._items.move_to_end(key)
            return e.value

    def put(self, key: Hashable, value: T, nbytes: int | None = None) -> T:
        """Store ``value`` (sized with :func:`deep_nbytes` unless ``nbytes`` is given), evicting the least
        recently used entries until it fits; returns ``value``. A value larger than the budget is not kept."""
        size = deep_nbytes(value) if nbytes is None else int(nbytes)
        with self._lock:
            old = self._items.pop(key, None)
            if old is not None:
                self._used -= old.nbytes
            if size > self.max_bytes:
                log.warning("cache: %s (%.1f MB) is larger than the whole budget; not kept", key, size / MIB)
                return value
            while self._items and self._used + size > self.max_bytes:
                k, e = self._items.popitem(last=False)
                self._used -= e.nbytes
                self.evictions += 1
                log.info("cache: evicted %s (%.1f MB)", k, e.nbytes / MIB)
            self._items[key] = _Entry(value, size)
            self._used += size
        return value

    def get_or_put(self, key: Hashable, make: Callable[[], T]) -> T:
        """The value under ``key``, or ``make()`` stored there (``make`` runs outside the lock)."""
        hit = self.get(key)
        if hit is not None:
            return hit
        return self.put(key, make())

    def discard(self, key: Hashable) -> None:
        with self._lock:
            e = self._items.pop(key, None)
            if e is not None:
                self._used -= e.nbytes

    def keys(self, kind: str | None = None) -> list[Hashable]:
        """Stored keys, least recently used first (only those of cache ``kind`` when given)."""
        with self._lock:
            return [k for k in self._items if kind is None or (isinstance(k, tuple) and k and k[0] == kind)]

    def stats(self) -> dict[str, Any]:
        """``{"used_mb", "budget_mb", "entries", "evictions", "by_kind": {kind: MB}}``."""
        with self._lock:
            by: dict[str, float] = {}
            for k, e in self._items.items():
                kind = str(k[0]) if isinstance(k, tuple) and k else "other"
                by[kind] = by.get(kind, 0.0) + e.nbytes / MIB
            return {
                "used_mb": round(self._used / MIB, 2),
                "budget_mb": round(self.max_bytes / MIB, 2),
                "entries": len(self._items),
                "evictions": self.evictions,
                "by_kind": {k: round(v, 2) for k, v in by.items()},
            }
