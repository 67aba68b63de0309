"""Real-pair evaluation (`gta eval --pairs`): ground truth, misses, the identity baseline, outputs and the CLI."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from app.cli import main
from gta_core.correspondence import Match
from gta_core.errors import GroundingError, KeypointsError, SchemaError
from gta_core.evaluation import real_pairs as rp
from gta_core.scene import Camera, Frame, load_frame, save_frame
from tests.conftest import ROOT, SAMPLE_DATA

SPATULA = SAMPLE_DATA / "spatula"


def _pixels(path: Path, key: str = "keypoints") -> dict[str, list[float]]:
    data = json.loads(path.read_text())
    return {n: [round(v["pixel"][0], 2), round(v["pixel"][1], 2)] for n, v in data[key].items()}


def _pairs_file(tmp_path: Path, pairs: list[dict], frames: Path = SPATULA, name: str = "pairs.json") -> Path:
    p = tmp_path / name
    p.write_text(json.dumps({"frames_root": os.path.relpath(frames, tmp_path), "pairs": pairs}))
    return p


def _spatula_pair() -> dict:
    return {
        "reference": "reference_0",
        "target": "target_v1_c0",
        "object": "spatula",
        "reference_keypoints": _pixels(SPATULA / "reference_0" / "keypoints.json"),
        "target_keypoints": _pixels(SPATULA / "target_v1_c0" / "gt.json"),
    }


def _flat_frame(depth: np.ndarray, name: str = "flat") -> Frame:
    h, w = depth.shape
    cam = Camera(w, h, np.array([[100.0, 0, w / 2], [0, 100.0, h / 2], [0, 0, 1]]))
    return Frame(np.zeros((h, w, 3), np.uint8), cam, depth.astype(np.float32), name=name)


def _table_rows(md: str) -> dict[str, list[str]]:
    """Method table of summary.md: {method: cells}."""
    out = {}
    for line in md.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 9 and cells[0] not in ("method", "---") and not cells[0].startswith("-"):
            out[cells[0]] = cells
    return out


# --------------------------------------------------------------------------- ground truth and medians


def test_robust_depth_takes_the_nearest_surface_in_the_window():
    d = np.full((40, 40), 1.0)
    d[:, 20:] = 0.8  # an object edge: the object (0.8 m) in front of a wall (1.0 m)
    d[5:8, 5:8] = 0.0  # a 3x3 hole on the wall
    d[30:40, 0:10] = 0.0  # a large hole
    f = _flat_frame(d)
    assert rp.robust_depth(f, (19, 10)) == pytest.approx(0.8)  # on the wall pixel next to the edge: the object wins
    assert rp.robust_depth(f, (6, 6)) == pytest.approx(1.0)  # a small hole takes its neighbours
    assert rp.robust_depth(f, (3, 36)) is None  # no depth in the 7x7 window
    p = rp.lift_pixel(f, (20, 20))
    np.testing.assert_allclose(p, [0.0, 0.0, 0.8], atol=1e-9)  # the principal point, 0.8 m ahead (T = identity)
    assert rp.lift_pixel(f, (3, 36)) is None


def _row(err: float | None, method: str = "m") -> rp.Row:
    return rp.Row(0, "a", "b", "o", "k", method, err, "" if err is not None else "missed")


def test_median_counts_misses_as_infinite():
    assert rp.median_with_misses([_row(1.0), _row(2.0), _row(None)]) == 2.0
    assert rp.median_with_misses([_row(1.0), _row(2.0), _row(3.0), _row(None)]) == 2.5
    assert math.isinf(rp.median_with_misses([_row(1.0), _row(None)]))
    assert math.isinf(rp.median_with_misses([_row(None), _row(None), _row(1.0)]))
    s = rp.summarise([_row(1.0), _row(2.5), _row(None), _row(10.0), _row(0.5, "other")], "m", refused_pairs=1)
    assert (s.n, s.misses, s.refused_pairs) == (4, 1, 1)
    assert s.median_cm == pytest.approx(6.25)
    assert s.within[3.0] == 0.5 and s.within[2.0] == 0.25


def test_method_table_ratio_is_identity_median_over_method_median():
    sums = [rp.summarise([_row(2.0, "geo")], "geo"), rp.summarise([_row(6.0, "identity")], "identity")]
    rows = _table_rows(rp.method_table(sums))
    assert rows["geo"][2] == "2.0" and rows["geo"][-1] == "3.00"
    assert rows["identity"][-1] == "1.00"
    sums = [rp.summarise([_row(None, "geo")], "geo"), rp.summarise([_row(6.0, "identity")], "identity")]
    rows = _table_rows(rp.method_table(sums))
    assert rows["geo"][2] == "miss" and rows["geo"][-1] == "0.00"


# --------------------------------------------------------------------------- end to end, in process


def test_evaluate_spatula_pair_writes_consistent_outputs(tmp_path):
    pair = _spatula_pair()
    off = dict(
        pair,
        reference_keypoints={"handle": [3.0, 3.0]},
        target_keypoints={"handle": pair["target_keypoints"]["handle"]},
    )
    pf = _pairs_file(tmp_path, [pair, off])
    res = rp.evaluate_pairs(pf, tmp_path / "out", backbone="geometry", progress=False)
    data = json.loads((tmp_path / "out" / "results.json").read_text())
    assert data["backbone"] == "geometry" == res.method
    rows = data["rows"]
    # every keypoint of every pair is scored by both methods: none dropped
    assert len(rows) == 2 * (3 + 1)
    assert {(r["pair"], r["keypoint"], r["method"]) for r in rows} == {
        (i, k, m) for i, p in enumerate([pair, off]) for k in p["target_keypoints"] for m in ("geometry", "identity")
    }
    # the identity baseline (the reference pixel copied onto another scene): scored, and a real distance
    ident = [r for r in rows if r["method"] == "identity" and r["pair"] == 0]
    assert all(r["error_cm"] is not None and r["error_cm"] > 1.0 for r in ident)
    # a click off the object (the image corner) is never dropped: a miss, with its reason
    geo_off = next(r for r in rows if r["pair"] == 1 and r["method"] == "geometry")
    assert geo_off["error_cm"] is None and geo_off["reason"]
    # summary.md agrees with results.json
    table = _table_rows((tmp_path / "out" / "summary.md").read_text())
    for m in ("geometry", "identity"):
        errs = [math.inf if r["error_cm"] is None else r["error_cm"] for r in rows if r["method"] == m]
        cells = table[m]
        assert int(cells[1]) == len(errs) == 4
        med = float(np.median(errs))
        assert cells[2] == ("miss" if math.isinf(med) else f"{med:.1f}")
        assert cells[3] == f"{100 * np.mean(np.array(errs) <= 3.0):.0f}%"
        assert int(cells[5]) == sum(math.isinf(e) for e in errs)
        summ = next(s for s in data["summary"] if s["method"] == m)
        assert summ["n_keypoints"] == 4 and summ["misses"] == int(cells[5])
    assert sorted(p.name for p in (tmp_path / "out" / "pairs").iterdir()) == ["00.png", "01.png"]
    img = load_frame_png(tmp_path / "out" / "pairs" / "00.png")
    assert img.shape[1] == 640 * 2 + 8 and img.shape[0] > 480


def test_target_object_holding_the_annotations_is_counted(tmp_path):
    pair = _spatula_pair()
    tk = dict(pair["target_keypoints"])
    tk["handle"] = [5.0, 5.0]  # on the table in the image's corner: off the spatula the search is limited to
    pf = _pairs_file(tmp_path, [pair, dict(pair, object="one annotation on the table", target_keypoints=tk)])
    rp.evaluate_pairs(pf, tmp_path / "out", backbone="geometry", progress=False, images=False)
    data = json.loads((tmp_path / "out" / "results.json").read_text())
    summ = {s["method"]: s for s in data["summary"]}
    assert (summ["geometry"]["target_holds_annotations"], summ["geometry"]["pairs"]) == (1, 2)
    assert summ["identity"]["target_holds_annotations"] is None
    held = {t["pair"]: t for t in data["target_objects"]}
    assert held[0]["holds_annotations"] and held[0]["annotated_on_target_object"] == 3
    assert not held[1]["holds_annotations"] and held[1]["annotated_on_target_object"] == 2
    assert held[1]["target_object"]["how"] == "only object"
    md = (tmp_path / "out" / "summary.md").read_text()
    assert _table_rows(md)["geometry"][7] == "1 of 2" and _table_rows(md)["identity"][7] == "-"
    assert "#0 only object: all 3 on it" in md and "#0 only object: 2 of 3 on it" in md


def _boxes_frame(boxes: list[tuple[int, int, int, int, float, tuple[int, int, int]]], name: str) -> Frame:
    """A camera looking down at a grey table 0.8 m away with boxes ``(u0, v0, u1, v1, height, rgb)`` on it."""
    depth = np.full((480, 640), 0.8, dtype=np.float32)
    rng = np.random.default_rng(0)
    color = np.clip(150 + rng.integers(-6, 7, (480, 640, 3)), 0, 255).astype(np.uint8)
    for u0, v0, u1, v1, h, rgb in boxes:
        depth[v0:v1, u0:u1] = 0.8 - h
        color[v0:v1, u0:u1] = rgb
    cam = Camera(640, 480, np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]]), 0.0001)
    return Frame(color, cam, depth, name=name)


def test_also_pointed_scores_each_pair_again_with_its_target_object_pointed_at(tmp_path, capsys):
    """The reference is a red box; the target scene holds a red box and a blue one, and the annotations lie on
    the blue one. The automatic choice takes the red box (its colour), the pointed run the blue one."""
    red, blue = (200, 40, 40), (40, 60, 200)
    save_frame(_boxes_frame([(100, 100, 220, 200, 0.06, red)], "ref"), tmp_path / "frames" / "ref")
    tgt = [(80, 260, 200, 360, 0.06, red), (380, 120, 500, 220, 0.06, blue)]
    save_frame(_boxes_frame(tgt, "tgt"), tmp_path / "frames" / "tgt")
    pair = {
        "reference": "ref",
        "target": "tgt",
        "object": "red box -> blue box",
        "reference_keypoints": {"corner": [110.0, 110.0], "middle": [160.0, 150.0]},
        "target_keypoints": {"corner": [390.0, 130.0], "middle": [440.0, 170.0]},
    }
    pf = _pairs_file(tmp_path, [pair], frames=tmp_path / "frames")
    res = rp.evaluate_pairs(pf, tmp_path / "out", backbone="geometry", progress=False, also_pointed=True)
    assert [s.method for s in res.summaries] == ["geometry", "geometry (target pointed)", "identity"]
    data = json.loads((tmp_path / "out" / "results.json").read_text())
    methods = {r["method"] for r in data["rows"]}
    assert methods == {"geometry", "geometry (target pointed)", "identity"}
    assert len(data["rows"]) == 3 * 2  # every keypoint under every method, none dropped
    choice = {t["method"]: t for t in data["target_objects"]}
    assert choice["geometry"]["target_object"]["how"] == "best match" and not choice["geometry"]["holds_annotations"]
    pointed = choice["geometry (target pointed)"]
    assert pointed["target_object"]["how"] == "pointed" and pointed["holds_annotations"]
    err = {(r["method"], r["keypoint"]): r["error_cm"] for r in data["rows"]}
    assert all(err[("geometry (target pointed)", k)] < err[("geometry", k)] for k in ("corner", "middle"))
    table = _table_rows((tmp_path / "out" / "summary.md").read_text())
    assert table["geometry"][7] == "0 of 1" and table["geometry (target pointed)"][7] == "1 of 1"
    assert (tmp_path / "out" / "pairs" / "00-pointed.png").is_file()
    # Not with --point-targets (every run is pointed then), nor without --pairs.
    with pytest.raises(GroundingError, match="also_pointed"):
        rp.evaluate_pairs(
            pf, tmp_path / "o2", backbone="geometry", progress=False, also_pointed=True, point_targets=True
        )
    args = ["eval", "--pairs", str(pf), "--out", str(tmp_path / "o3"), "--also-pointed", "--point-targets"]
    assert main([*args, "--no-progress"]) == 2
    err_lines = capsys.readouterr().err.strip().splitlines()
    assert len(err_lines) == 1 and err_lines[0].startswith("error: ") and "--also-pointed" in err_lines[0]
    assert main(["eval", "--data", str(tmp_path), "--also-pointed", "--out", str(tmp_path / "o4")]) == 2
    assert "--also-pointed applies to --pairs" in capsys.readouterr().err


def test_on_search_region_counts_annotations_on_the_focus():
    f = _flat_frame(np.full((20, 30), 0.5))
    kps = {"a": [3.0, 4.0], "b": [20.0, 10.0], "c": [29.4, 19.4]}
    assert rp.on_search_region(f, kps) == 3  # not focused: the search covers the frame
    focus = np.zeros((20, 30), bool)
    focus[8:20, 15:30] = True
    assert rp.on_search_region(dataclasses.replace(f, focus=focus), kps) == 2
    # an annotation on the outline: its ground-truth window reaches the object beside it
    near = {"edge": [12.0, 10.0], "far": [10.0, 10.0]}
    assert rp.on_search_region(dataclasses.replace(f, focus=focus), near) == 1
    assert rp.on_search_region(dataclasses.replace(f, focus=focus), near, window=1) == 0


def load_frame_png(path: Path) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path))
    assert img is not None
    return img


def test_refused_pairs_and_ungrounded_keypoints_are_misses(tmp_path, monkeypatch):
    pair = _spatula_pair()
    pf = _pairs_file(tmp_path, [pair, dict(pair, object="refused")])
    calls = []

    def fake_transfer(reference, keypoints, target, backbone="auto", **kw):
        calls.append(kw)
        if len(calls) == 2:
            raise GroundingError("reference keypoint 'tip' is off the object")
        gt = rp.lift_pixel(target, pair["target_keypoints"]["handle"])
        heat = np.zeros((target.height, target.width), np.float32)
        m = {
            "handle": Match(
                "handle", np.array(pair["target_keypoints"]["handle"]), gt + [0.01, 0, 0], 0.9, False, "x", heatmap=heat
            ),
            "neck": Match("neck", np.array([10.0, 10.0]), None, 0.1, True, "x"),
        }  # 'tip' is absent from the result
        return SimpleNamespace(matches=m, keypoints={}, failures={"tip": "no surface near the match"})

    monkeypatch.setattr(rp, "transfer", fake_transfer)
    res = rp.evaluate_pairs(pf, tmp_path / "out", backbone="geometry", progress=False)
    assert all(kw.get("return_heatmaps") for kw in calls)
    by = {(r.pair, r.keypoint): r for r in res.rows if r.method == "geometry"}
    assert by[(0, "handle")].error_cm == pytest.approx(1.0, abs=1e-6)
    assert by[(0, "neck")].error_cm is None and "not grounded" in by[(0, "neck")].reason
    assert by[(0, "tip")].error_cm is None and by[(0, "tip")].reason == "no surface near the match"
    for k in ("handle", "neck", "tip"):
        assert by[(1, k)].error_cm is None and by[(1, k)].reason.startswith("pair refused: reference keypoint 'tip'")
    s = next(s for s in res.summaries if s.method == "geometry")
    assert (s.n, s.misses, s.refused_pairs) == (6, 5, 1)
    assert math.isinf(s.median_cm)  # 5 of 6 are misses: +inf, not the median of the one that matched
    data = json.loads(res.paths["results"].read_text())
    assert next(x for x in data["summary"] if x["method"] == "geometry")["median_cm"] is None
    assert "1" in data["refused"]
    md = res.paths["summary"].read_text()
    assert _table_rows(md)["geometry"][2] == "miss" and "pair 1 `tip` (geometry): pair refused" in md


def test_identity_pixel_without_target_depth_is_a_miss(tmp_path):
    frames = tmp_path / "frames"
    ref = load_frame(SPATULA / "reference_0")
    tgt = load_frame(SPATULA / "target_v1_c0")
    save_frame(ref, frames / "ref")
    uv = _pixels(SPATULA / "reference_0" / "keypoints.json")["tip"]
    depth = tgt.depth.copy()
    u, v = round(uv[0]), round(uv[1])
    depth[v - 10 : v + 11, u - 10 : u + 11] = 0.0  # a hole where the reference tip pixel falls on the target
    save_frame(Frame(tgt.color, tgt.camera, depth, name="tgt"), frames / "tgt")
    pair = dict(_spatula_pair(), reference="ref", target="tgt")
    pf = rp.load_pairs(_pairs_file(tmp_path, [pair], frames=frames))
    gt = rp.check_pairs(pf, lambda n: load_frame(frames / n))
    rows = rp.score_identity(pf.pairs[0], load_frame(frames / "tgt"), {k: gt[(0, k)] for k in pair["target_keypoints"]})
    by = {r.keypoint: r for r in rows}
    assert len(rows) == 3 and by["tip"].error_cm is None and "no target depth" in by["tip"].reason
    assert by["handle"].error_cm is not None and by["neck"].error_cm is not None


# --------------------------------------------------------------------------- input checks


def test_frames_root_and_override(tmp_path):
    pf = rp.load_pairs(_pairs_file(tmp_path, [_spatula_pair()]))
    assert pf.frames_root.resolve() == SPATULA.resolve() and len(pf.pairs) == 1
    bare = tmp_path / "bare.json"
    bare.write_text(json.dumps({"pairs": [_spatula_pair()]}))
    assert rp.load_pairs(bare).frames_root == tmp_path  # no frames_root: the file's own folder
    assert rp.load_pairs(bare, frames=SPATULA).frames_root == SPATULA


@pytest.mark.parametrize(
    "data",
    [
        {"pairs": []},
        {"pairs": [{"reference": "a", "target": "b", "reference_keypoints": {"k": [1, 2]}}]},
        {
            "pairs": [
                {"reference": "a", "target": "b", "reference_keypoints": {"k": [1]}, "target_keypoints": {"k": [1]}}
            ]
        },
        {
            "pairs": [
                {
                    "reference": "a",
                    "target": "b",
                    "reference_keypoints": {"k": [1, 2]},
                    "target_keypoints": {"j": [1, 2]},
                }
            ]
        },
        [1, 2],
    ],
)
def test_malformed_pairs_are_schema_errors(data):
    with pytest.raises(SchemaError):
        rp.parse_pairs(data)


def test_unscorable_annotation_is_refused_before_running(tmp_path):
    pair = dict(_spatula_pair(), target_keypoints={"handle": [700.0, 10.0], "neck": [1, 1], "tip": [2, 2]})
    with pytest.raises(KeypointsError, match="outside the 640x480 image"):
        rp.evaluate_pairs(_pairs_file(tmp_path, [pair]), tmp_path / "out", backbone="geometry", progress=False)
    assert not (tmp_path / "out" / "results.json").exists()


def _bad_inputs(tmp_path: Path) -> list[tuple[str, Path]]:
    bad_json = tmp_path / "bad.json"
    bad_json.write_text("{not json")
    unknown = _pairs_file(tmp_path, [dict(_spatula_pair(), target="target_v9_c9")], name="unknown.json")
    outside = _pairs_file(
        tmp_path,
        [dict(_spatula_pair(), reference_keypoints={"handle": [1, 2000], "neck": [1, 1], "tip": [2, 2]})],
        name="out.json",
    )
    return [
        ("not found", tmp_path / "missing.json"),
        ("not valid JSON", bad_json),
        ("no such frame folder", unknown),
        ("outside the 640x480 image", outside),
    ]


def test_cli_bad_input_is_one_error_line(tmp_path, capsys):
    for needle, path in _bad_inputs(tmp_path):
        assert main(["eval", "--pairs", str(path), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ") and needle in err[0], (needle, err)
    assert main(["eval", "--out", str(tmp_path / "o")]) == 2
    assert "--pairs FILE" in capsys.readouterr().err


def test_cli_end_to_end(tmp_path):
    pf = _pairs_file(tmp_path, [_spatula_pair()])
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "app.cli", "eval", "--pairs", str(pf), "--out", str(out), "--backbone", "geometry"]
    proc = subprocess.run([*cmd, "--no-progress"], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert proc.returncode == 0, proc.stderr
    table = _table_rows(proc.stdout)
    data = json.loads((out / "results.json").read_text())
    for s in data["summary"]:
        cells = table[s["method"]]
        assert int(cells[1]) == s["n_keypoints"] == 3
        assert cells[2] == ("miss" if s["median_cm"] is None else f"{s['median_cm']:.1f}")
        assert int(cells[5]) == s["misses"] and int(cells[6]) == s["refused_pairs"]
    assert (out / "summary.md").is_file() and (out / "pairs" / "00.png").is_file()
    assert re.search(r"wrote results: .*results\.json", proc.stdout)


# --------------------------------------------------------------------------- the development pairs


def test_dev_pairs_are_annotated_on_development_frames_with_depth(realdata):
    path = ROOT / "docs" / "realdata" / "dev_pairs.json"
    data = json.loads(path.read_text())
    pf = rp.load_pairs(path, frames=realdata)
    names = {n for p in pf.pairs for n in (p.reference, p.target)}
    assert names <= set(data["development_frames"]) and not names & set(data["reserved_frames"])
    n_kp = sum(len(p.target_keypoints) for p in pf.pairs)
    assert len(pf.pairs) >= 8 and n_kp >= 25
    frames: dict[str, Frame] = {}

    def frame(n: str) -> Frame:
        return frames.setdefault(n, load_frame(realdata / n))

    gt = rp.check_pairs(pf, frame)  # every frame loads, every pixel is inside, every target keypoint has depth
    assert len(gt) == n_kp
    for p in pf.pairs:  # the annotated target pixel itself has depth, not only its window
        t = frame(p.target)
        for name, (u, v) in p.target_keypoints.items():
            assert t.depth[round(v), round(u)] > 0, (p.index, name)
    rows = [
        r
        for p in pf.pairs
        for r in rp.score_identity(p, frame(p.target), {k: gt[(p.index, k)] for k in p.target_keypoints})
    ]
    assert len(rows) == n_kp
    s = rp.summarise(rows, rp.IDENTITY)
    # copying the pixel is far off on these pairs: the set measures transfer, not a static camera
    assert math.isfinite(s.median_cm) and s.median_cm > 5.0 and s.within[3.0] < 0.3


def test_dev_pairs_that_need_the_height_and_the_outline_snap_stay_within_3_cm(realdata, tmp_path):
    """Three development pairs whose fixes are guarded on the real frames they were found on (dev_pairs.json):
    ycbv_1's soup can (pair 3) picks the can, not the cracker box of the same colours, by its height above the
    table; ycbv_1's mustard cap_tip, clicked 1 px past the cap on the shelf behind it (pairs 1 and 20), is moved
    onto the cap. Measured: 0.4, 0.2 and 0.8 cm; each was 13 to 22 cm off before its fix."""
    data = json.loads((ROOT / "docs" / "realdata" / "dev_pairs.json").read_text())
    pairs = [data["pairs"][i] for i in (1, 3, 20)]
    pf = _pairs_file(tmp_path, pairs, frames=realdata)
    rp.evaluate_pairs(pf, tmp_path / "out", backbone="geometry-sift", progress=False)
    rows = json.loads((tmp_path / "out" / "results.json").read_text())["rows"]
    errs = [r["error_cm"] for r in rows if r["method"] == "geometry-sift"]
    assert len(errs) == 3 and all(e is not None and e <= 3.0 for e in errs), errs
