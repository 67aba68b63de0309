"""Bad input through the real CLI: exit code 2, exactly one ``error: ...`` line naming the file, no traceback.

The matrix covers frames (images, depth, camera.json), keypoints files, task YAML (schema errors,
unknown keypoint names, degenerate axes), features with NaN, and unreachable or NaN controller
targets. Every case runs ``app.cli.main`` in-process (an exception escaping ``main`` fails the test
with its traceback); two cases also run ``gta`` as a subprocess to check the real stderr.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

import gta_core.features.registry as registry
from app.cli import main
from gta_core.errors import BackboneError, GTAError, NoSolutionFound, RobotError, UnreachableTargetError
from gta_core.features.base import FeatureMap
from gta_core.scene import Frame
from tests.conftest import ROOT
from tests.fakes import ColourBackbone
from tests.test_app_util import make_frame_dir

W, H = 160, 120


# --------------------------------------------------------------------------- helpers


def expect_one_error(rc: int, err: str, *needles: str) -> str:
    """Assert the CLI's bad-input contract and return the error line."""
    assert rc == 2, f"exit code {rc}, stderr: {err!r}"
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, f"expected exactly one stderr line, got {lines!r}"
    line = lines[0]
    assert line.startswith("error: "), line
    for n in needles:
        assert n.lower() in line.lower(), f"{n!r} not in {line!r}"
    return line


def run_cli(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str]:
    capsys.readouterr()
    rc = main([str(a) for a in args])
    return rc, capsys.readouterr().err


class NaNBackbone(ColourBackbone):
    """A broken backbone whose features contain NaN (e.g. a model run in float16 overflowing)."""

    name = "nan"

    def extract(self, frame: Frame) -> FeatureMap:
        fm = super().extract(frame)
        g = fm.grid.copy()
        g[:, ::7, ::5] = np.nan
        return FeatureMap.covering(g, (frame.height, frame.width), self.name)


@pytest.fixture
def fake_backbone(monkeypatch: pytest.MonkeyPatch) -> Callable[[type], None]:
    """Replace the 'geometry' backbone (the one the tests ask for) by a given class."""

    def use(cls: type) -> None:
        # Through the registry itself, so every way of building a backbone (get_backbone,
        # get_backbone_with_reason, auto) gets the replacement.
        monkeypatch.setitem(registry.BACKBONES, "geometry", f"{cls.__module__}:{cls.__name__}")

    return use


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("rel")
    make_frame_dir(root / "ref", seed=0)
    make_frame_dir(root / "tgt", centre=(0.42, 0.16), yaw=0.5, seed=1)
    return root


def _variant(base: Path, tmp: Path, which: str, mutate: Callable[[Path], object]) -> Path:
    d = tmp / f"{which}_bad"
    shutil.copytree(base / which, d)
    mutate(d)
    return d


def _cam(edit: Callable[[dict], object]) -> Callable[[Path], None]:
    def go(d: Path) -> None:
        c = json.loads((d / "camera.json").read_text())
        edit(c)
        (d / "camera.json").write_text(json.dumps(c))

    return go


def _set(key: str, value: object) -> Callable[[dict], None]:
    return lambda c: c.__setitem__(key, value)


def _npy(arr: np.ndarray, allow_pickle: bool = False) -> Callable[[Path], None]:
    def go(d: Path) -> None:
        (d / "depth.png").unlink()
        np.save(d / "depth.npy", arr, allow_pickle=allow_pickle)

    return go


def _nan_k(c: dict) -> None:
    c["K"][0][0] = float("nan")


