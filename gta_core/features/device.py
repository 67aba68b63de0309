"""Device and dtype choice for the neural backbones.

``device="auto"`` picks CUDA when it is present, else the CPU. ``dtype="auto"`` picks
bfloat16 on a CUDA device that supports it, float16 on other CUDA devices, and
float32 on the CPU (half precision on the CPU is slow and inaccurate). Both can be
forced by name: ``device="cpu" | "cuda" | "cuda:1"``, ``dtype="float32" | "float16" | "bfloat16"``.
"""

from __future__ import annotations

from typing import Any

from gta_core.errors import BackboneError

DTYPES = ("float32", "float16", "bfloat16")


def resolve_device(device: str | None = "auto") -> str:
    """The device name to run on: ``"cuda"`` (or ``"cuda:N"``) or ``"cpu"``."""
    import torch

    if device in (None, "", "auto"):
        return "cuda" if torch.cuda.is_available() else "cpu"
    device = str(device)
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise BackboneError(
            f"device '{device}' was asked for, but CUDA is not available here: use device='cpu' or 'auto'"
        )
    if not (device == "cpu" or device.startswith("cuda")):
        raise BackboneError(f"unknown device '{device}': use 'auto', 'cpu', 'cuda' or 'cuda:N'")
    return device


def resolve_dtype(dtype: str | None, device: str) -> str:
    """The dtype name for ``device``: float32 on the CPU, bf16/fp16 on CUDA (see the module docstring)."""
    import torch

    if dtype in (None, "", "auto"):
        if not device.startswith("cuda"):
            return "float32"
        return "bfloat16" if torch.cuda.is_bf16_supported() else "float16"
    dtype = {"fp32": "float32", "fp16": "float16", "half": "float16", "bf16": "bfloat16"}.get(str(dtype), str(dtype))
    if dtype not in DTYPES:
        raise BackboneError(f"unknown dtype '{dtype}': use 'auto' or one of {', '.join(DTYPES)}")
    return dtype


def torch_dtype(name: str) -> Any:
    """torch dtype object for a dtype name."""
    import torch

    return {"float32": torch.float32, "float16": torch.float16, "bfloat16": torch.bfloat16}[name]


def choose(device: str | None = "auto", dtype: str | None = "auto") -> tuple[str, str]:
    """(device, dtype) names after resolving ``auto``."""
    d = resolve_device(device)
    return d, resolve_dtype(dtype, d)
