"""`gta import`: bags written with rosbags' own writer import to frames that `gta ground` grounds.

The bags hold a synthetic sample frame (sample_data/spatula/target_v1_c0) as a RealSense ROS driver would
publish it: colour (raw rgb8 / bgr8 / mono8, or compressed JPEG / PNG), depth aligned to colour (16UC1
millimetres or 32FC1 metres, REP 118), CameraInfo, and the camera pose on /tf + /tf_static. Malformed
bags each get exit 2 and one ``error:`` line.
"""

from __future__ import annotations

import json
import stat
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.cli import main
from gta_core.bagwrite import BagWriter, image_fields, info_fields, write_frames_bag
from gta_core.errors import RecordingError
from gta_core.recordings import list_frames, read_frame
from gta_core.scene import Frame, load_frame
from tests.conftest import ROOT

SOURCE = ROOT / "sample_data/spatula/target_v1_c0"
OTHER = ROOT / "sample_data/spatula/target_v0_c0"
REFERENCE = ROOT / "sample_data/spatula/reference_0"


def _gta() -> list[str]:
    exe = Path(sys.executable).with_name("gta")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "app.cli"]


def _run(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(_gta() + list(argv), cwd=ROOT, capture_output=True, text=True, timeout=300, umask=0o022)


@pytest.fixture(scope="module")
def source() -> Frame:
    return load_frame(SOURCE)


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory, source: Frame) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("bags")
    other = load_frame(OTHER)
    return {
        "ros1": write_frames_bag([source], d / "rs.bag", depth_encoding="16UC1", color="jpeg"),
        "ros2": write_frames_bag([source, other], d / "ros2bag", depth_encoding="32FC1", color="rgb8"),
        "mcap": write_frames_bag([source], d / "mcapbag", color="bgr8", storage="mcap", tf=False),
    }


def _mode(p: Path) -> int:
    return stat.S_IMODE(p.stat().st_mode)


