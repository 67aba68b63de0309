"""Real-browser tests: headless Debian Chromium (Playwright) against a running `gta app`.

One app process (on its default scene: the bundled scraping task, spatula reference
and target, pan as context) and one page are shared by the tests of this module, which
run in order: render -> click a keypoint -> heatmap -> grounding -> preview -> a bad
upload -> reconnect. Screenshots go to test-artifacts/. Clicks go through the canvas at the screen position of a
reference-cloud point; the app publishes that position (computed from the client's
camera) only when started with GTA_APP_TEST_HOOKS=1.
"""

from __future__ import annotations

import io
import os
import subprocess
import time
import zipfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.browser_util import ARTIFACTS, CHROMIUM, FLAGS, gta_executable, probe, stop_app
from tests.browser_util import free_port as _free_port
from tests.browser_util import wait_port as _wait_port
from tests.conftest import ROOT, SAMPLE_DATA

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def app_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    if not Path(CHROMIUM).exists():
        pytest.skip("Debian chromium is not installed")
    pytest.importorskip("playwright")
    if not (SAMPLE_DATA / "tasks" / "scraping.yaml").is_file():
        pytest.skip("sample_data is missing")
    tmp = tmp_path_factory.mktemp("app")
    port = _free_port()
    env = dict(os.environ, GTA_APP_TEST_HOOKS="1", GTA_APP_MAX_POINTS="8000", PYTHONUNBUFFERED="1")
    gta = gta_executable()
    log = open(tmp / "app.log", "w")  # noqa: SIM115 - closed below
    proc = subprocess.Popen(
        [
            gta,
            "app",
            "--port",
            str(port),
            "--max-points",
            "8000",
            "--workspace",
            str(tmp / "ws"),
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
        env=env,
        cwd=ROOT,
    )
    try:
        _wait_port(port, proc)
        yield f"http://127.0.0.1:{port}"
    finally:
        stop_app(proc, log, "browser-app.log")


@pytest.fixture(scope="module")
def page(app_url: str, tmp_path_factory: pytest.TempPathFactory):
    from playwright.sync_api import sync_playwright

    ARTIFACTS.mkdir(exist_ok=True)
    profile = tmp_path_factory.mktemp("chromium-profile")
    with sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            str(profile),
            executable_path=CHROMIUM,
            headless=True,
            args=FLAGS,
            viewport={"width": 1280, "height": 800},
        )
        pg = ctx.new_page()
        pg.goto(app_url)
        yield pg
        ctx.close()


def shot(pg, name: str) -> Path:
    path = ARTIFACTS / f"{name}.png"
    pg.screenshot(path=str(path))
    return path


def click_tab(pg, name: str) -> None:
    pg.get_by_role("tab", name=name).click()
    time.sleep(0.3)


def test_page_renders(page) -> None:
    page.wait_for_selector("canvas", timeout=30_000)
    p = probe(page, "ref_screen")
    assert page.get_by_text("Active backbone").count() == 1
    assert 0 < p["ref_screen"][0] < 1 and 0 < p["ref_screen"][1] < 1
    time.sleep(1.5)
    assert shot(page, "01-render").stat().st_size > 10_000


def test_click_on_reference_cloud_adds_keypoint(page) -> None:
    p = probe(page, "ref_screen")
    box = page.locator("canvas").first.bounding_box()
    assert box is not None
    x = box["x"] + p["ref_screen"][0] * box["width"]
    y = box["y"] + p["ref_screen"][1] * box["height"]
    page.mouse.click(x, y)
    p = probe(page, until=lambda d: len(d.get("keypoints", [])) >= 1)
    assert p["keypoints"][0] == "handle"  # the task's first required spatula keypoint
    click_tab(page, "Annotate")
    assert page.get_by_text("Required keypoints", exact=False).count() >= 1
    assert page.get_by_text("neck", exact=False).count() >= 1  # the next one, listed
    shot(page, "02-keypoint")


def test_heatmap_appears_on_target(page) -> None:
    p = probe(page, until=lambda d: d.get("heatmaps", 0) >= 1, timeout=90)
    assert p["heatmap_ms"] is not None and p["heatmap_ms"] < 1000  # loose: this machine is shared
    click_tab(page, "Heatmap")
    assert page.get_by_text("peak cosine", exact=False).count() >= 1
    time.sleep(1.0)
    shot(page, "03-heatmap")


def test_grounded_axes_show(page) -> None:
    click_tab(page, "Annotate")
    page.get_by_role("button", name="Load the reference's keypoints").click()
    probe(page, until=lambda d: len(d.get("keypoints", [])) >= 3)
    click_tab(page, "Grounding")
    page.get_by_role("button", name="Ground task on the targets").click()
    p = probe(page, until=lambda d: d.get("axes", 0) >= 1, timeout=120)
    assert p["axes"] >= 6  # spatula tip_dir, grasp_dir; pan surface_normal, surface_dir, scrape_dir, scrape_side
    assert page.get_by_text("task grounding", exact=False).count() >= 1
    assert page.get_by_text("ForceAlign", exact=False).count() >= 1  # the controllers table
    time.sleep(1.0)
    shot(page, "04-grounding")


def test_preview_plays(page) -> None:
    click_tab(page, "Preview")
    page.get_by_role("button", name="Run rollout").click()
    p1 = probe(page, until=lambda d: d.get("preview_frames", 0) >= 2, timeout=120)
    p2 = probe(page, until=lambda d: d.get("preview_frames", 0) > p1["preview_frames"] + 3, timeout=30)
    assert p2["preview_time"] >= p1["preview_time"]
    assert page.get_by_text("Steps", exact=False).count() >= 1
    for step in ("pregrasp", "grasp", "scrape"):
        assert page.get_by_text(step, exact=True).count() >= 1
    p3 = probe(page, until=lambda d: d.get("tool_moved", 0) > 0.05, timeout=60)
    assert p3["tool_moved"] > 0.05  # the spatula left the table with the gripper
    time.sleep(1.0)
    shot(page, "05-preview")


def _zip(files: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, data in files.items():
            z.writestr(name, data)
    return buf.getvalue()


def test_bad_upload_notifies_and_app_keeps_working(page) -> None:
    click_tab(page, "Scenes")
    frame = SAMPLE_DATA / "spatula" / "target_v0_c0"
    camera = (frame / "camera.json").read_bytes()
    color = (frame / "color.png").read_bytes()
    upload = page.locator('input[type="file"]:not([accept=".json"])').first
    bad = _zip({"color.png": color[:200], "camera.json": camera})  # a truncated PNG
    upload.set_input_files(files=[{"name": "truncated.zip", "mimeType": "application/zip", "buffer": bad}])
    page.get_by_text("Upload failed", exact=False).first.wait_for(timeout=30_000)
    shot(page, "06-bad-upload")
    good = _zip({"color.png": color, "depth.png": (frame / "depth.png").read_bytes(), "camera.json": camera})
    upload.set_input_files(files=[{"name": "good.zip", "mimeType": "application/zip", "buffer": good}])
    page.get_by_text("is ready", exact=False).first.wait_for(timeout=60_000)
    assert page.get_by_text("Uploaded", exact=False).count() >= 1


def test_reconnect_keeps_the_work(page) -> None:
    before = probe(page, until=lambda d: len(d.get("keypoints", [])) >= 3)
    page.reload()
    page.wait_for_selector("canvas", timeout=30_000)
    after = probe(page, until=lambda d: len(d.get("keypoints", [])) >= 3, timeout=60)
    assert after["keypoints"] == before["keypoints"]
    assert after["target"] == before["target"]  # the uploaded target, not the default
