"""`gta ground` through main(): the output contract and bad inputs (one error line, exit 2)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import gta_core.features.registry as registry
from app.cli import main
from gta_core.features.base import BaseBackbone, FeatureMap
from gta_core.scene import Camera, Frame, save_frame, save_keypoints

H, W = 48, 64


class ColourBackbone(BaseBackbone):
    """A fake backbone: features are the chroma of the image on a 1/4-resolution grid."""

    name = "fake"

    def extract(self, frame: Frame) -> FeatureMap:
        c = frame.color.astype(np.float32) / 255.0
        g = c.reshape(H // 4, 4, W // 4, 4, 3).mean(axis=(1, 3)).transpose(2, 0, 1)
        g = g - g.mean(axis=0, keepdims=True) + 1e-3
        return FeatureMap.covering(g, (H, W), self.name)


def _scene(tmp: Path, name: str, blobs: dict[tuple[int, int, int], tuple[int, int]], depth: bool = True) -> Path:
    img = np.full((H, W, 3), 128, np.uint8)
    for colour, (u, v) in blobs.items():
        img[v - 4 : v + 4, u - 4 : u + 4] = colour
    K = np.array([[60.0, 0, (W - 1) / 2], [0, 60.0, (H - 1) / 2], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking down at the table from 0.5 m
    T[:3, 3] = [0.4, 0.0, 0.5]
    d = None
    if depth:
        d = np.full((H, W), 0.5, np.float32)
        d[0:3, 0:3] = 0  # a hole
    return save_frame(Frame(img, Camera(W, H, K, 0.001, T), d, name=name), tmp / name)


RED, BLUE = (255, 0, 0), (0, 0, 255)


@pytest.fixture
def pair(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> dict[str, Path]:
    # Through the registry itself, so every way of building a backbone gets the replacement.
    monkeypatch.setitem(registry.BACKBONES, "geometry", f"{__name__}:ColourBackbone")
    ref = _scene(tmp_path, "ref", {RED: (12, 12), BLUE: (40, 30)}, depth=False)
    tgt = _scene(tmp_path, "tgt", {RED: (48, 36), BLUE: (20, 16)})
    kp = save_keypoints(tmp_path / "kp.json", {"tip": [12.0, 12.0], "handle": [40.0, 30.0]})
    return {"ref": ref, "tgt": tgt, "kp": kp, "tmp": tmp_path}


def test_ground_writes_the_contract(pair, capsys):
    out = pair["tmp"] / "g.json"
    argv = ["ground", "--reference", str(pair["ref"]), "--keypoints", str(pair["kp"]), "--target", str(pair["tgt"])]
    rc = main([*argv, "--backbone", "geometry", "--estimator", "argmax", "--out", str(out)])
    assert rc == 0
    doc = json.loads(out.read_text())
    assert set(doc) >= {"keypoints", "backbone", "backbone_reason", "estimator", "reference", "target"}
    assert doc["estimator"] == "argmax" and doc["target"] == str(pair["tgt"])
    kps = doc["keypoints"]
    assert set(kps) == {"tip", "handle"}
    # The red blob moved to (48, 36), the blue one to (20, 16): argmax lands inside each blob.
    assert abs(kps["tip"]["pixel"][0] - 48) <= 4 and abs(kps["tip"]["pixel"][1] - 36) <= 4
    assert abs(kps["handle"]["pixel"][0] - 20) <= 4 and abs(kps["handle"]["pixel"][1] - 16) <= 4
    for k in kps.values():
        assert len(k["point"]) == 3 and k["point"][2] == pytest.approx(0.0, abs=1e-6)  # on the table
        assert -1 <= k["score"] <= 1 and isinstance(k["low_confidence"], bool)
    table = capsys.readouterr().out
    assert "tip" in table and "handle" in table and "score" in table


def test_ground_soft_argmax_and_auto_warning(pair, capsys, monkeypatch):
    monkeypatch.setattr(registry, "resolve_auto", lambda **_: ("geometry", "no weights found (test)"))
    out = pair["tmp"] / "g.json"
    rc = main(
        ["ground", "--reference", str(pair["ref"]), "--keypoints", str(pair["kp"]), "--target", str(pair["tgt"])]
        + ["--out", str(out)]
    )
    assert rc == 0
    err = capsys.readouterr().err
    assert "fell back to the weights-free 'geometry' backbone" in err
    doc = json.loads(out.read_text())
    assert doc["backbone"] == "geometry" and doc["backbone_reason"] == "no weights found (test)"
    assert doc["estimator"] == "soft-argmax"
    tip = doc["keypoints"]["tip"]
    assert abs(tip["pixel"][0] - 48) < 3 and abs(tip["pixel"][1] - 36) < 3


def _err(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


def test_ground_bad_inputs(pair, capsys, tmp_path):
    ref, tgt, kp = str(pair["ref"]), str(pair["tgt"]), str(pair["kp"])
    base = ["ground", "--backbone", "geometry"]
    assert main([*base, "--keypoints", kp, "--target", tgt]) == 2
    assert "--reference" in _err(capsys)
    assert main([*base, "--reference", ref, "--target", tgt]) == 2
    assert "--keypoints" in _err(capsys)
    assert main([*base, "--reference", ref, "--keypoints", kp]) == 2
    assert "--target" in _err(capsys)
    # A keypoint outside the reference image.
    bad = save_keypoints(tmp_path / "bad.json", {"tip": [500.0, 12.0]})
    assert main([*base, "--reference", ref, "--keypoints", str(bad), "--target", tgt]) == 2
    msg = _err(capsys)
    assert "outside" in msg and "bad.json" in msg
    # Malformed keypoints file.
    junk = tmp_path / "junk.json"
    junk.write_text("{not json")
    assert main([*base, "--reference", ref, "--keypoints", str(junk), "--target", tgt]) == 2
    assert "junk.json" in _err(capsys)
    # Missing target directory.
    assert main([*base, "--reference", ref, "--keypoints", kp, "--target", str(tmp_path / "nope")]) == 2
    assert "nope" in _err(capsys)
    # An RGB-only target cannot be grounded in 3D.
    assert main([*base, "--reference", ref, "--keypoints", kp, "--target", ref]) == 2
    assert "no depth" in _err(capsys)
    # Mismatched repeats.
    assert main([*base, "--reference", ref, "--reference", ref, "--keypoints", kp, "--target", tgt]) == 2
    assert "one --keypoints per --reference" in _err(capsys)
    # Bad numbers.
    assert main([*base, "--reference", ref, "--keypoints", kp, "--target", tgt, "--temperature", "0"]) == 2
    assert "temperature" in _err(capsys)
    # Unknown backbone / estimator: argparse's one-line usage error.
    with pytest.raises(SystemExit) as e:
        main(["ground", "--reference", ref, "--keypoints", kp, "--target", tgt, "--estimator", "magic"])
    assert e.value.code == 2
    assert "magic" in _err(capsys)


def test_ground_two_references(pair, capsys):
    out = pair["tmp"] / "g2.json"
    ref2 = _scene(pair["tmp"], "ref2", {RED: (30, 20), BLUE: (10, 40)})
    kp2 = save_keypoints(pair["tmp"] / "kp2.json", {"tip": [30.0, 20.0]})
    argv = [
        "ground",
        "--backbone",
        "geometry",
        "--estimator",
        "argmax",
        "--out",
        str(out),
        "--target",
        str(pair["tgt"]),
    ]
    argv += ["--reference", str(pair["ref"]), "--keypoints", str(pair["kp"])]
    argv += ["--reference", str(ref2), "--keypoints", str(kp2), "--combine", "max"]
    assert main(argv) == 0
    doc = json.loads(out.read_text())
    assert isinstance(doc["reference"], list) and len(doc["reference"]) == 2
    tip = doc["keypoints"]["tip"]
    assert abs(tip["pixel"][0] - 48) <= 4 and abs(tip["pixel"][1] - 36) <= 4


TASK = """
name: mini
objects:
  spatula:
    class: spatula
    role: tool
    reference: {frame: spat_ref, keypoints: spat_kp.json}
    target: spat_tgt
  pan:
    class: pan
    role: target
    reference: {frame: pan_ref, keypoints: pan_kp.json}
    target: pan_tgt
