"""``sd``: Stable Diffusion v1-5 UNet decoder features at timestep 50.

Recipe (the SD-DINO reference's): resize the frame (whole image, no crop) so both sides are
multiples of 64 with the long side near ``size``; VAE-encode it (the latent mean, times the
VAE scaling factor); add seeded Gaussian noise at timestep ``t = 50`` with the DDPM forward
process (``scheduler.add_noise``); run the UNet once with the CLIP embedding of the empty
prompt; capture decoder features with forward hooks. With ``ensemble_size = E`` the UNet runs
on E noise draws (seeds ``seed .. seed + E - 1``, drawn on the CPU so they match across
devices) and the features are averaged.

Which decoder features (``layers``)
-----------------------------------
Layers are named in one of two ways:

- ``"up_blocks.i"``: the output of diffusers' ``unet.up_blocks[i]`` (after its upsampler, if any).
  For SD v1-5 at input size S: ``up_blocks.0`` -> 1280 ch at S/32, ``up_blocks.1`` -> 1280 ch at S/16,
  ``up_blocks.2`` -> 640 ch at S/8, ``up_blocks.3`` -> 320 ch at S/8.
- ``"output_blocks.k"``: the k-th (0-based) of the 12 decoder layers in the original LDM layout
  (``output_blocks`` of the CompVis UNet), which is how the SD-DINO reference indexes them
  (its ``block_indices = (2, 5, 8, 11)``). Up block ``b`` holds layers ``3b .. 3b + 2``; layer
  ``3b + j`` is resnet ``j`` followed by attention ``j`` where the block has attentions, and the last
  layer of a block includes its upsampler. So ``output_blocks.2/5/8/11`` equal ``up_blocks.0/1/2/3``.

Default (``layers="reference"``): ``up_blocks.0, up_blocks.1, up_blocks.2`` -- the SD-DINO reference's
first three up-block outputs (1/32, 1/16, 1/8; 1280, 1280, 640 channels).

The paper's "3rd, 5th and 11th decoder layers" (``layers="paper"``), as read here: ordinal (1-based)
positions in that same 12-layer list, i.e. ``output_blocks.2, output_blocks.4, output_blocks.10``:

- 3rd  = ``output_blocks.2``  = ``up_blocks.0`` output: 1280 ch at S/32 (the reference's first layer);
- 5th  = ``output_blocks.4``  = ``up_blocks[1]`` resnet 1 + attention 1, before its upsampler: 1280 ch at S/32;
- 11th = ``output_blocks.10`` = ``up_blocks[3]`` resnet 1 + attention 1: 320 ch at S/8.

(A 0-based reading, ``output_blocks.3, .5, .11``, is one argument away: ``layers=("output_blocks.3", ...)``.)
The UNet stops early once the deepest requested layer has run.

:meth:`SDBackbone.extract_layers` gives one :class:`FeatureMap` per layer on its own grid (what the
SD-DINO co-PCA needs). :meth:`SDBackbone.extract` / :meth:`SDBackbone.extract_pair` give the
SD-only ablation: every layer PCA-reduced (co-PCA for a pair) to ``pca_dims``, upsampled to the
finest layer's grid, concatenated and L2-normalised (``fusion="raw"``: raw channels instead of PCA).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from gta_core.errors import BackboneError
from gta_core.features import device as _device
from gta_core.features import weights as _weights
from gta_core.features.base import BaseBackbone, FeatureMap
from gta_core.features.dinov2 import fit_size, image_tensor
from gta_core.features.fusion import fuse
from gta_core.scene import Frame

DEFAULT_SIZE = {"cuda": 960, "cpu": 512}
LAYER_PRESETS: dict[str, tuple[str, ...]] = {
    "reference": ("up_blocks.0", "up_blocks.1", "up_blocks.2"),
    "paper": ("output_blocks.2", "output_blocks.4", "output_blocks.10"),
}


class _Stop(Exception):
    """Raised from the last needed hook to skip the rest of the UNet."""


def parse_layers(layers: str | Sequence[str]) -> tuple[str, ...]:
    """Normalise a preset name or a list of ``up_blocks.i`` / ``output_blocks.k`` names."""
    if isinstance(layers, str):
        if layers in LAYER_PRESETS:
            return LAYER_PRESETS[layers]
        layers = [s.strip() for s in layers.split(",") if s.strip()]
    out: list[str] = []
    for name in layers:
        kind, _, idx = str(name).partition(".")
        if kind not in ("up_blocks", "output_blocks") or not idx.isdigit():
            raise BackboneError(
                f"sd: bad layer '{name}': use 'up_blocks.i', 'output_blocks.k' or a preset ({', '.join(LAYER_PRESETS)})"
            )
        out.append(f"{kind}.{int(idx)}")
    if not out:
        raise BackboneError("sd: no layers given")
    return tuple(out)


def decoder_layers(unet: Any) -> list[tuple[str, Any]]:
    """The flattened decoder layers ``[("output_blocks.k", module)]`` of a diffusers UNet (see the module docstring)."""
    out: list[tuple[str, Any]] = []
    for block in unet.up_blocks:
        n = len(block.resnets)
        attns = getattr(block, "attentions", None)
        for j in range(n):
            if j == n - 1 and getattr(block, "upsamplers", None):
                module = block  # the block output includes the upsampler
            elif attns is not None:
                module = attns[j]
            else:
                module = block.resnets[j]
            out.append((f"output_blocks.{len(out)}", module))
    return out


def _resolve_modules(unet: Any, layers: tuple[str, ...]) -> list[Any]:
    flat = dict(decoder_layers(unet))
    mods = []
    for name in layers:
        kind, _, idx = name.partition(".")
        i = int(idx)
        if kind == "up_blocks":
            if i >= len(unet.up_blocks):
                raise BackboneError(f"sd: layer '{name}' does not exist: the UNet has {len(unet.up_blocks)} up blocks")
            mods.append(unet.up_blocks[i])
        else:
            if name not in flat:
                raise BackboneError(f"sd: layer '{name}' does not exist: the UNet has {len(flat)} decoder layers")
            mods.append(flat[name])
    return mods


def _tensor(out: Any) -> Any:
    if isinstance(out, tuple):
        return out[0]
    return getattr(out, "sample", out)


class SDBackbone(BaseBackbone):
    """Stable Diffusion decoder features (see the module docstring).

    Args:
        model: a model name (``stable-diffusion-v1-5``), a Hugging Face repo id, or a local diffusers folder.
        size: input long side in pixels (None: 960 on CUDA, 512 on the CPU); sides become multiples of 64.
        layers: a preset (``"reference"``, ``"paper"``) or names (``"up_blocks.i"``, ``"output_blocks.k"``).
        timestep: the diffusion timestep of the added noise.
        ensemble_size: number of noise draws averaged.
        seed: the first noise seed.
        prompt: the text prompt (empty, as in the reference).
        fusion: for :meth:`extract`/:meth:`extract_pair`: ``"co-pca"`` (PCA per layer) or ``"raw"``.
        pca_dims: PCA dimensions per layer (at most the layer's channels).
        weights_dir, device, dtype: see :mod:`gta_core.features.weights` and :mod:`gta_core.features.device`.
        components: already built :class:`~gta_core.features.weights.SDComponents` (tests, benchmarks).

    Raises:
        WeightsNotFoundError: at construction, when the weights are not found locally.
    """

    name = "sd"

    def __init__(
        self,
        model: str = _weights.SD15,
        size: int | None = None,
        layers: str | Sequence[str] = "reference",
        timestep: int = 50,
        ensemble_size: int = 1,
        seed: int = 0,
        prompt: str = "",
        fusion: str = "co-pca",
        pca_dims: int = 256,
        weights_dir: str | None = None,
        device: str | None = "auto",
        dtype: str | None = "auto",
        components: _weights.SDComponents | None = None,
    ) -> None:
        dev, dt = _device.choose(device, dtype)
        size = int(size) if size else DEFAULT_SIZE["cuda" if dev.startswith("cuda") else "cpu"]
        if int(ensemble_size) < 1:
            raise BackboneError(f"sd: ensemble_size must be >= 1, got {ensemble_size}")
        if fusion not in ("co-pca", "raw"):
            raise BackboneError(f"sd: fusion must be 'co-pca' or 'raw', got '{fusion}'")
        if int(pca_dims) < 1:
            raise BackboneError(f"sd: pca_dims must be >= 1, got {pca_dims}")
        self._path = None if components is not None else _weights.locate(model, weights_dir, kind=_weights.SD15)
        self._parts = components
        if components is not None:
            model = str(getattr(components, "path", None) or "custom-components")
        self._text: Any = None
        super().__init__(
            model=model,
            weights=_weights.fingerprint(self._path) if self._path is not None else "components",
            size=size,
            layers=list(parse_layers(layers)),
            timestep=int(timestep),
            ensemble_size=int(ensemble_size),
            seed=int(seed),
            prompt=str(prompt),
            fusion=fusion,
            pca_dims=int(pca_dims),
            device=dev,
            dtype=dt,
        )

    # ------------------------------------------------------------------ model parts

    @property
    def parts(self) -> _weights.SDComponents:
        """UNet, VAE, text encoder, tokenizer, scheduler; loaded on first use."""
        if self._parts is None:
            assert self._path is not None
            self._parts = _weights.load_sd(self._path, self.config["device"], _device.torch_dtype(self.config["dtype"]))
        return self._parts

    @property
    def multiple(self) -> int:
        """Input sides must be multiples of this: VAE downsampling x UNet downsampling."""
        p = self.parts
        vae_f = 2 ** (len(p.vae.config.block_out_channels) - 1)
        unet_f = 2 ** (len(p.unet.config.block_out_channels) - 1)
        return vae_f * unet_f

    def input_size(self, height: int, width: int) -> tuple[int, int]:
        """(Hr, Wr) the VAE sees for an (H, W) frame."""
        return fit_size(height, width, self.config["size"], self.multiple)

    def text_embedding(self) -> Any:
        """(1, 77, D) CLIP embedding of the prompt (the empty prompt by default), computed once."""
        import torch

        if self._text is None:
            p = self.parts
            ids = p.tokenizer(
                self.config["prompt"],
                padding="max_length",
                max_length=p.tokenizer.model_max_length,
                truncation=True,
                return_tensors="pt",
            ).input_ids
            with torch.inference_mode():
                self._text = p.text_encoder(ids.to(self.config["device"]))[0]
        return self._text

    # ------------------------------------------------------------------ features

    def extract_layers(self, frame: Frame) -> list[FeatureMap]:
        """One feature map per configured layer, each on its own grid, averaged over the ensemble."""
        import torch

        p = self.parts
        cfg = self.config
        dev, dt = cfg["device"], _device.torch_dtype(cfg["dtype"])
        h, w = frame.height, frame.width
        hr, wr = self.input_size(h, w)
        x = (image_tensor(frame.color, (hr, wr)) * 2 - 1).to(device=dev, dtype=dt)
        e = cfg["ensemble_size"]
        layers = tuple(cfg["layers"])
        modules = _resolve_modules(p.unet, layers)
        captured: dict[int, Any] = {}

        def hook(i: int) -> Any:
            def fn(_m: Any, _a: Any, out: Any) -> None:
                captured[i] = _tensor(out).float().mean(dim=0)
                if len(captured) == len(modules):
                    raise _Stop

            return fn

        handles = [m.register_forward_hook(hook(i)) for i, m in enumerate(modules)]
        try:
            with torch.inference_mode():
                latents = p.vae.encode(x).latent_dist.mean * float(p.vae.config.scaling_factor)
                gen = torch.Generator("cpu")
                noise = torch.cat(
                    [torch.randn(latents.shape, generator=gen.manual_seed(cfg["seed"] + k)) for k in range(e)]
                ).to(device=dev, dtype=dt)
                t = torch.full((e,), cfg["timestep"], dtype=torch.long, device=dev)
                noisy = p.scheduler.add_noise(latents.expand(e, -1, -1, -1), noise, t)
                text = self.text_embedding().expand(e, -1, -1)
                try:
                    p.unet(noisy, t, encoder_hidden_states=text)
                except _Stop:
                    pass
        finally:
            for hd in handles:
                hd.remove()
        if len(captured) != len(modules):
            raise BackboneError(f"sd: hooks captured {len(captured)} of {len(modules)} layers ({', '.join(layers)})")
        maps = []
        for i, name in enumerate(layers):
            grid = captured[i].cpu().numpy()
            if not np.isfinite(grid).all():
                raise BackboneError(f"sd: non-finite features in layer {name} for frame '{frame.name}'")
            maps.append(FeatureMap.covering(grid, (h, w), self.name, {**cfg, "layer": name}))
        return maps

    def extract(self, frame: Frame) -> FeatureMap:
        """SD-only features of one frame (PCA fitted on this frame alone; see :meth:`extract_pair`)."""
        return fuse([self.extract_layers(frame)], None, self.config, self.name)[0]

    def extract_pair(self, reference: Frame, target: Frame) -> tuple[FeatureMap, FeatureMap]:
        """SD-only features of a pair: each layer co-PCA'd on both frames, upsampled, concatenated, normalised."""
        a, b = fuse([self.extract_layers(reference), self.extract_layers(target)], None, self.config, self.name)
        return a, b
