"""Feature caching: on disk (safe ``.npz``, no pickle) and in memory (an LRU for the app).

The key of a frame's features is the SHA-256 of its colour bytes, depth bytes, camera,
the backbone name and the backbone's full config (JSON, sorted keys). A pair's key (for
backbones that fuse a pair jointly, such as ``sd-dino``'s co-PCA) is the hash of both frame
keys in order. Cached files live in ``$GTA_CACHE_DIR`` (else ``~/.cache/gta/features``), one
``<key>.npz`` per feature map, written atomically.

Typical use::

    cache = FeatureCache()
    fm = cache.extract(backbone, frame)
    ref_fm, tgt_fm = cache.extract_pair(backbone, ref, tgt)
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import sys
from collections import OrderedDict
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from gta_core.features.base import Backbone, BaseBackbone, FeatureMap
from gta_core.io import atomic_write_bytes
from gta_core.scene import Frame

ENV_CACHE_DIR = "GTA_CACHE_DIR"
FORMAT = 1
#: backbones whose extraction is slow enough for a progress bar
NEURAL = ("dinov2", "sd", "sd-dino")


def default_cache_dir() -> Path:
    """``$GTA_CACHE_DIR``, else ``~/.cache/gta/features``."""
    env = os.environ.get(ENV_CACHE_DIR)
    return Path(env).expanduser() if env else Path("~/.cache/gta/features").expanduser()


def _json(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)


def frame_key(frame: Frame) -> str:
    """SHA-256 of a frame's content (colour, depth, camera)."""
    h = hashlib.sha256()
    c = np.ascontiguousarray(frame.color)
    h.update(f"color{c.shape}{c.dtype}".encode())
    h.update(c.tobytes())
    if frame.depth is None:
        h.update(b"nodepth")
    else:
        d = np.ascontiguousarray(frame.depth, dtype=np.float32)
        h.update(f"depth{d.shape}".encode())
        h.update(d.tobytes())
    h.update(_json(frame.camera.to_json()).encode())
    return h.hexdigest()


def backbone_key(backbone: Backbone) -> str:
    """SHA-256 of a backbone's name and full config."""
    return hashlib.sha256(
        _json({"name": backbone.name, "config": backbone.config, "format": FORMAT}).encode()
    ).hexdigest()


def cache_key(backbone: Backbone, *frames: Frame) -> str:
    """The key of ``backbone``'s features of ``frames`` (one frame, or a (reference, target) pair)."""
    h = hashlib.sha256(backbone_key(backbone).encode())
    h.update(str(len(frames)).encode())
    for f in frames:
        h.update(frame_key(f).encode())
    return h.hexdigest()


def to_bytes(fm: FeatureMap) -> bytes:
    """A feature map as ``.npz`` bytes (arrays plus a JSON header; no pickled objects)."""
    meta = {
        "format": FORMAT,
        "image_size": list(fm.image_size),
        "scale": list(fm.scale),
        "offset": list(fm.offset),
        "backbone": fm.backbone,
        "config": fm.config,
    }
    arrays: dict[str, np.ndarray] = {
        "grid": np.ascontiguousarray(fm.grid, dtype=np.float32),
        "meta": np.frombuffer(_json(meta).encode("utf-8"), dtype=np.uint8),
    }
    if fm.valid is not None:
        arrays["valid"] = np.asarray(fm.valid, dtype=bool)
    if fm.pixel_mask is not None:
        arrays["pixel_mask"] = np.asarray(fm.pixel_mask, dtype=bool)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def from_bytes(data: bytes) -> FeatureMap:
    """The inverse of :func:`to_bytes` (``allow_pickle=False``)."""
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        meta = json.loads(z["meta"].tobytes().decode("utf-8"))
        grid = z["grid"].astype(np.float32)
        valid = z["valid"] if "valid" in z.files else None
        pixel_mask = z["pixel_mask"] if "pixel_mask" in z.files else None
    if meta.get("format") != FORMAT:
        raise ValueError(f"feature cache format {meta.get('format')} != {FORMAT}")
    return FeatureMap(
        grid,
        (int(meta["image_size"][0]), int(meta["image_size"][1])),
        (float(meta["scale"][0]), float(meta["scale"][1])),
        (float(meta["offset"][0]), float(meta["offset"][1])),
        str(meta["backbone"]),
        dict(meta["config"]),
        valid,
        pixel_mask,
    )


