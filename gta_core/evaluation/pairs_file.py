"""The annotated pairs of the real-pair evaluation (:mod:`gta_core.evaluation.real_pairs`): the pairs file
(:func:`load_pairs`, the format of ``realdata/dev_pairs.json``) and the ground truth of an annotated pixel
(:func:`lift_pixel`: back-projected through the target's depth with a robust window)."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gta_core.errors import FrameError, SchemaError
from gta_core.scene import Frame

#: side of the square depth window used to lift an annotated pixel, pixels
WINDOW = 7
#: depths farther than this behind the window's nearest valid depth are another surface, metres
BAND = 0.03


# --------------------------------------------------------------------------- the pairs file


@dataclass(frozen=True)
class AnnotatedPair:
    """One annotated pair: the same keypoint names in both frames, pixels ``[u, v]``."""

    index: int
    reference: str
    target: str
    object: str
    reference_keypoints: dict[str, tuple[float, float]]
    target_keypoints: dict[str, tuple[float, float]]


@dataclass(frozen=True)
class PairsFile:
    path: Path
    frames_root: Path
    pairs: list[AnnotatedPair]
    about: str = ""


def _pixels(data: Any, where: str) -> dict[str, tuple[float, float]]:
    if not isinstance(data, dict) or not data:
        raise SchemaError(f"{where}: expected a non-empty object {{name: [u, v]}}, got {type(data).__name__}")
    out: dict[str, tuple[float, float]] = {}
    for name, uv in data.items():
        ok = isinstance(uv, (list, tuple)) and len(uv) == 2
        ok = ok and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in uv)
        if not ok or not all(math.isfinite(float(x)) for x in uv):
            raise SchemaError(f"{where}: keypoint '{name}' must be a pixel [u, v] of two numbers, got {uv!r}")
        out[str(name)] = (float(uv[0]), float(uv[1]))
    return out


def parse_pairs(data: Any, where: str = "pairs file") -> list[AnnotatedPair]:
    """Validate the ``pairs`` list of a pairs file (frames are not opened here).

    Raises:
        SchemaError: naming the pair and the field that is wrong.
    """
    if not isinstance(data, dict) or not isinstance(data.get("pairs"), list):
        raise SchemaError(f'{where}: expected an object with a "pairs" list')
    if not data["pairs"]:
        raise SchemaError(f"{where}: the pairs list is empty")
    pairs = []
    for i, p in enumerate(data["pairs"]):
        w = f"{where}: pair {i}"
        if not isinstance(p, dict):
            raise SchemaError(f"{w}: expected an object, got {type(p).__name__}")
        for key in ("reference", "target"):
            if not isinstance(p.get(key), str) or not p[key].strip():
                raise SchemaError(f'{w}: "{key}" must name a frame folder')
        ref = _pixels(p.get("reference_keypoints"), f"{w} reference_keypoints")
        tgt = _pixels(p.get("target_keypoints"), f"{w} target_keypoints")
        if set(ref) != set(tgt):
            raise SchemaError(
                f"{w}: reference and target keypoints must have the same names, got {sorted(ref)} and {sorted(tgt)}"
            )
        pairs.append(AnnotatedPair(i, p["reference"], p["target"], str(p.get("object", "")), ref, tgt))
    return pairs


def load_pairs(path: str | Path, frames: str | Path | None = None) -> PairsFile:
    """Read a pairs file; ``frames`` overrides its ``frames_root`` (default: the file's own folder).

    Raises:
        SchemaError: missing or malformed file; FrameError: the frames folder does not exist.
    """
    path = Path(path)
    if not path.is_file():
        raise SchemaError(f"{path}: pairs file not found")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise SchemaError(f"{path}: not valid JSON ({e})") from None
    pairs = parse_pairs(data, str(path))
    if frames is not None:
        root = Path(frames)
    elif isinstance(data.get("frames_root"), str):
        root = Path(os.path.normpath(path.parent / data["frames_root"]))
    else:
        root = path.parent
    if not root.is_dir():
        raise FrameError(f"{root}: frames folder not found (the pairs file's frames_root; set it with --frames DIR)")
    return PairsFile(path, root, pairs, str(data.get("about", "")))


# --------------------------------------------------------------------------- ground truth


def robust_depth(frame: Frame, uv: Sequence[float], window: int = WINDOW, band: float = BAND) -> float | None:
    """Depth (metres) at pixel ``uv``: the median of the window's valid depths within ``band`` of its nearest one.

    Returns None when the ``window`` x ``window`` neighbourhood has no valid depth.
    """
    d = frame.require_depth()
    u = int(np.clip(round(uv[0]), 0, frame.width - 1))
    v = int(np.clip(round(uv[1]), 0, frame.height - 1))
    h = window // 2
    z = d[max(0, v - h) : v + h + 1, max(0, u - h) : u + h + 1]
    z = z[z > 0]
    if z.size == 0:
        return None
    return float(np.median(z[z <= z.min() + band]))


def lift_pixel(frame: Frame, uv: Sequence[float], window: int = WINDOW, band: float = BAND) -> np.ndarray | None:
    """World point (3,) of pixel ``uv`` through :func:`robust_depth`, or None without depth there."""
    z = robust_depth(frame, uv, window, band)
    if z is None:
        return None
    return frame.camera.pixel_to_world(np.asarray(uv, dtype=np.float64).reshape(1, 2), np.array([z]))[0]


__all__ = ["BAND", "WINDOW", "AnnotatedPair", "PairsFile", "lift_pixel", "load_pairs", "parse_pairs", "robust_depth"]
