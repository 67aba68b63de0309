"""A real browser on an app whose reference is a bare photo (one image file: no depth, no camera).

The photo lies in the scene as an image; one click on it places one keypoint (viser reports a click on the
image twice, as the image's and the scene's, with rays a milliradian apart), and its heatmap lands on the
target's spatula next to the ground-truth keypoint.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.browser_util import (
    CHROMIUM,
    click_screen,
    image_pixel_screen,
    open_app,
    probe,
    serve_app,
    settled_view,
    stop_app,
)
from tests.conftest import SAMPLE_DATA
from tests.test_browser_app import ARTIFACTS, shot

pytestmark = pytest.mark.browser

PHOTO = SAMPLE_DATA / "spatula" / "reference_1" / "color.png"
TARGET = SAMPLE_DATA / "spatula" / "target_v1_c0"


def test_a_click_on_a_photo_reference_places_one_keypoint_and_its_heatmap_finds_the_spatula(tmp_path: Path) -> None:
    if not Path(CHROMIUM).exists():
        pytest.skip("Debian chromium is not installed")
    pytest.importorskip("playwright")
    if not PHOTO.is_file():
        pytest.skip("sample_data is missing")
    from playwright.sync_api import sync_playwright

    from gta_core.scene import load_frame

    proc, url, log = serve_app(tmp_path, "--reference", str(PHOTO), "--target", str(TARGET))
    ARTIFACTS.mkdir(exist_ok=True)
    try:
        with sync_playwright() as p:
            browser, pg = open_app(p, url)
            ready = settled_view(pg)
            assert ready.get("ref_screen") is None  # a photo has no cloud: the image is what one clicks
            neck = json.loads((PHOTO.parent / "keypoints.json").read_text())["keypoints"]["neck"]["pixel"]
            click_screen(pg, image_pixel_screen(ready, neck))
            d = probe(pg, until=lambda d: d.get("heatmaps", 0) >= 1 and d.get("heatmap_px"), timeout=180)
            assert len(d["keypoints"]) == 1, d["keypoints"]
            placed = np.asarray(d["keypoint_px"][d["keypoints"][0]], dtype=float)
            assert np.linalg.norm(placed - neck) < 6.0, (placed, neck)  # the click lands where it was aimed
            gt = json.loads((TARGET / "gt.json").read_text())["keypoints"]["neck"]
            target = load_frame(TARGET)
            hit = target.lift(np.asarray([d["heatmap_px"]], dtype=float))[0]
            assert np.linalg.norm(hit - np.asarray(gt["point"])) < 0.03, (d["heatmap_px"], gt["pixel"])
            shot(pg, "photo-reference")
            browser.close()
    finally:
        stop_app(proc, log, "app-photo.log")
