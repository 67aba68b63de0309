"""The web surface: loopback by default, upload bombs and links, no client-named paths, safe loading.

Complements the app helper's upload tests (traversal, absolute names, zip bomb, pickled .npy) with
image decompression bombs, symbolic links, member counts, hostile labels, the app's handlers turning
bad input into notifications, a real ``gta app`` process checked for its listening address, and a
static scan of ``gta_core`` and ``app`` for unsafe deserialisation.
"""

from __future__ import annotations

import ast
import io
import os
import socket
import subprocess
import time
import zipfile
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from gta_core.errors import FrameError, UploadError
from tests.browser_util import free_port as _free_port
from tests.browser_util import gta_executable, stop_app
from tests.conftest import ROOT
from tests.test_app_util import make_frame_dir


def _frame_files(tmp: Path) -> dict[str, bytes]:
    d = make_frame_dir(tmp / "src")
    return {n: (d / n).read_bytes() for n in ("color.png", "depth.png", "camera.json")}


def _zip(members: dict[str, bytes], links: tuple[str, ...] = ()) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in members.items():
            info = zipfile.ZipInfo("x")
            info.filename = name
            if name in links:
                info.external_attr = 0o120777 << 16
            zf.writestr(info, data)
    return buf.getvalue()


# --------------------------------------------------------------------------- uploads


def _png_claiming(w: int, h: int) -> bytes:
    png = bytearray(cv2.imencode(".png", np.zeros((4, 4, 3), np.uint8))[1].tobytes())
    png[16:20], png[20:24] = w.to_bytes(4, "big"), h.to_bytes(4, "big")
    return bytes(png)


def _jpeg_claiming(w: int, h: int) -> bytes:
    jpg = bytearray(cv2.imencode(".jpg", np.zeros((8, 8, 3), np.uint8))[1].tobytes())
    i = jpg.find(b"\xff\xc0")
    jpg[i + 5 : i + 7], jpg[i + 7 : i + 9] = h.to_bytes(2, "big"), w.to_bytes(2, "big")
    return bytes(jpg)


@pytest.mark.parametrize("kind", ["png", "jpg"])
def test_image_decompression_bombs_are_refused_fast(kind: str, tmp_path: Path) -> None:
    """A few hundred bytes claiming 30000x30000 pixels: refused from the header, before any allocation."""
    from app.web.uploads import PendingFrame, store_frame

    files = _frame_files(tmp_path)
    bomb = _png_claiming(30000, 30000) if kind == "png" else _jpeg_claiming(30000, 30000)
    assert len(bomb) < 2000
    p = PendingFrame()
    p.add(f"color.{kind}", bomb)
    p.add("camera.json", files["camera.json"])
    t0 = time.perf_counter()
    with pytest.raises(FrameError, match="30000x30000"):
        store_frame(p.files, tmp_path / "ws")
    assert time.perf_counter() - t0 < 0.5
    assert not any((tmp_path / "ws").rglob("color.*"))


def test_symlink_members_and_too_many_members_are_refused(tmp_path: Path) -> None:
    from app.web.uploads import MAX_ZIP_MEMBERS, PendingFrame

    files = _frame_files(tmp_path)
    with pytest.raises(UploadError, match="symbolic link"):
        PendingFrame().add(
            "f.zip", _zip({"color.png": b"/etc/passwd", "camera.json": files["camera.json"]}, ("color.png",))
        )
    many = {f"junk{i}.txt": b"x" for i in range(MAX_ZIP_MEMBERS + 1)} | {"camera.json": files["camera.json"]}
    with pytest.raises(UploadError, match="members"):
        PendingFrame().add("f.zip", _zip(many))
    with pytest.raises(UploadError, match="backslashes"):
        PendingFrame().add("f.zip", _zip({"..\\..\\color.png": files["color.png"]}))


def test_zip_with_a_lying_directory_offset_is_an_upload_error() -> None:
    """Found by the fuzz job: a central-directory offset past its real place made zipfile seek to -5."""
    import struct

    from app.web.uploads import PendingFrame

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("color.png", b"\x89PNG\r\n\x1a\n" + b"x" * 100)
    b = bytearray(buf.getvalue())
    e = b.rfind(b"PK\x05\x06")
    b[e + 16 : e + 20] = struct.pack("<I", struct.unpack("<I", b[e + 16 : e + 20])[0] + 5)
    with pytest.raises(UploadError, match="corrupt"):
        PendingFrame().add("frame.zip", bytes(b))


