"""`gta capture`: without pyrealsense2, or without a camera, one clear `error:` line and exit 2.

The happy path runs against a stand-in for the ``pyrealsense2`` module (there is no camera on the test
machines): it checks that the frame takes the colour stream's intrinsics and the device's depth scale, and
that depth is aligned to colour on the device side.
"""

from __future__ import annotations

import json
import subprocess
import sys
import types
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.cli import main
from gta_core.capture import CaptureConfig, capture_frame
from gta_core.errors import CameraError
from gta_core.scene import load_frame
from tests.conftest import ROOT


def _gta() -> list[str]:
    exe = Path(sys.executable).with_name("gta")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "app.cli"]


class _Obj:
    def __init__(self, **kw: Any) -> None:
        self.__dict__.update(kw)


def fake_realsense(devices: int = 1, depth_scale: float = 0.0001) -> types.ModuleType:
    """A stand-in for pyrealsense2 with ``devices`` cameras streaming one synthetic scene."""
    rs = types.ModuleType("pyrealsense2")
    rs.stream = _Obj(depth="depth", color="color")  # type: ignore[attr-defined]
    rs.format = _Obj(z16="z16", rgb8="rgb8")  # type: ignore[attr-defined]
    rs.camera_info = _Obj(name="name", serial_number="serial")  # type: ignore[attr-defined]
    calls: dict[str, Any] = {"streams": [], "aligned_to": None, "stopped": False}
    rs.calls = calls  # type: ignore[attr-defined]
    intr = _Obj(width=64, height=48, fx=40.0, fy=41.0, ppx=31.5, ppy=23.5)
    color = np.full((48, 64, 3), 90, np.uint8)
    raw = np.full((48, 64), 4000, np.uint16)  # 0.4 m at 0.1 mm per unit

    class Device:
        def get_info(self, key: str) -> str:
            return {"name": "Intel RealSense D405", "serial": "123"}[key]

        def first_depth_sensor(self) -> Any:
            return _Obj(get_depth_scale=lambda: depth_scale)

    class VideoFrame:
        def __init__(self, data: np.ndarray) -> None:
            self.data = data

        def __bool__(self) -> bool:
            return True

        def get_data(self) -> np.ndarray:
            return self.data

        def get_profile(self) -> Any:
            return _Obj(as_video_stream_profile=lambda: _Obj(get_intrinsics=lambda: intr))

    class Frames:
        def __init__(self, aligned: bool) -> None:
            self.aligned = aligned

        def get_color_frame(self) -> VideoFrame:
            return VideoFrame(color)

        def get_depth_frame(self) -> VideoFrame:
            return VideoFrame(raw if self.aligned else raw[:10])

    class Pipeline:
        def start(self, cfg: Any) -> Any:
            return _Obj(get_device=lambda: Device())

        def wait_for_frames(self, timeout_ms: int) -> Frames:
            return Frames(aligned=False)

        def stop(self) -> None:
            calls["stopped"] = True

    class Config:
        def enable_device(self, serial: str) -> None:
            calls["serial"] = serial

        def enable_stream(self, *args: Any) -> None:
            calls["streams"].append(args)

    class Align:
        def __init__(self, to: str) -> None:
            calls["aligned_to"] = to

        def process(self, frames: Frames) -> Frames:
            return Frames(aligned=True)

    rs.context = lambda: _Obj(query_devices=lambda: [Device()] * devices)  # type: ignore[attr-defined]
    rs.pipeline, rs.config, rs.align = Pipeline, Config, Align  # type: ignore[attr-defined]
    return rs


def test_without_the_driver_one_error_line(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # import fails as if not installed
    rc = main(["capture", "--out", str(tmp_path / "f")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("error: no RealSense driver: pyrealsense2 is not installed")
    assert "[realsense]" in err[0] and not (tmp_path / "f").exists()


def test_without_a_camera_one_error_line(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(sys.modules, "pyrealsense2", fake_realsense(devices=0))
    rc = main(["capture", "--out", str(tmp_path / "f")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and err == [
        "error: no RealSense camera connected (pyrealsense2 found no device; check the USB 3 cable)"
    ]


def test_the_real_command_says_why_it_cannot_capture(tmp_path: Path) -> None:
    """As installed here (no camera; the extra may or may not be there): exit 2, one line, no traceback."""
    r = subprocess.run(
        _gta() + ["capture", "--out", str(tmp_path / "f")], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert r.stderr.startswith(("error: no RealSense driver", "error: no RealSense camera connected")), r.stderr


def test_capture_writes_the_device_frame(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    rs = fake_realsense()
    monkeypatch.setitem(sys.modules, "pyrealsense2", rs)
    out = tmp_path / "live"
    assert main(["capture", "--out", str(out), "--width", "64", "--height", "48", "--warmup", "2"]) == 0
    frame = load_frame(out)
    cam = json.loads((out / "camera.json").read_text())
    assert cam["K"] == [[40.0, 0.0, 31.5], [0.0, 41.0, 23.5], [0.0, 0.0, 1.0]] and cam["depth_scale"] == 0.0001
    assert frame.depth is not None and np.allclose(frame.depth, 0.4)
    assert rs.calls["aligned_to"] == "color" and rs.calls["stopped"]  # type: ignore[attr-defined]
    assert ("depth", 64, 48, "z16", 30) in rs.calls["streams"]  # type: ignore[attr-defined]


def test_unknown_serial(monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(CameraError, match="no RealSense camera with serial 999 .connected: Intel RealSense D405 123"):
        capture_frame(CaptureConfig(serial="999"), rs=fake_realsense())
