"""Scenes of several objects: the reference object under the clicks, the target object found or pointed at,
per-keypoint failures, and `gta ground --target-object / --strict`."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gta_core.correspondence import transfer
from gta_core.errors import GroundingError
from gta_core.scene import Camera, Frame, save_frame

K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
RED, BLUE = (200, 40, 40), (40, 60, 200)


def _scene(boxes: list[tuple[int, int, int, int, float, tuple[int, int, int]]], name: str) -> Frame:
    """A camera looking down at a table 0.8 m away with coloured boxes ``(u0, v0, u1, v1, height, rgb)``."""
    depth = np.full((480, 640), 0.8, dtype=np.float32)
    color = np.full((480, 640, 3), 150, dtype=np.uint8)
    rng = np.random.default_rng(0)
    color = np.clip(color + rng.integers(-6, 7, color.shape), 0, 255).astype(np.uint8)
    for u0, v0, u1, v1, h, rgb in boxes:
        depth[v0:v1, u0:u1] = 0.8 - h
        color[v0:v1, u0:u1] = rgb
        color[v0 + 5 : v0 + 15, u0 + 5 : u0 + 15] = (240, 240, 240)  # a mark in one corner
    return Frame(color, Camera(640, 480, K, 0.0001), depth, name=name)


REF = _scene([(100, 100, 220, 200, 0.06, RED), (380, 260, 480, 380, 0.09, BLUE)], "ref")
TGT = _scene([(350, 80, 470, 180, 0.06, RED), (120, 250, 220, 370, 0.09, BLUE)], "tgt")


def test_the_target_object_is_the_best_match_and_the_search_stays_on_it() -> None:
    res = transfer(REF, {"corner": np.array([110.0, 110.0]), "far": np.array([210.0, 190.0])}, TGT, "geometry")
    assert not res.failures
    t = res.target_object
    assert t is not None and t.how == "best match" and t.n_objects == 2
    assert 350 <= t.center_px[0] <= 470 and 80 <= t.center_px[1] <= 180  # the red box
    assert t.runner_up is not None and t.runner_up[1] < t.score
    for m in res.matches.values():
        assert 345 <= m.pixel[0] <= 475 and 75 <= m.pixel[1] <= 185, m.pixel
    ref = res.reference_objects[0]
    assert ref is not None and ref.how == "keypoints"


def test_pointing_at_the_other_object_moves_the_match_there() -> None:
    res = transfer(REF, {"corner": np.array([110.0, 110.0])}, TGT, "geometry", target_object=[170, 300])
    assert res.target_object.how == "pointed"
    assert 115 <= res.matches["corner"].pixel[0] <= 225 and 245 <= res.matches["corner"].pixel[1] <= 375
    with pytest.raises(GroundingError, match=r"not on an object.*nearest object"):
        transfer(REF, {"corner": np.array([110.0, 110.0])}, TGT, "geometry", target_object=[600, 460])


def test_a_click_off_every_object_fails_alone_with_the_nearest_object_named() -> None:
    res = transfer(REF, {"corner": np.array([110.0, 110.0]), "table": np.array([600.0, 40.0])}, TGT, "geometry")
    assert set(res.keypoints) == {"corner"}
    assert "table" in res.failures and "nearest object" in res.failures["table"]
    with pytest.raises(GroundingError, match="no keypoint could be matched"):
        transfer(REF, {"table": np.array([600.0, 40.0])}, TGT, "geometry")


def test_gta_ground_lists_what_failed_and_strict_refuses(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from app.cli import main

    ref, tgt = save_frame(REF, tmp_path / "ref"), save_frame(TGT, tmp_path / "tgt")
    kp = tmp_path / "kp.json"
    kp.write_text(json.dumps({"keypoints": {"corner": {"pixel": [110, 110]}, "table": {"pixel": [600, 40]}}}))
    out = tmp_path / "g.json"
    argv = ["ground", "--reference", str(ref), "--keypoints", str(kp), "--target", str(tgt), "--backbone", "geometry"]
    assert main([*argv, "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert set(doc["keypoints"]) == {"corner"} and "table" in doc["failed"]
    assert doc["objects"]["target"]["how"] == "best match"
    assert "target object: #" in capsys.readouterr().out
    assert main([*argv, "--strict"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "table" in err[0]
    assert main([*argv, "--target-object", "170,300", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["objects"]["target"]["how"] == "pointed"
    assert main([*argv, "--target-object", "17x"]) == 2
    assert "expected a pixel U,V" in capsys.readouterr().err


def test_a_focus_keeps_out_what_stands_behind_or_in_front_of_its_object() -> None:
    """A short box right in front of a tall one: the tall box's pixels next to the short one's outline, 15 cm
    deeper, are neither in the short box's focus nor in its segment, however near they are in the image."""
    from gta_core.correspondence.objects import focused
    from gta_core.features.geometry import DEFAULT_CONFIG
    from gta_core.features.geometry_segment import segment_depth
    from gta_core.parsing import parse_scene

    f = _scene([(200, 150, 300, 250, 0.2, RED), (200, 250, 300, 330, 0.05, BLUE)], "front and back")
    p = parse_scene(f)
    front = p.object_at([250, 290])
    assert front is not None and front != p.object_at([250, 200])
    g = focused(f, p, front)
    assert g.focus[290, 250] and not g.focus[246, 250]  # 4 px above its outline: the tall box
    seg = segment_depth(g, dict(DEFAULT_CONFIG))
    rows = np.nonzero(seg.mask.any(axis=1))[0]
    assert rows.min() >= 248, rows.min()


