"""Fuzzing the input surface with hypothesis: only typed errors (GTAError subclasses) may escape.

Targets: ``frame_from_bytes`` (mutated colour PNG/JPEG, depth PNG, depth .npy, camera.json),
``parse_keypoints`` (random JSON values and mutated keypoint files), the task YAML loader
(random and mutated YAML documents) and the upload path (random zips with ``../``, absolute and
odd member names, single files with any name); uploads must only ever write inside the workspace.

Case counts: ``GTA_FUZZ_EXAMPLES`` examples per test (default 60 in CI, a few hundred in all);
``python tests/fuzz_job.py`` runs several thousand and writes the counts (``GTA_FUZZ_REPORT``).
"""

from __future__ import annotations

import io
import json
import os
import shutil
import tempfile
import textwrap
import zipfile
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gta_core.errors import GTAError
from gta_core.scene import frame_from_bytes, parse_keypoints
from tests.test_app_util import make_frame_dir

EXAMPLES = int(os.environ.get("GTA_FUZZ_EXAMPLES", "60"))
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
)
#: outcome counts per test: {"test": {"ok": n, "ErrorType": n}}
COUNTS: dict[str, Counter[str]] = {}


def _record(test: str, outcome: str) -> None:
    COUNTS.setdefault(test, Counter())[outcome] += 1


def typed(test: str, fn, *args, **kwargs):  # noqa: ANN001, ANN201 - a test helper
    """Call fn; a GTAError is an accepted outcome (recorded), anything else fails the test."""
    try:
        out = fn(*args, **kwargs)
    except GTAError as e:
        _record(test, type(e).__name__)
        assert str(e).strip(), f"{type(e).__name__} with an empty message"
        return None
    _record(test, "ok")
    return out


@pytest.fixture(scope="module", autouse=True)
def _report() -> None:
    yield
    path = os.environ.get("GTA_FUZZ_REPORT")
    if path:
        old = json.loads(Path(path).read_text()) if Path(path).is_file() else {}
        old.update({k: dict(v) for k, v in COUNTS.items()})
        Path(path).write_text(json.dumps(old, indent=2))


# --------------------------------------------------------------------------- seeds

_SEED_DIR = Path(tempfile.mkdtemp(prefix="gta-fuzz-"))
_FRAME = make_frame_dir(_SEED_DIR / "frame", size=(40, 30))
COLOR = (_FRAME / "color.png").read_bytes()
DEPTH = (_FRAME / "depth.png").read_bytes()
CAMERA = (_FRAME / "camera.json").read_bytes()
KEYPOINTS = (_FRAME / "keypoints.json").read_bytes()
JPEG = cv2.imencode(".jpg", cv2.imread(str(_FRAME / "color.png")))[1].tobytes()
_buf = io.BytesIO()
np.save(_buf, np.full((30, 40), 0.35, np.float32))
NPY = _buf.getvalue()


@st.composite
def mutated(draw: st.DrawFn, seed: bytes) -> bytes:
    """``seed`` with a few random edits: byte flips, overwrites, insertions, deletions, truncation."""
    b = bytearray(seed)
    for _ in range(draw(st.integers(1, 6))):
        op = draw(st.sampled_from(["flip", "set", "insert", "delete", "truncate", "int32"]))
        if not b:
            break
        i = draw(st.integers(0, len(b) - 1))
        if op == "flip":
            b[i] ^= 1 << draw(st.integers(0, 7))
        elif op == "set":
            b[i] = draw(st.integers(0, 255))
        elif op == "insert":
            b[i:i] = draw(st.binary(min_size=1, max_size=16))
        elif op == "delete":
            del b[i : i + draw(st.integers(1, 16))]
        elif op == "truncate":
            del b[i:]
        else:  # a header field overwritten with an extreme 32-bit value (sizes, lengths)
            b[i : i + 4] = draw(st.sampled_from([0, 1, 0x7FFFFFFF, 0xFFFFFFFF, 65535, 65536])).to_bytes(4, "big")
    return bytes(b)


