"""The feature-backbone protocol and the feature map that travels between stages.

A backbone turns a :class:`~gta_core.scene.Frame` into a :class:`FeatureMap`: a
(C, Hg, Wg) grid of descriptors plus the exact affine map from grid cells to image
pixels. Grid cell ``(gx, gy)`` has its centre at pixel

    u = offset[0] + scale[0] * gx,    v = offset[1] + scale[1] * gy

For a grid that covers the whole image uniformly (the usual case),
``scale = (W / Wg, H / Hg)`` and ``offset = (scale - 1) / 2``, which is exactly the
sampling of ``torch.nn.functional.interpolate(mode="bilinear", align_corners=False)``:
upsampling the grid to (H, W) with that call equals :meth:`FeatureMap.sample` at
every integer pixel (coordinates clamped to the grid's edge cells).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from gta_core.scene import Frame


@dataclass
class FeatureMap:
    """Grid features of one frame.

    Attributes:
        grid: (C, Hg, Wg) float32 descriptors.
        image_size: (H, W) of the frame described, in pixels.
        scale: (sx, sy) pixels per grid cell.
        offset: (ox, oy) pixel position of grid cell (0, 0)'s centre.
        backbone: the backbone's registry name.
        config: the backbone's full configuration (everything that changes the output).
        valid: optional (Hg, Wg) bool mask of cells that carry a descriptor (e.g. on the object).
        pixel_mask: optional (H, W) bool mask of the pixels the descriptors describe (the object's own pixels).
            A target's matches are searched there only: the interpolated feature of a pixel next to a valid cell
            has that cell's cosine, so without it a thin part's neighbours (the table seen between a whisk's
            wires, centimetres behind it) would share its score.
    """

    grid: np.ndarray
    image_size: tuple[int, int]
    scale: tuple[float, float]
    offset: tuple[float, float]
    backbone: str
    config: dict[str, Any] = field(default_factory=dict)
    valid: np.ndarray | None = None
    pixel_mask: np.ndarray | None = None

    @staticmethod
    def covering(
        grid: np.ndarray,
        image_size: tuple[int, int],
        backbone: str,
        config: dict[str, Any] | None = None,
        valid: np.ndarray | None = None,
    ) -> FeatureMap:
        """A feature map whose grid covers the whole (H, W) image uniformly."""
        grid = np.ascontiguousarray(grid, dtype=np.float32)
        _, hg, wg = grid.shape
        h, w = image_size
        sx, sy = w / wg, h / hg
        return FeatureMap(
            grid, (int(h), int(w)), (sx, sy), ((sx - 1) / 2, (sy - 1) / 2), backbone, dict(config or {}), valid
        )

    @property
    def channels(self) -> int:
        return int(self.grid.shape[0])

    @property
    def grid_size(self) -> tuple[int, int]:
        """(Hg, Wg)."""
        return int(self.grid.shape[1]), int(self.grid.shape[2])

    def pixel_to_grid(self, uv: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) [u, v] -> continuous grid coordinates (N, 2) [gx, gy], clamped to the grid."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        hg, wg = self.grid_size
        gx = np.clip((uv[:, 0] - self.offset[0]) / self.scale[0], 0, wg - 1)
        gy = np.clip((uv[:, 1] - self.offset[1]) / self.scale[1], 0, hg - 1)
        return np.stack([gx, gy], axis=1)

    def grid_to_pixel(self, g: np.ndarray) -> np.ndarray:
        """Grid coordinates (N, 2) [gx, gy] -> pixels (N, 2) [u, v]."""
        g = np.asarray(g, dtype=np.float64).reshape(-1, 2)
        return np.stack([self.offset[0] + self.scale[0] * g[:, 0], self.offset[1] + self.scale[1] * g[:, 1]], axis=1)

    def sample(self, uv: np.ndarray) -> np.ndarray:
        """Bilinearly interpolated features (N, C) at pixels (N, 2)."""
        g = self.pixel_to_grid(uv)
        hg, wg = self.grid_size
        x0 = np.floor(g[:, 0]).astype(int)
        y0 = np.floor(g[:, 1]).astype(int)
        x1 = np.minimum(x0 + 1, wg - 1)
        y1 = np.minimum(y0 + 1, hg - 1)
        fx = (g[:, 0] - x0)[:, None]
        fy = (g[:, 1] - y0)[:, None]
        G = self.grid
        f = (
            G[:, y0, x0].T * (1 - fx) * (1 - fy)
            + G[:, y0, x1].T * fx * (1 - fy)
            + G[:, y1, x0].T * (1 - fx) * fy
            + G[:, y1, x1].T * fx * fy
        )
        return f.astype(np.float32)

    def upsample(self) -> np.ndarray:
        """(C, H, W) features at every pixel: the naive, memory-hungry way (tests and benchmarks)."""
        h, w = self.image_size
        v, u = np.mgrid[0:h, 0:w]
        uv = np.stack([u.ravel(), v.ravel()], axis=1)
        return self.sample(uv).T.reshape(self.channels, h, w)


@runtime_checkable
class Backbone(Protocol):
    """Frame in, feature map out. ``config`` carries every setting that changes the output."""

    name: str
    config: dict[str, Any]

    def extract(self, frame: Frame) -> FeatureMap:
        """Features of one frame."""
        ...

    def extract_pair(self, reference: Frame, target: Frame) -> tuple[FeatureMap, FeatureMap]:
        """Features of a reference and a target, fused jointly where the recipe needs it (co-PCA)."""
        ...


class BaseBackbone:
    """Convenience base: ``extract_pair`` extracts each frame on its own."""

    name: str = "base"

    def __init__(self, **config: Any) -> None:
        self.config: dict[str, Any] = dict(config)

    def extract(self, frame: Frame) -> FeatureMap:  # pragma: no cover - abstract
        raise NotImplementedError

    def extract_pair(self, reference: Frame, target: Frame) -> tuple[FeatureMap, FeatureMap]:
        return self.extract(reference), self.extract(target)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.config})"


def extract_pair_with_keypoints(
    backbone: Backbone, reference: Frame, target: Frame, keypoints: Mapping[str, Any] | None
) -> tuple[FeatureMap, FeatureMap]:
    """``backbone.extract_pair``, handing it the reference's ``keypoints`` when it says it uses them.

    A backbone whose ``extract_pair`` has ``accepts_keypoints`` set (the geometry backbone, which segments a
    photo's object under its clicks: :func:`gta_core.features.photo.photo_dispatch`) gets them; others do not.
    """
    if getattr(backbone.extract_pair, "accepts_keypoints", False):
        return backbone.extract_pair(reference, target, keypoints=keypoints)  # type: ignore[call-arg]
    return backbone.extract_pair(reference, target)
