"""A posed RGB-only picture's round body (gta_core.features.round_body): the fitted body and its handle's azimuth."""

from __future__ import annotations

import json
import pathlib

import numpy as np
import pytest

from gta_core.features.geometry import GeometryBackbone
from gta_core.features.round_body import Body, body_hits, fit_body, handle_axis, handle_azimuth
from gta_core.scene import Camera, load_frame
from tests.conftest import SAMPLE_DATA
from tests.scene_files import development_mugs, keypoint_error_cm


@pytest.fixture(scope="module")
def seed0_mugs(tmp_path_factory: pytest.TempPathFactory) -> pathlib.Path:
    return development_mugs(tmp_path_factory.mktemp("round_body_mugs"), seed=0)


def test_a_ray_meets_the_body_where_its_wall_and_top_are() -> None:
    cam = Camera.from_json(
        {
            "width": 64,
            "height": 48,
            "K": [[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]],
            "depth_scale": 0.001,
            "T_world_camera": [[1, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 1.0], [0, 0, 0, 1]],  # 1 m above, down
        }
    )
    body = Body(np.array([0.0, 0.0]), 0.1, 0.2, 0.1)
    o, d = cam.ray(np.array([[32.0, 24.0], [32.0 + 60 * 0.1 / 0.8 - 0.5, 24.0], [32.0 + 60 * 0.1 / 0.8 + 0.5, 24.0]]))
    # straight down the axis; just inside the top's rim (0.8 m away); just outside it
    assert body_hits(o, d, body).tolist() == [True, True, False]
    cone = Body(np.array([0.0, 0.0]), 0.1, 0.2, 0.05)  # narrower at the top: the same ray near the rim misses
    assert not body_hits(o, d[1:2], cone)[0]


def test_a_mugs_picture_gives_its_body_and_its_handles_azimuth(seed0_mugs: pathlib.Path) -> None:
    """Seed 0's RGB-only mug references (seen from 69 to 79 degrees up): the fitted body stands within 0.2 cm
    of the mug's axis, its height within 2-5% of the rim's, and the handle's azimuth within 3 degrees (the
    shadow footprint's axis was 2 to 10 degrees off it)."""
    bb = GeometryBackbone()
    for name in ("reference_3", "reference_4", "reference_5"):
        frame = load_frame(seed0_mugs / name)
        assert not frame.has_depth
        gt = json.loads((seed0_mugs / name / "gt.json").read_text())["keypoints"]
        geo = bb.analyze(frame)
        origin = (geo.box[0], geo.box[2])
        body = fit_body(frame, geo.segment.region, origin, bb.config)
        foot, handle = np.asarray(gt["bottom"]["point"]), np.asarray(gt["handle"]["point"])
        assert np.linalg.norm(body.centre - foot[:2]) < 0.002, name
        assert abs(body.height / gt["rim"]["point"][2] - 1) < 0.08, name
        region = geo.segment.region
        gv, gu = np.nonzero(np.ones_like(region))
        o, d = frame.camera.ray(np.stack([gu + origin[1], gv + origin[0]], axis=1).astype(np.float64))
        off_body = region & ~body_hits(o, d, body).reshape(region.shape)
        phi = handle_azimuth(o, d[off_body.ravel()], body, 0.55, 40)
        truth = np.arctan2(*(handle - foot)[1::-1])
        assert phi is not None and abs(np.degrees(np.angle(np.exp(1j * (phi - truth))))) < 3, name
        axis = handle_axis(frame, geo, bb.config)
        assert axis is not None and axis.geometry.frame.sign_source == "given", name
        assert np.allclose(axis.geometry.frame.R[:2, 0], [np.cos(phi), np.sin(phi)], atol=1e-6)
        assert axis.geometry.segment is geo.segment and np.all(np.isfinite(axis.geometry.local[region]))
        # the handle map: the handle's keypoint off the body (but reference_3's, whose handle stands in front of
        # the body, inside its outline), the rim on it, nothing off the silhouette
        (hu, hv), (ru, rv) = (np.round(gt[k]["pixel"]).astype(int) for k in ("handle", "rim"))
        y0, x0 = origin
        assert axis.handle[hv - y0, hu - x0] == (0.0 if name == "reference_3" else 1.0), name
        assert axis.handle[rv - y0, ru - x0] == 0.0, name
        assert np.isnan(axis.handle[~region]).all() and 0.05 < np.nanmean(axis.handle) < 0.25, name


