"""The virtual view of an RGB-only reference's pair: the target's frame comes from its object's own pixels."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from gta_core.features.geometry import GeometryBackbone
from gta_core.features.virtual_view import virtual_view
from gta_core.scene import load_frame
from tests.conftest import SAMPLE_DATA
from tests.scene_files import development_mugs, keypoint_error_cm


def _analysed(cls: str, reference: str, target: str):
    """(backbone, reference, target, their analyses) of a sample pair; skips where the sample data is absent."""
    ref_dir, tgt_dir = SAMPLE_DATA / cls / reference, SAMPLE_DATA / cls / target
    if not ref_dir.is_dir():
        pytest.skip("sample data not present")
    ref, tgt = load_frame(ref_dir), load_frame(tgt_dir)
    bb = GeometryBackbone()
    return bb, ref, tgt, bb.analyze(ref), bb.analyze(tgt)


def test_see_through_holes_take_coordinates_but_do_not_shape_the_virtual_frame() -> None:
    """A whisk's cage: the table seen through it, lifted to the wires' height, cast its virtual shadows past
    the tip and pulled the tip 0.2 of the half-length inward (seed 0: 7 of 9 failed pairs of the class)."""
    bb, ref, tgt, ref_geo, tgt_geo = _analysed("whisk", "reference_1", "target_v0_c0")
    seg = tgt_geo.segment
    assert not ref.has_depth and seg.holes.sum() > 100
    with_holes = virtual_view(bb.config, ref, ref_geo, tgt_geo).target
    solid = dataclasses.replace(tgt_geo, segment=dataclasses.replace(seg, holes=np.zeros_like(seg.holes)))
    without = virtual_view(bb.config, ref, ref_geo, solid).target
    assert np.isfinite(with_holes[seg.holes]).all()  # the holes still get coordinates
    assert np.allclose(with_holes[seg.mask], without[seg.mask], atol=1e-9)


def test_virtual_camera_stands_where_a_scaled_copy_of_the_reference_scene_puts_it(monkeypatch) -> None:
    """An RGB-only mug's shadow footprint is longer than the mug by the shadows of its rim and handle. A virtual
    camera placed at the ratio of the target's own footprint to that shadow footprint stands too close: the
    target's virtual shadows then come out 15% larger than that ratio says. Refined, the camera's ratio and the
    shadows' agree, as in a scaled copy of the reference scene."""
    import gta_core.features.virtual_view as vv

    ref_dir, tgt_dir = SAMPLE_DATA / "mug" / "reference_1", SAMPLE_DATA / "mug" / "target_v0_c0"
    if not ref_dir.is_dir():
        pytest.skip("sample data not present")
    ref, tgt = load_frame(ref_dir), load_frame(tgt_dir)
    assert not ref.has_depth and tgt.has_depth
    real = vv.canonical_frame
    frames: list = []

    def recorded(points, normal, offset, cfg, *args, **kwargs):
        out = real(points, normal, offset, cfg, *args, **kwargs)
        if not cfg["round_body_frame"]:  # the virtual footprint's frames, not the round-body check
            frames.append(out)
        return out

    monkeypatch.setattr(vv, "canonical_frame", recorded)
    gaps = {}
    for iterations in (0, 3):
        bb = GeometryBackbone(virtual_scale_iterations=iterations)
        ref_geo, tgt_geo = bb.analyze(ref), bb.analyze(tgt)
        frames.clear()
        virtual_view(bb.config, ref, ref_geo, tgt_geo)
        assert len(frames) == iterations + 1
        ratios = [tgt_geo.frame.size / ref_geo.frame.size] + [f.length / ref_geo.frame.size for f in frames]
        gaps[iterations] = abs(ratios[-1] / ratios[-2] - 1)  # the shadows' ratio against the camera's
    assert gaps[0] > 0.1
    assert gaps[3] < 0.01


def test_an_isotropic_reference_leaves_the_target_its_own_axes(monkeypatch) -> None:
    """A bowl's round footprint takes world x as its axis, a convention. Its target's virtual shadows stretch away
    from the virtual camera, and their major axis turned the target's axes (by 57 deg on a seed-3 bowl): every
    planar coordinate turned with it, and the bowl's centre moved by centimetres. The virtual frame now keeps
    the target's axes; the sample bowl's centre lands 1.2 cm from the truth, against 3.1 cm before."""
    import json

    import gta_core.features.virtual_view as vv
    from gta_core.correspondence import match

    bb, ref, tgt, ref_geo, tgt_geo = _analysed("bowl", "reference_1", "target_v1_c0")
    ref_dir, tgt_dir = SAMPLE_DATA / "bowl" / "reference_1", SAMPLE_DATA / "bowl" / "target_v1_c0"
    assert not ref.has_depth and ref_geo.frame.sign_source == "world-x"
    assert ref_geo.frame.anisotropy < bb.config["isotropy_ratio"]
    real = vv.canonical_frame
    frames: list = []

    def recorded(*args, **kwargs):
        frames.append(real(*args, **kwargs))
        return frames[-1]

    monkeypatch.setattr(vv, "canonical_frame", recorded)
    fr, ft = bb.extract_pair(ref, tgt)
    monkeypatch.undo()
    assert frames and all(f.sign_source == "given" for f in frames)
    assert np.allclose(frames[-1].R[:, 0], tgt_geo.frame.R[:, 0], atol=1e-9)
    clicks = {
        k: np.asarray(v["pixel"], float)
        for k, v in json.loads((ref_dir / "keypoints.json").read_text())["keypoints"].items()
    }
    truth = json.loads((tgt_dir / "gt.json").read_text())["keypoints"]["center"]["point"]
    centre = match(fr, {"center": clicks["center"]}, ft, tgt)["center"].point
    assert np.linalg.norm(np.asarray(centre) - truth) < 0.02