@pytest.mark.parametrize(
    "label", ["../../../etc/cron.d/x", "/etc/passwd", "..", "a/../../b", "\x00\n\r<script>", "C:\\Windows"]
)
def test_hostile_upload_labels_stay_inside_the_workspace(label: str, tmp_path: Path) -> None:
    from app.web.uploads import store_frame

    ws = tmp_path / "ws"
    dest, _ = store_frame(_frame_files(tmp_path), ws, label=label)
    assert dest.resolve().parent == (ws / "uploads").resolve()
    assert {p.resolve() for p in tmp_path.rglob("*") if p.is_file()} - {
        p.resolve() for p in (tmp_path / "src").iterdir()
    } <= {p.resolve() for p in ws.rglob("*") if p.is_file()}


# --------------------------------------------------------------------------- clients never name server paths


def test_client_values_never_become_server_paths(tmp_path: Path) -> None:
    """Dropdown values map only to server-side catalog keys; autosave names are sanitised."""
    from app.web.catalog import Catalog
    from app.web.state import StateStore

    cat = Catalog(None)
    cat.add_dir("cli:reference", make_frame_dir(tmp_path / "ref"), "reference", "ref (cli)")
    for hostile in ("/etc", "../../..", str(tmp_path / "ref"), "file:///etc/passwd"):
        assert cat.key_for_label(hostile) is None  # a label the client sends that the server never offered
        with pytest.raises(FrameError, match="unknown frame"):
            cat.get(hostile)
    store = StateStore(tmp_path / "ws")
    for ref in ("../../../../etc/passwd", "/abs/path", "a/../../b", "\x00"):
        p = store.autosave_path(ref).resolve()
        assert p.parent == (tmp_path / "ws" / "autosave").resolve()


def test_server_does_not_open_paths_from_gui_values() -> None:
    """Review by code: no GUI value (``.value``) flows into a path or file-opening call on the same line."""
    web = ROOT / "app" / "web"
    sinks = {"Path", "open", "load_frame", "load_keypoints", "load_task", "add_dir", "read_text", "read_bytes"}
    bad = []
    for path in [web / "server.py", *sorted((web / "panels").glob("*.py"))]:
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.Call):
                fn = node.func
                name = fn.id if isinstance(fn, ast.Name) else fn.attr if isinstance(fn, ast.Attribute) else ""
                if name in sinks:
                    for arg in ast.walk(node):
                        if isinstance(arg, ast.Attribute) and arg.attr == "value" and arg is not fn:
                            bad.append(f"{path.name} line {node.lineno}: {ast.unparse(node)}")
                            break
    # The one allowed case: the upload's file *name* only becomes a sanitised label (store_frame re-cleans it).
    bad = [b for b in bad if "f.name" not in b]
    assert not bad, "GUI values used as server paths:\n" + "\n".join(bad)


# --------------------------------------------------------------------------- handlers notify and keep running


class _FakeClient:
    def __init__(self) -> None:
        self.notes: list[tuple[str, str, str]] = []
        self.client_id = 7

    def add_notification(
        self, title: str, body: str, color: str = "", auto_close_seconds: float | None = None, **_: object
    ):
        self.notes.append((title, body, color))
        return SimpleNamespace(remove=lambda: None)


def _fake_session(tmp_path: Path) -> SimpleNamespace:
    """A session (its notify and guarded) and the handler side of a panel (``ctx``, upload state), no GUI."""
    from app.web.panels import FrameView
    from app.web.server import ClientSession
    from app.web.state import ClientState
    from app.web.uploads import PendingFrame

    client = _FakeClient()
    sess = SimpleNamespace(
        client=client,
        pending=PendingFrame(),
        app=SimpleNamespace(workspace=tmp_path / "ws", catalog=None),
        upload_md=SimpleNamespace(content=""),
        md=SimpleNamespace(content=""),
        state=ClientState(7),
    )
    sess.notify = lambda *a, **k: ClientSession.notify(sess, *a, **k)
    sess.guarded = lambda what, fn, *args: ClientSession.guarded(sess, what, fn, *args)
    sess.ctx = SimpleNamespace(app=sess.app, state=sess.state, frames=FrameView(), notify=sess.notify)
    return sess


@pytest.mark.parametrize(
    "name,content",
    [
        ("color.png", b"\x89PNG\r\n\x1a\n" + b"\0" * 40),
        ("camera.json", b"{not json"),
        ("evil.pkl", b"\x80\x04K\x01."),
        ("../../etc/passwd.zip", b"PK\x03\x04garbage"),
        ("depth.npy", b"\x93NUMPY\x01\x00v\x00{'descr': '|O', 'fortran_order': False, 'shape': (1,), }"),
    ],
)
def test_upload_handler_notifies_and_keeps_running(name: str, content: bytes, tmp_path: Path) -> None:
    from app.web.panels.sources import FrameSources

    sess = _fake_session(tmp_path)
    sess.upload_btn = SimpleNamespace(value=SimpleNamespace(name=name, content=content))
    files = _frame_files(tmp_path)
    # the rest of the frame is already held, so the bad file completes it and reaches decoding
    sess.pending.files = {k: v for k, v in files.items() if k != name and k != "depth.png"}
    out = sess.guarded("Upload", FrameSources._on_upload, sess)
    assert out is None
    assert len(sess.client.notes) == 1, sess.client.notes
    title, body, color = sess.client.notes[0]
    assert title == "Upload failed" and color == "red" and body and "Traceback" not in body
    assert not (tmp_path / "ws" / "uploads").exists() or not any((tmp_path / "ws" / "uploads").iterdir())


