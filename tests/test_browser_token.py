"""The access token in a real browser: ``gta app --host 0.0.0.0 --token T`` and headless Chromium.

Without the token the page shows only the "Access token" prompt: no tab of the app. The test reads
every websocket frame the server sends to the page (viser's wire format: two little-endian sizes,
a zstd-compressed msgpack of messages, then raw buffers) and checks that no point cloud, image,
mesh or upload control reached the page before the token, nor after a wrong one. With the token
entered, the full app opens, and the same decoder sees the clouds arrive (so the check can fail). A
second page without the token, open while the first one reloads and opens its session again, gets
none of it either. (Playwright delivers websocket events only while a page call runs, hence the
``wait_for_timeout`` calls.)
Loopback without a token is what tests/test_browser_app.py runs.
"""

from __future__ import annotations

import os
import re
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.browser_util import ARTIFACTS, CHROMIUM, FLAGS, free_port, gta_executable, stop_app, wait_port
from tests.conftest import ROOT, SAMPLE_DATA

pytestmark = pytest.mark.browser

TOKEN = "lab-token-7f3a9c2e"
#: Messages that carry the session's data (scene content, images) or open an upload.
DATA_MESSAGES = {
    "PointCloudMessage",
    "ImageMessage",
    "GuiImageMessage",
    "BackgroundImageMessage",
    "MeshMessage",
    "SkinnedMeshMessage",
    "BatchedMeshesMessage",
    "GaussianSplatsMessage",
    "GuiUploadButtonMessage",
    "GuiTabGroupMessage",
}


def message_types(frame: bytes) -> list[str]:
    """The ``type`` of every viser message in one websocket frame from the server (an empty background
    image, which viser sends when it resets its scene, is ``BackgroundCleared``)."""
    import msgspec
    import zstandard

    raw = int.from_bytes(frame[:8], "little")
    size = int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16 : 16 + size], max_output_size=raw)
    data = msgspec.msgpack.decode(inner)
    out = []
    for m in data.get("messages", []):
        if not isinstance(m, dict):
            continue
        kind = str(m.get("type", "?"))
        if kind == "BackgroundImageMessage" and m.get("rgb_data") is None and m.get("depth_data") is None:
            kind = "BackgroundCleared"  # viser's own reset at start-up: no image in it
        out.append(kind)
    return out


@pytest.fixture(scope="module")
def gated_app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Path]]:
    if not Path(CHROMIUM).exists():
        pytest.skip("Debian chromium is not installed")
    pytest.importorskip("playwright")
    if not (SAMPLE_DATA / "tasks" / "scraping.yaml").is_file():
        pytest.skip("sample_data is missing")
    tmp = tmp_path_factory.mktemp("gated")
    port = free_port()
    env = dict(os.environ, GTA_APP_TEST_HOOKS="1", PYTHONUNBUFFERED="1")
    env.pop("GTA_APP_TOKEN", None)
    log_path = tmp / "app.log"
    log = open(log_path, "w")  # noqa: SIM115 - closed below
    cmd = [gta_executable(), "app", "--host", "0.0.0.0", "--port", str(port), "--token", TOKEN]
    cmd += ["--max-points", "3000", "--workspace", str(tmp / "ws")]
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=ROOT)
    try:
        wait_port(port, proc)
        yield f"http://127.0.0.1:{port}/", log_path
    finally:
        stop_app(proc, log, "browser-token.log")


def _serving_line(log_path: Path, timeout: float = 30.0) -> str:
    t0 = time.time()
    while time.time() - t0 < timeout:
        m = re.search(r"GTA Studio serving on .*", log_path.read_text(errors="replace"))
        if m:
            return m.group(0)
        time.sleep(0.2)
    raise AssertionError("no serving line in the app's output")


def _field(pg):  # noqa: ANN001, ANN202 - a Playwright page and locator
    """The text input of the "Access token" row (viser labels it without ``id``/``for`` pairing)."""
    return pg.locator(
        "xpath=//label[normalize-space()='Access token']/ancestor::div[contains(@class,'mantine-Flex-root')][1]//input"
    )


def click_tab(pg, name: str) -> None:  # noqa: ANN001
    pg.get_by_role("tab", name=name).click()