@pytest.mark.parametrize("kind", ["ros1", "ros2"])
def test_bag_imports_to_a_frame_that_grounds(kind: str, bags: dict[str, Path], source: Frame, tmp_path: Path) -> None:
    out = tmp_path / "frame"
    r = _run("import", str(bags[kind]), "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "pose from TF (world -> camera)" in r.stdout
    assert sorted(p.name for p in out.iterdir()) == ["camera.json", "color.png", "depth.png"]
    assert all(_mode(p) == 0o644 for p in out.iterdir()), [oct(_mode(p)) for p in out.iterdir()]
    frame = load_frame(out)
    # depth matches the source to 1 mm (16UC1 rounds the 0.1 mm source to millimetres; 32FC1 is exact)
    assert frame.depth is not None and source.depth is not None
    assert np.array_equal(frame.depth > 0, source.depth > 0)
    err = np.abs(frame.depth - source.depth).max()
    assert err <= (0.0005 + 1e-6 if kind == "ros1" else 1e-6), err
    np.testing.assert_allclose(frame.camera.K, source.camera.K)
    np.testing.assert_allclose(frame.camera.T_world_camera, source.camera.T_world_camera, atol=1e-9)
    colour_err = np.abs(frame.color.astype(int) - source.color).mean()
    assert colour_err < (3.0 if kind == "ros1" else 1e-9), colour_err  # JPEG vs raw rgb8

    g = tmp_path / "ground.json"
    r = _run(
        "ground",
        "--reference",
        str(REFERENCE),
        "--keypoints",
        str(REFERENCE / "keypoints.json"),
        "--target",
        str(out),
        "--backbone",
        "geometry",
        "--out",
        str(g),
    )
    assert r.returncode == 0, r.stderr
    assert _mode(g) == 0o644
    grounded = json.loads(g.read_text())["keypoints"]
    gt = json.loads((SOURCE / "gt.json").read_text())["keypoints"]
    assert {"handle", "neck", "tip"} <= set(grounded)
    for name in ("handle", "neck", "tip"):  # the geometry backbone lands these within a few cm on this pair
        dist = np.linalg.norm(np.array(grounded[name]["point"]) - gt[name]["point"])
        assert dist < 0.05, (name, dist)


def test_frame_choice_by_index_and_time(bags: dict[str, Path], source: Frame) -> None:
    stamps = list_frames(bags["ros2"])
    assert [s.index for s in stamps] == [0, 1]
    assert stamps[0].t == pytest.approx(0.0, abs=1e-5) and stamps[1].t == pytest.approx(1 / 15, abs=1e-5)
    other = load_frame(OTHER)
    assert np.array_equal(read_frame(bags["ros2"], index=1).frame.color, other.color)
    assert np.array_equal(read_frame(bags["ros2"], time=0.06).frame.color, other.color)
    assert np.array_equal(read_frame(bags["ros2"], time=0.01).frame.color, source.color)
    # depth and pose follow the chosen colour frame
    f1 = read_frame(bags["ros2"], index=1).frame
    np.testing.assert_allclose(f1.camera.T_world_camera, other.camera.T_world_camera, atol=1e-9)
    assert other.depth is not None and np.abs(f1.depth - other.depth).max() < 1e-6
    # the .db3 file inside a ROS 2 bag folder is accepted too
    db3 = next(bags["ros2"].glob("*.db3"))
    assert read_frame(db3, index=1).index == 1


def test_mcap_bgr8_without_tf_omits_the_pose(bags: dict[str, Path], source: Frame, tmp_path: Path) -> None:
    out = tmp_path / "f"
    assert main(["import", str(bags["mcap"]), "--out", str(out)]) == 0
    cam = json.loads((out / "camera.json").read_text())
    assert "T_world_camera" not in cam and cam["width"] == 640
    assert np.array_equal(load_frame(out).color, source.color)


@pytest.mark.parametrize("color", ["mono8", "png"])
def test_mono8_and_png_colour(color: str, source: Frame, tmp_path: Path) -> None:
    bag = write_frames_bag([source], tmp_path / "b.bag", color=color)
    got = read_frame(bag).frame.color
    if color == "png":
        assert np.array_equal(got, source.color)
    else:
        grey = cv2.cvtColor(source.color, cv2.COLOR_RGB2GRAY)
        assert all(np.array_equal(got[..., i], grey) for i in range(3))


def test_explicit_topics_and_the_list(bags: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["import", str(bags["ros2"]), "--list"]) == 0
    assert "2 colour frames" in capsys.readouterr().out
    imp = read_frame(
        bags["ros2"],
        color_topic="/camera/color/image_raw",
        depth_topic="/camera/aligned_depth_to_color/image_raw",
        info_topic="/camera/aligned_depth_to_color/camera_info",
    )
    assert imp.topics.info == "/camera/aligned_depth_to_color/camera_info" and imp.frame.has_depth


# --------------------------------------------------------------------------- malformed bags


def _bag(path: Path, color: tuple[str, np.ndarray] | None, depth: tuple[str, np.ndarray] | None, info: bool) -> Path:
    """A one-frame bag with only the given parts (encoding, array)."""
    t = 1_700_000_000_000_000_000
    K = np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]])
    with BagWriter(path) as bw:
        if color:
            bw.add("/camera/color/image_raw", "sensor_msgs/msg/Image")
            bw.write("/camera/color/image_raw", t, image_fields(bw.header(t, "cam"), color[1], color[0]))
        if depth:
            bw.add("/camera/aligned_depth_to_color/image_raw", "sensor_msgs/msg/Image")
            fields = image_fields(bw.header(t, "cam"), depth[1], depth[0])
            bw.write("/camera/aligned_depth_to_color/image_raw", t, fields)
        if info:
            bw.add("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo")
            fields = info_fields(bw.header(t, "cam"), 64, 48, K)
            if bw.ros == 1:
                fields = {({"d": "D", "k": "K", "r": "R", "p": "P"}.get(k, k)): v for k, v in fields.items()}
            bw.write("/camera/color/camera_info", t, fields)
    return path