axes:
  spatula.tip_dir: {from_keypoints: [neck, tip]}
  pan.surface_normal: {normal_at: center, radius: 0.03}
steps:
  - name: grasp
    controllers:
      - AxisAlign: {a1: gripper.z, a2: world.down}
      - PosAlign: {g1: gripper.tcp, g2: spatula.handle}
    grasp: {object: spatula, at: handle}
"""

GREEN = (0, 255, 0)


def test_ground_task_writes_axes_and_controllers(pair, capsys):
    tmp = pair["tmp"]
    _scene(tmp, "spat_ref", {RED: (12, 12), BLUE: (30, 24), GREEN: (50, 36)})
    _scene(tmp, "spat_tgt", {RED: (52, 10), BLUE: (34, 24), GREEN: (12, 38)})
    save_keypoints(tmp / "spat_kp.json", {"handle": [12.0, 12.0], "neck": [30.0, 24.0], "tip": [50.0, 36.0]})
    _scene(tmp, "pan_ref", {RED: (20, 20), BLUE: (44, 30)})
    _scene(tmp, "pan_tgt", {RED: (40, 28), BLUE: (16, 12)})
    save_keypoints(tmp / "pan_kp.json", {"center": [20.0, 20.0], "handle": [44.0, 30.0]})
    (tmp / "task.yaml").write_text(TASK)
    out = tmp / "task_g.json"
    argv = ["ground", "--task", str(tmp / "task.yaml"), "--backbone", "geometry", "--estimator", "argmax"]
    assert main([*argv, "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert set(doc["keypoints"]) == {"spatula.handle", "spatula.neck", "spatula.tip", "pan.center", "pan.handle"}
    assert abs(doc["keypoints"]["pan.center"]["pixel"][0] - 40) <= 4
    tip_dir = np.array(doc["axes"]["spatula.tip_dir"]["vector"])
    # neck (34, 24) -> tip (12, 38) in the image; the camera looks down with x right, y flipped: world -x, -y.
    assert tip_dir[0] < -0.5 and tip_dir[1] < 0 and abs(tip_dir[2]) < 1e-6
    normal = doc["axes"]["pan.surface_normal"]
    np.testing.assert_allclose(normal["vector"], [0, 0, 1], atol=1e-6)
    assert normal["provenance"].startswith("normal@pan.center (PCA, r=0.03 m")
    assert doc["steps"][0]["name"] == "grasp" and len(doc["steps"][0]["controllers"]) == 2
    assert doc["backbone"] == "geometry" and doc["task"] == str(tmp / "task.yaml")
    printed = capsys.readouterr().out
    assert "AxisAlign" in printed and "spatula.tip_dir" in printed
    # Targets by object name; an unknown object is one error line.
    assert main([*argv, "--target", f"pan={tmp / 'pan_tgt'}"]) == 0
    capsys.readouterr()
    assert main([*argv, "--target", f"cup={tmp / 'pan_tgt'}"]) == 2
    assert "unknown object 'cup'" in _err(capsys)
    assert main([*argv, "--reference", str(pair["ref"])]) == 2
    assert "brings its own references" in _err(capsys)
