"""Retake the README's four quick-start screenshots from a running app (headless Debian Chromium).

    python tests/screenshots.py [--out static/screenshots]

It starts ``gta app`` on the bundled scraping scene with the test probe on, walks the four steps as a new
user would (one real click on the reference, the heatmap, grounding, the rollout paused mid-way with the
robot in view), and writes ``step1-keypoints.png`` ... ``step4-preview.png``. Then it starts the app on a bare
photo reference (``sample_data/spatula/reference_1/color.png``: one image, no depth, no camera), clicks the
spatula's neck on it and writes ``photo-reference.png`` with the heatmap on the target. Not a test: the browser
tests check the same steps; this only takes the pictures.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.browser_util import (  # noqa: E402
    click_screen,
    image_pixel_screen,
    open_app,
    probe,
    serve_app,
    settled_view,
)

ROOT = Path(__file__).resolve().parents[1]


def _close_notifications(pg) -> None:
    for button in pg.locator(".mantine-Notification-closeButton").all():
        try:
            button.click(timeout=1000)
        except Exception:  # noqa: BLE001 - a notification may close itself meanwhile
            pass
    time.sleep(0.3)


def _hide_probe(pg) -> None:
    pg.evaluate(
        "() => document.querySelectorAll('p, div').forEach(e => {"
        " if (e.childElementCount === 0 && e.textContent.startsWith('PROBE ')) e.style.display = 'none'; })"
    )


def _shot(pg, path: Path) -> None:
    _close_notifications(pg)
    _hide_probe(pg)
    time.sleep(1.0)
    pg.screenshot(path=str(path))
    print("wrote", path)


def _serve(*extra: str) -> tuple[subprocess.Popen, str, object]:
    return serve_app(Path(tempfile.mkdtemp(prefix="gta-shots-")), *extra, max_points=20000)


def take_photo(out: Path) -> None:
    """``photo-reference.png``: a click on a bare photo reference and its heatmap on the target."""
    import json

    from playwright.sync_api import sync_playwright

    photo = ROOT / "sample_data" / "spatula" / "reference_1" / "color.png"
    proc, url, log = _serve("--reference", str(photo), "--target", str(photo.parents[1] / "target_v1_c0"))
    try:
        with sync_playwright() as p:
            browser, pg = open_app(p, url)
            d = settled_view(pg)
            neck = json.loads((photo.parent / "keypoints.json").read_text())["keypoints"]["neck"]["pixel"]
            click_screen(pg, image_pixel_screen(d, neck))
            probe(pg, until=lambda d: d.get("heatmaps", 0) >= 1, timeout=180)
            pg.get_by_role("tab", name="Heatmap").click()
            _shot(pg, out / "photo-reference.png")
            browser.close()
    finally:
        proc.terminate()
        proc.wait(10)
        log.close()


def take(out: Path) -> None:
    from playwright.sync_api import sync_playwright

    out.mkdir(parents=True, exist_ok=True)
    proc, url, log = _serve()
    try:
        with sync_playwright() as p:
            browser, pg = open_app(p, url)
            d = probe(pg, until=lambda d: d.get("ref_screen"), timeout=120)
            time.sleep(2.0)
            click_screen(pg, d["ref_screen"])
            probe(pg, until=lambda d: d.get("keypoints") and d.get("heatmaps", 0) >= 1, timeout=120)
            _shot(pg, out / "step1-keypoints.png")
            pg.get_by_role("tab", name="Heatmap").click()
            _shot(pg, out / "step2-heatmap.png")
            pg.get_by_role("tab", name="Annotate").click()
            pg.get_by_role("button", name="Load the reference's keypoints").click()
            probe(pg, until=lambda d: len(d.get("keypoints", [])) >= 3, timeout=120)
            pg.get_by_role("tab", name="Grounding").click()
            probe(pg, until=lambda d: d.get("robot_meshes", 0) > 0, timeout=120)
            pg.get_by_role("button", name="Ground task on the targets").click()
            probe(pg, until=lambda d: d.get("axes", 0) >= 1, timeout=120)
            _shot(pg, out / "step3-grounding.png")
            pg.get_by_role("tab", name="Preview").click()
            pg.get_by_role("button", name="Run rollout").click()
            probe(pg, until=lambda d: d.get("tool_moved", 0) > 0.05 and d.get("plots", 0) == 4, timeout=240)
            pg.get_by_role("button", name="Play / pause").click()
            pg.get_by_role("button", name="Hide quick start").click()
            pg.locator(".js-plotly-plot").first.scroll_into_view_if_needed()
            _shot(pg, out / "step4-preview.png")
            browser.close()
    finally:
        proc.terminate()
        proc.wait(10)
        log.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "static" / "screenshots")
    out = ap.parse_args().out
    take(out)
    take_photo(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