@pytest.mark.parametrize(
    "content",
    [
        b'{"keypoints": {"tip": {"pixel": ["a", 1]}}}',
        b'{"keypoints": {}}',
        b"[1, 2]",
        b"\xff\xfe{",
        b'{"keypoints": {"../x": {"pixel": [1, 2]}}}',
    ],
)
def test_keypoints_upload_handler_notifies(content: bytes, tmp_path: Path) -> None:
    from app.web.panels import AnnotatePanel

    sess = _fake_session(tmp_path)
    sess.kp_upload = SimpleNamespace(value=SimpleNamespace(name="keypoints.json", content=content))
    sess.guarded("Load keypoints", AnnotatePanel._load_uploaded_keypoints, sess)
    assert len(sess.client.notes) == 1 and sess.client.notes[0][2] == "red", sess.client.notes
    assert sess.state.annotation.keypoints == {}


def test_unexpected_exception_in_a_handler_is_notified_not_raised(tmp_path: Path) -> None:
    from app.web.server import ClientSession

    sess = _fake_session(tmp_path)

    def boom() -> None:
        raise ZeroDivisionError("division by zero")

    assert ClientSession.guarded(sess, "Heatmap", boom) is None
    assert sess.client.notes == [("Heatmap failed", "ZeroDivisionError: division by zero", "red")]


# --------------------------------------------------------------------------- loopback


def _non_loopback_ip() -> str | None:
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.connect(("192.0.2.1", 9))  # no packet is sent; this only picks the outgoing interface
            ip = s.getsockname()[0]
        return None if ip.startswith("127.") else ip
    except OSError:
        return None


def test_cli_default_host_is_loopback() -> None:
    from app.cli import build_parser

    assert build_parser().parse_args(["app"]).host == "127.0.0.1"


