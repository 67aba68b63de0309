"""Feature backbones behind one protocol (see :mod:`gta_core.features.base`).

Names: ``geometry`` (weights-free), ``dinov2``, ``sd``, ``sd-dino`` and ``auto``. Model weights are
looked up by :mod:`gta_core.features.weights`; features are cached by :mod:`gta_core.features.cache`.
"""

from gta_core.features.base import Backbone, BaseBackbone, FeatureMap
from gta_core.features.registry import NAMES, get_backbone, get_backbone_with_reason, resolve_auto

__all__ = [
    "NAMES",
    "Backbone",
    "BaseBackbone",
    "FeatureMap",
    "get_backbone",
    "get_backbone_with_reason",
    "resolve_auto",
]