def _any_bytes(seed: bytes) -> st.SearchStrategy[bytes]:
    return st.one_of(mutated(seed), st.binary(max_size=256), st.just(seed[:8] + b"\x00" * 16))


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(10**12), 10**12) | st.floats() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=12), inner, max_size=5),
    max_leaves=20,
)


def _camera_docs() -> st.SearchStrategy[bytes]:
    base = json.loads(CAMERA)
    keys = ["width", "height", "K", "depth_scale", "T_world_camera"]

    @st.composite
    def edited(draw: st.DrawFn) -> bytes:
        doc = json.loads(json.dumps(base))
        for _ in range(draw(st.integers(1, 3))):
            k = draw(st.sampled_from(keys))
            if draw(st.booleans()):
                doc.pop(k, None)
            else:
                doc[k] = draw(json_values)
        return json.dumps(doc, allow_nan=True).encode()

    return st.one_of(edited(), mutated(CAMERA), json_values.map(lambda v: json.dumps(v, allow_nan=True).encode()))


# --------------------------------------------------------------------------- frames


@FUZZ
@given(color=st.one_of(_any_bytes(COLOR), _any_bytes(JPEG)))
def test_fuzz_colour_bytes(color: bytes) -> None:
    fr = typed("colour", frame_from_bytes, color, CAMERA, DEPTH)
    if fr is not None:
        assert fr.color.shape == (30, 40, 3) and fr.color.dtype == np.uint8


@FUZZ
@given(depth=_any_bytes(DEPTH), npy=_any_bytes(NPY), which=st.sampled_from(["png", "npy"]))
def test_fuzz_depth_bytes(depth: bytes, npy: bytes, which: str) -> None:
    fr = typed("depth", frame_from_bytes, COLOR, CAMERA, depth if which == "png" else npy, which)
    if fr is not None:
        d = fr.depth
        assert d is not None and d.shape == (30, 40) and np.isfinite(d).all() and (d >= 0).all() and (d > 0).any()


@FUZZ
@given(camera=_camera_docs())
def test_fuzz_camera_json(camera: bytes) -> None:
    fr = typed("camera", frame_from_bytes, COLOR, camera, DEPTH)
    if fr is not None:
        cam = fr.camera
        assert np.isfinite(cam.K).all() and cam.fx > 0 and cam.fy > 0 and cam.depth_scale > 0
        pts, _, _ = fr.point_cloud()
        assert np.isfinite(pts).all()


# --------------------------------------------------------------------------- keypoints


def _keypoint_docs() -> st.SearchStrategy[object]:
    pixel = st.one_of(
        st.tuples(st.floats(-1, 41), st.floats(-1, 31)).map(list),
        st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=0, max_size=3),
        st.tuples(st.integers(-100, 100), st.integers(-100, 100)).map(list),
        json_values,
    )
    entry = st.one_of(st.fixed_dictionaries({"pixel": pixel}), json_values)
    doc = st.fixed_dictionaries({"keypoints": st.dictionaries(st.text(max_size=6), entry, max_size=4)})
    return st.one_of(doc, json_values, mutated(KEYPOINTS).map(lambda b: b.decode("latin-1")))


@FUZZ
@given(data=_keypoint_docs(), with_camera=st.booleans())
def test_fuzz_parse_keypoints(data: object, with_camera: bool) -> None:
    from gta_core.scene import Camera

    cam = Camera.from_json(json.loads(CAMERA)) if with_camera else None
    if isinstance(data, str):  # mutated file text: parse it as the loader would
        try:
            data = json.loads(data)
        except ValueError:
            _record("keypoints", "invalid JSON")
            return
    out = typed("keypoints", parse_keypoints, data, "kp.json", cam)
    if out is not None:
        assert out and all(np.isfinite(v).all() and v.shape == (2,) for v in out.values())
        if cam is not None:
            assert all(cam.in_image(v)[0] for v in out.values())


# --------------------------------------------------------------------------- tasks

