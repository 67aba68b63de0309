"""Kernel embeddings of coordinates: descriptors whose dot product is a kernel of the coordinates' difference.

The weights-free backbones describe a pixel by *where it lies* (normalised object coordinates, a hole's radius,
an opening's distance) and compare descriptors by cosine, as the neural ones do. Random Fourier features make
the dot product of two unit-norm embeddings approximate a Gaussian kernel ``exp(-|dx|^2 / (2 sigma^2))``, with an
error of about ``1 / sqrt(2 n_freq)`` (0.125 at the default 32 frequencies) at any distance.

That error sets how far one kernel can see. Beyond about 2.5 widths the kernel (below 0.05) is under the
noise, so among places that all lie a few widths off, which one wins is chance: a mug's rim clicked on the
inner edge of its lip matched the inner wall 6 cm below the target's lip (the right place across, the wrong
height) rather than the lip a little further out; with the coarse copy, the lip (1.5 cm off, from 6.3).
:func:`position_blocks` therefore adds a *coarse* copy of the position kernels, ``coarse_scale`` times wider
and weighted ``w_coarse``: where the fine kernels agree it shifts the peak by little, and where they have
fallen to noise it still ranks places by distance.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def fourier_features(coords: np.ndarray, sigma: np.ndarray | float, n_freq: int, seed: int, tag: int) -> np.ndarray:
    """Unit-norm random Fourier features (N, 2 n_freq) of coords (N, D): dot ~ Gaussian kernel of width sigma.

    ``seed`` and ``tag`` pick the frequencies, so each feature group draws its own. In float32, as the
    descriptors are stored: its sine and cosine are several times faster than float64's.
    """
    rng = np.random.default_rng([seed, tag])
    W = rng.standard_normal((coords.shape[1], n_freq)).astype(np.float32)
    z = (coords / sigma).astype(np.float32) @ W
    return np.concatenate([np.cos(z), np.sin(z)], axis=1) / np.float32(np.sqrt(n_freq))


def position_blocks(
    u_planar: np.ndarray, u_spatial: np.ndarray, has_depth: bool, cfg: dict[str, Any]
) -> list[np.ndarray]:
    """The position groups of a geometry descriptor, each weighted: ``planar`` of (N, 2) ``u_planar``,
    ``spatial`` of (N, 3) ``u_spatial`` (a zero block without depth), and, when ``w_coarse`` > 0, their coarse
    copies (kernel widths times ``coarse_scale``) in the same order.

    ``cfg`` holds ``n_frequencies``, ``seed``, ``sigma_planar``, ``sigma_spatial`` (three widths), ``w_planar``,
    ``w_spatial``, ``w_coarse`` and ``coarse_scale`` (the geometry backbone's configuration).
    """
    nf, seed = int(cfg["n_frequencies"]), int(cfg["seed"])
    depth = 1.0 if has_depth else 0.0
    sig_pl = np.full(2, float(cfg["sigma_planar"]))
    sig_sp = np.asarray(cfg["sigma_spatial"], dtype=np.float64)
    blocks = [
        float(cfg["w_planar"]) * fourier_features(u_planar, sig_pl, nf, seed, 1),
        float(cfg["w_spatial"]) * depth * fourier_features(u_spatial, sig_sp, nf, seed, 2),
    ]
    wc = float(cfg["w_coarse"])
    if wc > 0:
        k = float(cfg["coarse_scale"])
        blocks.append(wc * float(cfg["w_planar"]) * fourier_features(u_planar, k * sig_pl, nf, seed, 5))
        blocks.append(wc * float(cfg["w_spatial"]) * depth * fourier_features(u_spatial, k * sig_sp, nf, seed, 6))
    return blocks


__all__ = ["fourier_features", "position_blocks"]