def test_a_flat_round_body_takes_body_radius_coordinates_in_both_shadow_footprints() -> None:
    """A pan's extent-centred coordinates put its centre a fifth of the handle's length toward the handle on a
    pan whose handle is longer for its size (seed 3: 7 of 54 pan pairs missed by 2-3 cm). A flat round body found
    in both shadow footprints takes body-radius coordinates from the body's centre on both sides, where the
    reference's centre click and the target's centre agree; a mug (a tall body, whose shadow is stretched by its
    height) and a bowl (no protrusion) keep their own."""
    import json

    root = SAMPLE_DATA / "pan"
    if not root.is_dir():
        pytest.skip("sample data not present")
    bb = GeometryBackbone()
    ref = load_frame(root / "reference_1")
    ref_geo = bb.analyze(ref)
    assert not ref.has_depth and ref_geo.frame.sign_source == "round-body"
    y0, _, x0, _ = ref_geo.box
    u, v = np.round(json.loads((root / "reference_1" / "keypoints.json").read_text())["keypoints"]["center"]["pixel"])
    for name in ("target_v0_c0", "target_v1_c0"):
        tgt = load_frame(root / name)
        tgt_geo = bb.analyze(tgt)
        view = virtual_view(bb.config, ref, ref_geo, tgt_geo)
        assert view.reference is not None
        body = ref_geo.frame.normalise(np.append(view.reference[int(v) - y0, int(u) - x0, :2], 0.0)[None])[0, :2]
        own = ref_geo.frame.normalise(np.append(ref_geo.local[int(v) - y0, int(u) - x0, :2], 0.0)[None])[0, :2]
        assert abs(own[0] - body[0]) > 0.25  # extent-centred: the handle's length shifts the centre
        gu, gv = np.round(json.loads((root / name / "gt.json").read_text())["keypoints"]["center"]["pixel"])
        ty0, _, tx0, _ = tgt_geo.box
        truth = tgt_geo.frame.normalise(np.append(view.target[int(gv) - ty0, int(gu) - tx0, :2], 0.0)[None])[0, :2]
        assert np.linalg.norm(body - truth) < 0.06
    for cls in ("mug", "bowl"):
        r, t = load_frame(SAMPLE_DATA / cls / "reference_1"), load_frame(SAMPLE_DATA / cls / "target_v0_c0")
        assert virtual_view(bb.config, r, bb.analyze(r), bb.analyze(t)).reference is None


def test_the_z_buffer_hides_points_behind_others_in_the_same_direction() -> None:
    from gta_core.features.virtual_view import hidden_from

    cam = np.array([0.0, 0.0, 0.5])
    g = np.mgrid[-0.05:0.05:0.002, -0.05:0.05:0.002].reshape(2, -1).T
    near = np.column_stack([g, np.zeros(len(g))])  # a wall 0.5 m below the camera ...
    far = np.column_stack([g * 1.2, np.full(len(g), -0.1)])  # ... and one 0.1 m behind it, in the same directions
    side = np.array([[0.3, 0.0, -0.1]])  # behind nothing
    hid = hidden_from(cam, np.concatenate([near, far, side]), 0.01, 0.005)
    assert not hid[: len(near)].any()
    assert hid[len(near) : 2 * len(near)].mean() > 0.95
    assert not hid[-1]
    # nothing is hidden behind a smaller gap than the tolerance
    assert not hidden_from(cam, np.concatenate([near, far]), 0.2, 0.005).any()


@pytest.fixture(scope="module")
def seed3_mugs(tmp_path_factory: pytest.TempPathFactory):
    return development_mugs(tmp_path_factory.mktemp("mugs3"), seed=3)


def test_a_tall_round_body_matches_only_where_the_virtual_camera_sees(seed3_mugs) -> None:
    """Seed 3's RGB-only ``reference_3``: the virtual ray through its handle's top goes on through the lower
    wall of ``target_v2_c0``, which casts the same shadow, and the handle matched 7.0 cm below its top (7.6 cm
    off). Only the target's points that the virtual camera sees take matches: 0.9 cm. (Both without the handle's
    axis of gta_core.features.round_body; with it, 4.4 and 0.7 cm.)"""
    assert not load_frame(seed3_mugs / "reference_3").has_depth

    def error(bb: GeometryBackbone) -> float:
        return keypoint_error_cm(bb, seed3_mugs, "reference_3", "target_v2_c0")

    assert error(GeometryBackbone(virtual_hidden_m=10.0, handle_axis=False)) > 5.0  # nothing is 10 m behind
    assert error(GeometryBackbone(handle_axis=False)) < 1.5
    assert error(GeometryBackbone()) < 1.5
    # a bowl (no protrusion) keeps every point
    bb = GeometryBackbone()
    r, t = load_frame(SAMPLE_DATA / "bowl" / "reference_1"), load_frame(SAMPLE_DATA / "bowl" / "target_v0_c0")
    assert virtual_view(bb.config, r, bb.analyze(r), bb.analyze(t)).hidden is None


def test_the_z_buffer_works_looking_straight_down() -> None:
    from gta_core.features.virtual_view import hidden_from

    g = np.mgrid[-0.05:0.05:0.002, -0.05:0.05:0.002].reshape(2, -1).T
    top = np.column_stack([g, np.full(len(g), 0.05)])
    floor = np.column_stack([g, np.zeros(len(g))])
    hid = hidden_from(np.array([0.0, 0.0, 0.6]), np.concatenate([top, floor]), 0.01, 0.005)
    assert not hid[: len(g)].any() and hid[len(g) :].mean() > 0.95
