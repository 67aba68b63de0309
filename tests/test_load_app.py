"""Under load: several Playwright pages (one headless Chromium) clicking a real ``gta app`` at once.

Each page is its own browser context (its own viser client). It clicks the reference cloud at the
screen point the app publishes (``GTA_APP_TEST_HOOKS=1``), and times click -> the page's probe showing
one more heatmap (a client-observable change); the server's own per-heatmap timing comes from its log
(``heatmap NAME: match X ms, update Y ms (server)``). Meanwhile a side thread checks that the server
still answers HTTP. Isolation: each page's probe lists exactly the keypoints it placed itself. At the
end the app is killed with SIGKILL and its autosave must still parse.

CI size: ``pytest tests/test_load_app.py`` (3 clients, ~20 s of clicking). The figures for the docs:

    python tests/test_load_app.py --clients 4 --seconds 120 [--out test-artifacts/load.json]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script
    sys.path.insert(0, str(ROOT))

from tests.test_app_util import make_frame_dir  # noqa: E402

CHROMIUM = "/usr/bin/chromium"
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
_HEAT_RE = re.compile(r"heatmap (\S+): match ([\d.]+) ms, update ([\d.]+) ms \(server\)")


@dataclass
class ClientStats:
    clicks: int = 0
    heatmaps: int = 0
    latencies_ms: list[float] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    isolation_ok: bool = True
    keypoints_seen: int = 0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _probe(pg) -> dict:  # noqa: ANN001 - a Playwright page
    loc = pg.get_by_text("PROBE ", exact=False)
    if not loc.count():
        return {}
    try:
        return json.loads(loc.first.inner_text(timeout=2000).split("PROBE ", 1)[1])
    except (ValueError, IndexError):
        return {}
    except Exception:  # noqa: BLE001 - a re-render between count() and inner_text()
        return {}


def _wait(pg, cond, timeout: float) -> dict:  # noqa: ANN001
    t0 = time.perf_counter()
    last: dict = {}
    while time.perf_counter() - t0 < timeout:
        last = _probe(pg)
        if last and cond(last):
            return last
        time.sleep(0.02)
    raise TimeoutError(f"probe condition not met in {timeout:.0f} s; last probe {last}")


def _pct(xs: list[float], q: float) -> float | None:
    return float(np.percentile(xs, q)) if xs else None


def run_load(clients: int, seconds: float, workdir: Path, click_timeout: float = 30.0) -> dict:
    """Start ``gta app``, drive it with ``clients`` pages for ``seconds``, return the figures."""
    from playwright.sync_api import sync_playwright

    ref = make_frame_dir(workdir / "ref", centre=(0.40, 0.18), seed=0)
    tgt = make_frame_dir(workdir / "tgt", centre=(0.42, 0.16), yaw=0.5, seed=1)
    port = _free_port()
    ws = workdir / "ws"
    env = dict(os.environ, GTA_APP_TEST_HOOKS="1", GTA_APP_MAX_POINTS="4000", PYTHONUNBUFFERED="1", GTA_LOG="INFO")
    gta = shutil.which("gta") or str(Path(sys.executable).parent / "gta")
    log_path = workdir / "app.log"
    log = open(log_path, "w")  # noqa: SIM115 - closed below
    proc = subprocess.Popen(
        [gta, "app", "--port", str(port), "--reference", str(ref), "--target", str(tgt), "--workspace", str(ws)],
        stdout=log,
        stderr=subprocess.STDOUT,
        env=env,
        cwd=workdir,
    )
    url = f"http://127.0.0.1:{port}"
    stats = [ClientStats() for _ in range(clients)]
    http_ms: list[float] = []
    http_errors: list[str] = []
    stop = threading.Event()
    result: dict = {}
    try:
        t0 = time.time()
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"gta app exited: {log_path.read_text()[-2000:]}")
            try:  # a real HTTP request (a bare TCP probe makes the websocket layer log a handshake error)
                with urllib.request.urlopen(url, timeout=2) as r:
                    r.read()
                break
            except OSError:
                if time.time() - t0 > 60:
                    raise
                time.sleep(0.3)

        def pinger() -> None:
            while not stop.is_set():
                t = time.perf_counter()
                try:
                    with urllib.request.urlopen(url, timeout=10) as r:
                        r.read()
                    http_ms.append((time.perf_counter() - t) * 1000)
                except Exception as e:  # noqa: BLE001
                    http_errors.append(f"{type(e).__name__}: {e}")
                stop.wait(0.5)

        with sync_playwright() as p:
            browser = p.chromium.launch(
                executable_path=CHROMIUM,
                headless=True,
                args=FLAGS,  # launch() gives the browser a fresh temporary profile of its own
            )
            pages = []
            for _ in range(clients):
                ctx = browser.new_context(viewport={"width": 1000, "height": 700})
                pg = ctx.new_page()
                pg.goto(url)
                pages.append(pg)
            for pg in pages:
                pg.wait_for_selector("canvas", timeout=60_000)
                _wait(pg, lambda d: d.get("ref_screen") is not None, 60)
            time.sleep(1.0)
            # warm-up: one click per page; the first extracts the (shared, cached) features, which can take
            # tens of seconds on 2 cores, so it is timed apart from the steady-state clicks
            warm_ms: list[float] = []
            for i, pg in enumerate(pages):
                before = _probe(pg)
                n0 = int(before.get("heatmaps", 0))
                box = pg.locator("canvas").first.bounding_box()
                sx, sy = before["ref_screen"]
                t = time.perf_counter()
                pg.mouse.click(box["x"] + sx * box["width"], box["y"] + sy * box["height"])
                stats[i].clicks += 1
                _wait(pg, lambda d, n0=n0: int(d.get("heatmaps", 0)) > n0, 240)
                warm_ms.append((time.perf_counter() - t) * 1000)
            threading.Thread(target=pinger, daemon=True).start()
            rng = np.random.default_rng(0)
            t_start = time.perf_counter()
            # Round-robin: Playwright's sync API is single-threaded, so pages take turns; each click's
            # latency is measured on its own page while the other pages' work is still in flight.
            while time.perf_counter() - t_start < seconds:
                for i, pg in enumerate(pages):
                    s = stats[i]
                    try:
                        before = _probe(pg)
                        n0 = int(before.get("heatmaps", 0))
                        k0 = len(before.get("keypoints", []))
                        box = pg.locator("canvas").first.bounding_box()
                        sx, sy = before["ref_screen"]
                        x = box["x"] + sx * box["width"] + rng.uniform(-2, 2)
                        y = box["y"] + sy * box["height"] + rng.uniform(-2, 2)
                        t = time.perf_counter()
                        pg.mouse.click(x, y)
                        s.clicks += 1
                        after = _wait(pg, lambda d, n0=n0: int(d.get("heatmaps", 0)) > n0, click_timeout)
                        s.latencies_ms.append((time.perf_counter() - t) * 1000)
                        s.heatmaps = int(after["heatmaps"])
                        kps = after.get("keypoints", [])
                        s.keypoints_seen = len(kps)
                        # isolation: a page never holds more keypoints than it placed itself
                        if len(kps) > s.clicks or len(kps) < k0 or len(set(kps)) != len(kps):
                            s.isolation_ok = False
                            s.errors.append(f"{len(kps)} keypoints after {s.clicks} own clicks: {kps}")
                    except Exception as e:  # noqa: BLE001 - count it and go on
                        s.errors.append(f"{type(e).__name__}: {str(e)[:200]}")
                    if time.perf_counter() - t_start >= seconds:
                        break
            duration = time.perf_counter() - t_start
            stop.set()
            # the app survives the load: a fresh page still renders
            fresh = browser.new_context().new_page()
            fresh.goto(url)
            fresh.wait_for_selector("canvas", timeout=60_000)
            fresh_probe = _wait(fresh, lambda d: d.get("ref_screen") is not None, 60)
            fresh_ok = bool(fresh_probe)
            # the app restores the reference's autosave on connect: a new tab starts from the work in
            # progress on that reference, whoever made it (recorded, see docs/reliability.md)
            fresh_restored = len(fresh_probe.get("keypoints", []))
            browser.close()
        alive = proc.poll() is None
        # SIGKILL the app: the autosave of the work in progress must still parse
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        from app.web.state import StateStore

        restored = StateStore(ws).restore("cli:reference")
        lat = [x for s in stats for x in s.latencies_ms]
        server = [(float(m[2]), float(m[3])) for m in _HEAT_RE.finditer(log_path.read_text())]
        tracebacks = log_path.read_text().count("Traceback")
        result = {
            "clients": clients,
            "duration_s": round(duration, 1),
            "clicks": sum(s.clicks for s in stats) - clients,
            "warmup_click_ms": warm_ms,
            "heatmaps_observed": len(lat),
            "click_to_heatmap_ms": {"p50": _pct(lat, 50), "p95": _pct(lat, 95), "max": max(lat) if lat else None},
            "server_match_ms": {"p50": _pct([a for a, _ in server], 50), "p95": _pct([a for a, _ in server], 95)},
            "server_update_ms": {"p50": _pct([b for _, b in server], 50), "p95": _pct([b for _, b in server], 95)},
            "client_errors": [e for s in stats for e in s.errors],
            "isolation_ok": all(s.isolation_ok for s in stats),
            "per_client_clicks": [s.clicks - 1 for s in stats],
            "per_client_keypoints": [s.keypoints_seen for s in stats],
            "http_ms": {"p50": _pct(http_ms, 50), "p95": _pct(http_ms, 95), "max": max(http_ms) if http_ms else None},
            "http_errors": http_errors,
            "server_alive_after": alive,
            "fresh_page_ok": fresh_ok,
            "server_tracebacks": tracebacks,
            "fresh_page_restored_keypoints": fresh_restored,
            "autosave_after_sigkill": None if restored is None else len(restored),
        }
    finally:
        stop.set()
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        log.close()
        (ROOT / "test-artifacts").mkdir(exist_ok=True)
        shutil.copy(log_path, ROOT / "test-artifacts" / "load-app.log")
    return result


@pytest.mark.browser
def test_concurrent_clients_get_their_own_heatmaps_fast(tmp_path: Path) -> None:
    if not Path(CHROMIUM).exists():
        pytest.skip("Debian chromium is not installed")
    pytest.importorskip("playwright")
    r = run_load(clients=3, seconds=float(os.environ.get("GTA_LOAD_SECONDS", "20")), workdir=tmp_path)
    (ROOT / "test-artifacts").mkdir(exist_ok=True)
    (ROOT / "test-artifacts" / "load-ci.json").write_text(json.dumps(r, indent=2))
    assert r["server_alive_after"] and r["fresh_page_ok"], r
    assert r["isolation_ok"], r["client_errors"]
    assert not r["client_errors"] and not r["http_errors"], r
    assert r["server_tracebacks"] == 0
    assert all(c >= 2 for c in r["per_client_clicks"]), r
    assert r["heatmaps_observed"] == r["clicks"]
    assert r["click_to_heatmap_ms"]["p95"] < 10_000, r  # generous: 2 shared cores, software WebGL
    assert r["http_ms"]["max"] < 5_000, r
    assert r["autosave_after_sigkill"] is not None and r["autosave_after_sigkill"] >= 1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Drive a real gta app with concurrent Playwright pages.")
    ap.add_argument("--clients", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=120)
    ap.add_argument("--out", type=Path, default=ROOT / "test-artifacts" / "load.json")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="gta-load-") as d:
        r = run_load(args.clients, args.seconds, Path(d))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(r, indent=2) + "\n")
    print(json.dumps(r, indent=2))
    return 0 if r["isolation_ok"] and not r["client_errors"] and r["server_alive_after"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
