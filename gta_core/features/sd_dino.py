"""``sd-dino``: Stable Diffusion decoder features fused with DINOv2 patch tokens.

Two fusions (``fusion=``, see :mod:`gta_core.features.fusion`): ``"co-pca"`` (SD-DINO: each SD layer
reduced by PCA fitted jointly on the reference and the target, then the SD and DINOv2 branches
L2-normalised and concatenated) and ``"raw"`` (GeoAware-SC zero-shot: raw SD channels, no PCA).

Co-PCA is a property of a *pair*, so :meth:`SDDINOBackbone.extract_pair` is the natural call.
:meth:`SDDINOBackbone.extract` on a single frame fits the PCA on that frame alone: its features are
then comparable to other frames only through ``raw`` fusion or a shared basis, so prefer pairs.

All grids cover the whole image (see :meth:`FeatureMap.covering`), and resampling one covering
grid to another with bilinear ``align_corners=False`` keeps the pixel map exact.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from gta_core.errors import BackboneError
from gta_core.features import weights as _weights
from gta_core.features.base import BaseBackbone, FeatureMap
from gta_core.features.dinov2 import DINOv2Backbone
from gta_core.features.fusion import fuse
from gta_core.features.sd import SDBackbone
from gta_core.scene import Frame


class SDDINOBackbone(BaseBackbone):
    """SD-DINO: SD v1-5 decoder features + DINOv2 ViT-B/14 tokens, fused (see the module docstring).

    Args:
        fusion: ``"co-pca"`` (SD-DINO) or ``"raw"`` (GeoAware-SC zero-shot).
        pca_dims: PCA dims per SD layer (co-pca only).
        sd_weight, dino_weight: branch weights in the concatenation.
        dino_size, sd_size: input long sides (None: the device defaults of each backbone).
        sd_layers, timestep, ensemble_size, seed: passed to :class:`~gta_core.features.sd.SDBackbone`.
        final_norm: passed to :class:`~gta_core.features.dinov2.DINOv2Backbone`.
        dino_model, sd_model: model names, repo ids or folders.
        weights_dir, device, dtype: shared by both branches.
        dino_module, sd_components: already built models (tests, benchmarks).
    """

    name = "sd-dino"

    def __init__(
        self,
        fusion: str = "co-pca",
        pca_dims: int = 256,
        sd_weight: float = 1.0,
        dino_weight: float = 1.0,
        dino_size: int | None = None,
        sd_size: int | None = None,
        sd_layers: str | Sequence[str] = "reference",
        timestep: int = 50,
        ensemble_size: int = 1,
        seed: int = 0,
        final_norm: bool = True,
        dino_model: str = _weights.DINOV2,
        sd_model: str = _weights.SD15,
        weights_dir: str | None = None,
        device: str | None = "auto",
        dtype: str | None = "auto",
        dino_module: Any = None,
        sd_components: _weights.SDComponents | None = None,
    ) -> None:
        if fusion not in ("co-pca", "raw"):
            raise BackboneError(f"sd-dino: fusion must be 'co-pca' or 'raw', got '{fusion}'")
        if sd_weight < 0 or dino_weight < 0 or sd_weight + dino_weight <= 0:
            raise BackboneError(f"sd-dino: branch weights must be >= 0 and not both 0, got {sd_weight}, {dino_weight}")
        self.dino = DINOv2Backbone(dino_model, dino_size, final_norm, weights_dir, device, dtype, module=dino_module)
        self.sd = SDBackbone(
            sd_model,
            sd_size,
            sd_layers,
            timestep,
            ensemble_size,
            seed,
            fusion="raw" if fusion == "raw" else "co-pca",
            pca_dims=pca_dims,
            weights_dir=weights_dir,
            device=device,
            dtype=dtype,
            components=sd_components,
        )
        super().__init__(
            fusion=fusion,
            pca_dims=int(pca_dims),
            sd_weight=float(sd_weight),
            dino_weight=float(dino_weight),
            dino=dict(self.dino.config),
            sd=dict(self.sd.config),
        )

    def extract(self, frame: Frame) -> FeatureMap:
        """Fused features of one frame, the PCA fitted on this frame alone (see the module docstring)."""
        return fuse([self.sd.extract_layers(frame)], [self.dino.extract(frame)], self.config, self.name)[0]

    def extract_pair(self, reference: Frame, target: Frame) -> tuple[FeatureMap, FeatureMap]:
        """Fused features of a reference and a target, with the PCA fitted jointly on both."""
        sd = [self.sd.extract_layers(reference), self.sd.extract_layers(target)]
        dino = [self.dino.extract(reference), self.dino.extract(target)]
        a, b = fuse(sd, dino, self.config, self.name)
        return a, b