TASK = textwrap.dedent(
    """
    name: fuzz
    description: a task for the fuzzer
    objects:
      spatula: {class: spatula, role: tool, reference: {frame: frame, keypoints: frame/keypoints.json}, target: frame}
      pan: {class: pan, role: target, reference: {frame: frame, keypoints: frame/keypoints.json}, target: frame}
    axes:
      spatula.tip_dir: {from_keypoints: [neck, tip]}
      pan.surface_normal: {normal_at: neck, radius: 0.02}
      pan.into: {axis: surface_normal, negate: true}
      pan.side: {cross: [surface_normal, into], project_onto: surface_normal}
    steps:
      - name: approach
        controllers:
          - AxisAlign: {a1: gripper.z, a2: world.down}
          - PosAlign: {g1: gripper.tcp, g2: spatula.handle, theta: 0.08, alpha: world.up}
        termination: {converged: {position: 0.005, rotation: 3}, timeout: 6}
      - name: grasp
        controllers:
          - PosAlign: {g1: gripper.tcp, g2: spatula.handle}
        grasp: {object: spatula, at: handle}
      - name: press
        controllers:
          - ForceAlign: {a1: pan.into, theta: 5, at: spatula.tip}
          - PosWaypoint: {g1: spatula.tip, g2: pan.neck, alpha: world.x, theta: [0.0, 0.03]}
        contact: {tool_point: spatula.tip, surface_point: pan.neck, surface_normal: pan.surface_normal, stiffness: 2000}
        termination: {force: {tolerance: 0.15}, waypoints: true, timeout: 10}
        release: true
    """
)
TOKENS = [
    "spatula",
    "pan",
    "world",
    "gripper.tcp",
    "neck",
    "tip",
    "blade",
    "../",
    "/etc/passwd",
    "-1",
    "0",
    "1e309",
    ".nan",
    "null",
    "[]",
    "{}",
    "- ",
    ": ",
    "!!python/object/apply:os.system ['true']",
    "&a",
    "*a",
    "\t",
    "'",
    '"',
]


@st.composite
def task_texts(draw: st.DrawFn) -> str:
    """The valid task with token-level edits (YAML-aware), or random YAML values."""
    if draw(st.integers(0, 4)) == 0:
        import yaml

        return yaml.safe_dump(draw(json_values), allow_unicode=True)
    words = TASK.split(" ")
    for _ in range(draw(st.integers(1, 4))):
        i = draw(st.integers(0, len(words) - 1))
        op = draw(st.sampled_from(["replace", "delete", "insert", "chars"]))
        if op == "replace":
            words[i] = draw(st.sampled_from(TOKENS))
        elif op == "delete":
            del words[i]
        elif op == "insert":
            words.insert(i, draw(st.sampled_from(TOKENS)))
        else:
            words[i] = draw(mutated(words[i].encode() or b"x")).decode("latin-1")
    return " ".join(words)


_TASK_DIR = _SEED_DIR / "task"
shutil.copytree(_FRAME, _TASK_DIR / "frame")


def test_fuzz_seed_task_is_valid() -> None:
    """The fuzzer's seed task loads, so the mutations start from a valid document."""
    from gta_core.skills.tasks import load_task

    p = _TASK_DIR / "seed.yaml"
    p.write_text(TASK)
    t = load_task(p)
    assert list(t.objects) == ["spatula", "pan"] and len(t.steps) == 3


@FUZZ
@given(text=task_texts())
def test_fuzz_task_yaml(text: str) -> None:
    from gta_core.skills.tasks import load_task

    p = _TASK_DIR / "task.yaml"
    p.write_text(text, encoding="utf-8", errors="surrogateescape")
    task = typed("task", load_task, p)
    if task is not None:
        assert task.steps and task.objects


# --------------------------------------------------------------------------- uploads

