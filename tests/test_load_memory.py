"""Bounded memory: more uploads than the cache budget holds, on a real ``gta app`` with two browser pages.

The app runs with a small budget (``--cache-mb 16``). Two pages (each its own session) upload
1280x960 RGB-D frames in turn, as zips, the way a user does; each loaded frame is about 9 MB in
memory, so the uploads add up to several times the budget. After every upload the test reads the
server's resident memory (``VmRSS``) and the cache figures the app publishes in its probe
(``GTA_APP_TEST_HOOKS=1``). It checks that:

- the caches never hold more than the budget, and they evicted;
- RSS never grows past the budget plus a fixed overhead (:data:`OVERHEAD_MB`) above what it was
  after the first upload of each page; without the budget the later uploads alone would pass it;
- every session still works: each page shows its own last upload, and one page opens its first
  upload again (evicted long ago, so loaded again from the workspace).

Run as a script for the figures of docs/reliability.md: ``python tests/test_load_memory.py``.
"""

from __future__ import annotations

import io
import json
import os
import re
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if __package__:
    from tests.browser_util import CHROMIUM, FLAGS, free_port, gta_executable, stop_app
    from tests.test_app_util import make_frame_dir
    from tests.test_load_app import LoadRunError, _probe, _wait
else:  # python tests/test_load_memory.py
    sys.path.insert(0, str(ROOT))
    from tests.browser_util import CHROMIUM, FLAGS, free_port, gta_executable, stop_app
    from tests.test_app_util import make_frame_dir
    from tests.test_load_app import LoadRunError, _probe, _wait

CACHE_MB = 16
#: RSS allowed above the budget (viser's upload buffers, the allocator's slack); the frames each tab
#: shows are already in the baseline, taken after each page's first upload.
OVERHEAD_MB = 24
FRAME_SIZE = (1280, 960)
#: One loaded frame in memory: RGB (3 bytes a pixel) and float32 depth (4), MiB (its cloud is small).
FRAME_MB = FRAME_SIZE[0] * FRAME_SIZE[1] * 7 / 2**20


def _rss_mb(pid: int) -> float:
    text = Path(f"/proc/{pid}/status").read_text()
    m = re.search(r"VmRSS:\s+(\d+) kB", text)
    assert m, "no VmRSS in /proc"
    return int(m[1]) / 1024.0


def _frame_zip(workdir: Path) -> bytes:
    d = make_frame_dir(workdir / "big", size=FRAME_SIZE, centre=(0.42, 0.05))
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name in ("color.png", "depth.png", "camera.json"):
            z.write(d / name, name)
    return buf.getvalue()


def _upload(pg, data: bytes, name: str, log_path: Path) -> dict:  # noqa: ANN001 - a Playwright page
    """Upload one frame zip as the page's target; returns the probe once the page shows it."""
    before = _probe(pg).get("target")
    pg.get_by_role("tab", name="Scenes").click()  # the upload lives in the Scenes tab
    pg.locator('input[type="file"]:not([accept=".json"])').first.set_input_files(
        files=[{"name": name, "mimeType": "application/zip", "buffer": data}]
    )
    return _wait(pg, lambda d: str(d.get("target", "")).startswith("upload:") and d["target"] != before, 60, log_path)


def _choose_target(pg, label: str) -> None:  # noqa: ANN001
    """Pick ``label`` in the page's Target dropdown (viser's Mantine select)."""
    row = pg.locator(
        "xpath=//label[normalize-space()='Target']/ancestor::div[contains(@class,'mantine-Flex-root')][1]//input"
    )
    row.first.click()
    pg.get_by_role("option", name=label).click()


