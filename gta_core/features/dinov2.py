"""``dinov2``: DINOv2 ViT patch tokens of the last block (transformers ``Dinov2Model``).

The frame is resized (bilinear, antialiased, the whole image kept: no crop, no pad) to
``(Hr, Wr)``, both multiples of the patch size 14, with the long side close to ``size``
and the aspect ratio kept as closely as the multiples allow. The ViT sees ``Hr/14 x Wr/14``
patches; patch ``(gx, gy)`` covers resized pixels ``[14 gx, 14 gx + 14)`` whose centre maps
back to original pixel ``u = (14 gx + 7) * W / Wr - 0.5 = sx gx + (sx - 1) / 2`` with
``sx = W / Wg`` (and the same for v): exactly :meth:`FeatureMap.covering`'s map. The two axes
may have slightly different scales when ``W / H`` is not a ratio of multiples of 14.

Pixels are normalised with the ImageNet mean and std. The descriptor of a cell is the patch
token of the last transformer block: ``last_hidden_state`` (after the final layer norm) by
default, or the raw block output (``final_norm=False``, the SD-DINO reference's "token" facet),
with the CLS token (and any register tokens) removed.

The SD-DINO reference runs 840 px (a 60 x 60 grid); the default here is 840 on CUDA and
448 on the CPU (32 x 24 cells for a 640 x 480 frame).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from gta_core.errors import BackboneError
from gta_core.features import device as _device
from gta_core.features import weights as _weights
from gta_core.features.base import BaseBackbone, FeatureMap
from gta_core.scene import Frame

PATCH = 14
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
DEFAULT_SIZE = {"cuda": 840, "cpu": 448}

#: real DINOv2 sizes (hidden, layers, heads), for :func:`random_model`
CONFIGS = {"small": (384, 12, 6), "base": (768, 12, 12), "large": (1024, 24, 16), "giant": (1536, 40, 24)}


def fit_size(height: int, width: int, long_side: int, multiple: int) -> tuple[int, int]:
    """(Hr, Wr): both multiples of ``multiple``, long side near ``long_side``, aspect kept as well as possible."""
    if long_side < multiple:
        raise BackboneError(
            f"input size {long_side} px is smaller than one {multiple}-px cell: use at least {multiple}"
        )
    s = long_side / max(height, width)
    hr = max(multiple, int(round(height * s / multiple)) * multiple)
    wr = max(multiple, int(round(width * s / multiple)) * multiple)
    return hr, wr


def image_tensor(color: np.ndarray, size: tuple[int, int]) -> Any:
    """(1, 3, Hr, Wr) float32 in [0, 1]: ``color`` (H, W, 3) uint8 resized over the whole image."""
    import torch
    import torch.nn.functional as F

    x = torch.from_numpy(np.ascontiguousarray(color)).permute(2, 0, 1)[None].float() / 255.0
    if tuple(x.shape[-2:]) != tuple(size):
        x = F.interpolate(x, size=size, mode="bilinear", align_corners=False, antialias=True).clamp_(0, 1)
    return x


def random_model(config: str = "base", **overrides: Any) -> Any:
    """A real-size DINOv2 (``small``/``base``/``large``/``giant``) with random weights, for benchmarks and tests."""
    from transformers import Dinov2Config, Dinov2Model

    if config not in CONFIGS:
        raise BackboneError(f"unknown DINOv2 config '{config}': choose from {', '.join(CONFIGS)}")
    hidden, layers, heads = CONFIGS[config]
    kw: dict[str, Any] = {
        "hidden_size": hidden,
        "num_hidden_layers": layers,
        "num_attention_heads": heads,
        "intermediate_size": 4 * hidden,
        "patch_size": PATCH,
        "image_size": 518,
    }
    kw.update(overrides)
    return Dinov2Model(Dinov2Config(**kw)).eval()


class DINOv2Backbone(BaseBackbone):
    """DINOv2 ViT-B/14 patch tokens (see the module docstring).

    Args:
        model: a model name (``dinov2-base``), a Hugging Face repo id, or a local folder.
        size: input long side in pixels (None: 840 on CUDA, 448 on the CPU).
        final_norm: True for ``last_hidden_state`` (after the final layer norm), False for the raw last-block output.
        weights_dir: local weights folder (else ``$GTA_WEIGHTS_DIR``, then the HF cache).
        device, dtype: ``"auto"`` or a name (see :mod:`gta_core.features.device`).
        module: an already built model (benchmarks, tests); skips the weights look-up. It is called as
            ``module(pixel_values=x, output_hidden_states=...)`` and must return ``last_hidden_state``
            (and ``hidden_states``) like ``Dinov2Model``.

    Raises:
        WeightsNotFoundError: at construction, when the weights are not found locally.
    """

    name = "dinov2"

    def __init__(
        self,
        model: str = _weights.DINOV2,
        size: int | None = None,
        final_norm: bool = True,
        weights_dir: str | None = None,
        device: str | None = "auto",
        dtype: str | None = "auto",
        module: Any = None,
    ) -> None:
        dev, dt = _device.choose(device, dtype)
        size = int(size) if size else DEFAULT_SIZE["cuda" if dev.startswith("cuda") else "cpu"]
        if size < PATCH:
            raise BackboneError(f"dinov2: size {size} px is smaller than one {PATCH}-px patch")
        self._path = None if module is not None else _weights.locate(model, weights_dir, kind=_weights.DINOV2)
        self._model = module
        if module is not None:
            model = str(getattr(getattr(module, "config", None), "_name_or_path", "") or "custom-module")
        super().__init__(
            model=model,
            weights=_weights.fingerprint(self._path) if self._path is not None else "module",
            size=size,
            patch=PATCH,
            final_norm=bool(final_norm),
            device=dev,
            dtype=dt,
            layer="last",
        )

    @property
    def model(self) -> Any:
        """The torch module, loaded on first use."""
        if self._model is None:
            assert self._path is not None
            self._model = _weights.load_dinov2(
                self._path, self.config["device"], _device.torch_dtype(self.config["dtype"])
            )
        return self._model

    def input_size(self, height: int, width: int) -> tuple[int, int]:
        """(Hr, Wr) the ViT sees for an (H, W) frame."""
        return fit_size(height, width, self.config["size"], PATCH)

    def extract(self, frame: Frame) -> FeatureMap:
        import torch

        h, w = frame.height, frame.width
        hr, wr = self.input_size(h, w)
        x = image_tensor(frame.color, (hr, wr))
        mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
        std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
        x = ((x - mean) / std).to(device=self.config["device"], dtype=_device.torch_dtype(self.config["dtype"]))
        model = self.model
        final_norm = self.config["final_norm"]
        with torch.inference_mode():
            out = model(pixel_values=x, output_hidden_states=not final_norm)
        tokens = out.last_hidden_state if final_norm else out.hidden_states[-1]
        hg, wg = hr // PATCH, wr // PATCH
        n_prefix = 1 + int(getattr(getattr(model, "config", None), "num_register_tokens", 0) or 0)
        patches = tokens[0, n_prefix:]
        if patches.shape[0] != hg * wg:
            raise BackboneError(
                f"dinov2: expected {hg}x{wg} = {hg * wg} patch tokens for a {wr}x{hr} input, got {patches.shape[0]}"
            )
        grid = patches.float().reshape(hg, wg, -1).permute(2, 0, 1).cpu().numpy()
        if not np.isfinite(grid).all():
            raise BackboneError(f"dinov2: non-finite features for frame '{frame.name}' (dtype {self.config['dtype']})")
        return FeatureMap.covering(grid, (h, w), self.name, self.config)
