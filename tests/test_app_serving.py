"""Serving the app on a lab network: the access token, the job queue and the memory budget, unit by unit.

The browser side (a real page behind the token, the websocket checked) is tests/test_browser_token.py;
the figures under load are tests/test_load_app.py.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from app.web import access
from app.web.access import AccessGate, choose_token, is_loopback
from app.web.catalog import Catalog
from app.web.jobs import CANCELLED, DONE, QUEUED, RUNNING, JobQueue
from app.web.memory import MIB, ByteBudget, deep_nbytes
from app.web.server import AppConfig, ClientSession, GTAApp
from gta_core.errors import GTAError
from tests.test_app_panels import FakeClient
from tests.test_app_util import make_frame_dir

TOKEN = "s3cret-lab-token"

# ---------------------------------------------------------------------- the token


@pytest.mark.parametrize(
    ("host", "loop"), [("127.0.0.1", True), ("localhost", True), ("::1", True), ("0.0.0.0", False), ("10.0.0.5", False)]
)
def test_loopback_hosts(host: str, loop: bool) -> None:
    assert is_loopback(host) is loop


def test_token_choice_follows_flag_then_env_then_random() -> None:
    assert choose_token("127.0.0.1", None, False, {}).token is None  # loopback: as before, no token
    rnd = choose_token("0.0.0.0", None, False, {})
    assert rnd.source == "random" and len(rnd.token or "") == 64 and int(rnd.token or "", 16) >= 0  # 32 bytes, hex
    assert choose_token("0.0.0.0", None, False, {}).token != rnd.token
    assert choose_token("0.0.0.0", None, False, {"GTA_APP_TOKEN": TOKEN}) == access.TokenChoice(TOKEN, "GTA_APP_TOKEN")
    assert choose_token("0.0.0.0", "flag-token-1", False, {"GTA_APP_TOKEN": TOKEN}).token == "flag-token-1"
    assert choose_token("127.0.0.1", TOKEN, False, {}).token == TOKEN  # asked for on loopback: honoured
    assert choose_token("0.0.0.0", None, True, {"GTA_APP_TOKEN": TOKEN}).token is None
    with pytest.raises(GTAError, match="contradict"):
        choose_token("0.0.0.0", TOKEN, True, {})
    with pytest.raises(GTAError, match="at least 8"):
        choose_token("0.0.0.0", "short", False, {})


def test_no_token_beyond_loopback_warns_loudly() -> None:
    out: list[str] = []
    access.warn_no_token("0.0.0.0", out.append)
    assert "WARNING" in out[0] and "ANYONE" in out[0] and "ssh -L" in out[0]
    out.clear()
    access.warn_no_token("127.0.0.1", out.append)
    assert out == []


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_five_wrong_attempts_then_one_try_every_two_seconds(caplog: pytest.LogCaptureFixture) -> None:
    clock = FakeClock()
    gate = AccessGate(TOKEN, clock=clock)
    caplog.set_level(logging.INFO, logger="gta.app")
    for i in range(5):  # five wrong ones at full speed
        res = gate.attempt("10.0.0.9", f"wrong-{i}")
        assert not res.ok
    assert res.wait_s == pytest.approx(2.0)
    clock.t += 0.5
    soon = gate.attempt("10.0.0.9", TOKEN)  # even the right token is refused unchecked when too soon
    assert not soon.ok and soon.wait_s == pytest.approx(1.5) and "wait" in soon.message
    assert gate.attempt("10.0.0.7", TOKEN).ok  # another client is not slowed down
    clock.t += 1.6
    assert not gate.attempt("10.0.0.9", "wrong-again").ok  # a try per 2 s: checked, wrong
    clock.t += 1.0
    assert not gate.attempt("10.0.0.9", TOKEN).ok  # 1 s after the last try: too soon
    clock.t += 1.0
    assert gate.attempt("10.0.0.9", TOKEN).ok  # 2 s after it: checked, right
    assert gate.attempt("10.0.0.9", "wrong").wait_s == 0.0  # a success forgives the past
    text = caplog.text
    assert "wrong token" in text and "right token" in text and "too soon" in text
    assert TOKEN not in text and "wrong-0" not in text  # attempts are logged, tokens never


def test_tokens_are_compared_in_constant_time(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[tuple[bytes, bytes]] = []
    real = access.hmac.compare_digest

    def spy(a: bytes, b: bytes) -> bool:
        calls.append((a, b))
        return real(a, b)

    monkeypatch.setattr(access.hmac, "compare_digest", spy)
    assert AccessGate(TOKEN).attempt("x", TOKEN).ok
    assert calls == [(TOKEN.encode(), TOKEN.encode())]


def test_without_a_token_everyone_is_let_in() -> None:
    gate = AccessGate(None)
    assert not gate.required and gate.attempt("x", "").ok


def _gated_app(tmp_path: Path, token: str | None, cache_mb: float = 64) -> GTAApp:
    (tmp_path / "empty").mkdir(exist_ok=True)
    cfg = AppConfig(port=0, sample_root=tmp_path / "empty", workspace=tmp_path / "ws", backbone="geometry")
    cfg.token, cfg.cache_mb = token, cache_mb
    gta = GTAApp(cfg)
    gta.catalog.add_dir("ref_a", make_frame_dir(tmp_path / "ref_a", centre=(0.40, 0.18)), "reference", "ref_a")
    gta.catalog.add_dir("tgt_a", make_frame_dir(tmp_path / "tgt_a", centre=(0.45, 0.05)), "target", "tgt_a")
    return gta


def test_a_gated_session_builds_nothing_until_the_right_token(tmp_path: Path) -> None:
    gta = _gated_app(tmp_path, TOKEN)
    try:
        client = FakeClient(gta.server, client_id=3)
        sess = ClientSession(gta, client)  # type: ignore[arg-type]
        gta.sessions[3] = sess
        assert sess.prompt is not None and sess.panels == [] and sess.ctx is None
        assert client.scene.nodes == {} and sess.state.token == ""  # no scene, no session claimed
        assert sess.prompt.field.label == "Access token" and sess.prompt.button.label == "Enter"
        with pytest.raises(GTAError, match="access token"):
            sess.background("Grounding", lambda: None)  # no compute either
        assert not sess.prompt.submit("not-the-token")
        assert "Wrong token" in sess.prompt.note.content and sess.panels == []
        assert sess.prompt.submit(TOKEN)
        assert [type(p).__name__ for p in sess.panels][0] == "ScenesPanel" and sess.prompt is None
        assert client.scene.under("/target"), "the app opened with its scene"
    finally:
        gta.sessions.clear()
        gta.jobs.shutdown(wait=True)
        gta.server.stop()


def test_loopback_session_opens_at_once(tmp_path: Path) -> None:
    gta = _gated_app(tmp_path, None)
    try:
        sess = ClientSession(gta, FakeClient(gta.server, client_id=4))  # type: ignore[arg-type]
        assert sess.prompt is None and len(sess.panels) == 5
        assert gta.serving_line() == f"GTA Studio serving on http://127.0.0.1:{gta.server.get_port()}/"
        gta.cfg.host = "0.0.0.0"
        assert gta.serving_line().endswith("(NO access token: anyone who reaches this port can use the app)")
        gta.cfg.token, gta.cfg.token_source = TOKEN, "--token"
        assert gta.serving_line().endswith(f"/ (access token: {TOKEN})")
        gta.cfg.token_source = "GTA_APP_TOKEN"  # a token from the environment stays out of the logs
        assert gta.serving_line().endswith("(access token: from GTA_APP_TOKEN)")
    finally:
        gta.jobs.shutdown(wait=True)
        gta.server.stop()


def test_cli_refuses_contradicting_token_flags(capsys: pytest.CaptureFixture[str]) -> None:
    from app.cli import main

    assert main(["app", "--host", "0.0.0.0", "--token", TOKEN, "--no-token"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("error:") and "contradict" in err[-1]
    assert main(["app", "--cache-mb", "1"]) == 2
    assert main(["app", "--workers", "0"]) == 2


# ---------------------------------------------------------------------- the queue


class Gate:
    """Jobs that block until released, recording what ran."""

    def __init__(self) -> None:
        self.started: list[str] = []
        self.events: dict[str, threading.Event] = {}
        self.lock = threading.Lock()

    def job(self, name: str):  # noqa: ANN201
        ev = self.events.setdefault(name, threading.Event())

        def run() -> None:
            with self.lock:
                self.started.append(name)
            assert ev.wait(10), f"{name} never released"

        return run


def _until(cond, timeout: float = 5.0) -> None:  # noqa: ANN001
    t0 = time.time()
    while not cond():
        assert time.time() - t0 < timeout, "condition never held"
        time.sleep(0.005)


def test_one_running_job_per_client_and_places_in_line() -> None:
    q = JobQueue(workers=2)
    g = Gate()
    seen: dict[str, list[tuple[str, int]]] = {}

    def watch(name: str):  # noqa: ANN202
        return lambda j: seen.setdefault(name, []).append((j.state, j.position))

    try:
        a1 = q.submit("A", "a1", g.job("a1"), watch("a1"))
        _until(lambda: a1.state == RUNNING)
        a2 = q.submit("A", "a2", g.job("a2"), watch("a2"))
        b1 = q.submit("B", "b1", g.job("b1"), watch("b1"))
        _until(lambda: b1.state == RUNNING)
        # two workers, but A has one running already: a2 waits although a worker... is busy with b1
        assert a2.state == QUEUED and a2.position == 1
        c1 = q.submit("C", "c1", g.job("c1"), watch("c1"))
        assert c1.position == 2 and q.snapshot()["queued"] == [["A", "a2", 1], ["C", "c1", 2]]
        g.events["b1"].set()  # a worker frees up: a2 cannot start (A still runs a1), so c1 goes first
        _until(lambda: c1.state == RUNNING)
        assert a2.state == QUEUED and a2.position == 1
        assert g.started == ["a1", "b1", "c1"]
        g.events["a1"].set()
        g.events["c1"].set()
        _until(lambda: a2.state == RUNNING)
        g.events["a2"].set()
        assert q.idle(5)
        assert all(j.state == DONE for j in (a1, a2, b1, c1))
        assert ("queued", 2) in seen["c1"] and seen["c1"][-1] == (DONE, 0)  # every change was reported
        assert seen["a2"][0] == (QUEUED, 1) and (RUNNING, 0) in seen["a2"]
    finally:
        for ev in g.events.values():
            ev.set()
        q.shutdown(wait=True)


def test_a_client_that_leaves_cancels_its_queued_jobs() -> None:
    q = JobQueue(workers=1)
    g = Gate()
    try:
        b1 = q.submit("B", "b1", g.job("b1"))
        _until(lambda: b1.state == RUNNING)
        a1 = q.submit("A", "a1", g.job("a1"))
        a2 = q.submit("A", "a2", g.job("a2"))
        c1 = q.submit("C", "c1", g.job("c1"))
        assert (a1.position, a2.position, c1.position) == (1, 2, 3)
        assert q.cancel_owner("A") == 2
        assert a1.state == a2.state == CANCELLED and a1.wait(0) and c1.position == 1  # c1 moved up
        assert q.cancel_owner("B") == 0 and b1.cancelled  # the running job is told to stop
        g.events["b1"].set()
        _until(lambda: c1.state == RUNNING)
        g.events["c1"].set()
        assert q.idle(5)
        assert g.started == ["b1", "c1"] and b1.state == CANCELLED and c1.state == DONE
    finally:
        for ev in g.events.values():
            ev.set()
        q.shutdown(wait=True)


def test_a_failing_job_keeps_the_worker() -> None:
    q = JobQueue(workers=1)
    try:
        bad = q.submit("A", "bad", lambda: 1 / 0)
        good = q.submit("A", "good", lambda: None)
        assert good.wait(5) and bad.state == DONE and isinstance(bad.error, ZeroDivisionError)
    finally:
        q.shutdown(wait=True)


def test_session_jobs_go_through_the_queue_and_leave_with_the_client(tmp_path: Path) -> None:
    gta = _gated_app(tmp_path, None)
    release = threading.Event()
    try:
        a = ClientSession(gta, FakeClient(gta.server, client_id=1))  # type: ignore[arg-type]
        b = ClientSession(gta, FakeClient(gta.server, client_id=2))  # type: ignore[arg-type]
        gta.sessions.update({1: a, 2: b})
        first = b.background("Grounding", release.wait, 10)
        _until(lambda: first.state == RUNNING)
        ran: list[str] = []
        queued = a.background("Extracting features", ran.append, "a")
        assert queued.state == QUEUED and queued.position == 1
        assert a.ctx is not None and "place 1 in the queue" in a.ctx.status.busy_md.content
        assert a.ctx.status.progress.visible
        gta._on_disconnect(a.client)  # type: ignore[arg-type]
        assert queued.state == CANCELLED
        release.set()
        assert gta.jobs.idle(10) and ran == []
        assert b.ctx is not None and not b.ctx.status.progress.visible  # idle again once its job ended
    finally:
        release.set()
        gta.sessions.clear()
        gta.jobs.shutdown(wait=True)
        gta.server.stop()


# ---------------------------------------------------------------------- the memory budget


def test_budget_evicts_least_recently_used_by_bytes() -> None:
    b = ByteBudget(10 * MIB)
    mb = np.zeros(MIB, dtype=np.uint8)
    b.put(("features", "a"), mb.copy())
    b.put(("frame", "b"), np.zeros(4 * MIB, np.uint8))
    b.put(("robot", "c"), np.zeros(4 * MIB, np.uint8))
    assert b.used_bytes == 9 * MIB and b.evictions == 0
    assert b.get(("features", "a")) is not None  # a is now the most recently used
    b.put(("frame", "d"), np.zeros(3 * MIB, np.uint8))  # needs 2 MB more: b (the oldest) goes
    assert b.keys() == [("robot", "c"), ("features", "a"), ("frame", "d")]
    assert b.used_bytes == 8 * MIB <= b.max_bytes and b.evictions == 1
    assert b.stats()["by_kind"] == {"robot": 4.0, "features": 1.0, "frame": 3.0}
    big = np.zeros(11 * MIB, np.uint8)
    assert b.put(("frame", "huge"), big) is big and ("frame", "huge") not in b  # returned, never kept
    b.put(("robot", "c"), np.zeros(MIB, np.uint8))  # replacing an entry frees its old size
    assert b.used_bytes == 5 * MIB


def test_deep_nbytes_counts_each_buffer_once() -> None:
    a = np.zeros((100, 100), np.float32)
    obj = {"a": a, "view": a[10:], "again": [a, (a.T,)], "b": b"12345", "n": 3}
    assert deep_nbytes(obj) == a.nbytes + 5
    torch = pytest.importorskip("torch")
    assert deep_nbytes([torch.zeros(10, dtype=torch.float64)]) == 80


def test_catalog_frames_share_the_budget_and_reload_after_eviction(tmp_path: Path) -> None:
    dirs = [make_frame_dir(tmp_path / f"f{i}", centre=(0.40 + 0.01 * i, 0.0)) for i in range(4)]
    probe = Catalog(None)
    probe.add_dir("x", dirs[0])
    one = deep_nbytes(probe.get("x"))
    budget = ByteBudget(int(2.5 * one))  # two frames fit, not three
    cat = Catalog(None, budget=budget)
    for i, d in enumerate(dirs):
        cat.add_dir(f"k{i}", d)
        assert cat.get(f"k{i}").entry.key == f"k{i}"
        assert budget.used_bytes <= budget.max_bytes
    assert budget.keys("frame") == [("frame", "k2"), ("frame", "k3")] and budget.evictions == 2
    again = cat.get("k0")  # evicted: loaded again from its directory, same data
    assert np.array_equal(again.frame.color, probe.get("x").frame.color)
    assert budget.keys("frame") == [("frame", "k3"), ("frame", "k0")]


def test_a_budget_smaller_than_one_feature_pair_still_draws_the_heatmap_once(tmp_path: Path) -> None:
    gta = _gated_app(tmp_path, None, cache_mb=0.01)  # 10 kB: no frame and no feature pair is ever kept
    submitted: list[str] = []
    real_submit = gta.jobs.submit

    def counting_submit(owner, what, fn, on_change=None):  # noqa: ANN001, ANN202
        submitted.append(what)
        return real_submit(owner, what, fn, on_change)

    gta.jobs.submit = counting_submit  # type: ignore[method-assign]
    try:
        sess = ClientSession(gta, FakeClient(gta.server, client_id=6))  # type: ignore[arg-type]
        gta.sessions[6] = sess
        assert sess.ctx is not None and sess.ctx.frames.ref is not None
        name, kp = next(iter(sess.ctx.frames.ref.gt["keypoints"].items()))
        sess.panels[1].place_keypoint(np.asarray(kp["pixel"], dtype=np.float64))  # type: ignore[attr-defined]
        assert gta.jobs.idle(60)
        assert submitted == ["Extracting features"], submitted  # drawn from the job's own pair: no loop
        assert sess.panels[2].count == 1  # type: ignore[attr-defined]
        assert gta.cache.used_bytes == 0 and len(gta.cache) == 0
    finally:
        gta.sessions.clear()
        gta.jobs.shutdown(wait=True)
        gta.server.stop()


def test_the_robot_description_lives_in_the_budget_and_comes_back_after_eviction(tmp_path: Path) -> None:
    gta = GTAApp(AppConfig(port=0, workspace=tmp_path / "ws", backbone="geometry", cache_mb=16))
    try:
        urdf = gta.urdf
        assert urdf is not None and ("robot", "display") in gta.cache
        assert gta.cache.stats()["by_kind"]["robot"] > 0
        gta.cache.discard(("robot", "display"))  # as an eviction would
        again = gta.urdf
        assert again is not None and again is not urdf and ("robot", "display") in gta.cache
    finally:
        gta.jobs.shutdown(wait=True)
        gta.server.stop()


def test_tabs_submitting_at_once_neither_deadlock_nor_stay_busy(tmp_path: Path) -> None:
    gta = _gated_app(tmp_path, None)
    gta.jobs = gta.pool = JobQueue(workers=2)
    try:
        sessions = [ClientSession(gta, FakeClient(gta.server, client_id=10 + i)) for i in range(3)]  # type: ignore[arg-type]
        jobs: list = []

        def burst(sess: ClientSession) -> None:
            for _ in range(10):
                jobs.append(sess.background("Grounding", time.sleep, 0.002))

        threads = [threading.Thread(target=burst, args=(s,)) for s in sessions for _ in range(2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(20)
        assert not any(t.is_alive() for t in threads), "submitting deadlocked"
        assert gta.jobs.idle(20) and len(jobs) == 60 and all(j.state == DONE for j in jobs)
        # the last reports may still be on their way when the queue is idle: every tab ends idle
        _until(lambda: all(not s.ctx.status.progress.visible and s.ctx.status.busy_md.content == "" for s in sessions))  # type: ignore[union-attr]
        time.sleep(0.2)
        assert [s.ctx.status.busy_md.content for s in sessions] == ["", "", ""]  # type: ignore[union-attr]
    finally:
        gta.jobs.shutdown(wait=True)
        gta.server.stop()