def run_memory(workdir: Path, uploads_per_page: int = 4, cache_mb: int = CACHE_MB) -> dict:
    """Start the app with ``--cache-mb cache_mb``, upload from two pages, return the figures."""
    from playwright.sync_api import sync_playwright

    port = free_port()
    data = _frame_zip(workdir)
    log_path = workdir / "app.log"
    env = dict(os.environ, GTA_APP_TEST_HOOKS="1", PYTHONUNBUFFERED="1")
    cmd = [gta_executable(), "app", "--port", str(port), "--workspace", str(workdir / "ws")]
    cmd += ["--cache-mb", str(cache_mb), "--max-points", "2000"]
    log = open(log_path, "w")  # noqa: SIM115 - closed below
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=ROOT)
    url = f"http://127.0.0.1:{port}/"
    try:
        t0 = time.time()
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
            pages = []
            while True:
                if proc.poll() is not None:
                    raise LoadRunError(f"gta app exited: {log_path.read_text()[-2000:]}")
                try:
                    pg = browser.new_context(viewport={"width": 1000, "height": 700}).new_page()
                    pg.goto(url, timeout=5000)
                    pages.append(pg)
                    break
                except Exception:  # noqa: BLE001 - not listening yet
                    if time.time() - t0 > 60:
                        raise
                    time.sleep(0.5)
            pg2 = browser.new_context(viewport={"width": 1000, "height": 700}).new_page()
            pg2.goto(url)
            pages.append(pg2)
            for pg in pages:
                _wait(pg, lambda d: d.get("ref_screen") is not None, 60, log_path)
            # the first upload of each page warms the upload path (zip, PNG decoding, viser's buffers)
            last: list[str] = []
            n = 0
            for pg in pages:
                n += 1
                last.append(_upload(pg, data, f"big{n}.zip", log_path)["target"])
            first_key = last[0]
            rss0 = _rss_mb(proc.pid)
            rss: list[float] = []
            cache: list[dict] = []
            for _ in range(uploads_per_page - 1):
                for i, pg in enumerate(pages):
                    n += 1
                    d = _upload(pg, data, f"big{n}.zip", log_path)
                    last[i] = d["target"]
                    rss.append(_rss_mb(proc.pid))
                    cache.append(d["cache"])
            # every session still works: its own last upload on show, and an evicted upload opens again
            shown = [_probe(pg).get("target") for pg in pages]
            _choose_target(pages[0], "upload 1: big1")
            reopened = _wait(pages[0], lambda d: d.get("target") == first_key, 60, log_path)
            rss.append(_rss_mb(proc.pid))
            browser.close()
        text = log_path.read_text(errors="replace")
        return {
            "cache_mb": cache_mb,
            "frame_px": list(FRAME_SIZE),
            "uploads": n,
            "frame_mb": round(FRAME_MB, 1),
            "uploaded_mb": round(n * FRAME_MB, 1),
            "rss_after_first_uploads_mb": round(rss0, 1),
            "rss_max_mb": round(max(rss), 1),
            "rss_growth_max_mb": round(max(rss) - rss0, 1),
            "rss_growth_mb": [round(x - rss0, 1) for x in rss],
            "cache_used_max_mb": max(c["used_mb"] for c in cache),
            "cache_entries_last": cache[-1]["entries"],
            "evictions": reopened["cache"]["evictions"],
            "targets_shown_ok": shown == last,
            "evicted_upload_reopened": reopened.get("target") == first_key,
            "app_failures": re.findall(r"client \d+: [^:\n]* failed: [^\n]*", text),
            "server_tracebacks": text.count("Traceback (most recent call last)"),
            "seconds": round(time.time() - t0, 1),
        }
    finally:
        stop_app(proc, log, "load-memory.log")


@pytest.mark.browser
@pytest.mark.slow  # about a minute: eight 1280x960 uploads through a real page
def test_uploads_past_the_budget_keep_memory_bounded(tmp_path: Path) -> None:
    if not Path(CHROMIUM).exists():
        pytest.skip("Debian chromium is not installed")
    pytest.importorskip("playwright")
    r = run_memory(tmp_path)
    (ROOT / "test-artifacts").mkdir(exist_ok=True)
    (ROOT / "test-artifacts" / "load-memory.json").write_text(json.dumps(r, indent=2) + "\n")
    print(r)
    assert not r["app_failures"], r
    assert r["cache_used_max_mb"] <= r["cache_mb"] and r["evictions"] > 0, r
    # without the budget, the uploads after the baseline alone would grow RSS past the bound
    assert (r["uploads"] - 2) * r["frame_mb"] > r["cache_mb"] + OVERHEAD_MB, "too few uploads to test the budget"
    assert r["rss_growth_max_mb"] < r["cache_mb"] + OVERHEAD_MB, r
    assert r["targets_shown_ok"] and r["evicted_upload_reopened"], r


if __name__ == "__main__":
    with tempfile.TemporaryDirectory(prefix="gta-mem-") as d:
        res = run_memory(Path(d), uploads_per_page=int(os.environ.get("GTA_MEM_UPLOADS", "4")))
    print(json.dumps(res, indent=2))