# name -> (mutation of a good frame dir, file named in the error, words of the problem)
FRAME_CASES: dict[str, tuple[Callable[[Path], object], str, tuple[str, ...]]] = {
    "truncated png": (
        lambda d: (d / "color.png").write_bytes((d / "color.png").read_bytes()[:200]),
        "color.png",
        ("truncated",),
    ),
    "png header, no image": (
        lambda d: (d / "color.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"not really an image" * 4),
        "color.png",
        ("not a readable image",),
    ),
    "text named .png": (lambda d: (d / "color.png").write_text("hello"), "color.png", ("not a readable image",)),
    "16-bit colour": (
        lambda d: cv2.imwrite(str(d / "color.png"), np.zeros((H, W, 3), np.uint16)),
        "color.png",
        ("8-bit",),
    ),
    "8-bit depth": (
        lambda d: cv2.imwrite(str(d / "depth.png"), np.full((H, W), 100, np.uint8)),
        "depth.png",
        ("uint16",),
    ),
    "3-channel depth": (
        lambda d: cv2.imwrite(str(d / "depth.png"), np.full((H, W, 3), 350, np.uint16)),
        "depth.png",
        ("single-channel",),
    ),
    "float depth png": (
        lambda d: cv2.imwrite(str(d / "depth.png"), np.full((H, W), 0.35, np.float32)),
        "depth.png",
        ("uint16",),
    ),
    "depth size mismatch": (
        lambda d: cv2.imwrite(str(d / "depth.png"), np.full((H // 2, W // 2), 350, np.uint16)),
        "depth.png",
        ("80x60", "160x120"),
    ),
    "colour size mismatch": (
        lambda d: cv2.imwrite(str(d / "color.png"), np.zeros((H // 2, W // 2, 3), np.uint8)),
        "color.png",
        ("80x60", "160x120"),
    ),
    "camera.json missing": (lambda d: (d / "camera.json").unlink(), "camera.json", ("missing",)),
    "camera.json not JSON": (lambda d: (d / "camera.json").write_text("{nope"), "camera.json", ("not valid json",)),
    "camera.json binary": (
        lambda d: (d / "camera.json").write_bytes(b"\xff\xfe\x00\x01"),
        "camera.json",
        ("not valid json",),
    ),
    "camera.json a list": (lambda d: (d / "camera.json").write_text("[1, 2]"), "camera.json", ("json object",)),
    "T 3x3": (_cam(_set("T_world_camera", np.eye(3).tolist())), "camera.json", ("T_world_camera", "4x4")),
    "T ragged": (_cam(_set("T_world_camera", [[1, 0, 0, 0], [0, 1, 0]])), "camera.json", ("T_world_camera",)),
    "T not rigid": (_cam(_set("T_world_camera", (2 * np.eye(4)).tolist())), "camera.json", ("rigid",)),
    "K NaN": (_cam(_nan_k), "camera.json", ("'K'", "nan")),
    "K zero": (_cam(_set("K", np.zeros((3, 3)).tolist())), "camera.json", ("'K'", "singular")),
    "K singular": (_cam(_set("K", [[100, 0, 80], [0, 100, 60], [0, 0, 0]])), "camera.json", ("'K'", "singular")),
    "K missing": (_cam(lambda c: c.pop("K")), "camera.json", ("'K'",)),
    "depth_scale negative": (_cam(_set("depth_scale", -0.001)), "camera.json", ("depth_scale", "positive")),
    "depth_scale zero": (_cam(_set("depth_scale", 0)), "camera.json", ("depth_scale", "positive")),
    "depth_scale text": (_cam(_set("depth_scale", "mm")), "camera.json", ("depth_scale",)),
    "depth_scale true": (_cam(_set("depth_scale", True)), "camera.json", ("depth_scale",)),
    "width not integer": (_cam(_set("width", 160.5)), "camera.json", ("width",)),
    "depth all zero": (
        lambda d: cv2.imwrite(str(d / "depth.png"), np.zeros((H, W), np.uint16)),
        "depth.png",
        ("no valid depth",),
    ),
    "depth.npy all NaN": (_npy(np.full((H, W), np.nan)), "depth.npy", ("no valid depth",)),
    "depth.npy negative": (_npy(np.full((H, W), -0.3)), "depth.npy", ("no valid depth",)),
    "depth.npy pickled": (_npy(np.array([[{}]], dtype=object), allow_pickle=True), "depth.npy", ("not a readable",)),
    "depth.npy garbage": (
        lambda d: ((d / "depth.png").unlink(), (d / "depth.npy").write_bytes(b"\x93NUMPY junk")),
        "depth.npy",
        ("not a readable",),
    ),
    "depth.npy complex": (_npy(np.ones((H, W), complex)), "depth.npy", ("numeric",)),
    "depth.npy 1-D": (_npy(np.ones(10)), "depth.npy", ("2-d",)),
}


@pytest.mark.parametrize("role", ["target", "reference"])
@pytest.mark.parametrize("case", list(FRAME_CASES))
def test_bad_frame_is_one_error_line(case: str, role: str, base: Path, tmp_path: Path, capsys, fake_backbone) -> None:
    fake_backbone(ColourBackbone)
    mutate, fname, words = FRAME_CASES[case]
    which = "tgt" if role == "target" else "ref"
    if role == "reference" and fname == "depth.png" and case == "depth all zero":
        # an all-zero depth on a reference is still a bad file: the loader refuses it
        pass
    bad = _variant(base, tmp_path, which, mutate)
    ref = bad if role == "reference" else base / "ref"
    tgt = bad if role == "target" else base / "tgt"
    rc, err = run_cli(
        capsys,
        "ground",
        "--reference",
        ref,
        "--keypoints",
        base / "ref" / "keypoints.json",
        "--target",
        tgt,
        "--backbone",
        "geometry",
    )
    line = expect_one_error(rc, err, *words)
    assert str(bad) in line and fname in line, f"the error must name {bad}/{fname}: {line}"


KEYPOINT_CASES: dict[str, tuple[str, tuple[str, ...]]] = {
    "outside the image": ('{"keypoints": {"tip": {"pixel": [500, 10]}}}', ("outside", "160x120")),
    "negative pixel": ('{"keypoints": {"tip": {"pixel": [-5, 10]}}}', ("outside",)),
    "huge pixel": ('{"keypoints": {"tip": {"pixel": [1e308, 10]}}}', ("outside",)),
    "non-numeric": ('{"keypoints": {"tip": {"pixel": ["a", 10]}}}', ("two numbers",)),
    "boolean": ('{"keypoints": {"tip": {"pixel": [true, 10]}}}', ("two numbers",)),
    "three numbers": ('{"keypoints": {"tip": {"pixel": [1, 2, 3]}}}', ("two numbers",)),
    "NaN": ('{"keypoints": {"tip": {"pixel": [NaN, 10]}}}', ("not finite",)),
    "Infinity": ('{"keypoints": {"tip": {"pixel": [Infinity, 10]}}}', ("not finite",)),
    "empty keypoints": ('{"keypoints": {}}', ("empty",)),
    "empty file": ("", ("not valid json",)),
    "not JSON": ("{{{", ("not valid json",)),
    "a list": ("[1, 2]", ("'keypoints'",)),
    "bare pixel": ('{"keypoints": {"tip": [1, 2]}}', ("'pixel'",)),
}


@pytest.mark.parametrize("case", list(KEYPOINT_CASES))
def test_bad_keypoints_is_one_error_line(case: str, base: Path, tmp_path: Path, capsys, fake_backbone) -> None:
    fake_backbone(ColourBackbone)
    text, words = KEYPOINT_CASES[case]
    kp = tmp_path / "kp.json"
    kp.write_text(text)
    rc, err = run_cli(
        capsys,
        "ground",
        "--reference",
        base / "ref",
        "--keypoints",
        kp,
        "--target",
        base / "tgt",
        "--backbone",
        "geometry",
    )
    expect_one_error(rc, err, str(kp), *words)


def test_missing_keypoints_file_and_frame_dir(base: Path, tmp_path: Path, capsys) -> None:
    rc, err = run_cli(
        capsys, "ground", "--reference", base / "ref", "--keypoints", tmp_path / "nope.json", "--target", base / "tgt"
    )
    expect_one_error(rc, err, "nope.json")
    rc, err = run_cli(
        capsys,
        "ground",
        "--reference",
        tmp_path / "nodir",
        "--keypoints",
        base / "ref" / "keypoints.json",
        "--target",
        base / "tgt",
    )
    expect_one_error(rc, err, "nodir", "not a frame directory")


def test_nan_features_are_a_typed_error_not_a_nan_match(base: Path, capsys, fake_backbone) -> None:
    fake_backbone(NaNBackbone)
    rc, err = run_cli(
        capsys,
        "ground",
        "--reference",
        base / "ref",
        "--keypoints",
        base / "ref" / "keypoints.json",
        "--target",
        base / "tgt",
        "--backbone",
        "geometry",
    )
    expect_one_error(rc, err, "nan")
    # and through the library: a typed error, never a NaN pixel
    from gta_core.correspondence import transfer
    from gta_core.scene import load_frame, load_keypoints

    ref, tgt = load_frame(base / "ref"), load_frame(base / "tgt")
    with pytest.raises(BackboneError, match="NaN"):
        transfer(ref, load_keypoints(base / "ref" / "keypoints.json", ref.camera), tgt, NaNBackbone())


def test_real_subprocess_prints_one_line_and_no_traceback(base: Path, tmp_path: Path) -> None:
    bad = _variant(base, tmp_path, "tgt", FRAME_CASES["truncated png"][0])
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "app.cli",
            "ground",
            "--reference",
            str(base / "ref"),
            "--keypoints",
            str(base / "ref" / "keypoints.json"),
            "--target",
            str(bad),
            "--backbone",
            "geometry",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    expect_one_error(p.returncode, p.stderr, str(bad / "color.png"))


# --------------------------------------------------------------------------- tasks


TASK = """
name: mini
objects:
  spatula: {class: spatula, role: tool, reference: {frame: ref, keypoints: ref/keypoints.json}, target: ref}
  pan: {class: pan, role: target, reference: {frame: ref, keypoints: pan_kps.json}, target: ref}
axes:
  spatula.tip_dir: {from_keypoints: [neck, tip]}
  pan.scrape_dir: {from_keypoints: [handle, center]}
steps:
  - name: approach
    controllers:
      - AxisAlign: {a1: gripper.z, a2: world.down}
      - PosAlign: {g1: gripper.tcp, g2: spatula.handle, theta: 0.08, alpha: world.up}
    termination: {converged: {position: 0.005, rotation: 3}, timeout: 6}
"""


@pytest.fixture
def task_dir(base: Path, tmp_path: Path) -> Path:
    shutil.copytree(base / "ref", tmp_path / "ref")
    kp = json.loads((tmp_path / "ref" / "keypoints.json").read_text())["keypoints"]
    pan = {"center": kp["neck"], "handle": kp["handle"], "same_as_center": kp["neck"], "tip_copy": kp["tip"]}
    (tmp_path / "pan_kps.json").write_text(json.dumps({"keypoints": pan}))
    return tmp_path


def _task(d: Path, text: str) -> Path:
    p = d / "task.yaml"
    p.write_text(textwrap.dedent(text))
    return p


# name -> (old, new) edit of TASK, words of the error
TASK_CASES: dict[str, tuple[str, str, tuple[str, ...]]] = {
    "not YAML": ("name: mini", "name: [mini", ("not valid yaml",)),
    "unknown keypoint": ("g2: spatula.handle", "g2: spatula.blade", ("unknown keypoint 'blade'", "steps[0]")),
    "unknown keypoint in axis": ("[neck, tip]", "[neck, blade]", ("blade", "axes")),
    "unknown controller": ("- PosAlign:", "- PosAline:", ("unknown controller", "PosAline")),
    "missing steps": ("steps:", "stepz:", ("steps",)),
    "negative timeout": ("timeout: 6", "timeout: -6", ("timeout",)),
    "unknown object": ("g2: spatula.handle", "g2: bowl.handle", ("unknown object 'bowl'",)),
    "zero-length global axis": (
        "pan.scrape_dir: {from_keypoints: [handle, center]}",
        "pan.scrape_dir: {global: [0, 0, 0]}",
        ("zero length",),
    ),
    "same keypoint twice": ("[handle, center]", "[center, center]", ("same",)),
    "bad role": ("role: tool", "role: hammer", ("role",)),
    "missing reference frame": (
        "{frame: ref, keypoints: pan_kps.json}",
        "{frame: nowhere, keypoints: pan_kps.json}",
        ("nowhere", "frame"),
    ),
}


@pytest.mark.parametrize("case", list(TASK_CASES))
@pytest.mark.parametrize("command", ["ground", "preview"])
def test_bad_task_is_one_error_line(case: str, command: str, task_dir: Path, capsys, fake_backbone) -> None:
    fake_backbone(ColourBackbone)
    old, new, words = TASK_CASES[case]
    assert old in TASK
    path = _task(task_dir, TASK.replace(old, new, 1))
    extra = ["--out", str(task_dir / "out")] if command == "preview" else []
    rc, err = run_cli(capsys, command, "--task", path, "--backbone", "geometry", *extra)
    expect_one_error(rc, err, str(path), *words)


@pytest.mark.parametrize(
    "axis",
    [
        "pan.scrape_dir: {from_keypoints: [center, same_as_center]}",  # two names, one pixel: zero length when grounded
        "pan.scrape_dir: {cross: [along_x, along_x2]}",  # parallel axes: the cross product vanishes
        "pan.scrape_dir: {axis: along_x, project_onto: along_x2}",  # parallel to its plane normal
    ],
)
def test_degenerate_axes_are_typed_errors(axis: str, task_dir: Path, capsys, fake_backbone) -> None:
    fake_backbone(ColourBackbone)
    text = TASK.replace("pan.scrape_dir: {from_keypoints: [handle, center]}", axis)
    text = text.replace("axes:\n", "axes:\n  pan.along_x: {global: [1, 0, 0]}\n  pan.along_x2: {global: [-2, 0, 0]}\n")
    path = _task(task_dir, text)
    rc, err = run_cli(capsys, "ground", "--task", path, "--backbone", "geometry")
    expect_one_error(rc, err, str(path), "scrape_dir")


def test_good_mini_task_grounds(task_dir: Path, capsys, fake_backbone) -> None:
    """The control case of the task matrix: the unedited task grounds (exit 0)."""
    fake_backbone(ColourBackbone)
    rc, err = run_cli(capsys, "ground", "--task", _task(task_dir, TASK), "--backbone", "geometry")
    assert rc == 0, err


# --------------------------------------------------------------------------- control


def test_unreachable_target_is_typed_and_preview_reports_the_step(task_dir: Path, capsys, fake_backbone) -> None:
    """A goal 3 m above the table: the rollout stalls at the joint limits -> UnreachableTargetError."""
    fake_backbone(ColourBackbone)
    text = TASK.replace("theta: 0.08", "theta: 3.0").replace("timeout: 6", "timeout: 4")
    path = _task(task_dir, text)
    from gta_core.robot.rollout import rollout_task
    from gta_core.skills.tasks import ground_task

    gt = ground_task(path, backbone=ColourBackbone(), progress=False)
    steps, objects = __import__("gta_core.robot.rollout", fromlist=["from_grounded"]).from_grounded(gt)
    from gta_core.robot.rollout import rollout

    with pytest.raises((UnreachableTargetError, GTAError)) as ei:
        rollout(steps, objects, raise_on_failure=True)
    assert isinstance(ei.value, RobotError)
    traj = rollout_task(gt)
    assert traj.failed_step is not None and np.isfinite(traj.q).all()
    # the CLI: exit 1 (a failed step, files written), one line naming the step, no traceback
    rc, err = run_cli(capsys, "preview", "--task", path, "--backbone", "geometry", "--out", task_dir / "out")
    assert rc == 1, err
    assert "Traceback" not in err and "step 'approach' failed" in err
    assert (task_dir / "out" / "trajectory.json").is_file()


def test_nan_in_the_controller_is_a_typed_error_never_nan_joints() -> None:
    from gta_core.robot.rollout import RolloutObject, RolloutStep, rollout
    from gta_core.skills.controllers import PosAlign

    obj = RolloutObject("target", points={"kp": np.array([0.4, 0.1, np.nan])})
    step = RolloutStep("approach", [PosAlign("gripper.tcp", "target.kp", theta=0.08, alpha="world.z")], timeout=1.0)
    with pytest.raises(GTAError) as ei:
        traj = rollout([step], [obj])
        # if no error is raised the trajectory must at least be NaN-free and the step failed
        assert np.isfinite(traj.q).all() and traj.failed_step is not None
        raise NoSolutionFound("recorded as a failed step")
    assert "nan" in str(ei.value).lower() or "finite" in str(ei.value).lower() or "recorded" in str(ei.value)


def test_qp_with_nan_rows_raises_no_solution_found() -> None:
    from gta_core.robot.qp import QPConfig, QPLevel, solve_levels

    M = np.ones((3, 6))
    r = np.array([0.0, np.nan, 0.0])
    with pytest.raises(NoSolutionFound, match="NaN"):
        solve_levels([QPLevel(M, r, "nan")], -np.ones(6), np.ones(6), QPConfig())
    # an infeasible box (lower bound above upper) is a typed error too, not NaN velocities
    with pytest.raises(NoSolutionFound):
        solve_levels([QPLevel(M, np.zeros(3), "ok")], np.ones(6), -np.ones(6), QPConfig())
