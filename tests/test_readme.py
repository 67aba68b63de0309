"""The README's examples run as written (from the repository root)."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import ROOT

README = (ROOT / "README.md").read_text(encoding="utf-8")


def _block(marker: str) -> str:
    m = re.search(rf"<!-- {re.escape(marker)} -->\s*```\w+\n(.*?)```", README, re.S)
    assert m, f"README has no code block after <!-- {marker} -->"
    return m.group(1)


def _gta() -> list[str]:
    exe = Path(sys.executable).with_name("gta")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "app.cli"]


def test_setup_commands_install_what_they_need() -> None:
    run, test = _block("run-command").strip(), _block("test-command").strip()
    for cmd in (run, test):
        assert "libusb-1.0-0" in cmd and "pip install torch==2.13.0 -e ." in cmd.replace("'.[test]'", ".")
    assert run.endswith("gta app")
    assert "chromium" in test and "pytest" in test


@pytest.mark.parametrize("line", [ln for ln in _block("example: cli").splitlines() if ln.strip()])
def test_cli_example_runs(line: str, tmp_path: Path) -> None:
    argv = shlex.split(line.replace("/tmp/", f"{tmp_path}/"))
    assert argv[0] == "gta"
    r = subprocess.run(_gta() + argv[1:], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    if argv[1] == "ground":
        out = tmp_path / "gta-ground.json"
        assert {"handle", "neck", "tip"} <= set(__import__("json").loads(out.read_text())["keypoints"])
    if argv[1] == "preview":
        assert (tmp_path / "gta-scraping" / "trajectory.json").is_file()
        if "--export" in argv:
            assert Path(argv[argv.index("--export") + 1]).exists()
    if argv[1] == "import":
        assert (tmp_path / "gta-imported" / "depth.png").is_file()


@pytest.mark.parametrize("line", [ln for ln in _block("example: cli-camera").splitlines() if ln.strip()])
def test_cli_camera_example_runs(line: str, tmp_path: Path) -> None:
    """`gta capture` writes a frame where a RealSense is connected, else says why in one line (exit 2)."""
    argv = shlex.split(line.replace("/tmp/", f"{tmp_path}/"))
    r = subprocess.run(_gta() + argv[1:], cwd=ROOT, capture_output=True, text=True, timeout=120)
    if r.returncode == 0:
        assert (Path(argv[argv.index("--out") + 1]) / "color.png").is_file()
    else:
        assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
        assert r.stderr.startswith(("error: no RealSense driver", "error: no RealSense camera connected")), r.stderr


def test_python_example_runs() -> None:
    code = _block("example: python")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "tip" in r.stdout and "ForceAlign" in r.stdout
