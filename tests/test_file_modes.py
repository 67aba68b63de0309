"""Shareable outputs: files the CLI writes get the umask's mode (0644 under 022), not mkstemp's 0600.

`gta ground` and `gta import` are checked in tests/test_recordings.py, `gta preview` (and its export) in
tests/test_export.py, the atomic save under SIGKILL in tests/test_crash_safety.py.
"""

from __future__ import annotations

import stat
import subprocess
import sys
from pathlib import Path

from gta_core.io import atomic_write_text, current_umask, file_mode
from tests.conftest import ROOT


def _gta() -> list[str]:
    exe = Path(sys.executable).with_name("gta")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "app.cli"]


def test_synth_files_follow_the_umask(tmp_path: Path) -> None:
    """Under the usual umask 022 every file is 0644 (other umasks: test_umask_is_read_without_changing_it)."""
    umask, mode = 0o022, 0o644
    out = tmp_path / "synth"
    argv = ["synth", "--out", str(out), "--classes", "mug", "--variants", "1", "--configs", "1", "--references", "1"]
    r = subprocess.run(_gta() + argv, cwd=ROOT, capture_output=True, text=True, timeout=300, umask=umask)
    assert r.returncode == 0, r.stderr[-2000:]
    files = [p for p in out.rglob("*") if p.is_file()]
    assert len(files) >= 8 and (out / "index.json") in files
    modes = {str(p.relative_to(out)): oct(stat.S_IMODE(p.stat().st_mode)) for p in files}
    assert set(modes.values()) == {oct(mode)}, modes


def test_umask_is_read_without_changing_it(tmp_path: Path) -> None:
    import os

    old = os.umask(0o027)
    try:
        assert current_umask() == 0o027 and file_mode() == 0o640
        p = atomic_write_text(tmp_path / "a.json", "{}")
        assert stat.S_IMODE(p.stat().st_mode) == 0o640
        assert current_umask() == 0o027
    finally:
        os.umask(old)


def test_app_autosave_is_shareable(tmp_path: Path) -> None:
    import os

    import numpy as np

    from app.web.state import ClientState, StateStore

    old = os.umask(0o022)
    try:
        store = StateStore(tmp_path / "ws")
        st = ClientState(client_id=1, reference="sample:spatula/reference_0", token="cd" * 16)
        st.annotation.replace({"tip": np.array([10.0, 20.0])})
        store.autosave(st)
    finally:
        os.umask(old)
    saved = [p for p in (tmp_path / "ws").rglob("*") if p.is_file()]
    assert saved and all(stat.S_IMODE(p.stat().st_mode) == 0o644 for p in saved), saved