def _enter(pg, token: str) -> None:  # noqa: ANN001 - a Playwright page
    field = _field(pg)
    field.fill(token)
    field.press("Tab")  # the value reaches the server on change
    pg.wait_for_timeout(600)
    pg.get_by_role("button", name="Enter").click()


def test_the_app_shows_nothing_before_the_token(gated_app: tuple[str, Path]) -> None:
    from playwright.sync_api import sync_playwright

    url, log_path = gated_app
    line = _serving_line(log_path)
    assert line.startswith("GTA Studio serving on http://0.0.0.0:") and line.endswith(f"(access token: {TOKEN})")
    frames: list[bytes] = []
    lock = threading.Lock()

    def on_ws(ws) -> None:  # noqa: ANN001
        def got(payload) -> None:  # noqa: ANN001
            if isinstance(payload, (bytes, bytearray)):
                with lock:
                    frames.append(bytes(payload))

        ws.on("framereceived", got)

    def types_so_far() -> set[str]:
        with lock:
            return {t for f in frames for t in message_types(f)}

    ARTIFACTS.mkdir(exist_ok=True)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
        pg = browser.new_context(viewport={"width": 1200, "height": 800}).new_page()
        pg.on("websocket", on_ws)
        pg.goto(url)
        _field(pg).wait_for(timeout=60_000)
        assert pg.get_by_role("button", name="Enter").count() == 1
        pg.wait_for_timeout(3000)  # anything else the server would send has arrived (events flow while waiting)
        pg.screenshot(path=str(ARTIFACTS / "token-01-prompt.png"))
        for tab in ("Scenes", "Annotate", "Heatmap", "Grounding", "Preview"):
            assert pg.get_by_role("tab", name=tab).count() == 0, f"tab {tab} shown before the token"
        before = types_so_far()
        assert frames and "GuiTextMessage" in before, before  # the decoder reads the prompt itself
        assert not before & DATA_MESSAGES, f"data reached the page before the token: {before & DATA_MESSAGES}"

        _enter(pg, "not-the-token")
        pg.get_by_text("Wrong token", exact=False).first.wait_for(timeout=20_000)
        pg.wait_for_timeout(1000)
        assert not types_so_far() & DATA_MESSAGES
        assert pg.get_by_role("tab", name="Scenes").count() == 0
        _enter(pg, TOKEN)
        pg.get_by_role("tab", name="Scenes").wait_for(timeout=60_000)
        for tab in ("Annotate", "Heatmap", "Grounding", "Preview"):
            pg.get_by_role("tab", name=tab).wait_for(timeout=30_000)
        assert pg.get_by_text("Access token").count() == 0  # the prompt is gone
        t0 = time.time()
        while "PointCloudMessage" not in types_so_far():
            assert time.time() - t0 < 60, f"no cloud after the token: {types_so_far()}"
            pg.wait_for_timeout(300)
        assert {"ImageMessage", "GuiTabGroupMessage", "GuiUploadButtonMessage"} <= types_so_far()
        pg.get_by_text("PROBE ", exact=False).first.wait_for(state="attached", timeout=60_000)
        pg.screenshot(path=str(ARTIFACTS / "token-02-open.png"))
        # A second browser without the token, while the first works: it gets none of the first one's data.
        other_frames: list[bytes] = []
        pg2 = browser.new_context(viewport={"width": 1200, "height": 800}).new_page()
        pg2.on("websocket", lambda ws: ws.on("framereceived", lambda b: other_frames.append(bytes(b))))
        pg2.goto(url)
        _field(pg2).wait_for(timeout=60_000)
        click_tab(pg, "Scenes")
        pg.reload()  # the first page opens its session again (new scene messages to it) meanwhile
        _field(pg).wait_for(timeout=60_000)
        _enter(pg, TOKEN)
        pg.get_by_role("tab", name="Scenes").wait_for(timeout=60_000)
        pg2.wait_for_timeout(3000)
        other = {t for f in other_frames for t in message_types(f)}
        assert other_frames and "GuiTextMessage" in other
        assert not other & DATA_MESSAGES, f"another client's data reached a page without the token: {other}"
        browser.close()
    text = log_path.read_text(errors="replace")
    assert "gave a wrong token" in text and "gave the right token" in text
    assert "not-the-token" not in text and text.count(TOKEN) == 1  # only the serving line shows it
