"""Position kernels of the geometry descriptor: the coarse copy ranks places that the fine kernels cannot."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SAMPLE_DATA

from gta_core.errors import BackboneError
from gta_core.features.geometry import DEFAULT_CONFIG, GeometryBackbone
from gta_core.features.kernels import fourier_features, position_blocks
from gta_core.scene import load_frame


def _cos(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a * b).sum(1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))


def _desc(u: np.ndarray, cfg: dict) -> np.ndarray:
    """The position groups of (N, 3) depth-frame coordinates ``u``, concatenated."""
    return np.concatenate(position_blocks(u[:, :2], u, True, cfg), axis=1)


def _nearer_wins(w_coarse: float, n: int = 400) -> float:
    """How often a place 3 kernel widths from a reference coordinate outscores one 6 widths away."""
    rng = np.random.default_rng(1)
    sig = np.asarray(DEFAULT_CONFIG["sigma_spatial"])
    ref = rng.uniform(-1, 1, (n, 3))

    def step(k: float) -> np.ndarray:
        d = rng.normal(size=(n, 3))
        return ref + d / np.linalg.norm(d, axis=1, keepdims=True) * k * sig

    near, far = step(3.0), step(6.0)
    cfg = {**DEFAULT_CONFIG, "w_coarse": w_coarse}
    d, dn, df = _desc(ref, cfg), _desc(near, cfg), _desc(far, cfg)
    return float(np.mean(_cos(d, dn) > _cos(d, df)))


def test_the_coarse_kernel_ranks_places_beyond_the_fine_kernels_reach():
    # Fine kernels alone: at 3 and 6 widths both are under the random features' noise, the order is chance.
    assert _nearer_wins(0.0) < 0.6
    assert DEFAULT_CONFIG["w_coarse"] > 0
    assert _nearer_wins(float(DEFAULT_CONFIG["w_coarse"])) > 0.88


def test_the_coarse_kernel_keeps_a_close_match_the_best():
    # Within a kernel width the fine kernels decide as before: a place half a width off beats one 1.5 widths off.
    rng = np.random.default_rng(2)
    sig = np.asarray(DEFAULT_CONFIG["sigma_spatial"])
    ref = rng.uniform(-1, 1, (300, 3))
    d = rng.normal(size=(300, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    c0 = _cos(_desc(ref, DEFAULT_CONFIG), _desc(ref + 0.5 * d * sig, DEFAULT_CONFIG))
    c1 = _cos(_desc(ref, DEFAULT_CONFIG), _desc(ref + 1.5 * d * sig, DEFAULT_CONFIG))
    assert np.mean(c0 > c1) > 0.97
    assert np.median(c0) > 0.8


def test_blocks_are_unit_norm_before_weighting_and_zero_without_depth():
    u = np.random.default_rng(3).uniform(-1, 1, (50, 3))
    f = fourier_features(u, np.ones(3) * 0.1, 32, 0, 2)
    assert f.shape == (50, 64) and f.dtype == np.float32
    assert np.allclose(np.linalg.norm(f, axis=1), 1.0, atol=1e-5)
    blocks = position_blocks(u[:, :2], u, False, DEFAULT_CONFIG)
    assert len(blocks) == 4  # planar, spatial, and their coarse copies
    assert not blocks[1].any() and not blocks[3].any()  # no depth: the spatial groups are zero blocks
    assert len(position_blocks(u[:, :2], u, True, {**DEFAULT_CONFIG, "w_coarse": 0})) == 2


def test_geometry_channels_follow_w_coarse():
    d = SAMPLE_DATA / "mug" / "reference_0"
    if not d.is_dir():
        pytest.skip(f"{d} not present")
    frame = load_frame(d)
    off = GeometryBackbone(w_coarse=0.0).extract(frame)
    on = GeometryBackbone().extract(frame)
    nf = int(DEFAULT_CONFIG["n_frequencies"])
    assert on.grid.shape[0] - off.grid.shape[0] == 4 * nf  # two coarse groups of 2 nf channels
    # The fine groups are the same numbers either way: the coarse ones are appended after them.
    assert np.array_equal(on.grid[: 4 * nf], off.grid[: 4 * nf])


def test_bad_coarse_options_are_refused():
    with pytest.raises(BackboneError, match="'w_coarse' must be a non-negative weight"):
        GeometryBackbone(w_coarse=-1)
    with pytest.raises(BackboneError, match="'coarse_scale' must be > 0"):
        GeometryBackbone(coarse_scale=0)