RGB = ("rgb8", np.full((48, 64, 3), 120, np.uint8))
DEPTH = ("16UC1", np.full((48, 64), 500, np.uint16))


def _malformed(kind: str, d: Path) -> tuple[list[str], str]:
    """(gta import arguments, a phrase the error must contain) for each malformed input."""
    if kind == "no-colour":
        return [str(_bag(d / "b.bag", None, DEPTH, True))], "no colour topic"
    if kind == "no-info":
        return [str(_bag(d / "b2", RGB, DEPTH, False))], "no sensor_msgs/CameraInfo"
    if kind == "unknown-topic":
        return [str(_bag(d / "b.bag", RGB, DEPTH, True)), "--color-topic", "/nope"], "/nope: no such topic"
    if kind == "sizes":
        small = ("16UC1", np.full((24, 32), 500, np.uint16))
        return [str(_bag(d / "b.bag", RGB, small, True))], "depth /camera/aligned_depth_to_color/image_raw is 32x24"
    if kind == "colour-encoding":
        return [str(_bag(d / "b.bag", ("yuv422", np.zeros((48, 64, 2), np.uint8)), DEPTH, True))], "'yuv422'"
    if kind == "depth-encoding":
        return [str(_bag(d / "b2", RGB, ("8UC1", np.zeros((48, 64), np.uint8)), True))], "depth encoding '8UC1'"
    if kind == "truncated-file":
        good = _bag(d / "good.bag", RGB, DEPTH, True).read_bytes()
        (d / "cut.bag").write_bytes(good[: len(good) // 2])
        return [str(d / "cut.bag")], "cut.bag"
    if kind == "truncated-ros2":
        bag = _bag(d / "ros2", RGB, DEPTH, True)
        db3 = next(bag.glob("*.db3"))
        db3.write_bytes(db3.read_bytes()[: db3.stat().st_size // 2])
        return [str(bag)], "unreadable bag"
    if kind == "truncated-image":
        bag = d / "short.bag"
        t = 1_700_000_000_000_000_000
        with BagWriter(bag) as bw:
            bw.add("/camera/color/image_raw", "sensor_msgs/msg/Image")
            fields = image_fields(bw.header(t, "cam"), RGB[1], "rgb8")
            fields["data"] = fields["data"][:1000]
            bw.write("/camera/color/image_raw", t, fields)
            bw.add("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo")
            info = info_fields(bw.header(t, "cam"), 64, 48, np.diag([50.0, 50.0, 1.0]))
            bw.write(
                "/camera/color/camera_info",
                t,
                {({"k": "K", "d": "D", "r": "R", "p": "P"}).get(k, k): v for k, v in info.items()},
            )
        return [str(bag)], "(truncated)"
    if kind == "not-a-bag":
        (d / "photo.bag").write_bytes((SOURCE / "color.png").read_bytes())
        return [str(d / "photo.bag")], "not a ROS 1 bag"
    if kind == "not-a-bag-name":
        return [str(SOURCE / "color.png")], "not a bag"
    if kind == "folder":
        return [str(SOURCE)], "no metadata.yaml"
    if kind == "missing":
        return [str(d / "nothing.bag")], "no such bag"
    if kind == "index":
        return [str(_bag(d / "b.bag", RGB, DEPTH, True)), "--index", "5"], "has 1 frames"
    if kind == "time":
        return [str(_bag(d / "b.bag", RGB, DEPTH, True)), "--time", "30"], "outside the recording"
    raise AssertionError(kind)


MALFORMED = [
    "no-colour",
    "no-info",
    "unknown-topic",
    "sizes",
    "colour-encoding",
    "depth-encoding",
    "truncated-file",
    "truncated-ros2",
    "truncated-image",
    "not-a-bag",
    "not-a-bag-name",
    "folder",
    "missing",
    "index",
    "time",
]


@pytest.mark.parametrize("kind", MALFORMED)
def test_malformed_bag_is_one_error_line(kind: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args, phrase = _malformed(kind, tmp_path)
    out = tmp_path / "out"
    rc = main(["import", *args, "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("error: "), (rc, err)
    assert phrase in err[0], err[0]
    assert not out.exists(), "nothing is written for a malformed bag"


def test_truncated_bag_through_the_real_cli(tmp_path: Path) -> None:
    good = _bag(tmp_path / "good.bag", RGB, DEPTH, True).read_bytes()
    (tmp_path / "cut.bag").write_bytes(good[: len(good) - 300])
    r = _run("import", str(tmp_path / "cut.bag"), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and r.stderr.startswith("error: "), r.stderr
    assert "Traceback" not in r.stderr


def test_library_raises_a_typed_error(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="no colour topic"):
        read_frame(_bag(tmp_path / "b.bag", None, DEPTH, True))


# --------------------------------------------------------------------------- depth not aligned to colour


def _view_from(source: Frame, K_d: np.ndarray, T_color_depth: np.ndarray) -> np.ndarray:
    """The source's depth as a second camera (intrinsics K_d, pose T_color_depth in the colour camera) sees it."""
    assert source.depth is not None
    v, u = np.nonzero(source.depth > 0)
    p = source.camera.backproject(np.stack([u, v], axis=1), source.depth[v, u])
    T = np.linalg.inv(T_color_depth)
    p = p @ T[:3, :3].T + T[:3, 3]
    ud = np.rint(K_d[0, 0] * p[:, 0] / p[:, 2] + K_d[0, 2]).astype(int)
    vd = np.rint(K_d[1, 1] * p[:, 1] / p[:, 2] + K_d[1, 2]).astype(int)
    ok = (ud >= 0) & (ud < 640) & (vd >= 0) & (vd < 480)
    z = np.full((480, 640), np.inf)
    np.minimum.at(z, (vd[ok], ud[ok]), p[ok, 2])
    return np.where(np.isfinite(z), z, 0.0)


T_CD = np.eye(4)
T_CD[:3, 3] = [-0.015, 0.001, 0.0]  # the depth camera sits 15 mm beside the colour camera
K_D = np.array([[390.0, 0, 318.0], [0, 390.0, 242.0], [0, 0, 1]])


def _registered_close(got: np.ndarray, source: Frame) -> None:
    assert source.depth is not None
    both = (got > 0) & (source.depth > 0)
    assert both.sum() > 0.6 * (source.depth > 0).sum(), "registration left too many holes"
    err = np.abs(got[both] - source.depth[both])
    assert np.median(err) < 0.001 and np.percentile(err, 90) < 0.003, (np.median(err), np.percentile(err, 90))


def test_unaligned_ros_depth_is_registered_with_tf(source: Frame, tmp_path: Path) -> None:
    from gta_core.bagwrite import transform_fields

    t = 1_700_000_000_000_000_000
    depth_view = _view_from(source, K_D, T_CD)
    bag = tmp_path / "unaligned"
    with BagWriter(bag) as bw:
        for topic, typ in [
            ("/camera/color/image_raw", "sensor_msgs/msg/Image"),
            ("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo"),
            ("/camera/depth/image_rect_raw", "sensor_msgs/msg/Image"),
            ("/camera/depth/camera_info", "sensor_msgs/msg/CameraInfo"),
            ("/tf_static", "tf2_msgs/msg/TFMessage"),
        ]:
            bw.add(topic, typ)
        tf = [transform_fields(bw.header(t, "camera_color_optical_frame"), "camera_depth_optical_frame", T_CD)]
        bw.write("/tf_static", t, {"transforms": tf})
        bw.write(
            "/camera/color/image_raw", t, image_fields(bw.header(t, "camera_color_optical_frame"), source.color, "rgb8")
        )
        bw.write(
            "/camera/color/camera_info",
            t,
            info_fields(bw.header(t, "camera_color_optical_frame"), 640, 480, source.camera.K),
        )
        raw = np.round(depth_view * 1000).astype(np.uint16)
        bw.write(
            "/camera/depth/image_rect_raw", t, image_fields(bw.header(t, "camera_depth_optical_frame"), raw, "16UC1")
        )
        bw.write("/camera/depth/camera_info", t, info_fields(bw.header(t, "camera_depth_optical_frame"), 640, 480, K_D))
    imp = read_frame(bag)
    assert imp.topics.depth == "/camera/depth/image_rect_raw"
    assert any("registered" in w and "TF" in w for w in imp.warnings), imp.warnings
    assert imp.frame.depth is not None
    _registered_close(imp.frame.depth, source)
    # the colour optical frame is the TF root here: pose from TF, identity
    assert imp.has_pose and imp.world_frame == "camera_color_optical_frame"


def test_realsense_viewer_recording(source: Frame, tmp_path: Path) -> None:
    """The RealSense viewer's layout: /device_0/sensor_N/<Stream>_0/..., Z16 depth in 'Depth Units', stream extrinsics."""
    from gta_core.bagwrite import _ros1_fields

    t = 1_700_000_000_000_000_000
    depth_units = 0.0001  # a D405's default
    raw = np.round(_view_from(source, K_D, T_CD) / depth_units).astype(np.uint16)
    color, depth = "/device_0/sensor_1/Color_0", "/device_0/sensor_0/Depth_0"
    bag = tmp_path / "realsense.bag"
    with BagWriter(bag) as bw:
        bw.add(f"{color}/image/data", "sensor_msgs/msg/Image")
        bw.add(f"{color}/info/camera_info", "sensor_msgs/msg/CameraInfo")
        bw.add(f"{color}/tf/0", "geometry_msgs/msg/Transform")
        bw.add(f"{depth}/image/data", "sensor_msgs/msg/Image")
        bw.add(f"{depth}/info/camera_info", "sensor_msgs/msg/CameraInfo")
        bw.add(f"{depth}/tf/0", "geometry_msgs/msg/Transform")
        bw.add("/device_0/sensor_0/option/Depth Units/value", "std_msgs/msg/Float32")
        bw.write("/device_0/sensor_0/option/Depth Units/value", t, {"data": depth_units})

        def tf(T: np.ndarray) -> dict:
            from gta_core.bagwrite import transform_fields

            return transform_fields({}, "", T)["transform"]

        bw.write(f"{color}/tf/0", t, tf(T_CD))  # librealsense: from the reference (depth) stream to this one
        bw.write(f"{depth}/tf/0", t, tf(np.eye(4)))
        for s in range(2):
            ts = t + s * 33_000_000
            bw.write(f"{color}/image/data", ts, image_fields(bw.header(ts, ""), source.color, "rgb8"))
            bw.write(
                f"{color}/info/camera_info",
                ts,
                _ros1_fields(info_fields(bw.header(ts, ""), 640, 480, source.camera.K), 1),
            )
            bw.write(f"{depth}/image/data", ts + 1000, image_fields(bw.header(ts, ""), raw, "mono16"))
            bw.write(f"{depth}/info/camera_info", ts, _ros1_fields(info_fields(bw.header(ts, ""), 640, 480, K_D), 1))
    out = tmp_path / "frame"
    assert main(["import", str(bag), "--out", str(out), "--index", "1"]) == 0
    frame = load_frame(out)
    assert frame.depth is not None and not (out / "camera.json").read_text().count("T_world_camera")
    _registered_close(frame.depth, source)


def test_shipped_recording_is_made_by_the_project(tmp_path: Path) -> None:
    """sample_data/recordings/*.bag is what `python -m gta_core.bagwrite` writes, byte for byte, and small."""
    from gta_core.bagwrite import main as bagwrite_main

    shipped = ROOT / "sample_data/recordings/spatula_target_v1_c0.bag"
    assert shipped.stat().st_size < 1_000_000
    assert bagwrite_main([str(SOURCE), str(tmp_path / "again.bag")]) == 0
    assert (tmp_path / "again.bag").read_bytes() == shipped.read_bytes()
