"""Shared pieces of the tests that drive a real ``gta app`` (browser, load and web-surface tests).

Importable both as ``tests.browser_util`` (pytest) and as ``browser_util`` (``python tests/test_load_app.py``).
"""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

#: The repository root (the app runs from there).
REPO = Path(__file__).resolve().parents[1]

#: Debian's Chromium; Playwright never downloads a browser of its own here.
CHROMIUM = "/usr/bin/chromium"

#: Headless software-WebGL flags; without the networking ones the closed network refuses Chromium's connections.
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def open_app(playwright: Any, url: str, width: int = 1400, height: int = 860) -> tuple[Any, Any]:
    """Debian's Chromium (headless, :data:`FLAGS`) on ``url`` at ``width`` x ``height``: (browser, page), once the
    app's canvas is on the page."""
    browser = playwright.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
    pg = browser.new_page(viewport={"width": width, "height": height})
    pg.goto(url)
    pg.wait_for_selector("canvas", timeout=30_000)
    return browser, pg


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_port(port: int, proc: subprocess.Popen, timeout: float = 60.0) -> None:
    """Wait until ``proc`` listens on 127.0.0.1:``port``; raise if it exits or the timeout passes."""
    t0 = time.time()
    while time.time() - t0 < timeout:
        if proc.poll() is not None:
            raise RuntimeError(f"gta app exited early with code {proc.returncode}")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.3)
    raise TimeoutError(f"gta app did not listen on port {port}")


def gta_executable() -> str:
    """The ``gta`` console script of the running interpreter's environment."""
    return shutil.which("gta") or str(Path(sys.executable).parent / "gta")


def serve_app(tmp: Path, *extra: str, max_points: int = 8000) -> tuple[subprocess.Popen, str, Any]:
    """Start ``gta app`` (test probes on, workspace and log in ``tmp``, ``extra`` arguments) and wait until it
    listens: (process, URL, open log file). The caller stops it (:func:`stop_app`); a start that fails stops it."""
    import os

    port = free_port()
    env = dict(os.environ, GTA_APP_TEST_HOOKS="1", PYTHONUNBUFFERED="1")
    cmd = [
        gta_executable(),
        "app",
        "--port",
        str(port),
        "--max-points",
        str(max_points),
        "--workspace",
        str(tmp / "ws"),
    ]
    log = open(tmp / "app.log", "w")  # noqa: SIM115 - closed by the caller
    proc = subprocess.Popen([*cmd, *extra], stdout=log, stderr=subprocess.STDOUT, env=env, cwd=REPO)
    try:
        wait_port(port, proc)
    except BaseException:
        proc.kill()
        proc.wait(10)
        log.close()
        raise
    return proc, f"http://127.0.0.1:{port}", log


#: Where the app logs of the browser and load tests are kept for reading after a run.
ARTIFACTS = REPO / "test-artifacts"


def stop_app(proc: subprocess.Popen, log: Any, keep_as: str = "") -> None:
    """Stop a ``gta app`` started by a test (kill it after 10 s), close its log and keep a copy as ``keep_as``."""
    proc.terminate()
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()
    log.close()
    if keep_as:
        ARTIFACTS.mkdir(exist_ok=True)
        shutil.copy(log.name, ARTIFACTS / keep_as)


def probe(pg, key: str | None = None, timeout: float = 30.0, until=None) -> dict:
    """The app's test probe (JSON in a markdown element); waits until ``until(probe)`` holds."""
    t0 = time.time()
    last: dict = {}
    while time.time() - t0 < timeout:
        loc = pg.get_by_text("PROBE ", exact=False)
        if loc.count():
            try:
                last = json.loads(loc.first.inner_text().split("PROBE ", 1)[1])
            except (ValueError, IndexError):
                last = {}
            if (key is None or last.get(key) is not None) and (until is None or until(last)):
                return last
        time.sleep(0.25)
    raise AssertionError(f"probe condition not met in {timeout}s; last probe: {last}")


def image_pixel_screen(p: dict, uv: Any) -> list[float]:
    """Normalised screen position of reference image pixel ``uv`` ([u, v]) from the probe's image corners.

    The image lies flat in the scene, so its four corners' screen positions fix a homography."""
    import cv2
    import numpy as np

    w, h = p["ref_image_size"]
    src = np.float32([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]])
    H = cv2.getPerspectiveTransform(src, np.float32(p["ref_image_corners"]))
    q = cv2.perspectiveTransform(np.float32([[uv]]), H)[0, 0]
    return [float(q[0]), float(q[1])]


def click_screen(pg: Any, xy: list[float]) -> None:
    """Click the scene canvas at normalised screen position ``xy``."""
    box = pg.locator("canvas").first.bounding_box()
    pg.mouse.click(box["x"] + xy[0] * box["width"], box["y"] + xy[1] * box["height"])


def settled_view(pg: Any) -> dict:
    """The probe once the view has settled: the reference image's corners on screen stay put for a second."""
    last: list | None = None
    d: dict = {}
    for _ in range(60):
        d = probe(pg, until=lambda d: d.get("camera") and d.get("target") and d.get("ref_image_corners"), timeout=120)
        if d["ref_image_corners"] == last:
            return d
        last = d["ref_image_corners"]
        time.sleep(1.0)
    raise AssertionError(f"the view did not settle; last probe: {d}")
