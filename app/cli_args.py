"""Argument handling shared by several ``gta`` commands, in one place.

- :func:`parse_targets`: ``--target OBJECT=DIR`` / bare ``DIR`` lists of ``gta preview`` and ``gta ground --task``.
- :func:`warn_auto_fallback`: the loud ``--backbone auto`` fallback warning of ``gta ground`` and ``gta app``.
- :func:`parse_pixel`, :func:`parse_target_objects`: ``--target-object U,V`` (``OBJECT=U,V`` for tasks).
- :func:`parse_backbone_options`: ``--backbone-option KEY=VALUE`` of ``gta eval``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from gta_core.errors import GTAError, SchemaError


def parse_targets(values: list[str], object_names: list[str], where: str) -> dict[str, str]:
    """``{object: dir}`` from ``OBJECT=DIR`` items or bare DIRs in object order (not both for one object)."""
    out: dict[str, str] = {}
    bare = [v for v in values if "=" not in v]
    named = [v for v in values if "=" in v]
    if len(bare) > len(object_names):
        raise SchemaError(
            f"--target: {len(bare)} bare target folders but {where} has {len(object_names)} objects "
            f"({', '.join(object_names)}); use OBJECT=DIR"
        )
    for name, d in zip(object_names, bare, strict=False):
        out[name] = d
    for v in named:
        name, d = v.split("=", 1)
        if name not in object_names:
            raise SchemaError(f"--target {v}: unknown object '{name}'; {where} has {', '.join(object_names)}")
        if name in out:
            raise SchemaError(f"--target: object '{name}' given twice")
        out[name] = d
    for name, d in out.items():
        if not Path(d).is_dir():
            raise SchemaError(f"--target {name}={d}: not a folder")
    return out


def warn_auto_fallback(asked: str, used: str, reason: str) -> None:
    """Say loudly on stderr when ``--backbone auto`` fell back to a weights-free backbone."""
    if asked == "auto" and used in ("geometry", "geometry-sift", "sift"):
        sys.stderr.write(
            f"WARNING: --backbone auto fell back to the weights-free '{used}' backbone ({reason}); "
            "results are not SD-DINO quality; see `gta weights status`\n"
        )


def parse_pixel(value: str, flag: str = "--target-object") -> tuple[float, float]:
    """``"U,V"`` -> (u, v) pixel coordinates, or a one-line error naming the flag."""
    parts = value.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        u, v = float(parts[0]), float(parts[1])
    except ValueError:
        raise GTAError(f"{flag} {value!r}: expected a pixel U,V (column,row), e.g. 320,240") from None
    if not (u == u and v == v) or u < 0 or v < 0:
        raise GTAError(f"{flag} {value!r}: expected non-negative pixel coordinates")
    return u, v


def parse_target_objects(values: list[str], object_names: list[str], where: str) -> dict[str, tuple[float, float]]:
    """``{object: (u, v)}`` from ``OBJECT=U,V`` items, or one bare ``U,V`` for a single-object task."""
    out: dict[str, tuple[float, float]] = {}
    for v in values:
        if "=" in v:
            name, px = v.split("=", 1)
            if name not in object_names:
                raise SchemaError(
                    f"--target-object {v}: unknown object '{name}'; {where} has {', '.join(object_names)}"
                )
        elif len(object_names) == 1:
            name, px = object_names[0], v
        else:
            raise SchemaError(
                f"--target-object {v}: {where} has {len(object_names)} objects ({', '.join(object_names)}); "
                "use OBJECT=U,V"
            )
        out[name] = parse_pixel(px)
    return out


def parse_backbone_options(values: list[str] | None) -> dict[str, Any]:
    """``{key: value}`` from ``KEY=VALUE`` items; a value reads as JSON (``4``, ``0.5``, ``true``), else as text.

    The backbone itself checks the keys and values (an unknown key names the valid ones).
    """
    out: dict[str, Any] = {}
    for item in values or []:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key or not raw.strip():
            raise GTAError(f"--backbone-option {item!r}: expected KEY=VALUE, e.g. stride=4 or w_appearance=0.5")
        if key in out:
            raise GTAError(f"--backbone-option: '{key}' given twice")
        try:
            out[key] = json.loads(raw)
        except ValueError:
            out[key] = raw.strip()
    return out
