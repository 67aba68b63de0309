"""The geometry descriptor's ``part`` group: a round body's protrusion described by its height below its top."""

from __future__ import annotations

import pathlib

import numpy as np
import pytest

from gta_core.correspondence import match
from gta_core.evaluation.scoring import reference_keypoints
from gta_core.features.base import extract_pair_with_keypoints
from gta_core.features.canonical import canonical_frame, protrusion_coords, protrusion_top
from gta_core.features.geometry import DEFAULT_CONFIG, GeometryBackbone
from gta_core.scene import load_frame
from tests.conftest import SAMPLE_DATA
from tests.scene_files import development_mugs, keypoint_error_cm


def _mug_points(top: float) -> np.ndarray:
    """A mug seen from above at one side: its wall (radius 4 cm, 9 cm tall) and a handle at +x, 1 to 3 cm out,
    from 2 cm up to ``top``."""
    rng = np.random.default_rng(0)
    a = rng.uniform(-np.pi, np.pi, 4000)
    wall = np.column_stack([0.04 * np.cos(a), 0.04 * np.sin(a), rng.uniform(0, 0.09, 4000)])
    handle = np.column_stack(
        [rng.uniform(0.041, 0.07, 800), rng.uniform(-0.006, 0.006, 800), rng.uniform(0.02, top, 800)]
    )
    return np.concatenate([wall, handle]) + [0.4, 0.1, 0.0]


def test_protrusion_coordinates_measure_down_from_the_handles_top() -> None:
    pts = _mug_points(top=0.07)
    cf = canonical_frame(pts, np.array([0.0, 0, 1]), 0.0, DEFAULT_CONFIG, heights=pts[:, 2])
    assert cf.sign_source == "round-body" and abs(cf.body_radius - 0.04) < 0.002
    local = cf.to_local(pts)
    top = protrusion_top(local, cf, DEFAULT_CONFIG)
    assert top is not None and abs(top - 0.07) < 0.002
    m, dh = protrusion_coords(local, cf, top, DEFAULT_CONFIG)
    wall, handle = m[:4000], m[4000:]
    assert wall.max() < 0.3  # the wall's points lie within a few millimetres of the circle
    far = local[4000:, 0] > 0.045  # more than 0.1 radii beyond the body
    assert np.all(handle[far] == 1.0)
    # height below the top, in object heights (the wall's 9 cm): the handle's top is 0, its foot 0.5 / 0.09
    near_top = local[4000:, 2] > 0.069
    assert np.all(np.abs(dh[4000:][near_top]) < 0.03)
    assert abs(dh[4000:].max() - (0.07 - 0.02) / 0.09) < 0.03


def test_a_body_without_radius_coordinates_has_no_protrusion() -> None:
    pts = _mug_points(top=0.07)
    cf = canonical_frame(pts, np.array([0.0, 0, 1]), 0.0, {**DEFAULT_CONFIG, "round_body_frame": False})
    assert cf.body_radius == 0.0 and protrusion_top(cf.to_local(pts), cf, DEFAULT_CONFIG) is None


@pytest.fixture(scope="module")
def seed0_mugs(tmp_path_factory: pytest.TempPathFactory) -> pathlib.Path:
    return development_mugs(tmp_path_factory.mktemp("mugs"), seed=0)


def test_a_square_handles_top_finds_an_ear_handles_top(seed0_mugs: pathlib.Path) -> None:
    """Seed 0's ``reference_1`` has a square handle, whose top (where the handle keypoint lies) reaches 1.5 body
    radii out; ``target_v2_c0``'s ear handle keeps its top within 1.1. By position alone the keypoint matched a
    point 1.5 cm lower down the target's handle loop and 1.7 cm further out (2.3 cm off); by the height below the
    handle's top, 0.6 cm."""
    on = keypoint_error_cm(GeometryBackbone(), seed0_mugs, "reference_1", "target_v2_c0")
    off = keypoint_error_cm(GeometryBackbone(w_part=0.0), seed0_mugs, "reference_1", "target_v2_c0")
    assert off > 1.8
    assert on < 1.0


def test_the_part_group_needs_a_protrusion_in_both_frames() -> None:
    """An RGB-only reference (no heights) has no part group, so its pair matches as without one: a group in the
    target alone would scale its cosines, and the soft-argmax's spread with them."""
    bb, plain = GeometryBackbone(), GeometryBackbone(w_part=0.0)
    ref = load_frame(SAMPLE_DATA / "mug" / "reference_1")
    tgt = load_frame(SAMPLE_DATA / "mug" / "target_v0_c0")
    kps = reference_keypoints(SAMPLE_DATA / "mug" / "reference_1")
    fr, ft = extract_pair_with_keypoints(bb, ref, tgt, kps)
    assert ft.config["part"] is False
    a = match(fr, kps, ft, tgt)
    pr, pt = extract_pair_with_keypoints(plain, ref, tgt, kps)
    c = match(pr, kps, pt, tgt)
    for name in kps:
        assert np.allclose(a[name].point, c[name].point, atol=1e-6)
    # two depth frames that both show the handle turn it on
    ref0 = load_frame(SAMPLE_DATA / "mug" / "reference_0")
    _, ft0 = extract_pair_with_keypoints(bb, ref0, tgt, reference_keypoints(SAMPLE_DATA / "mug" / "reference_0"))
    assert ft0.config["part"] is True
