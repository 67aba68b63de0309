"""Backbones by name: ``geometry``, ``dinov2``, ``sd``, ``sd-dino`` and ``auto``.

Factories are imported lazily, so ``geometry`` never imports transformers or diffusers.
"""

from __future__ import annotations

import importlib
from typing import Any

from gta_core.errors import BackboneError
from gta_core.features.base import Backbone

#: name -> "module:Class"
BACKBONES: dict[str, str] = {
    "geometry": "gta_core.features.geometry:GeometryBackbone",
    "dinov2": "gta_core.features.dinov2:DINOv2Backbone",
    "sd": "gta_core.features.sd:SDBackbone",
    "sd-dino": "gta_core.features.sd_dino:SDDINOBackbone",
}

NAMES = (*BACKBONES, "auto")


def get_backbone(name: str, **options: Any) -> Backbone:
    """Build the backbone registered as ``name`` (``auto`` resolves first; see :func:`resolve_auto`)."""
    if name == "auto":
        name, _reason = resolve_auto(**options)
    if name not in BACKBONES:
        raise BackboneError(f"unknown backbone '{name}': choose one of {', '.join(NAMES)}")
    module_name, cls_name = BACKBONES[name].split(":")
    try:
        cls = getattr(importlib.import_module(module_name), cls_name)
    except (ImportError, AttributeError) as e:
        raise BackboneError(f"backbone '{name}' is not available: {e}") from None
    return cls(**options)


def resolve_auto(**options: Any) -> tuple[str, str]:
    """Pick ``sd-dino``, then ``dinov2``, then ``geometry``; returns (name, why)."""
    try:
        from gta_core.features import weights
    except ImportError:  # weights module not built yet
        return "geometry", "no model weights support installed; using the weights-free geometry backbone"
    return weights.resolve_auto(**options)
