"""Real-browser tests of the first ten minutes: the quick start, a click and a drag on the reference, the target
object picked by click in a two-object scene (the heatmap follows), and the interactive plots.

The app runs on the user's own target frame: a generated scene with two mugs (``tests/scene_files.py``), so
no real data is needed. Clicks go through the canvas at screen positions the test computes from the camera
the app publishes in its probe (``GTA_APP_TEST_HOOKS=1``).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from tests.browser_util import CHROMIUM, click_screen, open_app, probe, serve_app, stop_app
from tests.conftest import SAMPLE_DATA
from tests.test_browser_app import ARTIFACTS, shot

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, np.ndarray]:
    from tests.scene_files import two_object_scene

    return two_object_scene(tmp_path_factory.mktemp("two") / "two_mugs")


@pytest.fixture(scope="module")
def page(scene, tmp_path_factory: pytest.TempPathFactory) -> Iterator[object]:
    if not Path(CHROMIUM).exists():
        pytest.skip("Debian chromium is not installed")
    pytest.importorskip("playwright")
    if not (SAMPLE_DATA / "spatula").is_dir():
        pytest.skip("sample_data is missing")
    from playwright.sync_api import sync_playwright

    tmp = tmp_path_factory.mktemp("app15")
    proc, url, log = serve_app(tmp, "--target", str(scene[0]))
    ARTIFACTS.mkdir(exist_ok=True)
    try:
        with sync_playwright() as p:
            browser, pg = open_app(p, url)
            yield pg
            browser.close()
    finally:
        stop_app(proc, log, "browser-first-view.log")


def _screen(cam: dict, p: np.ndarray) -> tuple[float, float]:
    from scipy.spatial.transform import Rotation

    w, x, y, z = cam["wxyz"]
    R = Rotation.from_quat([x, y, z, w]).as_matrix()
    pc = R.T @ (np.asarray(p, dtype=float) - np.asarray(cam["position"]))
    t = np.tan(cam["fov"] / 2)
    return 0.5 + pc[0] / pc[2] / (2 * t * cam["aspect"]), 0.5 + pc[1] / pc[2] / (2 * t)


def _object_point(scene, k: int) -> np.ndarray:
    """A world point (3,) in the middle of the k-th object of the generated scene."""
    from gta_core.scene import load_frame

    frame = load_frame(scene[0])
    mask = scene[1][k] & frame.valid
    vv, uu = np.nonzero(mask)
    i = int(np.argmin((vv - np.median(vv)) ** 2 + (uu - np.median(uu)) ** 2))
    return frame.lift(np.array([[uu[i], vv[i]]], dtype=float))[0]


def _in_mask(mask: np.ndarray, px: list[float], grow: int = 3) -> bool:
    u, v = int(round(px[0])), int(round(px[1]))
    return bool(mask[max(0, v - grow) : v + grow + 1, max(0, u - grow) : u + grow + 1].any())


def test_first_view_teaches(page) -> None:
    p = probe(page, "ref_screen")
    assert page.get_by_text("Quick start", exact=False).count() >= 1
    assert page.get_by_text("keypoint", exact=False).count() >= 1
    assert page.get_by_text("Place keypoints on the reference", exact=False).count() == 1
    assert page.get_by_role("tab", name="Annotate").get_attribute("aria-selected") == "true"
    tabs = [page.get_by_role("tab", name=n).bounding_box() for n in ("Scenes", "Annotate", "Preview")]
    assert len({round(b["y"]) for b in tabs}) == 1  # one row at 1400 px
    assert p["task"].startswith("(none")  # the user's target shows alone
    assert p["context"] == []
    time.sleep(1.0)
    shot(page, "15-first-view")
    page.get_by_role("button", name="Hide quick start").click()
    page.get_by_text("Place keypoints on the reference", exact=False).wait_for(state="hidden", timeout=10_000)
    page.get_by_role("button", name="Help").last.click()
    page.get_by_role("button", name="Show the quick start").click()
    page.get_by_text("Place keypoints on the reference", exact=False).wait_for(timeout=10_000)


def test_click_places_keypoint_and_drag_moves_it(page) -> None:
    p = probe(page, "ref_screen")
    click_screen(page, p["ref_screen"])
    p = probe(page, until=lambda d: len(d.get("keypoints", [])) >= 1 and d.get("kp_screen"))
    before = p["keypoint_px"][p["keypoints"][0]]
    probe(page, until=lambda d: d.get("heatmaps", 0) >= 1, timeout=90)
    box = page.locator("canvas").first.bounding_box()
    x, y = box["x"] + p["kp_screen"][0] * box["width"], box["y"] + p["kp_screen"][1] * box["height"]
    page.mouse.move(x, y)
    page.mouse.down()
    for i in range(1, 9):
        page.mouse.move(x, y + 2.5 * i)
        time.sleep(0.08)
    page.mouse.up()
    p = probe(page, until=lambda d: d.get("drags", 0) >= 1, timeout=20)
    after = p["keypoint_px"][p["keypoints"][0]]
    assert np.hypot(after[0] - before[0], after[1] - before[1]) > 1.0


def _steady_camera(pg) -> dict:
    """The client camera once it has settled (the first view frames the scene after the page loads)."""
    last = None
    for _ in range(40):
        cam = probe(pg, "camera")["camera"]
        if cam == last:
            return cam
        last = cam
        time.sleep(0.5)
    return last


def test_click_on_an_object_moves_the_heatmap(page, scene) -> None:
    p = probe(page, "ref_screen")
    if not p.get("heatmaps"):  # a heatmap needs a reference keypoint (this test may run alone)
        page.get_by_role("tab", name="Annotate").click()
        page.get_by_role("button", name="Load the reference's keypoints").click()
        probe(page, until=lambda d: len(d.get("keypoints", [])) >= 1 and d.get("heatmaps", 0) >= 1, timeout=90)
    masks = scene[1]
    for k in (1, 0):
        cam = _steady_camera(page)
        p = probe(page)
        kps, n = len(p.get("keypoints", [])), p["heatmaps"]
        click_screen(page, _screen(cam, _object_point(scene, k)))
        p = probe(page, until=lambda d, n=n: d.get("target_object") is not None and d["heatmaps"] > n, timeout=60)
        assert _in_mask(masks[k], p["heatmap_px"]), (k, p["heatmap_px"])
        assert len(p.get("keypoints", [])) == kps  # a click on the target is not a reference keypoint
    shot(page, "15-target-object")


def test_plots_render_and_a_hover_moves_the_time(page) -> None:
    page.get_by_role("tab", name="Preview").click()
    probe(page, until=lambda d: d.get("cell_visible") and d.get("robot_meshes", 0) > 0, timeout=60)
    page.get_by_role("button", name="Run rollout").click()
    probe(page, until=lambda d: d.get("plots", 0) == 4, timeout=180)
    page.wait_for_selector(".js-plotly-plot .main-svg", timeout=30_000)
    page.get_by_role("button", name="Play / pause").click()  # pause: the hover must move the time
    time.sleep(0.5)
    plot = page.locator(".js-plotly-plot").first
    plot.scroll_into_view_if_needed()
    box = plot.bounding_box()
    jumps = probe(page)["jumps"]
    for fx in (0.3, 0.6):
        page.mouse.move(box["x"] + fx * box["width"], box["y"] + 0.45 * box["height"])
        time.sleep(0.4)
    p = probe(page, until=lambda d: d["jumps"] > jumps, timeout=20)
    t1 = p["preview_time"]
    # Each jump redraws the four figures with the time line; a pointer event that lands while Plotly
    # redraws is dropped, so approach the sample the way a hand does (a few moves) and click again
    # if the first click found no hover data. The time must still move to where the click was.
    moved = None
    for attempt in range(4):
        fx = 0.25 - 0.02 * attempt
        for step in (0.06, 0.03, 0.0):
            page.mouse.move(box["x"] + (fx + step) * box["width"], box["y"] + 0.45 * box["height"])
            time.sleep(0.15)
        page.mouse.click(box["x"] + fx * box["width"], box["y"] + 0.45 * box["height"])
        try:
            moved = probe(page, until=lambda d: d["preview_time"] < t1 - 1e-3, timeout=8)
            break
        except AssertionError:
            continue
    assert moved is not None, "neither a hover nor a click on the left of the plot moved the time back"
    p = moved
    assert not p["playing"]
    shot(page, "15-plots")