def test_the_target_choice_weighs_height_the_top_down_view_hides() -> None:
    """Seen from above, a box shows only its top: its extents are a footprint. Two red boxes of that footprint's
    size, one 6 cm tall like the reference's, one 16 cm tall with the very same footprint: the height above the
    table picks the 6 cm one, although its footprint is a little off (13 x 16 cm against 15 x 15)."""
    from gta_core.correspondence.objects import choose_target, focus_reference

    ref = _scene([(100, 100, 200, 200, 0.06, RED)], "ref")  # 14.8 cm square at 0.74 m
    # 116 px at 0.64 m: the same 14.8 cm square, 10 cm taller; 90 x 110 px at 0.74 m: 13.3 x 16.3 cm, 6 cm tall.
    tgt = _scene([(80, 120, 196, 236, 0.16, RED), (400, 150, 490, 260, 0.06, RED)], "tgt")
    fref, choice, fails = focus_reference(ref, {"c": np.array([150.0, 150.0])})
    assert not fails and choice is not None and choice.height == pytest.approx(0.06, abs=0.005)
    _, t = choose_target(fref, tgt, reference_choice=choice)
    assert t is not None and t.how == "best match"
    assert 400 <= t.center_px[0] <= 490, t.center_px  # the 6 cm box
    # Without the height the two boxes' extents alone favour the tall one: the height is what decides.
    _, t_flat = choose_target(fref, tgt, reference_choice=replace(choice, height=None))
    assert 80 <= t_flat.center_px[0] <= 196, t_flat.center_px


