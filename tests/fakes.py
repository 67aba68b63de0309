"""Fake feature backbones for tests that need exact, instant features."""

from __future__ import annotations

from typing import Any

import numpy as np

from gta_core.features.base import FeatureMap
from gta_core.scene import Frame


class ColourBackbone:
    """Protocol-only backbone (no BaseBackbone): the pixel colour on the full-resolution grid.

    Every pixel matches itself exactly, so transfers between a frame and itself are exact. Options
    the registry passes are kept in ``config``.
    """

    name = "colour"

    def __init__(self, **config: Any) -> None:
        self.config: dict[str, Any] = dict(config)

    def extract(self, frame: Frame) -> FeatureMap:
        g = frame.color.astype(np.float32).transpose(2, 0, 1) / 255.0 + 0.01
        return FeatureMap.covering(np.ascontiguousarray(g), (frame.height, frame.width), self.name)

    def extract_pair(self, reference: Frame, target: Frame) -> tuple[FeatureMap, FeatureMap]:
        return self.extract(reference), self.extract(target)
