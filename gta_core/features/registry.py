"""Backbones by name: ``geometry``, ``dinov2``, ``sd``, ``sd-dino`` and ``auto``.

Factories are imported lazily, so ``geometry`` never imports transformers or diffusers.
``auto`` picks ``sd-dino`` when the DINOv2 and SD v1-5 weights are both found locally, else
``dinov2``, else the weights-free ``geometry-sift`` (see :func:`gta_core.features.weights.resolve_auto`);
:func:`get_backbone_with_reason` also returns why, for the CLI and the app to show.
"""

from __future__ import annotations

import importlib
import logging
from typing import Any

from gta_core.errors import BackboneError
from gta_core.features.base import Backbone

log = logging.getLogger(__name__)

#: name -> "module:Class"
BACKBONES: dict[str, str] = {
    "geometry": "gta_core.features.geometry:GeometryBackbone",
    "geometry-sift": "gta_core.features.hybrid:GeometrySiftBackbone",
    "sift": "gta_core.features.appearance:AppearanceBackbone",
    "dinov2": "gta_core.features.dinov2:DINOv2Backbone",
    "sd": "gta_core.features.sd:SDBackbone",
    "sd-dino": "gta_core.features.sd_dino:SDDINOBackbone",
}

NAMES = (*BACKBONES, "auto")

#: options only the neural backbones take; dropped when ``auto`` falls back to ``geometry``
NEURAL_OPTIONS = frozenset({"weights_dir", "device", "dtype"})


def get_backbone(name: str, **options: Any) -> Backbone:
    """Build the backbone registered as ``name`` (``auto`` resolves first; see :func:`resolve_auto`).

    With ``auto`` the returned backbone carries the reason in its ``auto_reason`` attribute.
    """
    backbone, _reason = get_backbone_with_reason(name, **options)
    return backbone


def get_backbone_with_reason(name: str, **options: Any) -> tuple[Backbone, str]:
    """(backbone, why it was chosen): for ``auto`` the reason says what was found and missing."""
    reason = f"backbone '{name}' was asked for"
    if name == "auto":
        name, reason = resolve_auto(**options)
        log.warning(reason)
        from gta_core.features.weights import WEIGHTS_FREE_NAMES

        if name in WEIGHTS_FREE_NAMES:
            options = {k: v for k, v in options.items() if k not in NEURAL_OPTIONS}
    if name not in BACKBONES:
        raise BackboneError(f"unknown backbone '{name}': choose one of {', '.join(NAMES)}")
    module_name, cls_name = BACKBONES[name].split(":")
    try:
        cls = getattr(importlib.import_module(module_name), cls_name)
    except (ImportError, AttributeError) as e:
        raise BackboneError(f"backbone '{name}' is not available: {e}") from None
    try:
        backbone = cls(**options)
    except TypeError as e:
        raise BackboneError(f"backbone '{name}': bad option: {e}") from None
    try:
        backbone.auto_reason = reason
        backbone.registry_name = name  # what ``auto`` resolved to, whatever the class calls itself
    except AttributeError:  # pragma: no cover - a backbone with __slots__
        pass
    return backbone, reason


def resolve_auto(**options: Any) -> tuple[str, str]:
    """Pick ``sd-dino``, then ``dinov2``, then ``geometry``; returns (name, why)."""
    try:
        from gta_core.features import weights
    except ImportError:  # pragma: no cover - the weights module is part of the package
        return "geometry", "no model weights support installed; using the weights-free geometry backbone"
    return weights.resolve_auto(weights_dir=options.get("weights_dir"))