def test_a_target_object_of_another_height_ranks_after_those_of_the_reference_height(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The reference is a red box 8 cm tall. The target holds a red box 3 cm tall (its colour, under half its
    height) and a blue box 9 cm tall with the reference's footprint. Colour and size together favour the low red
    box; the height gate takes the blue one, and the warnings name the red box it passed over. Without the gate,
    or when no candidate has the reference's height, the best signature wins."""
    from gta_core.correspondence import objects as O

    ref = _scene([(100, 100, 200, 200, 0.08, RED)], "ref")
    tgt = _scene([(80, 120, 180, 220, 0.03, RED), (400, 150, 500, 250, 0.09, BLUE)], "tgt")
    fref, choice, fails = O.focus_reference(ref, {"c": np.array([150.0, 150.0])})
    assert not fails and choice is not None and choice.height == pytest.approx(0.08, abs=0.005)
    _, t = O.choose_target(fref, tgt, reference_choice=choice)
    assert t is not None and t.how == "best match" and 400 <= t.center_px[0] <= 500, t.center_px
    assert any("better by colour and size" in w and "times its height" in w for w in t.warnings), t.warnings
    low = t.runner_up[0]
    assert t.runner_up[1] > t.score  # the red box scored higher, and ranks second
    monkeypatch.setattr(O, "HEIGHT_GATE", 1e6)
    _, ungated = O.choose_target(fref, tgt, reference_choice=choice)
    assert ungated.index == low and 80 <= ungated.center_px[0] <= 180 and not ungated.warnings
    monkeypatch.setattr(O, "HEIGHT_GATE", 1.01)  # neither box within it: the gate says nothing
    _, none_within = O.choose_target(fref, tgt, reference_choice=choice)
    assert none_within.index == low and not none_within.warnings


def test_a_click_just_past_the_outline_is_moved_onto_the_object() -> None:
    """A click just past a box's edge is on the table behind it, which the focus leaves out; its descriptor is
    taken on the box's nearest parsed pixel, 3 px in, so it transfers like a click there, and a warning says so."""
    off = transfer(REF, {"edge": np.array([220.0, 150.0])}, TGT, "geometry")  # the table: 0.80 m, not 0.74
    on = transfer(REF, {"edge": np.array([217.0, 150.0])}, TGT, "geometry")  # the box's last parsed pixel
    assert not off.failures
    assert off.matches["edge"].pixel == pytest.approx(on.matches["edge"].pixel, abs=1e-6)
    warns = off.reference_objects[0].warnings
    assert any("past the object's outline" in w and "[217, 150]" in w for w in warns), warns
    assert not any("outline" in w for w in on.reference_objects[0].warnings)


def test_the_reference_signature_leaves_out_the_table_around_its_object() -> None:
    """The focus of a reference object holds the table around its foot (the margin for low, thin parts). Its
    colour must not count in the signature: the table around the red box is green here, and the target holds a
    red box and a box of the same size, half red, half green. The red box is the match, as it is with a plain
    table; counting the green ring would favour the mixed box."""
    from gta_core.correspondence import objects as O
    from gta_core.features.appearance import standing_pixels

    ref = _scene([(100, 100, 200, 200, 0.04, RED)], "ref")  # 4 cm: the table beside it is in its focus
    ring = np.zeros((480, 640), dtype=bool)
    ring[85:215, 85:215] = True
    ring[100:200, 100:200] = False
    ref.color[ring] = (40, 170, 60)
    tgt = _scene([(80, 120, 180, 220, 0.04, RED), (400, 150, 500, 250, 0.04, RED)], "tgt")
    tgt.color[150:250, 450:500] = (40, 170, 60)
    fref, choice, fails = O.focus_reference(ref, {"c": np.array([150.0, 150.0])})
    assert not fails and choice is not None
    assert fref.focus[ring].mean() > 0.5  # the focus holds most of the ring ...
    standing = standing_pixels(fref)
    assert not standing[ring].any() and standing[105:195, 105:195].all()  # ... the signature none of it
    _, t = O.choose_target(fref, tgt, reference_choice=choice)
    assert t is not None and t.how == "best match" and 80 <= t.center_px[0] <= 180, t.center_px
    # The whole focus, ring and all, would have chosen the half-green box.
    whole = O._signature(fref, fref.focus, None)
    mixed = np.zeros((480, 640), dtype=bool)
    mixed[150:250, 400:500] = True
    red = np.zeros((480, 640), dtype=bool)
    red[120:220, 80:180] = True
    assert O._similarity(whole, O._signature(tgt, mixed, None)) > O._similarity(whole, O._signature(tgt, red, None))


def test_a_part_standing_in_the_air_beside_its_object_is_a_fragment_of_it() -> None:
    """A handle the parser cut from its body (a depth step between them) stands in the air (its lowest point 3.5
    cm above the table) and meets the body within 3 cm of depth: it belongs to the body's focus, and a click on it
    alone makes the body the reference object, the handle included. A box of its own beside the body, as tall but
    more than a quarter of the body's size, is not a fragment."""
    from gta_core.correspondence import objects as O
    from gta_core.parsing import parse_scene

    f = _scene(
        [(100, 100, 200, 200, 0.06, RED), (200, 130, 220, 170, 0.035, BLUE), (300, 100, 400, 200, 0.06, RED)], "h"
    )
    f.depth[100:200, 400:460] = 0.8 - 0.035  # a box of 60 x 100 px against the second body
    f.color[100:200, 400:460] = BLUE
    p = parse_scene(f)
    body, handle, other = p.object_at([150, 150]), p.object_at([210, 150]), p.object_at([430, 150])
    second = p.object_at([350, 150])
    assert len({body, handle, other, second}) == 4, "the parser keeps the four parts apart"
    assert p.objects[handle].base == pytest.approx(0.035, abs=0.004)
    region = O.focus_region(p, body)
    assert region[p.objects[handle].mask].all()
    assert not O.focus_region(p, second)[p.objects[other].mask].any()  # 60 % of the body's size: its own object
    fref, choice, fails = O.focus_reference(f, {"grip": np.array([210.0, 150.0])})
    assert not fails and choice is not None and choice.index == body and choice.how == "keypoints"
    assert fref.focus[150, 150] and fref.focus[150, 210]
    _, pointed = O.choose_target(fref, f, target_object=[210, 150])  # pointing at the handle points at the body
    assert pointed is not None and pointed.how == "pointed" and pointed.index == body


def test_a_target_part_that_matches_best_brings_the_object_that_holds_it() -> None:
    """The reference is a blue box; in the target the bluest part is a handle standing in the air on a red body
    (a whisk's cage the parser cut from its handle matches a whisk best, alone). The choice is the body with its
    handle, and the runner-up is another object, not the handle."""
    from gta_core.correspondence import objects as O

    ref = _scene([(100, 100, 140, 140, 0.035, BLUE)], "ref")
    tgt = _scene(
        [(100, 100, 200, 200, 0.06, RED), (200, 130, 220, 170, 0.035, BLUE), (400, 300, 470, 370, 0.05, RED)], "t"
    )
    fref, choice, fails = O.focus_reference(ref, {"c": np.array([120.0, 120.0])})
    assert not fails and choice is not None
    ftgt, t = O.choose_target(fref, tgt, reference_choice=choice)
    assert t is not None and t.how == "best match"
    assert 100 <= t.center_px[0] <= 200 and 100 <= t.center_px[1] <= 200, t.center_px  # the red body ...
    assert ftgt.focus[150, 210] and ftgt.focus[150, 150]  # ... with its blue handle
    assert t.runner_up is not None and t.runner_up[0] != t.index
    assert 400 <= O.parse_scene(tgt).objects[t.runner_up[0]].center_px[0] <= 470  # the other red box


def test_thin_wires_reaching_out_from_an_object_join_its_focus() -> None:
    """A whisk's wires lose their depth to the parser's flying-pixel filter: they are left to no object. Thin
    unclaimed structures above the table that reach out from the object join its focus; a short stub of the same
    height, within reach of the focus margin (as the ghost of table that smoothed depth leaves), is not added."""
    from gta_core.correspondence import objects as O
    from gta_core.parsing import parse_scene

    f = _scene([(100, 200, 200, 260, 0.04, RED)], "whisk")
    p = parse_scene(f)
    body = p.object_at([150, 230])
    wire = np.zeros((480, 640), dtype=bool)
    wire[228:230, 200:300] = True  # two pixels wide, 100 px out from the handle's end, 3 cm up
    band = np.zeros((480, 640), dtype=bool)
    band[244:246, 200:230] = True  # a 30 px stub: it ends 5 px past the focus margin
    parse = replace(p, labels=p.labels.copy())
    for m in (wire, band):
        f.depth[m] = 0.8 - 0.03
        parse.labels[m] = -1  # what the flying-pixel filter leaves to no object
    region = O.focus_region(parse, body, depth=f.depth)
    assert not region[wire].all()
    added = O._wires(f, parse, region)
    assert added[wire].all() and not added[band].any()
    assert O.object_region(f, parse, body)[wire].all()


def test_a_close_call_between_two_target_objects_is_said(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Two red boxes alike in the target: the choice is a close call, said in its warnings, by `gta ground` on
    stderr (the result still returned) and not when pointed at; a clear best match says nothing."""
    from app.cli import main
    from gta_core.correspondence.objects import CLOSE_CALL

    twins = _scene([(100, 100, 220, 200, 0.06, RED), (380, 260, 500, 360, 0.06, RED)], "twins")
    res = transfer(REF, {"corner": np.array([110.0, 110.0])}, twins, "geometry")
    t = res.target_object
    assert t is not None and t.how == "best match" and t.runner_up is not None
    assert t.score - t.runner_up[1] < CLOSE_CALL
    assert any("close call" in w and "--target-object" in w for w in t.warnings), t.warnings
    assert "warnings" in t.to_json()
    clear = transfer(REF, {"corner": np.array([110.0, 110.0])}, TGT, "geometry").target_object
    assert clear.score - clear.runner_up[1] >= CLOSE_CALL and not any("close call" in w for w in clear.warnings)
    pointed = transfer(REF, {"corner": np.array([110.0, 110.0])}, twins, "geometry", target_object=[440, 310])
    assert not any("close call" in w for w in pointed.target_object.warnings)

    ref, tgt = save_frame(REF, tmp_path / "ref"), save_frame(twins, tmp_path / "twins")
    kp = tmp_path / "kp.json"
    kp.write_text(json.dumps({"keypoints": {"corner": {"pixel": [110, 110]}}}))
    argv = ["ground", "--reference", str(ref), "--keypoints", str(kp), "--target", str(tgt), "--backbone", "geometry"]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "warning: " in err and "close call" in err