def test_depth_frames_and_slender_tools_keep_their_own_axis() -> None:
    """A depth frame has its own axis; a spatula's picture is no round body: the best body inside its
    silhouette covers half of it (51%)."""
    bb = GeometryBackbone()
    for cls, name in (("mug", "target_v0_c0"), ("spatula", "reference_1")):
        path = SAMPLE_DATA / cls / name
        if not path.is_dir():
            pytest.skip("sample data not present")
        frame = load_frame(path)
        assert (cls == "mug") == frame.has_depth
        geo = bb.analyze(frame)
        assert handle_axis(frame, geo, bb.config) is None, name
        if not frame.has_depth:  # the same picture passes when half a silhouette may be a handle
            assert handle_axis(frame, geo, {**bb.config, "body_min_explained": 0.4}) is not None


def test_the_handle_axis_lines_up_a_mugs_virtual_view(seed0_mugs: pathlib.Path) -> None:
    """Seed 0's RGB-only ``reference_4`` against ``target_v2_c0``, a mug whose depth shows its handle, from exact
    clicks: the shadow axis and the virtual shadows' own axis put the handle 5.4 cm off and the rim 1.4 cm;
    with the handle's azimuth, the target's own axis and the ``protrusion`` group, 0.3 and 0.35 cm.
    ``reference_3``: the handle from 1.9 to 0.3 cm. (``reference_5``'s handle goes the other way, from 0.4 to
    4.1 cm, while its rim comes from 4.7 to 2.2 cm.)"""
    on, off = GeometryBackbone(), GeometryBackbone(handle_axis=False)
    err = {
        (ref, kp, flag): keypoint_error_cm(bb, seed0_mugs, ref, "target_v2_c0", kp)
        for ref in ("reference_3", "reference_4")
        for kp in ("handle", "rim")
        for flag, bb in (("on", on), ("off", off))
    }
    assert err["reference_4", "handle", "off"] > 4.0 and err["reference_4", "rim", "off"] > 1.2
    assert err["reference_4", "handle", "on"] < 0.6 and err["reference_4", "rim", "on"] < 0.6
    assert err["reference_3", "handle", "off"] > 1.5 and err["reference_3", "handle", "on"] < 0.5


def test_the_protrusion_group_marks_the_handle_on_both_sides(seed0_mugs: pathlib.Path) -> None:
    """The descriptor's last column: ``w_protrusion`` on the reference's handle and on the target's, zero on
    their bodies, and zero for a pair without a round body's handle axis (a depth reference)."""
    bb = GeometryBackbone()
    w = bb.config["w_protrusion"]
    ref, tgt = load_frame(seed0_mugs / "reference_4"), load_frame(seed0_mugs / "target_v2_c0")
    fr, ft = bb.extract_pair(ref, tgt)
    for fmap, frame, truth in (
        (fr, ref, json.loads((seed0_mugs / "reference_4" / "gt.json").read_text())["keypoints"]),
        (ft, tgt, json.loads((seed0_mugs / "target_v2_c0" / "gt.json").read_text())["keypoints"]),
    ):
        col = fmap.grid[-1]
        assert set(np.unique(np.round(col[fmap.valid] / w, 6))) - {0.0} and col.max() <= w + 1e-6, frame.name
        for name, want in (("handle", w), ("rim", 0.0)):
            u, v = truth[name]["pixel"]
            cx, cy = (np.array([u, v]) - fmap.offset) / fmap.scale
            assert abs(col[int(round(cy)), int(round(cx))] - want) < 0.35 * w, (frame.name, name)
    depth_ref = load_frame(seed0_mugs / "reference_0")
    assert depth_ref.has_depth
    fr0, ft0 = bb.extract_pair(depth_ref, tgt)
    assert not fr0.grid[-1].any() and not ft0.grid[-1].any()


def test_the_fused_backbone_describes_a_mugs_pair_with_the_handle_axis(seed0_mugs: pathlib.Path) -> None:
    """geometry-sift (the weights-free default of real frames) builds on the same descriptor, the protrusion
    group included: seed 0 ``reference_4``'s handle on ``target_v2_c0`` from 5.3 cm off to 0.3 cm."""
    from gta_core.features.hybrid import GeometrySiftBackbone

    bb = GeometrySiftBackbone()
    ref, tgt = load_frame(seed0_mugs / "reference_4"), load_frame(seed0_mugs / "target_v2_c0")
    fr, ft = bb.extract_pair(ref, tgt)
    assert fr.grid.shape[0] == ft.grid.shape[0]
    assert fr.valid.sum() > 100 and ft.valid.sum() > 100
    assert keypoint_error_cm(bb, seed0_mugs, "reference_4", "target_v2_c0") < 1.0
    assert keypoint_error_cm(GeometrySiftBackbone(handle_axis=False), seed0_mugs, "reference_4", "target_v2_c0") > 4
