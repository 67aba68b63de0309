"""The evaluation protocol: error metrics, pairing, the per-class skills, resumability, `gta eval` end to end."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from gta_core import evaluation as ev
from gta_core.errors import GroundingError, GTAError, WeightsNotFoundError
from gta_core.evaluation.scoring import _sel
from gta_core.features.base import BaseBackbone, FeatureMap
from gta_core.io import write_json
from gta_core.scene import Camera, Frame, save_frame

# --------------------------------------------------------------------------- metrics


def test_position_error_is_euclidean_in_cm():
    assert ev.position_error_cm([0, 0, 0], [0.03, 0.04, 0.0]) == pytest.approx(5.0)
    assert ev.position_error_cm([0.4, 0.1, 0.02], [0.4, 0.1, 0.02]) == 0.0
    assert ev.position_error_cm(np.array([1.0, 2.0, 3.0]), [1.0, 2.0, 3.01]) == pytest.approx(1.0)


def test_rotation_error_hand_computed_angles():
    assert ev.rotation_error_deg([1, 0, 0], [0, 1, 0]) == pytest.approx(90.0)
    assert ev.rotation_error_deg([0, 0, 1], [0, 0, 1]) == 0.0
    # Axes are directed: the reverse axis is 180 degrees off, not 0.
    assert ev.rotation_error_deg([0, 0, 1], [0, 0, -1]) == pytest.approx(180.0)
    # Length does not matter.
    assert ev.rotation_error_deg([2, 0, 0], [1, 1, 0]) == pytest.approx(45.0)
    assert ev.rotation_error_deg([0, 0, 5], [0, math.sin(math.radians(3)), math.cos(math.radians(3))]) == pytest.approx(
        3.0
    )
    # Tiny angles stay accurate (atan2, not arccos of a rounded dot product).
    assert ev.rotation_error_deg([1, 0, 0], [1, 1e-9, 0]) == pytest.approx(math.degrees(1e-9), rel=1e-6)


def test_metrics_refuse_bad_vectors():
    with pytest.raises(GroundingError):
        ev.rotation_error_deg([0, 0, 0], [0, 0, 1])
    with pytest.raises(GroundingError):
        ev.position_error_cm([0, np.nan, 0], [0, 0, 0])
    with pytest.raises(GroundingError):
        ev.rotation_error_deg([1, 0], [0, 0, 1])


# --------------------------------------------------------------------------- pairing


def _index(n_variants: int = 3, n_configs: int = 3, n_refs: int = 6) -> list[ev.FrameEntry]:
    out = []
    for c in ev.CLASS_ORDER:
        for v in range(n_variants):
            for j in range(n_configs):
                out.append(ev.FrameEntry(f"{c}/target_v{v}_c{j}", c, "target", True, v, j))
        for k in range(n_refs):
            out.append(ev.FrameEntry(f"{c}/reference_{k}", c, "reference", k < n_refs // 2))
    return out


def test_pairs_are_54_per_class_and_432_in_all():
    pairs = ev.make_pairs(_index(), cross_object=False)
    assert len(pairs) == 432
    for c in ev.CLASS_ORDER:
        mine = [p for p in pairs if p.cls == c]
        assert len(mine) == 54
        assert len({p.target.path for p in mine}) == 9
        assert len({p.reference.path for p in mine}) == 6
        assert sum(p.reference.has_depth for p in mine) == 27  # 3 of 6 references carry depth
    assert all(p.reference.role == "reference" and p.target.role == "target" for p in pairs)
    assert all(p.reference.cls == p.target.cls for p in pairs)
    assert len({(p.reference.path, p.target.path) for p in pairs}) == 432


def test_cross_object_pairs_whisk_references_on_spatula_targets():
    pairs = ev.make_pairs(_index())
    cross = [p for p in pairs if p.experiment == "cross"]
    assert len(pairs) == 432 + 54 and len(cross) == 54
    assert {p.reference.cls for p in cross} == {"whisk"} and {p.target.cls for p in cross} == {"spatula"}
    assert not any(p.experiment == "cross" for p in ev.make_pairs(_index(), classes=["spatula"]))


def test_photo_references_make_their_own_experiment():
    """Pose-free photo references pair with every target of their class, apart from the main pairs."""
    idx = _index() + [
        ev.FrameEntry(f"{c}/photo_{k}", c, "reference", False, photo=True) for c in ("mug",) for k in (3, 4)
    ]
    pairs = ev.make_pairs(idx)
    photo = [p for p in pairs if p.experiment == "photo"]
    assert len(photo) == 2 * 9 and {p.cls for p in photo} == {"mug"} and all(p.reference.photo for p in photo)
    assert len([p for p in pairs if p.experiment == "main"]) == 432  # the main pairs are unchanged
    assert not any(p.reference.photo for p in pairs if p.experiment in ("main", "cross"))


def test_photo_rows_get_their_own_tables():
    """The report and the held-out summary show photo references beside the same references posed."""
    from gta_core.evaluation import heldout

    def row(exp: str, ref: str, err: float) -> dict:
        return {
            "experiment": exp,
            "class": "bowl",
            "reference": ref,
            "reference_has_depth": False,
            "target": "t",
            "backbone": "geometry",
            "controller": "PosAlign(center)",
            "controller_type": "position",
            "position_error_cm": err,
        }

    rows = [row("main", "r0", 0.5), row("main", "r1", 0.7), row("photo", "p0", 3.0), row("photo", "p1", 5.0)]
    md = ev.summary_markdown(rows)
    assert "Pose-free photo references" in md
    assert "| bowl | 4.00 [3.50, 4.50] |" in md and "0.60 [0.55, 0.65]" in md
    fig = heldout.seed_figures(rows, "geometry")
    assert fig["photo_references"]["photo"]["position_cm"]["median"] == pytest.approx(4.0)
    assert fig["photo_references"]["posed"]["position_cm"]["median"] == pytest.approx(0.6)
    assert fig["all"]["pairs"] == 2  # photo pairs are not main pairs
    doc = {"seeds": {"1": fig}, "seeds_run": [1], "heldout_seeds": [1], "dev_seed": 0}
    table = "\n".join(heldout.photo_table(doc))
    assert "| 1 | 4.00 /" in table and "0.60 /" in table


def test_pairing_filters_and_refuses():
    pairs = ev.make_pairs(_index(), classes=["pan", "bowl"])
    assert {p.cls for p in pairs} == {"pan", "bowl"} and len(pairs) == 108
    with pytest.raises(GTAError, match="not in the dataset"):
        ev.make_pairs(_index(), classes=["teapot"])
    idx = [e for e in _index() if not (e.cls == "pan" and e.role == "reference")]
    with pytest.raises(GTAError, match="references"):
        ev.make_pairs(idx, classes=["pan"])
    idx = [ev.FrameEntry(e.path, e.cls, e.role, e.role == "reference", e.variant, e.config) for e in _index()]
    with pytest.raises(GTAError, match="no depth"):
        ev.make_pairs(idx, classes=["bowl"])


def test_every_class_has_a_shipped_skill_with_controllers_of_both_types():
    assert sorted(p.stem for p in ev.PROTOCOL_DIR.glob("*.yaml")) == sorted(ev.CLASS_ORDER)
    for c in ev.CLASS_ORDER:
        specs = ev.controllers_for(c)
        types = {s.type for s in specs}
        assert types == {"position", "rotation"}, c
        assert all(s.keypoints for s in specs)
        assert all(s.axis is not None for s in specs if s.type == "rotation")


def test_the_protocol_skills_are_tasks_any_user_could_use(tmp_path):
    from gta_core.skills.task_schema import load_skill

    sk = load_skill(ev.PROTOCOL_DIR / "pan.yaml")
    assert sk.roles == ["object"] and "object.scrape_dir" in sk.axes
    # A task that uses the pan skill gets its axes under its own object's name.
    ref = Path(__file__).resolve().parent.parent / "sample_data" / "pan" / "reference_0"
    (tmp_path / "t.yaml").write_text(
        f"name: t\nobjects:\n  pan: {{class: pan, role: target, reference: {{frame: {ref}, "
        f"keypoints: {ref / 'keypoints.json'}}}}}\nsteps:\n  - {{use: {ev.PROTOCOL_DIR / 'pan.yaml'}, bind: {{object: pan}}}}\n"
    )
    from gta_core.skills.tasks import load_task

    task = load_task(tmp_path / "t.yaml")
    assert task.axes["pan.scrape_dir"].project_onto == "pan.surface_normal"
    assert [c.params.get("a2") for c in task.steps[0].controllers] == [None, "pan.surface_normal", "pan.scrape_dir"]


def test_a_skill_folder_replaces_the_shipped_definitions(tmp_path):
    skills = tmp_path / "skills"
    skills.mkdir()
    text = (ev.PROTOCOL_DIR / "bowl.yaml").read_text()
    text = text.replace("{support_at: center, radius: 0.15}", "{normal_at: center, radius: 0.02}")
    (skills / "bowl.yaml").write_text(text)
    proto = ev.load_protocol("bowl", skills)
    assert ev.recipe_text(proto, proto.rotations[0]) == "normal(center, r=2 cm)"
    with pytest.raises(GTAError, match="no skill definition for class 'pan'.*defines bowl"):
        ev.load_protocol("pan", skills)
    (skills / "mug.yaml").write_text("skill: mug\nroles: [a, b]\nsteps: [{name: s, controllers: []}]\n")
    with pytest.raises(GTAError, match="one role"):
        ev.load_protocol("mug", skills)
    (skills / "screw.yaml").write_text(
        "skill: screw\nroles: [object]\nsteps:\n  - name: s\n    controllers:\n"
        "      - PosAlign: {g1: gripper.tcp, g2: object.tip}\n      - AxisAlign: {a1: gripper.z, a2: world.up}\n"
    )
    with pytest.raises(GTAError, match="scores an axis defined on 'object'"):
        ev.load_protocol("screw", skills)


# --------------------------------------------------------------------------- a tiny dataset

W, H = 160, 120
CAM_Z = 0.5
R_DOWN = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # camera looking straight down


def _camera() -> Camera:
    T = np.eye(4)
    T[:3, :3] = R_DOWN
    T[:3, 3] = [0.4, 0.1, CAM_Z]
    K = np.array([[200.0, 0, (W - 1) / 2], [0, 200.0, (H - 1) / 2], [0, 0, 1]])
    return Camera(W, H, K, 0.001, T)


COLORS = {"head": (230, 40, 40), "tip": (40, 40, 230), "center": (40, 200, 40), "rim": (220, 220, 40)}
CLASS_KPS = {"screw": ("head", "tip"), "bowl": ("center", "rim")}


def _write_frame(root: Path, rel: str, cls: str, shift: tuple[float, float], depth: bool, role: str) -> dict:
    cam = _camera()
    color = np.full((H, W, 3), 120, np.uint8)
    base = {"head": (50, 60), "tip": (110, 60), "center": (80, 55), "rim": (80, 95)}
    vv, uu = np.mgrid[0:H, 0:W]
    kps, pix = {}, {}
    for n in CLASS_KPS[cls]:
        u, v = base[n][0] + shift[0], base[n][1] + shift[1]
        color[(uu - u) ** 2 + (vv - v) ** 2 <= 25] = COLORS[n]
        p = cam.pixel_to_world(np.array([[u, v]]), np.array([CAM_Z]))[0]
        kps[n] = {"pixel": [u, v], "point": p.tolist(), "visible": True}
        pix[n] = {"pixel": [u, v]}
    axes = {"up": [0.0, 0.0, 1.0]}
    if cls == "screw":
        d = np.asarray(kps["tip"]["point"]) - np.asarray(kps["head"]["point"])
        axes = {"screw_axis": (d / np.linalg.norm(d)).tolist()}
    dmap = np.full((H, W), CAM_Z, np.float32)
    if cls == "screw":  # the shank: a 7 px wide strip 1 cm above the table from head to tip (a principal direction)
        (hu, hv), (tu, _) = kps["head"]["pixel"], kps["tip"]["pixel"]
        dmap[(abs(vv - hv) <= 3) & (uu >= hu) & (uu <= tu)] = CAM_Z - 0.01
    frame = Frame(color, cam, dmap if depth else None, name=rel)
    save_frame(frame, root / rel)
    write_json(root / rel / "gt.json", {"class": cls, "keypoints": kps, "axes": axes})
    if role == "reference":
        write_json(root / rel / "keypoints.json", {"keypoints": pix})
    return {"path": rel, "class": cls, "role": role, "has_depth": depth}


def make_tiny_dataset(root: Path, classes=("screw", "bowl"), n_targets: int = 2, n_refs: int = 2) -> Path:
    frames = []
    for c in classes:
        for t in range(n_targets):
            frames.append(_write_frame(root, f"{c}/target_v{t}_c0", c, (1.0 + 3.0 * t, -2.0 * t), True, "target"))
        for k in range(n_refs):
            frames.append(_write_frame(root, f"{c}/reference_{k}", c, (-2.0 * k, 1.0 * k), k < n_refs / 2, "reference"))
    write_json(root / "index.json", {"frames": frames})
    return root


class ColorBackbone(BaseBackbone):
    """A weights-free test backbone: the frame's colour averaged on a 4x4-pixel grid, plus a constant."""

    name = "color-test"

    def extract(self, frame: Frame) -> FeatureMap:
        c = frame.color.astype(np.float32) / 255.0
        g = c.reshape(frame.height // 4, 4, frame.width // 4, 4, 3).mean(axis=(1, 3)).transpose(2, 0, 1)
        g = np.concatenate([g, np.full((1, *g.shape[1:]), 0.2, np.float32)], axis=0)
        return FeatureMap.covering(g, (frame.height, frame.width), self.name)


class NoWeightsBackbone(BaseBackbone):
    name = "no-weights-test"

    def extract(self, frame: Frame) -> FeatureMap:
        raise WeightsNotFoundError("no-weights-test: weights not found in /nowhere")


@pytest.fixture
def fake_backbones(monkeypatch):
    from gta_core.features import registry

    monkeypatch.setitem(registry.BACKBONES, "color-test", f"{__name__}:ColorBackbone")
    monkeypatch.setitem(registry.BACKBONES, "no-weights-test", f"{__name__}:NoWeightsBackbone")


@pytest.fixture
def tiny(tmp_path) -> Path:
    return make_tiny_dataset(tmp_path / "data")


def test_axis_definitions_on_a_flat_target(tiny):
    from gta_core.scene import load_frame
    from tests.axis_util import ground_def

    frame = load_frame(tiny / "bowl/target_v0_c0")
    gt = json.loads((tiny / "bowl/target_v0_c0/gt.json").read_text())
    pts = {n: np.asarray(v["point"]) for n, v in gt["keypoints"].items()}
    defs = {
        "up": {"normal_at": "center", "radius": 0.015},
        "d": {"from_keypoints": ["center", "rim"], "project_onto": "up"},
        "x": {"cross": ["up", "d"]},
        "t": {"from_keypoints": ["center", "tip"]},
    }
    n = ground_def(defs, "up", pts, frame)
    assert ev.rotation_error_deg(n.vector, [0, 0, 1]) < 1e-3  # oriented toward the camera above: +z
    d = ground_def(defs, "d", pts, frame)
    want = pts["rim"] - pts["center"]
    assert ev.rotation_error_deg(d.vector, want) < 1e-3
    x = ground_def(defs, "x", pts, frame)
    assert ev.rotation_error_deg(x.vector, np.cross([0, 0, 1], want)) < 1e-3
    with pytest.raises(GroundingError, match="needs keypoint 'tip'"):
        ground_def(defs, "t", pts, frame)


# --------------------------------------------------------------------------- the run


def test_run_eval_resumes_and_is_deterministic(tiny, tmp_path, fake_backbones, monkeypatch):
    out = tmp_path / "out"
    r1 = ev.run_eval(tiny, out, backbones=["color-test"], progress=False, log=lambda s: None)
    n_pairs = 2 * (2 * 2)
    assert r1.pairs == n_pairs and r1.resumed == 0
    assert len(r1.rows) == 4 * len(ev.controllers_for("screw")) + 4 * len(ev.controllers_for("bowl"))
    first = (out / "results.json").read_bytes()

    calls = []
    real = ev.evaluate_pair
    monkeypatch.setattr(ev.run, "evaluate_pair", lambda *a, **k: calls.append(1) or real(*a, **k))
    r2 = ev.run_eval(tiny, out, backbones=["color-test"], progress=False, log=lambda s: None)
    assert calls == [] and r2.resumed == n_pairs
    assert (out / "results.json").read_bytes() == first

    # An interrupted run: drop half the finished pairs from the state; only those are redone.
    state = out / ".eval_state" / "partial.json"
    doc = json.loads(state.read_text())
    keys = sorted(doc["pairs"])
    for k in keys[: n_pairs // 2]:
        del doc["pairs"][k]
    state.write_text(json.dumps(doc))
    r3 = ev.run_eval(tiny, out, backbones=["color-test"], progress=False, log=lambda s: None)
    assert len(calls) == n_pairs // 2 and r3.resumed == n_pairs // 2
    assert (out / "results.json").read_bytes() == first  # deterministic

    # Another estimator is another configuration: nothing is reused.
    r4 = ev.run_eval(
        tiny, out, backbones=["color-test"], config=ev.EvalConfig(estimator="argmax"), progress=False, log=print
    )
    assert r4.resumed == 0


def test_features_are_extracted_once_per_frame(tiny, tmp_path, fake_backbones, monkeypatch):
    seen: list[str] = []
    orig = ColorBackbone.extract
    monkeypatch.setattr(ColorBackbone, "extract", lambda self, f: seen.append(str(f.path)) or orig(self, f))
    ev.run_eval(tiny, tmp_path / "o", backbones=["color-test"], progress=False, log=lambda s: None)
    assert len(seen) == 8 and len(set(seen)) == 8  # 2 classes x (2 targets + 2 references), each once
    seen.clear()
    ev.run_eval(tiny, tmp_path / "o", backbones=["color-test"], progress=False, log=lambda s: None, fresh=True)
    assert seen == []  # cached on disk


def test_gta_eval_end_to_end(tiny, tmp_path, fake_backbones, capsys):
    from app.cli import main

    out = tmp_path / "res"
    rc = main(
        ["eval", "--data", str(tiny), "--backbones", "color-test,no-weights-test", "--out", str(out), "--no-progress"]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "skipped backbone 'no-weights-test'" in text
    rows = json.loads((out / "results.json").read_text())
    assert len(rows) == 4 * 3 + 4 * 2  # screw: 3 controllers, bowl: 2, 4 pairs each
    for r in rows:
        for k in ("class", "reference", "reference_has_depth", "target", "backbone", "controller", "score"):
            assert k in r
        key = "position_error_cm" if r["controller_type"] == "position" else "rotation_error_deg"
        assert r[key] is not None and math.isfinite(r[key])
        assert r["backbone"] == "color-test"
    # The colour blobs are found: the tiny dataset is easy.
    pos = [r["position_error_cm"] for r in rows if r["controller_type"] == "position"]
    assert np.median(pos) < 1.0
    summary = (out / "eval_summary.md").read_text()
    assert "## Backbone `color-test`" in summary and "| screw |" in summary and "RGB-only references" in summary
    assert "no-weights-test" in summary
    assert (out / "eval.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_gta_eval_user_errors(tmp_path, capsys):
    from app.cli import main

    assert main(["eval", "--data", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "index.json" in capsys.readouterr().err
    make_tiny_dataset(tmp_path / "d", classes=("bowl",), n_targets=1, n_refs=2)
    assert main(["eval", "--data", str(tmp_path / "d"), "--backbones", "nope", "--out", str(tmp_path / "o")]) == 2
    assert "unknown backbone" in capsys.readouterr().err


def test_summary_tables_and_goals():
    rows = []
    for i, e in enumerate([0.5, 0.7, 0.9, 1.5]):
        rows.append(
            {
                "experiment": "main",
                "class": "bowl",
                "reference": f"r{i}",
                "reference_has_depth": i < 2,
                "target": "t",
                "backbone": "geometry",
                "controller": "PosAlign(center)",
                "controller_type": "position",
                "position_error_cm": e,
            }
        )
        rows.append(
            {
                "experiment": "main",
                "class": "bowl",
                "reference": f"r{i}",
                "reference_has_depth": i < 2,
                "target": "t",
                "backbone": "geometry",
                "controller": "AxisAlign(up)",
                "controller_type": "rotation",
                "rotation_error_deg": None if i == 3 else 2.0 + i,
                "failure": "degenerate" if i == 3 else None,
            }
        )
    s = ev.stat(_sel(rows, controller_type="position"))
    assert s.median == pytest.approx(0.8) and s.q25 == pytest.approx(0.65) and s.q75 == pytest.approx(1.05)
    r = ev.stat(_sel(rows, controller_type="rotation"))
    # The failed row is an infinite error: it moves the median (3.0 without it) and makes the 75th percentile inf.
    assert r.median == pytest.approx(3.5) and r.q75 == math.inf and r.n == 3 and r.failed == 1
    goals = ev.class_goals(rows, "geometry")
    assert goals["bowl"][2] is False
    # Pairs r0-r2 are within 2 cm and 10 deg; r3 failed its rotation.
    assert ev.success_rate(rows) == (3, 4)
    md = ev.summary_markdown(rows)
    assert "0.80 [0.65, 1.05]" in md and "3.50 [2.75, inf] (1 failed)" in md and "met for 0 of 1 classes" in md
    assert "| bowl | 4 |" in md and "75.0%" in md
    assert "| geometry | main | bowl | r3 | t | AxisAlign(up) | degenerate |" in md


def test_percentiles_count_failures_as_infinite():
    assert ev.percentile_with_failures([1.0, 2.0, 3.0], 50) == 2.0
    assert ev.percentile_with_failures([1.0, 2.0, math.inf], 50) == 2.0
    assert ev.percentile_with_failures([1.0, 2.0, math.inf, math.inf], 50) == math.inf
    assert ev.percentile_with_failures([1.0, 3.0], 50) == pytest.approx(np.percentile([1.0, 3.0], 50))


def test_click_noise_is_seeded_per_reference_and_keypoint():
    kps = {"tip": np.array([100.0, 50.0]), "neck": np.array([200.0, 80.0])}
    a = ev.noisy_clicks(kps, "spatula/reference_0", 2.0)
    assert ev.noisy_clicks(kps, "spatula/reference_0", 2.0)["tip"].tolist() == a["tip"].tolist()
    assert ev.noisy_clicks(kps, "spatula/reference_1", 2.0)["tip"].tolist() != a["tip"].tolist()
    assert ev.noisy_clicks(kps, "spatula/reference_0", 0.0)["tip"].tolist() == [100.0, 50.0]
    offsets = np.concatenate([ev.noisy_clicks(kps, f"r{i}", 2.0)["tip"] - kps["tip"] for i in range(400)])
    assert abs(offsets.mean()) < 0.3 and 1.8 < offsets.std() < 2.2


class FlakyBackbone(ColorBackbone):
    """Fails on one frame, like a backbone that cannot describe an odd view."""

    name = "flaky-test"

    def extract(self, frame: Frame) -> FeatureMap:
        if str(frame.path).endswith("bowl/target_v1_c0"):
            from gta_core.errors import BackboneError

            raise BackboneError(f"{frame.name}: descriptor contains NaN")
        return super().extract(frame)


def test_a_failing_pair_becomes_failed_rows(tiny, tmp_path, monkeypatch):
    from gta_core.features import registry

    monkeypatch.setitem(registry.BACKBONES, "flaky-test", f"{__name__}:FlakyBackbone")
    res = ev.run_eval(tiny, tmp_path / "o", backbones=["flaky-test"], progress=False, log=lambda s: None)
    assert res.backbones_run == ["flaky-test"]
    bad = [r for r in res.rows if r["target"] == "bowl/target_v1_c0"]
    assert len(bad) == 2 * 2 and all(
        r.get("failure") and r.get("position_error_cm", r.get("rotation_error_deg")) is None for r in bad
    )
    good = [r for r in res.rows if r["target"] != "bowl/target_v1_c0"]
    assert good and not any(r.get("failure") for r in good)
    assert "Failed groundings" in (tmp_path / "o" / "eval_summary.md").read_text()


def test_recipe_floor_grounds_each_recipe_on_the_true_keypoints(tiny, tmp_path, fake_backbones):
    idx = ev.load_index(tiny)
    floor = ev.recipe_floor(tiny, idx)
    assert len(floor) == 2 * 1 + 2 * 1  # 2 screw targets (screw_axis), 2 bowl targets (up)
    for r in floor:
        assert r["rotation_error_deg"] is not None and r["rotation_error_deg"] < 1.0, r
    assert {r["recipe"] for r in floor} == {
        "principal(mid(head,tip), r=3 cm, z>3 mm), head->tip",
        "support(center, r=15 cm)",
    }
    res = ev.run_eval(tiny, tmp_path / "o", backbones=["color-test"], progress=False, log=lambda s: None)
    assert res.floor == floor
    text = (tmp_path / "o" / "eval_summary.md").read_text()
    assert "## Axis recipes on the targets' true keypoints" in text and "`support(center, r=15 cm)`" in text
    assert json.loads((tmp_path / "o" / "recipe_floor.json").read_text()) == floor


def test_gta_eval_with_a_users_skill_folder(tiny, tmp_path, fake_backbones, capsys):
    from app.cli import main

    skills = tmp_path / "skills"
    skills.mkdir()
    (skills / "bowl.yaml").write_text(
        "skill: bowl\nroles: [part]\naxes:\n  part.up: {normal_at: center, radius: 0.02}\nsteps:\n  - name: reach\n"
        "    controllers:\n      - AxisAlign: {a1: gripper.z, a2: part.up}\n"
    )
    out = tmp_path / "res"
    base = ["eval", "--data", str(tiny), "--backbones", "color-test", "--out", str(out), "--no-progress"]
    assert main([*base, "--skills", str(skills)]) == 2  # no screw.yaml in the folder
    assert "no skill definition for class 'screw'" in capsys.readouterr().err
    assert main([*base, "--skills", str(skills), "--classes", "bowl"]) == 0
    rows = json.loads((out / "results.json").read_text())
    assert {r["controller"] for r in rows} == {"AxisAlign(up)"} and len(rows) == 4
    summary = (out / "eval_summary.md").read_text()
    assert f"skill definitions: `{skills.resolve()}`" in summary and "`normal(center, r=2 cm)`" in summary
    assert main([*base, "--skills", str(tmp_path / "nope")]) == 2
    assert "is not a folder" in capsys.readouterr().err


def test_pair_features_get_the_clicks_where_the_backbone_uses_them(tmp_path: Path) -> None:
    """A photo's object is segmented under its clicks in `gta ground`; the evaluation hands them over too."""
    from gta_core.evaluation.run import FeatureStore

    seen: list[object] = []

    class Clicks(BaseBackbone):
        name = "clicks"

        def extract(self, frame: Frame) -> FeatureMap:  # pragma: no cover - pairs only here
            raise AssertionError

        def extract_pair(self, reference: Frame, target: Frame, keypoints=None):  # noqa: ANN001, ANN201
            seen.append(keypoints)
            return None, None

        extract_pair.accepts_keypoints = True  # type: ignore[attr-defined]

    class NoClicks(Clicks):
        def extract_pair(self, reference: Frame, target: Frame):  # noqa: ANN201
            seen.append("none")
            return None, None

    frame = Frame(np.zeros((4, 4, 3), np.uint8), Camera.nominal(4, 4), None, name="f")
    kps = {"tip": np.array([1.0, 2.0])}
    FeatureStore(Clicks(), tmp_path).get_pair(frame, frame, kps)
    FeatureStore(NoClicks(), tmp_path).get_pair(frame, frame, kps)
    assert seen[0] is kps and seen[1] == "none"


def test_the_object_step_of_gta_ground_can_be_scored(tiny, tmp_path, fake_backbones, monkeypatch, capsys):
    """`--objects`: each pair goes through gta ground's object step; the screw's target is matched on its parsed
    shank (the flat bowl has no object above the table: the whole frame); the setting is its own configuration."""
    from app.cli import main
    from gta_core.correspondence import keypoint_transfer as kt

    out = tmp_path / "out"
    ev.run_eval(tiny, out, backbones=["color-test"], progress=False, log=lambda s: None)
    steps, focus = [], {}
    real_step, real_eval = kt.focus_objects, ev.evaluate_pair
    monkeypatch.setattr(kt, "focus_objects", lambda *a, **k: steps.append(1) or real_step(*a, **k))

    matched: dict[str, set[int]] = {}

    def spy(p, ref_fm, kps, t_fm, tgt, *a, **k):  # noqa: ANN001, ANN202
        focus[(p.cls, p.reference.path, p.target.path)] = tgt.focus
        matched.setdefault(p.target.path, set()).add(id(tgt))
        return real_eval(p, ref_fm, kps, t_fm, tgt, *a, **k)

    monkeypatch.setattr(ev.run, "evaluate_pair", spy)
    res = ev.run_eval(
        tiny, out, backbones=["color-test"], config=ev.EvalConfig(objects=True), progress=False, log=lambda s: None
    )
    assert res.resumed == 0 and len(steps) == res.pairs == 8
    screw = [f for (c, *_), f in focus.items() if c == "screw"]
    assert len(screw) == 4 and all(f is not None and f[59, 83] and not f[5, 5] and f.mean() < 0.4 for f in screw)
    assert all(f is None for (c, *_), f in focus.items() if c == "bowl")
    # one focused target frame for all its references: the geometry backbone's memo keys on frame identity
    assert all(len(ids) == 1 for t, ids in matched.items() if t.startswith("screw")), matched
    assert "object step" in (out / "eval_summary.md").read_text()
    pos = [r["position_error_cm"] for r in res.rows if r["class"] == "screw" and r["controller_type"] == "position"]
    assert pos and max(pos) < 1.0  # the blobs on the shank's ends are still found
    capsys.readouterr()
    assert main(["eval", "--pairs", str(tmp_path / "p.json"), "--objects"]) == 2
    assert "--objects applies to --data" in capsys.readouterr().err
    assert main(["eval", "--publish", "--objects"]) == 2
    assert "drop --objects" in capsys.readouterr().err


def test_a_backbone_whose_settings_changed_is_scored_again(tiny, tmp_path, fake_backbones, monkeypatch):
    """Finished pairs resume only under the backbone's own settings, defaults included: a rerun into the same
    folder after the backbone's defaults changed scores every pair again instead of reporting the old rows."""
    out = tmp_path / "out"
    r1 = ev.run_eval(tiny, out, backbones=["color-test"], progress=False, log=lambda s: None)
    notes: list[str] = []
    monkeypatch.setattr(ColorBackbone, "__init__", lambda self, **kw: BaseBackbone.__init__(self, level=0.3, **kw))
    r2 = ev.run_eval(tiny, out, backbones=["color-test"], progress=False, log=notes.append)
    assert r2.resumed == 0 and len(r2.rows) == len(r1.rows)
    assert any("color-test: its settings are not those of the earlier run" in n for n in notes)
    r3 = ev.run_eval(tiny, out, backbones=["color-test"], progress=False, log=notes.append)
    assert r3.resumed == r3.pairs  # the same settings again: everything resumes
