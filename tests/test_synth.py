"""Synthetic scenes: objects, renderer, dataset writer and `gta synth`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.cli import main
from gta_core.errors import SynthError
from gta_core.scene import load_frame, load_keypoints
from gta_core.synth import (
    AXIS_NAMES,
    CLASSES,
    KEYPOINT_NAMES,
    SceneObject,
    generate_dataset,
    make_object,
    orbit_camera,
    place_object,
    render,
)
from gta_core.synth.dataset import REACH, SHOULDER, SPLIT_Y, TARGET_Y, TOOL_Y
from gta_core.synth.objects import TOOL_CLASSES
from tests.conftest import SAMPLE_DATA

EXPECTED_KEYPOINTS = {
    "spatula": {"handle", "neck", "tip"},
    "whisk": {"handle", "neck", "tip"},
    "pan": {"center", "handle", "rim"},
    "mug": {"handle", "rim", "center", "bottom"},
    "bowl": {"center", "rim"},
    "screw": {"head", "tip"},
    "screwdriver": {"handle", "tip"},
    "plate_hole": {"hole", "corner"},
}
EXPECTED_AXES = {
    "spatula": {"tip_dir", "handle_dir"},
    "whisk": {"tip_dir", "handle_dir"},
    "pan": {"surface_normal", "scrape_dir"},
    "mug": {"up", "pour_axis"},
    "bowl": {"up"},
    "screw": {"screw_axis"},
    "screwdriver": {"shaft_dir"},
    "plate_hole": {"hole_axis"},
}
DONE_ARGS = ["--classes", "mug,spatula", "--variants", "1", "--configs", "2", "--references", "2"]


def backprojection_errors(root: Path) -> np.ndarray:
    """Distance (m) between each visible surface keypoint's world point and its pixel lifted with the noisy depth."""
    index = json.loads((root / "index.json").read_text())
    errs = []
    for f in index["frames"]:
        if not f["has_depth"]:
            continue
        frame = load_frame(root / f["path"])
        gt = json.loads((root / f["path"] / "gt.json").read_text())
        for k in gt["keypoints"].values():
            if not (k["visible"] and k["on_surface"]):
                continue
            uv = np.asarray(k["pixel"])[None]
            p = frame.camera.pixel_to_world(uv, frame.depth_at(uv))[0]
            errs.append(np.linalg.norm(p - np.asarray(k["point"])))
    return np.asarray(errs)


@pytest.fixture(scope="module")
def done_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "D"
    assert main(["synth", "--out", str(out), *DONE_ARGS, "--quiet"]) == 0
    return out


def test_keypoint_and_axis_names_per_class() -> None:
    assert set(CLASSES) == set(EXPECTED_KEYPOINTS)
    for cls in CLASSES:
        obj = make_object(cls, 3)
        assert set(obj.keypoints) == EXPECTED_KEYPOINTS[cls] == set(KEYPOINT_NAMES[cls])
        axes = obj.axes()
        assert set(axes) == EXPECTED_AXES[cls] == set(AXIS_NAMES[cls])
        for a in axes.values():
            assert np.isclose(np.linalg.norm(a), 1.0)
        assert obj.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-9), f"{cls} must rest on the table"


@pytest.mark.parametrize("cls", CLASSES)
def test_surface_keypoints_lie_on_the_mesh(cls: str) -> None:
    for seed in (0, 1):
        obj = make_object(cls, seed)
        v, f, _ = obj.mesh()
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32)))
        for name, p in obj.keypoints.items():
            q = o3d.core.Tensor(p[None].astype(np.float32))
            d = float(scene.compute_distance(q).numpy()[0])
            if obj.on_surface[name]:
                assert d < 2e-4, f"{cls}.{name} is {d * 1000:.2f} mm off the surface"
            else:
                assert (cls, name) in {("mug", "center"), ("plate_hole", "hole")}
                assert d > 2e-3  # the centre of an opening


def test_the_mug_handle_keypoint_is_on_the_handle() -> None:
    """On every mug the 'handle' keypoint lies on the handle, never on the body beside its upper attachment
    (the closest point of the whole mesh to the handle's anchor was the rim on about half the mugs)."""
    for seed in range(12):
        obj = make_object("mug", seed)
        dist = {}
        for part in ("handle", "body"):
            scene = o3d.t.geometry.RaycastingScene()
            for p in obj.parts:
                if p.name == part:
                    scene.add_triangles(
                        o3d.core.Tensor(p.vertices.astype(np.float32)), o3d.core.Tensor(p.triangles.astype(np.uint32))
                    )
            q = o3d.core.Tensor(obj.keypoints["handle"][None].astype(np.float32))
            dist[part] = float(scene.compute_distance(q).numpy()[0])
        assert dist["handle"] < 2e-4 and dist["body"] > 1e-3, (seed, dist)