MEMBER_NAMES = st.one_of(
    st.sampled_from(
        [
            "color.png",
            "depth.png",
            "camera.json",
            "frame/color.png",
            "frame/camera.json",
            "../color.png",
            "../../etc/camera.json",
            "/tmp/color.png",
            "/etc/passwd",
            "C:/x/color.png",
            "a\\..\\color.png",
            "./color.png",
            "frame/../../color.png",
            "a/b/c/d/color.png",
            "frame/",
            "",
            "color.png\x00.txt",
            "depth.npy",
            "keypoints.json",
        ]
    ),
    st.text(max_size=20),
)
CONTENTS = st.sampled_from([COLOR, DEPTH, CAMERA, NPY, KEYPOINTS, JPEG, b"", b"\x00" * 64]) | st.binary(max_size=64)


@st.composite
def zips(draw: st.DrawFn) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=draw(st.sampled_from([zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED]))) as zf:
        for _ in range(draw(st.integers(0, 6))):
            name = draw(MEMBER_NAMES)
            info = zipfile.ZipInfo(name or "x")
            info.filename = name  # bypass ZipInfo's own normalisation: the attacker writes raw names
            if draw(st.integers(0, 9)) == 0:
                info.external_attr = 0o120777 << 16  # a symbolic link
            zf.writestr(info, draw(CONTENTS))
    raw = buf.getvalue()
    return draw(st.one_of(st.just(raw), mutated(raw))) if raw else raw


@st.composite
def frame_zips(draw: st.DrawFn) -> bytes:
    """A valid frame zip (in a folder or flat) plus hostile extra members."""
    folder = draw(st.sampled_from(["", "frame/", "my frame/"]))
    members = [(folder + "color.png", COLOR), (folder + "camera.json", CAMERA)]
    if draw(st.booleans()):
        members.append(
            (folder + draw(st.sampled_from(["depth.png", "depth.npy"])), draw(st.sampled_from([DEPTH, NPY])))
        )
    members += [(draw(MEMBER_NAMES), draw(CONTENTS)) for _ in range(draw(st.integers(0, 2)))]
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, data in draw(st.permutations(members)):
            info = zipfile.ZipInfo("x")
            info.filename = name
            zf.writestr(info, data)
    return buf.getvalue()


@pytest.fixture(scope="module")
def upload_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("uploads")


def _files_under(root: Path) -> set[Path]:
    return {p for p in root.rglob("*")}


@FUZZ
@given(
    uploads=st.lists(
        st.one_of(
            st.tuples(st.sampled_from(["frame.zip", "../../x.zip", "/etc/frame.zip"]), zips() | frame_zips()),
            st.tuples(MEMBER_NAMES, CONTENTS),
            st.sampled_from([("color.png", COLOR), ("camera.json", CAMERA), ("depth.png", DEPTH), ("x.npy", NPY)]),
        ),
        min_size=1,
        max_size=4,
    )
)
def test_fuzz_upload_path(uploads: list[tuple[str, bytes]], upload_root: Path) -> None:
    from app.web.uploads import PendingFrame, store_frame

    ws = upload_root / "ws"
    ws.mkdir(exist_ok=True)
    outside_before = {p for p in _files_under(upload_root) if p != ws and ws not in p.parents}
    pending = PendingFrame()
    for name, content in uploads:
        typed("upload.add", pending.add, name, content)
    if pending.complete:
        res = typed("upload.store", store_frame, dict(pending.files), ws, label=uploads[-1][0])
        if res is not None:
            dest, frame = res
            assert dest.resolve().parent == (ws / "uploads").resolve()
            assert frame.color.dtype == np.uint8
    # nothing was written outside the workspace, and every file inside is a canonical frame file
    assert {p for p in _files_under(upload_root) if p != ws and ws not in p.parents} == outside_before
    for p in ws.rglob("*"):
        assert (ws / "uploads").resolve() in p.resolve().parents or p.resolve() == (ws / "uploads").resolve()
        if p.is_file():
            assert p.name in {
                "color.png",
                "color.jpg",
                "depth.png",
                "depth.npy",
                "camera.json",
                "keypoints.json",
                "gt.json",
            }
