"""Under load: several Playwright pages (one headless Chromium) clicking a real ``gta app`` at once.

The app runs on its default scene (the bundled scraping task: the spatula reference_0 and its
target, the pan as context). Each page is its own browser context, hence its own viser client
and session. Each page clicks the reference cloud at the screen point the app publishes
(``GTA_APP_TEST_HOOKS=1``); one round clicks every page at once, so the server has one heatmap
per page in flight, and a click's latency is click -> that page's probe showing one more heatmap
(a client-observable change). The server's own per-heatmap timing comes from its log
(``heatmap NAME: match X ms, update Y ms (server)``). A side thread checks that the server still
answers HTTP GETs. Isolation: each page's probe shows exactly as many keypoints and heatmaps as
that page's own clicks made. A failure the app reports to a page (a ``... failed`` notification,
also in its log) ends the run at once with that message instead of a timeout. At the end the app
is killed with SIGKILL and every session's autosave must still parse.

Bounded work: one more page, the *extractor*, keeps the server's job queue busy the whole run. It
places one keypoint, then uploads a target frame again and again; each upload is a new catalog
entry, so its features are extracted anew, as a job on the queue (``gta app --workers 1``). An
extraction window runs from the upload to the extractor's probe showing its heatmap. The clicking
pages' features are already extracted, so their clicks bypass the queue: the figures split their
click latencies into those made while an extraction ran and the others.

CI size: ``pytest tests/test_load_app.py`` (3 clients and the extractor, 15 s of clicking, ~80 s in all). The
figures for docs/reliability.md:

    python tests/test_load_app.py --clients 4 --seconds 90 [--out test-artifacts/load.json]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
if __package__:  # under pytest
    from tests.browser_util import CHROMIUM, FLAGS
    from tests.browser_util import free_port as _free_port
else:  # python tests/test_load_app.py
    from browser_util import CHROMIUM, FLAGS  # type: ignore[no-redef]
    from browser_util import free_port as _free_port  # type: ignore[no-redef]
SAMPLE_TASK = ROOT / "sample_data" / "tasks" / "scraping.yaml"
DEFAULT_REFERENCE = "sample:spatula/reference_0"  # the catalog key of the default scene's reference
_HEAT_RE = re.compile(r"heatmap (\S+): match ([\d.]+) ms, update ([\d.]+) ms \(server\)")
# ClientSession.notify logs every notification as "client N: TITLE: BODY"; failures are "... failed".
_FAIL_RE = re.compile(r"client (\d+): ([^:\n]* failed): ([^\n]*)")


class LoadRunError(RuntimeError):
    """The load run could not go on (the app reported a failure, or a page never updated)."""


@dataclass
class ClientStats:
    """One page's counts; ``clicks`` includes its warm-up click."""

    clicks: int = 0
    heatmaps: int = 0
    latencies_ms: list[float] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    isolation_ok: bool = True
    keypoints_seen: int = 0


def _probe(pg) -> dict:  # noqa: ANN001 - a Playwright page
    loc = pg.get_by_text("PROBE ", exact=False)
    try:
        if not loc.count():
            return {}
        return json.loads(loc.first.inner_text(timeout=2000).split("PROBE ", 1)[1])
    except (ValueError, IndexError):
        return {}
    except Exception:  # noqa: BLE001 - a re-render between count() and inner_text()
        return {}


def _app_failures(log_path: Path) -> list[str]:
    """Failure notifications the app sent to any page, from its log ("client N: X failed: why")."""
    try:
        text = log_path.read_text(errors="replace")
    except OSError:
        return []
    return [f"client {m[1]}: {m[2]}: {m[3]}" for m in _FAIL_RE.finditer(text)]


def _wait(pg, cond: Callable[[dict], bool], timeout: float, log_path: Path | None = None) -> dict:  # noqa: ANN001
    """Poll the page's probe until ``cond`` holds; stop early if the app logged a failure."""
    t0 = time.perf_counter()
    last: dict = {}
    while time.perf_counter() - t0 < timeout:
        last = _probe(pg)
        if last and cond(last):
            return last
        if log_path is not None and (fails := _app_failures(log_path)):
            raise LoadRunError(f"the app reported a failure: {fails[0]}; last probe {last}")
        time.sleep(0.02)
    raise LoadRunError(f"probe condition not met in {timeout:.0f} s; last probe {last}")


