"""geometry-sift in RGB-D pairs: the appearance and registered blocks count in proportion to how alike the two
objects' colours are (features.appearance.colour_agreement, the fusion's colour_agreement_* settings)."""

from __future__ import annotations

import numpy as np
import pytest

from gta_core.correspondence.objects import choose_target, focus_reference
from gta_core.errors import BackboneError
from gta_core.features.appearance import appearance_channels, colour_agreement
from gta_core.features.hybrid import GeometrySiftBackbone
from gta_core.scene import Camera, Frame

K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
RED, DARK_RED, BLUE = (200, 40, 40), (185, 45, 40), (40, 60, 200)


def _scene(rgb: tuple[int, int, int], u0: int, name: str) -> Frame:
    """A camera looking down at a grey table 0.8 m away with one 6 cm box of colour ``rgb``, a shade pattern on
    its top (so SIFT has edges to read) and an L-shaped step (so the alignment has a shape to hold)."""
    depth = np.full((480, 640), 0.8, dtype=np.float32)
    rng = np.random.default_rng(0)
    color = np.clip(150 + rng.integers(-6, 7, (480, 640, 3)), 0, 255).astype(np.uint8)
    v0 = 140
    depth[v0 : v0 + 110, u0 : u0 + 130] = 0.74
    depth[v0 : v0 + 50, u0 : u0 + 60] = 0.70  # a raised corner
    top = np.array(rgb, dtype=np.float64) * (0.75 + 0.25 * ((np.arange(130) // 10) % 2))[None, :, None]
    color[v0 : v0 + 110, u0 : u0 + 130] = np.clip(top, 0, 255).astype(np.uint8)
    return Frame(color, Camera(640, 480, K, 0.0001), depth, name=name)


def _pair(ref_rgb: tuple[int, int, int], tgt_rgb: tuple[int, int, int]) -> tuple[Frame, Frame]:
    ref = _scene(ref_rgb, 150, "ref")
    tgt = _scene(tgt_rgb, 330, "tgt")
    fref, choice, fails = focus_reference(ref, {"corner": np.array([170.0, 160.0])})
    assert not fails and choice is not None
    ftgt, pointed = choose_target(fref, tgt, target_object=[400.0, 200.0])
    assert pointed is not None and pointed.how == "pointed"
    return fref, ftgt


OFF = {"colour_agreement_low": 0.0, "colour_agreement_high": 0.0}


def _blocks(fm, bb: GeometrySiftBackbone) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # noqa: ANN001
    """(geometry, appearance, registered) channels of a fused map."""
    width = 2 * int(bb.config["registered_frequencies"])
    n_app = appearance_channels(bb.config["app_n_frequencies"])
    g = fm.grid
    return g[: -width - n_app], g[-width - n_app : -width], g[-width:]


def test_colour_agreement_is_one_for_one_colour_and_near_zero_between_red_and_blue() -> None:
    same = colour_agreement(*_pair(RED, RED))
    close = colour_agreement(*_pair(RED, DARK_RED))
    apart = colour_agreement(*_pair(RED, BLUE))
    assert same > 0.95
    assert 0.3 < close <= same
    assert apart < 0.1


def test_a_pair_of_one_colour_keeps_its_appearance_and_registered_blocks() -> None:
    ref, tgt = _pair(RED, RED)
    bb, off = GeometrySiftBackbone(), GeometrySiftBackbone(**OFF)
    fr, ft = bb.extract_pair(ref, tgt)
    orr, oft = off.extract_pair(ref, tgt)
    info = ft.config["registration"]
    assert info["registered"] and info["appearance_scale"] == 1.0 and info["colour_agreement"] > 0.95
    np.testing.assert_array_equal(fr.grid, orr.grid)
    np.testing.assert_array_equal(ft.grid, oft.grid)
    assert np.abs(_blocks(ft, bb)[2]).sum() > 0  # the alignment took part


def test_a_pair_of_different_colours_is_matched_on_geometry_alone() -> None:
    ref, tgt = _pair(RED, BLUE)
    bb, off = GeometrySiftBackbone(), GeometrySiftBackbone(**OFF)
    maps, plain = bb.extract_pair(ref, tgt), off.extract_pair(ref, tgt)
    info = maps[1].config["registration"]
    assert info["appearance_scale"] == 0.0 and info["colour_agreement"] < 0.15 and not info["registered"]
    for fm, pm in zip(maps, plain, strict=True):
        geo, app, reg = _blocks(fm, bb)
        pgeo, papp, _ = _blocks(pm, bb)
        np.testing.assert_array_equal(geo, pgeo)  # the geometry branch is untouched ...
        assert np.abs(papp).sum() > 0 and not app.any() and not reg.any()  # ... and decides alone
    # With the rule off, the same pair keeps its appearance channels.
    assert plain[1].config["registration"]["appearance_scale"] == 1.0


def test_the_scale_is_linear_between_the_two_agreements() -> None:
    bb = GeometrySiftBackbone(colour_agreement_low=0.2, colour_agreement_high=0.4)
    assert bb._colour_scale(0.1) == 0.0 and bb._colour_scale(0.2) == 0.0
    assert bb._colour_scale(0.3) == pytest.approx(0.5)
    assert bb._colour_scale(0.4) == 1.0 and bb._colour_scale(0.9) == 1.0
    assert GeometrySiftBackbone(**OFF)._colour_scale(0.0) == 1.0


@pytest.mark.parametrize("low, high", [(0.4, 0.2), (-0.1, 0.3), (0.1, 1.5), ("a", 0.3)])
def test_bad_colour_agreement_settings_are_refused(low: object, high: object) -> None:
    with pytest.raises(BackboneError, match="colour_agreement_low and colour_agreement_high"):
        GeometrySiftBackbone(colour_agreement_low=low, colour_agreement_high=high)
