"""Real-browser test: ``gta app --urdf FILE`` draws the loaded description's own meshes (a package:// STL)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.browser_util import CHROMIUM, open_app, probe, serve_app, stop_app

pytestmark = pytest.mark.browser


def test_app_urdf_shows_its_meshes(tmp_path: Path) -> None:
    if not Path(CHROMIUM).exists():
        pytest.skip("Debian chromium is not installed")
    pytest.importorskip("playwright")
    from playwright.sync_api import sync_playwright

    from tests.robot_files import renamed_cell

    urdf, pkg_path = renamed_cell(tmp_path)
    proc, url, log = serve_app(tmp_path, "--urdf", str(urdf), "--package-path", str(pkg_path), "--tcp-link", "my_tcp")
    try:
        with sync_playwright() as p:
            browser, pg = open_app(p, url)
            probe(pg, "ref_screen")
            pg.get_by_role("tab", name="Grounding").click()
            d = probe(pg, until=lambda d: d.get("robot_meshes", 0) > 0, timeout=60)
            assert 12 in d["robot_faces"]  # the package's STL cube, drawn from the loaded description
            browser.close()
    finally:
        stop_app(proc, log)