def _pct(xs: list[float], q: float) -> float | None:
    return float(np.percentile(xs, q)) if xs else None


def _click_ref(pg, probe: dict, rng: np.random.Generator | None = None) -> None:  # noqa: ANN001
    """Click the page's canvas at the reference-cloud point the probe publishes (jittered by <= 2 px)."""
    box = pg.locator("canvas").first.bounding_box()
    if box is None or probe.get("ref_screen") is None:
        raise LoadRunError(f"no canvas or no ref_screen to click (probe {probe})")
    sx, sy = probe["ref_screen"]
    dx, dy = rng.uniform(-2, 2, size=2) if rng is not None else (0.0, 0.0)
    pg.mouse.click(box["x"] + sx * box["width"] + dx, box["y"] + sy * box["height"] + dy)


def _check_isolation(s: ClientStats, probe: dict) -> None:
    """A page holds exactly the keypoints and heatmaps its own clicks made (none of another page's)."""
    kps = probe.get("keypoints", [])
    heat = int(probe.get("heatmaps", 0))
    s.keypoints_seen, s.heatmaps = len(kps), heat
    if len(kps) != s.clicks or heat != s.clicks or len(set(kps)) != len(kps):
        s.isolation_ok = False
        s.errors.append(f"after {s.clicks} own clicks: {heat} heatmaps, {len(kps)} keypoints {kps}")


EXTRACT_FRAME = ROOT / "sample_data" / "spatula" / "target_v0_c0"
_JOB_RE = re.compile(r"job done: (.+?) for client (\d+), waited ([\d.]+) s, ran ([\d.]+) s")


def _frame_zip(frame: Path) -> bytes:
    """A frame directory (color, depth, camera) as the bytes of a zip, the way a user uploads one."""
    import io
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name in ("color.png", "depth.png", "camera.json"):
            z.write(frame / name, name)
    return buf.getvalue()


class Extractor:
    """The page that keeps extractions on the queue (see the module docstring), ``pause_s`` apart."""

    def __init__(self, pg, pause_s: float = 3.0) -> None:  # noqa: ANN001 - a Playwright page
        self.pg = pg
        self.data = _frame_zip(EXTRACT_FRAME)
        self.pause_s = pause_s
        self.uploads = 0
        self.heatmaps = 1  # after its warm-up click
        self.started: float | None = None
        self.next_at = 0.0
        self.windows: list[tuple[float, float]] = []  # (start, end), perf_counter seconds

    def step(self) -> None:
        """Close the running extraction's window once its heatmap shows; start the next after the pause."""
        now = time.perf_counter()
        if self.started is not None:
            d = _probe(self.pg)
            if not d or int(d.get("heatmaps", 0)) <= self.heatmaps:
                return
            self.heatmaps = int(d["heatmaps"])
            self.windows.append((self.started, time.perf_counter()))
            self.started, self.next_at = None, time.perf_counter() + self.pause_s
            return
        if now < self.next_at:
            return
        self.uploads += 1
        self.started = now
        self.pg.get_by_role("tab", name="Scenes").click()  # the upload lives in the Scenes tab
        upload = self.pg.locator('input[type="file"]:not([accept=".json"])').first
        upload.set_input_files(
            files=[{"name": f"t{self.uploads}.zip", "mimeType": "application/zip", "buffer": self.data}]
        )

    def busy(self, t: float) -> bool:
        """Whether an extraction window (done or still running) covers perf_counter time ``t``."""
        if self.started is not None and t >= self.started:
            return True
        return any(a <= t <= b for a, b in self.windows)

    def busy_seconds(self, t0: float, t1: float) -> float:
        """Seconds of [t0, t1] covered by extraction windows."""
        return sum(max(0.0, min(b, t1) - max(a, t0)) for a, b in self.windows)