def test_realistic_sizes() -> None:
    expect = {  # class: (longest extent range in metres)
        "spatula": (0.25, 0.32),
        "whisk": (0.24, 0.32),
        "screwdriver": (0.17, 0.24),
        "screw": (0.055, 0.085),
        "bowl": (0.13, 0.19),
        "plate_hole": (0.12, 0.19),
    }
    for cls, (lo, hi) in expect.items():
        for seed in range(3):
            mn, mx = make_object(cls, seed).extent()
            assert lo <= (mx - mn)[:2].max() <= hi, cls
    mn, mx = make_object("mug", 0).extent()
    assert 0.08 <= mx[2] - mn[2] <= 0.11
    pan = make_object("pan", 0)
    assert 0.19 <= pan.params["diameter"] <= 0.29


def test_objects_are_deterministic_and_vary() -> None:
    for cls in CLASSES:
        a, b, c = make_object(cls, 7), make_object(cls, 7), make_object(cls, 8)
        assert np.array_equal(a.vertices, b.vertices)
        assert a.params == b.params
        assert a.vertices.shape != c.vertices.shape or not np.allclose(a.vertices, c.vertices)


@settings(max_examples=25, deadline=None)
@given(cls=st.sampled_from(CLASSES), seed=st.integers(0, 2**31 - 1))
def test_placement_respects_bands_and_reach(cls: str, seed: int) -> None:
    obj = make_object(cls, seed % 50)
    T = place_object(obj, np.random.default_rng(seed))
    band = TOOL_Y if cls in TOOL_CLASSES else TARGET_Y
    assert 0.30 <= T[0, 3] <= 0.50 and band[0] <= T[1, 3] <= band[1]
    v = obj.vertices @ T[:3, :3].T + T[:3, 3]
    if cls in TOOL_CLASSES:
        assert v[:, 1].min() > SPLIT_Y
    else:
        assert v[:, 1].max() < SPLIT_Y
    kp = np.stack(list(obj.keypoints_world(T).values()))
    assert np.linalg.norm(kp - SHOULDER, axis=1).max() <= REACH
    assert abs(v[:, 2].min()) < 1e-9  # resting on the table


def test_render_mask_depth_and_keypoints() -> None:
    obj = make_object("pan", 2)
    T = place_object(obj, np.random.default_rng(0))
    cam = orbit_camera(T[:3, 3], 0.5, np.radians(55), 0.2)
    r = render([SceneObject(obj, T)], cam, seed=1)
    assert r.frame.color.shape == (480, 640, 3) and r.frame.depth is not None
    assert r.instance.shape == (480, 640) and (r.instance == 1).mean() > 0.02
    valid = r.frame.depth > 0
    assert 0.85 < valid.mean() < 0.995  # holes exist, but not many
    # noise grows with range and stays small: D405-like
    dz = (r.frame.depth - r.depth_true)[valid]
    assert 0.0002 < np.std(dz) < 0.002
    for g in r.keypoints[0].values():
        if g.visible:
            u, v = np.round(g.pixel).astype(int)
            assert r.instance[v, u] == 1
    # determinism of the renderer itself
    r2 = render([SceneObject(obj, T)], cam, seed=1)
    assert np.array_equal(r.frame.color, r2.frame.color) and np.array_equal(r.frame.depth, r2.frame.depth)


def test_done_when_backprojection_within_5mm(done_dataset: Path) -> None:
    errs = backprojection_errors(done_dataset)
    assert len(errs) >= 10
    assert (errs < 0.005).mean() >= 0.9, f"only {(errs < 0.005).mean():.0%} within 5 mm; errors mm: {errs * 1000}"


