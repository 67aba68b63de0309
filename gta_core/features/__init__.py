"""Feature backbones behind one protocol (see :mod:`gta_core.features.base`)."""

from gta_core.features.base import Backbone, BaseBackbone, FeatureMap
from gta_core.features.registry import NAMES, get_backbone, resolve_auto

__all__ = ["NAMES", "Backbone", "BaseBackbone", "FeatureMap", "get_backbone", "resolve_auto"]
