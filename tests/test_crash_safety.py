"""No data lost: saves killed with SIGKILL at random moments never leave a truncated or invalid file.

A forked child saves a keypoints file in a loop (through ``save_keypoints``, and through the app's
autosave, ``StateStore.autosave``) and acknowledges each completed save on a pipe; the parent kills it
with SIGKILL at a random moment, many times. After every kill the file must parse as a keypoints file,
be exactly one of the saves the child made (never a mix), and be no older than the last acknowledged
save. The write itself must go temp file -> fsync -> rename, and a failing write keeps the old file.
"""

from __future__ import annotations

import json
import os
import random
import select
import signal
import stat
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

import gta_core.io as gio
from gta_core.scene import load_keypoints, save_keypoints

pytestmark = pytest.mark.skipif(not hasattr(os, "fork") or sys.platform != "linux", reason="needs fork and SIGKILL")

KILLS = int(os.environ.get("GTA_CRASH_KILLS", "60"))


def _doc(i: int) -> dict[str, list[float]]:
    """The i-th save: a few keypoints whose values encode i (so a mix of two saves is detectable)."""
    return {f"kp{j}": [float(i) + j, 0.5 * i + j] for j in range(12)}


def _seq_of(kps: dict[str, np.ndarray]) -> int:
    i = int(kps["kp0"][0])
    assert all(np.allclose(v, [i + j, 0.5 * i + j]) for j, v in enumerate(kps[f"kp{j}"] for j in range(12))), kps
    return i


def _kill_loop(save: Callable[[int], None], read_seq: Callable[[], int | None], kills: int) -> dict[str, int]:
    """Fork a saver ``kills`` times, SIGKILL it at a random moment, and check the file after each kill."""
    rng = random.Random(1234)
    start = 0
    stats = {"kills": 0, "saves_acked": 0, "file_newer_than_ack": 0}
    for _ in range(kills):
        r, w = os.pipe()
        pid = os.fork()
        if pid == 0:  # child: save forever, acknowledge each completed save
            os.close(r)
            try:
                i = start
                while True:
                    save(i)
                    os.write(w, f"{i}\n".encode())
                    i += 1
            finally:
                os._exit(0)
        os.close(w)
        # wait for the first ack (so there is always a completed save), then kill at a random moment
        buf = b""
        deadline = time.monotonic() + 10
        while b"\n" not in buf and time.monotonic() < deadline:
            if select.select([r], [], [], 0.05)[0]:
                buf += os.read(r, 65536)
        time.sleep(rng.uniform(0.0, 0.02))
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        while chunk := os.read(r, 65536):  # every ack written before the kill
            buf += chunk
        os.close(r)
        acked = [int(x) for x in buf.decode().split()]
        assert acked, "the child never completed a save"
        last = acked[-1]
        seq = read_seq()
        assert seq is not None, "the file does not parse after a SIGKILL"
        assert seq >= last, f"the last acknowledged save {last} was lost (file holds save {seq})"
        assert seq <= last + 1, f"file holds save {seq}, which was never started (last ack {last})"
        stats["kills"] += 1
        stats["saves_acked"] += len(acked)
        stats["file_newer_than_ack"] += int(seq > last)
        start = seq + 1
    return stats


def test_save_keypoints_survives_sigkill(tmp_path: Path) -> None:
    path = tmp_path / "keypoints.json"

    def save(i: int) -> None:
        save_keypoints(path, _doc(i), extra={"seq": i})

    def read() -> int | None:
        doc = json.loads(path.read_text())  # must be complete JSON
        seq = _seq_of(load_keypoints(path))
        assert doc["seq"] == seq
        return seq

    stats = _kill_loop(save, read, KILLS)
    assert stats["kills"] == KILLS and stats["saves_acked"] >= KILLS
    leftovers = [p.name for p in tmp_path.iterdir() if p.name != "keypoints.json"]
    # a kill between mkstemp and rename leaves a hidden temp file; it never replaces the real one
    assert all(n.startswith(".keypoints.json.") and n.endswith(".tmp") for n in leftovers), leftovers