def test_index_and_frame_layout(done_dataset: Path) -> None:
    index = json.loads((done_dataset / "index.json").read_text())
    photos = [f for f in index["frames"] if f.get("photo")]
    frames = [f for f in index["frames"] if not f.get("photo")]
    assert len(frames) == 2 * (1 * 2 + 2)
    # each RGB-only reference is also a pose-free photo: a cropped JPEG and its keypoints, nothing else
    assert sorted(f["path"] for f in photos) == ["mug/photo_1", "spatula/photo_1"]
    for f in photos:
        d = done_dataset / f["path"]
        assert f["role"] == "reference" and not f["has_depth"]
        assert sorted(x.name for x in d.iterdir()) == ["color.jpg", "keypoints.json"]
        photo = load_frame(d)
        assert not photo.has_depth and not photo.camera.posed and max(photo.width, photo.height) == 512
        kp = load_keypoints(d / "keypoints.json")
        src = json.loads((done_dataset / f["path"].replace("photo_", "reference_") / "gt.json").read_text())
        assert set(kp) == {n for n, k in src["keypoints"].items() if k["visible"]}
        for u, v in kp.values():
            assert 0 <= u < photo.width and 0 <= v < photo.height
    paths = {f["path"] for f in frames}
    assert {"mug/target_v0_c0", "mug/target_v0_c1", "mug/reference_0", "mug/reference_1"} <= paths
    for f in frames:
        assert set(f) >= {"path", "class", "role", "has_depth", "variant", "config"}
        d = done_dataset / f["path"]
        assert f["role"] in ("target", "reference")
        assert (d / "depth.png").is_file() == f["has_depth"]
        assert (d / "color.png").is_file() and (d / "camera.json").is_file() and (d / "mask.png").is_file()
        frame = load_frame(d)
        assert frame.has_depth == f["has_depth"]
        gt = json.loads((d / "gt.json").read_text())
        assert gt["class"] == f["class"] and gt["role"] == f["role"] and gt["variant"] == f["variant"]
        assert set(gt["keypoints"]) == EXPECTED_KEYPOINTS[f["class"]]
        assert set(gt["axes"]) == EXPECTED_AXES[f["class"]]
        assert np.asarray(gt["object_pose"]).shape == (4, 4)
        load_keypoints(d / "gt.json")  # a gt.json is a keypoints file as it is
        if f["role"] == "reference":
            kp = load_keypoints(d / "keypoints.json", camera=frame.camera)
            assert set(kp) == {n for n, k in gt["keypoints"].items() if k["visible"]}
    # RGB-only references: the second half
    assert [f["has_depth"] for f in frames if f["role"] == "reference" and f["class"] == "mug"] == [True, False]
    # references are other instances than the targets
    seeds = {
        (f["class"], f["role"]): json.loads((done_dataset / f["path"] / "gt.json").read_text())["object_seed"]
        for f in frames
    }
    assert seeds[("mug", "target")] != seeds[("mug", "reference")]


def test_same_seed_same_bytes_and_class_independence(done_dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "again"
    generate_dataset(out, "mug", variants=1, configs=2, references=2, seed=0, progress=False)
    files = sorted(p.relative_to(out / "mug") for p in (out / "mug").rglob("*") if p.is_file())
    assert len(files) >= 18
    for rel in files:
        assert (out / "mug" / rel).read_bytes() == (done_dataset / "mug" / rel).read_bytes(), rel


def test_other_seed_other_frames(tmp_path: Path) -> None:
    a = generate_dataset(tmp_path / "a", "screw", 1, 1, 0, seed=1, width=160, height=120, progress=False)
    b = generate_dataset(tmp_path / "b", "screw", 1, 1, 0, seed=2, width=160, height=120, progress=False)
    assert a["frames"] == b["frames"]
    p = "screw/target_v0_c0/color.png"
    assert (tmp_path / "a" / p).read_bytes() != (tmp_path / "b" / p).read_bytes()
    assert load_frame(tmp_path / "a" / "screw" / "target_v0_c0").camera.width == 160


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--classes", "mug,teapot"], "unknown class 'teapot'"),
        (["--classes", ","], "--classes is empty"),
        (["--variants", "0"], "--variants"),
        (["--references", "-1"], "--references"),
        (["--width", "10"], "--width"),
    ],
)
def test_cli_errors(args: list[str], needle: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["synth", "--out", str(tmp_path / "x"), *args, "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert err.startswith("error: ") and needle in err and "\n" not in err


def test_unknown_class_api() -> None:
    with pytest.raises(SynthError, match="expected one of"):
        make_object("teapot", 0)


@pytest.mark.skipif(not (SAMPLE_DATA / "index.json").is_file(), reason="sample_data not generated yet")
def test_committed_sample_data() -> None:
    index = json.loads((SAMPLE_DATA / "index.json").read_text())
    assert set(index["classes"]) == set(CLASSES)
    by_class: dict[str, list[dict]] = {}
    for f in index["frames"]:
        by_class.setdefault(f["class"], []).append(f)
        d = SAMPLE_DATA / f["path"]
        assert (d / "depth.png").is_file() == f["has_depth"]
        if f["role"] == "reference":
            assert load_keypoints(d / "keypoints.json")
    for cls, fs in by_class.items():
        roles = [(f["role"], f["has_depth"]) for f in fs]
        assert ("reference", False) in roles and ("reference", True) in roles and ("target", True) in roles, cls
    errs = backprojection_errors(SAMPLE_DATA)
    assert (errs < 0.005).mean() >= 0.9
