"""`gta preview --export`: CSV and JointTrajectory bags (ROS 1 file, ROS 2 folder) read back equal trajectory.json."""

from __future__ import annotations

import csv
import json
import stat
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from app.cli import main
from gta_core.robot.export import TOPIC, export_trajectory
from tests.conftest import ROOT

URDF_JOINTS = [
    j.get("name")
    for j in ET.parse(ROOT / "sample_data/robot/gp4.urdf").getroot().iter("joint")
    if j.get("type") == "revolute"
]


def _gta() -> list[str]:
    exe = Path(sys.executable).with_name("gta")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "app.cli"]


@pytest.fixture(scope="module")
def preview(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("preview")
    r = subprocess.run(
        _gta()
        + ["preview", "--task", "sample_data/tasks/scraping.yaml", "--backbone", "geometry", "--out", str(out)]
        + ["--export", str(out / "traj.bag")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        umask=0o022,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert f"exported {out / 'traj.bag'}" in r.stdout
    return out


def _expected(traj: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.array(traj["t"])
    q = np.array(traj["q"])
    qd = np.zeros_like(q)
    qd[:-1] = (q[1:] - q[:-1]) / (t[1:] - t[:-1])[:, None]  # the command integrated over each step; 0 at the end
    return t, q, qd


def _read_bag(path: Path) -> Any:
    with AnyReader([path]) as reader:
        msgs = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()]
        assert [c.topic for c in reader.connections] == [TOPIC]
        assert reader.connections[0].msgtype == "trajectory_msgs/msg/JointTrajectory"
    assert len(msgs) == 1
    return msgs[0]


def _check_bag(path: Path, traj: dict[str, Any]) -> None:
    msg = _read_bag(path)
    t, q, qd = _expected(traj)
    assert list(msg.joint_names) == traj["joint_names"] == URDF_JOINTS
    assert len(msg.points) == len(t)
    got_t = np.array([p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in msg.points])
    np.testing.assert_allclose(got_t, t, atol=1e-9)
    np.testing.assert_allclose(np.array([p.positions for p in msg.points]), q, atol=1e-12)
    np.testing.assert_allclose(np.array([p.velocities for p in msg.points]), qd, atol=1e-9)


def test_ros1_bag_from_the_cli(preview: Path) -> None:
    traj = json.loads((preview / "trajectory.json").read_text())
    _check_bag(preview / "traj.bag", traj)
    for name in ("grounding.json", "trajectory.json", "trajectory.png", "traj.bag"):
        assert stat.S_IMODE((preview / name).stat().st_mode) == 0o644, name  # shareable under umask 022


def test_ros2_bag_folder(preview: Path, tmp_path: Path) -> None:
    traj = json.loads((preview / "trajectory.json").read_text())
    dest = tmp_path / "traj_ros2"
    export_trajectory(traj, dest)
    assert (dest / "metadata.yaml").is_file()
    _check_bag(dest, traj)
    export_trajectory({**traj, "t": traj["t"][:5], "q": traj["q"][:5]}, dest)  # an existing export is replaced
    assert len(_read_bag(dest).points) == 5
    assert sorted(p.name for p in tmp_path.iterdir()) == ["traj_ros2"], "no temporary left behind"


def test_csv(preview: Path, tmp_path: Path) -> None:
    traj = json.loads((preview / "trajectory.json").read_text())
    path = export_trajectory(traj, tmp_path / "traj.csv")
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    names = traj["joint_names"]
    assert rows[0] == ["t", *(f"{n}_pos" for n in names), *(f"{n}_vel" for n in names)]
    data = np.array(rows[1:], dtype=float)
    t, q, qd = _expected(traj)
    np.testing.assert_allclose(data[:, 0], t, atol=1e-9)
    np.testing.assert_allclose(data[:, 1:7], q, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(data[:, 7:13], qd, rtol=1e-7, atol=1e-7)


def test_unknown_export_format_fails_before_grounding(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(
        ["preview", "--task", "sample_data/tasks/scraping.yaml", "--out", str(tmp_path / "o"), "--export", "x.json"]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "unknown format '.json'" in err[0]
    assert not (tmp_path / "o").exists()