class FeatureCache:
    """Disk + in-memory LRU cache of feature maps.

    Args:
        directory: where ``.npz`` files go (None: :func:`default_cache_dir`); ``disk=False`` keeps memory only.
        memory_items: how many feature maps the in-memory LRU keeps (0: none).
        disk: whether to read and write the disk cache.
        progress: show a tqdm bar while the neural backbones extract (None: when stderr is a terminal).

    Attributes:
        hits, misses: counters (memory or disk hits; extractions run).
    """

    def __init__(
        self,
        directory: str | os.PathLike[str] | None = None,
        memory_items: int = 32,
        disk: bool = True,
        progress: bool | None = None,
    ) -> None:
        self.directory = Path(directory).expanduser() if directory is not None else default_cache_dir()
        self.memory_items = int(memory_items)
        self.disk = bool(disk)
        self.progress = progress
        self._lru: OrderedDict[str, FeatureMap] = OrderedDict()
        self.hits = 0
        self.misses = 0

    # -------------------------------------------------------------- storage

    def path(self, key: str) -> Path:
        return self.directory / f"{key}.npz"

    def get(self, key: str) -> FeatureMap | None:
        """The cached map for ``key`` (memory first, then disk), or None."""
        if key in self._lru:
            self._lru.move_to_end(key)
            return self._lru[key]
        if self.disk:
            p = self.path(key)
            if p.is_file():
                try:
                    fm = from_bytes(p.read_bytes())
                except (OSError, ValueError, KeyError, json.JSONDecodeError):
                    return None  # a stale or damaged entry: recompute and overwrite it
                self._remember(key, fm)
                return fm
        return None

    def put(self, key: str, fm: FeatureMap) -> None:
        self._remember(key, fm)
        if self.disk:
            try:
                atomic_write_bytes(self.path(key), to_bytes(fm))
            except OSError as e:  # a read-only cache must not stop extraction
                sys.stderr.write(f"warning: could not write the feature cache {self.path(key)}: {e}\n")

    def _remember(self, key: str, fm: FeatureMap) -> None:
        if self.memory_items <= 0:
            return
        self._lru[key] = fm
        self._lru.move_to_end(key)
        while len(self._lru) > self.memory_items:
            self._lru.popitem(last=False)

    # -------------------------------------------------------------- extraction

    def _bar(self, backbone: Backbone, total: int, desc: str) -> Any:
        show = self.progress if self.progress is not None else sys.stderr.isatty()
        from tqdm import tqdm

        return tqdm(total=total, desc=desc, disable=not (show and backbone.name in NEURAL), leave=False)

    def extract(self, backbone: Backbone, frame: Frame) -> FeatureMap:
        """``backbone.extract(frame)``, cached."""
        key = cache_key(backbone, frame)
        fm = self.get(key)
        if fm is not None:
            self.hits += 1
            return fm
        self.misses += 1
        with self._bar(backbone, 1, f"{backbone.name} features") as bar:
            fm = backbone.extract(frame)
            bar.update(1)
        self.put(key, fm)
        return fm

    def extract_pair(self, backbone: Backbone, reference: Frame, target: Frame) -> tuple[FeatureMap, FeatureMap]:
        """``backbone.extract_pair(reference, target)``, cached per ordered pair.

        Backbones that do not fuse pairs (their ``extract_pair`` is :class:`BaseBackbone`'s) are cached per frame.
        """
        if getattr(type(backbone), "extract_pair", None) is BaseBackbone.extract_pair:
            return self.extract(backbone, reference), self.extract(backbone, target)
        key = cache_key(backbone, reference, target)
        a, b = self.get(key + "-ref"), self.get(key + "-tgt")
        if a is not None and b is not None:
            self.hits += 1
            return a, b
        self.misses += 1
        with self._bar(backbone, 1, f"{backbone.name} pair features") as bar:
            a, b = backbone.extract_pair(reference, target)
            bar.update(1)
        self.put(key + "-ref", a)
        self.put(key + "-tgt", b)
        return a, b

    def extract_many(self, backbone: Backbone, frames: Iterable[Frame]) -> list[FeatureMap]:
        """Features of many frames, with one progress bar."""
        frames = list(frames)
        out = []
        with self._bar(backbone, len(frames), f"{backbone.name} features") as bar:
            for f in frames:
                out.append(self.extract(backbone, f))
                bar.update(1)
        return out


_DEFAULT: FeatureCache | None = None


def default_cache() -> FeatureCache:
    """The process-wide cache (disk at :func:`default_cache_dir`, 32 maps in memory)."""
    global _DEFAULT
    if _DEFAULT is None or _DEFAULT.directory != default_cache_dir():
        _DEFAULT = FeatureCache()
    return _DEFAULT


class CachedBackbone:
    """A backbone wrapper whose ``extract`` / ``extract_pair`` go through a :class:`FeatureCache`.

    It keeps the wrapped backbone's ``name`` and ``config``, so it satisfies the same protocol.
    """

    def __init__(self, backbone: Backbone, cache: FeatureCache | None = None) -> None:
        self.backbone = backbone
        self.cache = cache or default_cache()
        self.name = backbone.name
        self.config = backbone.config

    def extract(self, frame: Frame) -> FeatureMap:
        return self.cache.extract(self.backbone, frame)

    def extract_pair(self, reference: Frame, target: Frame) -> tuple[FeatureMap, FeatureMap]:
        return self.cache.extract_pair(self.backbone, reference, target)

    def __getattr__(self, item: str) -> Any:
        return getattr(self.backbone, item)

    def __repr__(self) -> str:
        return f"cached({self.backbone!r})"


def cached(backbone: Backbone, cache: FeatureCache | None = None) -> CachedBackbone:
    """Wrap ``backbone`` so its features are cached (see :class:`CachedBackbone`)."""
    return CachedBackbone(backbone, cache)