def test_gta_app_listens_on_loopback_only(tmp_path: Path) -> None:
    psutil = pytest.importorskip("psutil")
    port = _free_port()
    gta = gta_executable()
    env = dict(os.environ, GTA_APP_MAX_POINTS="2000", PYTHONUNBUFFERED="1")
    ref = make_frame_dir(tmp_path / "ref")
    log = open(tmp_path / "app.log", "w")  # noqa: SIM115 - closed below
    proc = subprocess.Popen(
        [
            gta,
            "app",
            "--port",
            str(port),
            "--workspace",
            str(tmp_path / "ws"),
            "--reference",
            str(ref),
            "--target",
            str(ref),
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
        env=env,
        cwd=tmp_path,
    )
    try:
        listening: list[tuple[str, int]] = []
        t0 = time.time()
        while time.time() - t0 < 60 and not listening:
            assert proc.poll() is None, (tmp_path / "app.log").read_text()
            procs = [psutil.Process(proc.pid), *psutil.Process(proc.pid).children(recursive=True)]
            listening = [
                (c.laddr.ip, c.laddr.port)
                for p in procs
                for c in p.net_connections(kind="inet")
                if c.status == psutil.CONN_LISTEN and c.laddr.port == port
            ]
            time.sleep(0.3)
        assert listening, "gta app never listened on its port"
        assert all(ip in ("127.0.0.1", "::1") for ip, _ in listening), f"bound to {listening}, not loopback only"
        with socket.create_connection(("127.0.0.1", port), timeout=2):
            pass
        other = _non_loopback_ip()
        if other is not None:
            with pytest.raises(OSError):
                socket.create_connection((other, port), timeout=2).close()
    finally:
        stop_app(proc, log)


# --------------------------------------------------------------------------- safe loading


def _unsafe_calls(src: str, where: str) -> list[str]:
    """Unsafe deserialisation in Python source: pickle, torch.load without weights_only, np.load with pickles,
    yaml.load without a safe loader, from_pretrained without use_safetensors, eval/exec."""
    out = []
    tree = ast.parse(src)
    # dicts spread into calls (``**common``) that carry use_safetensors=True, followed through ``{**common}``
    safe_dicts: set[str] = set()
    for _ in range(2):
        for node in ast.walk(tree):
            if isinstance(node, ast.Assign) and isinstance(node.value, ast.Dict) and len(node.targets) == 1:
                pairs = list(zip(node.value.keys, node.value.values, strict=True))
                ok = any(
                    isinstance(k, ast.Constant) and k.value == "use_safetensors" and getattr(v, "value", None) is True
                    for k, v in pairs
                ) or any(k is None and isinstance(v, ast.Name) and v.id in safe_dicts for k, v in pairs)
                if ok and isinstance(node.targets[0], ast.Name):
                    safe_dicts.add(node.targets[0].id)
    for node in ast.walk(tree):
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            mods = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
            for m in mods:
                if m.split(".")[0] in ("pickle", "cPickle", "dill", "cloudpickle", "joblib", "shelve", "marshal"):
                    out.append(f"{where}:{node.lineno}: imports {m}")
        if not isinstance(node, ast.Call):
            continue
        text = ast.unparse(node.func)
        kw = {k.arg: k.value for k in node.keywords}
        spread = {k.value.id for k in node.keywords if k.arg is None and isinstance(k.value, ast.Name)}

        def const(name: str, kw: dict = kw) -> object:
            v = kw.get(name)
            return v.value if isinstance(v, ast.Constant) else ("<expr>" if v is not None else None)

        line = f"{where}:{node.lineno}: {ast.unparse(node)[:100]}"
        if text in ("eval", "exec"):
            out.append(line)
        elif text.endswith("torch.load") and const("weights_only") is not True:
            out.append(line)
        elif text in ("np.load", "numpy.load") and const("allow_pickle") is not False:
            out.append(line)
        elif text in ("yaml.load", "yaml.load_all") and not any(
            "Safe" in ast.unparse(v) for v in [*node.args[1:], *kw.values()]
        ):
            out.append(line)
        elif text in ("yaml.unsafe_load", "yaml.full_load", "yaml.unsafe_load_all", "pickle.loads", "pickle.load"):
            out.append(line)
        elif (
            text.endswith(".from_pretrained")
            and not text.split(".")[-2].endswith(("Tokenizer", "Scheduler", "Config"))  # no weights in these
            and const("use_safetensors") is not True
            and not spread & safe_dicts
        ):
            out.append(line)
        if const("allow_pickle") is True or const("trust_remote_code") is True:
            out.append(line)
    return out


def test_scanner_catches_each_unsafe_pattern() -> None:
    bad = """
import pickle
import torch, numpy as np, yaml
torch.load("w.pt")
torch.load("w.pt", weights_only=False)
np.load("d.npy", allow_pickle=True)
np.load("d.npy")
yaml.load(open("t.yaml"))
yaml.unsafe_load("x")
AutoModel.from_pretrained("dir")
kw = {"local_files_only": True}
UNet.from_pretrained("dir", **kw)
eval("1")
"""
    found = _unsafe_calls(bad, "bad.py")
    assert len(found) >= 10, found
    good = """
import torch, numpy as np, yaml
torch.load("w.pt", weights_only=True)
np.load("d.npy", allow_pickle=False)
yaml.safe_load("x")
yaml.load("x", Loader=yaml.SafeLoader)
AutoModel.from_pretrained("dir", use_safetensors=True, local_files_only=True)
common = {"use_safetensors": True}
diff = {**common, "torch_dtype": None}
UNet.from_pretrained("dir", **diff)
CLIPTokenizer.from_pretrained("dir")
"""
    assert _unsafe_calls(good, "good.py") == []


def test_no_unsafe_deserialisation_in_gta_core_or_app() -> None:
    found = []
    for pkg in ("gta_core", "app"):
        for p in sorted((ROOT / pkg).rglob("*.py")):
            found += _unsafe_calls(p.read_text(encoding="utf-8"), str(p.relative_to(ROOT)))
    assert not found, "unsafe loading:\n" + "\n".join(found)


class _Touch:
    """A pickle payload: unpickling it creates a marker file (what a malicious checkpoint would run)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):  # noqa: ANN204
        return (Path.touch, (self.marker,))


def test_a_malicious_pickle_checkpoint_is_never_unpickled(tmp_path: Path) -> None:
    import pickle

    from transformers import Dinov2Config

    from gta_core.errors import WeightsNotFoundError
    from gta_core.features.weights import clear_loaded, load_dinov2

    d = tmp_path / "dinov2-base"
    d.mkdir()
    Dinov2Config(hidden_size=32, num_hidden_layers=1, num_attention_heads=2, intermediate_size=64).save_pretrained(d)
    marker = tmp_path / "PWNED"
    (d / "pytorch_model.bin").write_bytes(pickle.dumps(_Touch(marker)))
    clear_loaded()
    with pytest.raises(WeightsNotFoundError, match="safetensors"):
        load_dinov2(d)
    assert not marker.exists(), "the checkpoint was unpickled"