@pytest.mark.parametrize("umask,mode", [(0o022, 0o644), (0o077, 0o600)])
def test_saves_get_the_umask_mode_and_survive_sigkill(tmp_path: Path, umask: int, mode: int) -> None:
    """Saved files are shareable (0644 under umask 022; the umask decides, not mkstemp's 0600), still atomic."""
    path = tmp_path / "keypoints.json"

    def save(i: int) -> None:
        save_keypoints(path, _doc(i), extra={"seq": i})

    def read() -> int | None:
        assert stat.S_IMODE(path.stat().st_mode) == mode, oct(path.stat().st_mode)
        return _seq_of(load_keypoints(path))

    old = os.umask(umask)  # the forked saver inherits it
    try:
        stats = _kill_loop(save, read, max(KILLS // 3, 10))
    finally:
        os.umask(old)
    assert stats["kills"] >= 10


def test_app_autosave_survives_sigkill(tmp_path: Path) -> None:
    from app.web.state import ClientState, StateStore

    store = StateStore(tmp_path / "ws")
    ref = "sample:spatula/reference_0"
    token = "ab" * 16  # autosaves are per session (browser token)

    def save(i: int) -> None:
        st = ClientState(client_id=1, reference=ref, token=token)
        st.annotation.replace({k: np.array(v) for k, v in _doc(i).items()})
        store.autosave(st)

    def read() -> int | None:
        kps = store.restore(ref, token)
        return None if not kps else _seq_of(kps)

    stats = _kill_loop(save, read, max(KILLS // 2, 10))
    assert stats["kills"] >= 10


def test_write_is_temp_fsync_rename(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The order of the system calls: data fsync-ed in a temp file in the same folder, then renamed."""
    calls: list[tuple[str, str]] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd: int) -> None:
        calls.append(("fsync", os.readlink(f"/proc/self/fd/{fd}")))
        real_fsync(fd)

    def replace(a: str, b: str) -> None:
        calls.append(("replace", f"{a} -> {b}"))
        real_replace(a, b)

    monkeypatch.setattr(gio.os, "fsync", fsync)
    monkeypatch.setattr(gio.os, "replace", replace)
    dest = tmp_path / "kp.json"
    save_keypoints(dest, {"tip": [1.0, 2.0]})
    kinds = [c[0] for c in calls]
    assert kinds[:2] == ["fsync", "replace"], calls
    tmp_file = calls[0][1]
    assert Path(tmp_file).parent == tmp_path and Path(tmp_file).name.startswith(".kp.json.")
    assert calls[1][1] == f"{tmp_file} -> {dest}"
    assert len(calls) == 3 and calls[2] == ("fsync", str(tmp_path)), "the folder is fsync-ed after the rename"


def test_failed_write_keeps_the_old_file_and_no_temp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    dest = tmp_path / "kp.json"
    save_keypoints(dest, {"tip": [1.0, 2.0]})
    before = dest.read_bytes()

    def full_disk(fd: int) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(gio.os, "fsync", full_disk)
    with pytest.raises(OSError):
        save_keypoints(dest, {"tip": [3.0, 4.0]})
    assert dest.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kp.json"]


def test_app_saves_go_through_the_atomic_writer() -> None:
    """Every JSON save in the app's code uses gta_core.io (no open(..., 'w') / write_text on saves)."""
    root = Path(__file__).resolve().parents[1]
    offenders = []
    for p in sorted((root / "app").rglob("*.py")) + sorted((root / "gta_core").rglob("*.py")):
        for n, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1):
            code = line.split("#", 1)[0]
            if ".write_text(" in code or ".write_bytes(" in code or "json.dump(" in code:
                offenders.append(f"{p.relative_to(root)}:{n}: {line.strip()}")
    assert not offenders, "non-atomic writes:\n" + "\n".join(offenders)