def run_load(clients: int, seconds: float, workdir: Path, click_timeout: float = 30.0, extract: bool = True) -> dict:
    """Start ``gta app`` on its default scene, drive it with ``clients`` pages (and, with ``extract``, the
    extractor page) for ``seconds``, return the figures."""
    from playwright.sync_api import sync_playwright

    port = _free_port()
    ws = workdir / "ws"
    env = dict(os.environ, GTA_APP_TEST_HOOKS="1", GTA_APP_MAX_POINTS="4000", PYTHONUNBUFFERED="1", GTA_LOG="INFO")
    gta = shutil.which("gta") or str(Path(sys.executable).parent / "gta")
    log_path = workdir / "app.log"
    log = open(log_path, "w")  # noqa: SIM115 - closed below
    t_all = time.perf_counter()
    proc = subprocess.Popen(
        [gta, "app", "--port", str(port), "--workspace", str(ws), "--workers", "1"],
        stdout=log,
        stderr=subprocess.STDOUT,
        env=env,
        cwd=ROOT,
    )
    url = f"http://127.0.0.1:{port}"
    stats = [ClientStats() for _ in range(clients)]
    click_at: list[list[float]] = [[] for _ in range(clients)]  # perf_counter time of each timed click
    http_ms: list[float] = []
    http_errors: list[str] = []
    stop = threading.Event()
    result: dict = {}
    try:
        t0 = time.time()
        while True:
            if proc.poll() is not None:
                raise LoadRunError(f"gta app exited: {log_path.read_text()[-2000:]}")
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
            for _ in range(clients + int(extract)):
                ctx = browser.new_context(viewport={"width": 1000, "height": 700})
                pg = ctx.new_page()
                pg.goto(url)
                pages.append(pg)
            extractor = Extractor(pages.pop()) if extract else None
            for pg in pages + ([extractor.pg] if extractor else []):
                pg.wait_for_selector("canvas", timeout=60_000)
                _wait(pg, lambda d: d.get("ref_screen") is not None, 60, log_path)
            time.sleep(1.0)  # the default camera lands; ref_screen follows the client's camera
            # Warm-up: one click per page, timed apart. The first extracts the shared, cached features
            # (seconds on 2 cores); the others then compute their first heatmap from the cache.
            warm_ms: list[float] = []
            for i, pg in enumerate(pages):
                before = _wait(pg, lambda d: d.get("ref_screen") is not None, 30, log_path)
                t = time.perf_counter()
                _click_ref(pg, before)
                stats[i].clicks += 1
                after = _wait(pg, lambda d: int(d.get("heatmaps", 0)) >= 1, 120, log_path)
                warm_ms.append((time.perf_counter() - t) * 1000)
                _check_isolation(stats[i], after)
            if extractor is not None:  # one keypoint of its own, on the features the warm-up extracted
                before = _wait(extractor.pg, lambda d: d.get("ref_screen") is not None, 30, log_path)
                _click_ref(extractor.pg, before)
                _wait(extractor.pg, lambda d: int(d.get("heatmaps", 0)) >= 1, 60, log_path)
                extractor.step()
            threading.Thread(target=pinger, daemon=True).start()
            rng = np.random.default_rng(0)
            rounds = 0
            t_start = time.perf_counter()
            # Rounds: click every page at once (the server has one heatmap per page in flight), then
            # poll the pages in turn and time each page's click -> its own probe showing the heatmap.
            while time.perf_counter() - t_start < seconds:
                rounds += 1
                clicked: dict[int, float] = {}
                for i, pg in enumerate(pages):
                    try:
                        before = _probe(pg)
                        _click_ref(pg, before, rng)
                        clicked[i] = time.perf_counter()
                        click_at[i].append(clicked[i])
                        stats[i].clicks += 1
                    except Exception as e:  # noqa: BLE001 - count it and go on
                        stats[i].errors.append(f"click: {type(e).__name__}: {str(e)[:200]}")
                pending = dict(clicked)
                while pending:
                    if extractor is not None:
                        extractor.step()
                    for i in list(pending):
                        s = stats[i]
                        d = _probe(pages[i])
                        if d and int(d.get("heatmaps", 0)) >= s.clicks:
                            s.latencies_ms.append((time.perf_counter() - pending.pop(i)) * 1000)
                            _check_isolation(s, d)
                        elif time.perf_counter() - pending[i] > click_timeout:
                            pending.pop(i)
                            s.errors.append(f"no heatmap {click_timeout:.0f} s after click {s.clicks}: probe {d}")
                    if fails := _app_failures(log_path):
                        raise LoadRunError(f"the app reported a failure: {fails[0]}")
                    if any(len(s.errors) > 3 for s in stats):
                        break  # one broken page: stop early, the errors are reported
                if any(len(s.errors) > 3 for s in stats):
                    break
            duration = time.perf_counter() - t_start
            stop.set()
            if extractor is not None:  # let the last extraction finish, so its window closes
                t_end = time.perf_counter()
                while extractor.started is not None and time.perf_counter() - t_end < 60:
                    extractor.step()
                    time.sleep(0.1)
            # the app survives the load: a fresh page still renders
            fresh = browser.new_context().new_page()
            fresh.goto(url)
            fresh.wait_for_selector("canvas", timeout=60_000)
            fresh_probe = _wait(fresh, lambda d: d.get("ref_screen") is not None, 60, log_path)
            fresh_ok = bool(fresh_probe)
            # a new tab is a new session: it starts without any other page's keypoints
            fresh_restored = len(fresh_probe.get("keypoints", []))
            browser.close()
        alive = proc.poll() is None
        # SIGKILL the app: every session's autosave of its work in progress must still parse
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        from app.web.state import ClientState, StateStore

        store = StateStore(ws)
        # per session: None when its session file or its autosave of the reference does not parse
        session_kps: list[int | None] = []
        for f in sorted((ws / "sessions").glob("*.json")):
            kps = store.restore(DEFAULT_REFERENCE, f.stem)
            saved = store.autosave_path(DEFAULT_REFERENCE, f.stem).is_file()
            ok = store.load_session(f.stem, ClientState(0)) and (kps is not None or not saved)
            session_kps.append(len(kps or {}) if ok else None)
        lat = [x for s in stats for x in s.latencies_ms]
        during: list[float] = []
        between: list[float] = []
        for i, s in enumerate(stats):
            for t_click, ms in zip(click_at[i], s.latencies_ms, strict=False):
                (during if extractor is not None and extractor.busy(t_click) else between).append(ms)
        jobs = [(m[1], float(m[3]), float(m[4])) for m in _JOB_RE.finditer(log_path.read_text(errors="replace"))]
        extract_s = [ran for what, waited, ran in jobs if what == "Extracting features"]
        windows = [b - a for a, b in extractor.windows] if extractor is not None else []
        text = log_path.read_text(errors="replace")
        server = [(float(m[2]), float(m[3])) for m in _HEAT_RE.finditer(text)]
        result = {
            "clients": clients,
            "rounds": rounds,
            "duration_s": round(duration, 1),
            "total_s": round(time.perf_counter() - t_all, 1),
            "clicks": sum(s.clicks for s in stats) - clients,
            "warmup_click_ms": warm_ms,
            "heatmaps_observed": len(lat),
            "click_to_heatmap_ms": {"p50": _pct(lat, 50), "p95": _pct(lat, 95), "max": max(lat) if lat else None},
            "clicks_during_extraction": len(during),
            "click_ms_during_extraction": {"p50": _pct(during, 50), "p95": _pct(during, 95)},
            "click_ms_without_extraction": {"p50": _pct(between, 50), "p95": _pct(between, 95)},
            "extractions": len(extractor.windows) if extractor is not None else 0,
            "extraction_busy_fraction": (
                round(extractor.busy_seconds(t_start, t_start + duration) / max(duration, 1e-9), 2)
                if extractor
                else 0.0
            ),
            "extraction_window_s": {"p50": _pct(windows, 50), "max": max(windows) if windows else None},
            "extraction_job_ran_s_max": max(extract_s) if extract_s else None,
            "jobs_done": len(jobs),
            "server_match_ms": {"p50": _pct([a for a, _ in server], 50), "p95": _pct([a for a, _ in server], 95)},
            "server_update_ms": {"p50": _pct([b for _, b in server], 50), "p95": _pct([b for _, b in server], 95)},
            "client_errors": [f"page {i}: {e}" for i, s in enumerate(stats) for e in s.errors],
            "app_failures": _app_failures(log_path),
            "isolation_ok": all(s.isolation_ok for s in stats),
            "per_client_clicks": [s.clicks - 1 for s in stats],
            "per_client_heatmaps": [s.heatmaps for s in stats],
            "per_client_keypoints": [s.keypoints_seen for s in stats],
            "http_requests": len(http_ms) + len(http_errors),
            "http_ms": {"p50": _pct(http_ms, 50), "p95": _pct(http_ms, 95), "max": max(http_ms) if http_ms else None},
            "http_errors": http_errors,
            "server_alive_after": alive,
            "fresh_page_ok": fresh_ok,
            "server_tracebacks": text.count("Traceback"),
            "fresh_page_restored_keypoints": fresh_restored,
            "autosave_after_sigkill": session_kps,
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


def summary(r: dict) -> str:
    """One line of the figures (printed by the test and the script)."""
    c = r["click_to_heatmap_ms"]
    return (
        f"load: {r['clients']} clients, {r['duration_s']} s ({r['total_s']} s in all), {r['clicks']} clicks, "
        f"click->heatmap p50 {c['p50']:.0f} ms p95 {c['p95']:.0f} ms max {c['max']:.0f} ms, "
        f"warm-up {[round(x) for x in r['warmup_click_ms']]} ms, errors {len(r['client_errors'])}, "
        f"HTTP {r['http_requests']} GETs p95 {r['http_ms']['p95'] or 0:.0f} ms, heatmaps per page "
        f"{r['per_client_heatmaps']}, isolation {'ok' if r['isolation_ok'] else 'BROKEN'}; "
        f"{r['extractions']} extractions (busy {r['extraction_busy_fraction']:.0%} of the run), clicks meanwhile "
        f"p50 {r['click_ms_during_extraction']['p50'] or 0:.0f} ms p95 {r['click_ms_during_extraction']['p95'] or 0:.0f}"
        f" ms ({r['clicks_during_extraction']}), otherwise p50 {r['click_ms_without_extraction']['p50'] or 0:.0f} ms"
    )


@pytest.mark.browser
def test_concurrent_clients_get_their_own_heatmaps_fast(tmp_path: Path) -> None:
    if not Path(CHROMIUM).exists():
        pytest.skip("Debian chromium is not installed")
    pytest.importorskip("playwright")
    if not SAMPLE_TASK.is_file():
        pytest.skip("sample_data is missing (the app's default scene)")
    r = run_load(clients=3, seconds=float(os.environ.get("GTA_LOAD_SECONDS", "15")), workdir=tmp_path)
    (ROOT / "test-artifacts").mkdir(exist_ok=True)
    (ROOT / "test-artifacts" / "load-ci.json").write_text(json.dumps(r, indent=2) + "\n")
    print(summary(r))
    assert r["server_alive_after"] and r["fresh_page_ok"], r
    assert not r["client_errors"] and not r["app_failures"], r
    assert r["isolation_ok"], r["client_errors"]
    assert r["server_tracebacks"] == 0, "tracebacks in test-artifacts/load-app.log"
    assert all(h >= 2 for h in r["per_client_heatmaps"]), r  # warm-up + at least one concurrent round
    assert r["heatmaps_observed"] == r["clicks"], r
    # generous: 2 shared cores, 3 software-rendered pages; p95 was 2-4 s idle, 7.7 s with other jobs on the cores
    assert r["click_to_heatmap_ms"]["p50"] < 3_000, r
    assert r["click_to_heatmap_ms"]["p95"] < 10_000, r
    # the server stayed responsive: GETs during the run answered, none slow
    assert r["http_requests"] >= 1 and not r["http_errors"], r
    assert r["http_ms"]["max"] < 5_000, r
    # one session per page (the fresh page too), each autosave parses and holds that page's own clicks
    kps = r["autosave_after_sigkill"]
    assert len(kps) >= r["clients"] and all(n is not None for n in kps), r
    assert sorted(kps, reverse=True)[: r["clients"]] == sorted(r["per_client_keypoints"], reverse=True), r
    assert r["fresh_page_restored_keypoints"] == 0, r  # no client sees another's work
    # bounded work: another client's extractions kept the queue busy, and clicks on extracted features stayed fast
    assert r["extractions"] >= 1 and r["clicks_during_extraction"] >= 3, r
    assert r["click_ms_during_extraction"]["p50"] < 3_000, r


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Drive a real gta app with concurrent Playwright pages.")
    ap.add_argument("--clients", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=90)
    ap.add_argument("--out", type=Path, default=ROOT / "test-artifacts" / "load.json")
    ap.add_argument("--no-extract", action="store_true", help="without the extractor page")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="gta-load-") as d:
        r = run_load(args.clients, args.seconds, Path(d), extract=not args.no_extract)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(r, indent=2) + "\n")
    print(json.dumps(r, indent=2))
    print(summary(r))
    ok = r["isolation_ok"] and not r["client_errors"] and not r["app_failures"] and r["server_alive_after"]
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
