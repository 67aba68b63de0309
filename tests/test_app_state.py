"""Unit tests of the app's logic: annotation undo/rename, upload safety, picking, per-client state."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.web.annotate import ClickDeduper, pick_cloud, pick_image
from app.web.scene_views import R_IMAGE, image_plane, rot_to_wxyz
from app.web.state import Annotation, StateStore
from app.web.uploads import MAX_UPLOAD_BYTES, PendingFrame, check_type, read_zip, store_frame
from gta_core.errors import FrameError, KeypointsError, UploadError
from tests.test_app_util import make_frame_dir

# --------------------------------------------------------------------------- annotation


def test_add_move_rename_delete_and_undo_each() -> None:
    a = Annotation()
    a.set("tip", [10, 20])
    a.set("neck", [30, 40])
    a.move("tip", [11, 21])
    a.rename("neck", "handle")
    assert list(a.keypoints) == ["tip", "handle"]
    a.delete("tip")
    assert list(a.keypoints) == ["handle"]
    assert a.undo() and list(a.keypoints) == ["tip", "handle"]
    assert a.undo() and list(a.keypoints) == ["tip", "neck"]
    assert a.undo() and np.allclose(a.keypoints["tip"], [10, 20])
    assert a.undo() and list(a.keypoints) == ["tip"]
    assert a.undo() and a.keypoints == {}
    assert not a.undo()


def test_rename_refuses_collisions_and_bad_names() -> None:
    a = Annotation()
    a.set("tip", [1, 2])
    a.set("neck", [3, 4])
    with pytest.raises(KeypointsError, match="exists"):
        a.rename("tip", "neck")
    with pytest.raises(KeypointsError, match="not valid"):
        a.rename("tip", "../evil")
    with pytest.raises(KeypointsError):
        a.set("tip", [float("nan"), 1])
    with pytest.raises(KeypointsError):
        a.delete("nope")
    assert list(a.keypoints) == ["tip", "neck"] and len(a.history) == 2


def test_next_required_and_contract_json() -> None:
    a = Annotation()
    req = ["handle", "neck", "tip"]
    assert a.next_required(req) == "handle"
    a.set("handle", [1, 2])
    a.set("tip", [5, 6])
    assert a.next_required(req) == "neck"
    doc = a.to_json()
    assert doc == {"keypoints": {"handle": {"pixel": [1.0, 2.0]}, "tip": {"pixel": [5.0, 6.0]}}}
    assert set(Annotation.parse(doc)) == {"handle", "tip"}


@settings(max_examples=60, deadline=None)
@given(st.lists(st.sampled_from(["set", "rename", "delete", "clear"]), min_size=1, max_size=12), st.randoms())
def test_undo_reverts_any_sequence_of_edits(ops: list[str], rnd) -> None:
    a = Annotation()
    snapshots = []
    for op in ops:
        before = {k: v.copy() for k, v in a.keypoints.items()}
        n_hist = len(a.history)
        try:
            if op == "set":
                a.set(rnd.choice(["a", "b", "c"]), [rnd.uniform(0, 100), rnd.uniform(0, 100)])
            elif op == "rename" and a.keypoints:
                a.rename(rnd.choice(list(a.keypoints)), rnd.choice(["x", "y", "z"]))
            elif op == "delete" and a.keypoints:
                a.delete(rnd.choice(list(a.keypoints)))
            elif op == "clear" and a.keypoints:
                a.clear()
            else:
                continue
        except KeypointsError:
            assert {k: v.tolist() for k, v in a.keypoints.items()} == {k: v.tolist() for k, v in before.items()}
            continue
        if len(a.history) > n_hist:  # a no-op (rename to the same name) records nothing
            snapshots.append(before)
    for before in reversed(snapshots):
        assert a.undo()
        assert list(a.keypoints) == list(before)
        assert all(np.allclose(a.keypoints[k], before[k]) for k in before)
    assert not a.undo()


# --------------------------------------------------------------------------- per-client state and autosave


TOKEN_A, TOKEN_B = "a1" * 16, "b2" * 16
REF = "sample:spatula/reference_0"


def test_clients_are_isolated_and_autosave_restores(tmp_path: Path) -> None:
    store = StateStore(tmp_path)
    s1, s2 = store.get(1), store.get(2)
    s1.reference = s2.reference = REF
    s1.token, s2.token = TOKEN_A, TOKEN_B
    s1.annotation.set("tip", [5, 5])
    s1.selected = "tip"
    s2.heatmap.temperature = 0.05
    assert s2.annotation.keypoints == {} and s2.selected is None
    assert s1.heatmap.temperature == 0.01
    path = store.autosave(s1)
    assert path is not None and path.parent == tmp_path / "autosave" / TOKEN_A
    store.drop(1)
    restored = store.restore(REF, TOKEN_A)
    assert restored is not None and np.allclose(restored["tip"], [5, 5])
    assert store.restore(REF, TOKEN_B) is None  # another session's work is never handed out
    assert store.get(1).annotation.keypoints == {}  # a fresh state for a new connection
    tokenless = store.get(3)
    tokenless.reference = REF
    tokenless.annotation.set("tip", [1, 1])
    assert store.autosave(tokenless) is None  # no session yet: nothing shared is written
    assert store.restore(REF, "") is None and store.restore(REF, "../x") is None


def test_corrupt_autosave_is_ignored(tmp_path: Path) -> None:
    store = StateStore(tmp_path)
    p = store.autosave_path("ref", TOKEN_A)
    p.parent.mkdir(parents=True)
    p.write_text('{"keypoints": {"tip": {"pixel": [1, ')
    assert store.restore("ref", TOKEN_A) is None


class _Storage:
    """A browser's localStorage: the session token survives reloads and server restarts."""

    def __init__(self, token: str | None = None) -> None:
        self.items: dict[str, str] = {} if token is None else {"gta-studio-session": token}

    def get_item(self, key: str, timeout: float = 0.0) -> str | None:
        return self.items.get(key)

    def set_item(self, key: str, value: str) -> None:
        self.items[key] = value


def _session(app: object, client_id: int, storage: _Storage) -> object:
    """A ClientSession without a viser client: the real token, restore and autosave code, no scene.

    ``scenes`` is its Scenes panel without GUI or scene (for :meth:`ScenesPanel.set_reference`).
    """
    from types import SimpleNamespace

    from app.web.panels import EventBus, FrameView
    from app.web.server import ClientSession

    sess = SimpleNamespace(
        app=app,
        client=SimpleNamespace(client_id=client_id, local_storage=storage),
        state=app.store.get(client_id),
        lock=__import__("threading").RLock(),
        notify=lambda *a, **k: None,
    )
    sess.autosave = lambda: ClientSession.autosave(sess)
    sess.restored = ClientSession._claim_token(sess)
    ctx = SimpleNamespace(
        app=app,
        state=sess.state,
        lock=sess.lock,
        frames=FrameView(),
        events=EventBus(),
        autosave=sess.autosave,
        notify=sess.notify,
    )
    sess.scenes = SimpleNamespace(ctx=ctx, layout=lambda: None)
    app.sessions[client_id] = sess
    return sess


def _fake_app(workspace: Path) -> object:
    from types import SimpleNamespace

    frame = SimpleNamespace(entry=SimpleNamespace(label="spatula reference_0"))
    return SimpleNamespace(
        store=StateStore(workspace),
        sessions={},
        cfg=SimpleNamespace(backbone="geometry"),
        catalog=SimpleNamespace(get=lambda key: frame),
    )


def test_new_session_never_starts_from_another_sessions_autosave(tmp_path: Path) -> None:
    """Two sessions on one reference: B starts empty, A's reconnect (also after a restart) gets A's work."""
    from app.web.panels import ScenesPanel

    app = _fake_app(tmp_path / "ws")
    browser_a, browser_b = _Storage(), _Storage()
    a = _session(app, 1, browser_a)
    ScenesPanel.set_reference(a.scenes, REF)
    a.state.annotation.set("tip", [40, 50])
    a.state.annotation.set("neck", [60, 70])
    a.autosave()
    token_a = browser_a.items["gta-studio-session"]

    b = _session(app, 2, browser_b)  # a new tab: no token yet
    ScenesPanel.set_reference(b.scenes, REF)
    assert not b.restored and b.state.token != token_a
    assert b.state.annotation.keypoints == {}
    b.state.annotation.set("handle", [1, 2])
    b.autosave()  # B's work never overwrites A's
    assert set(app.store.restore(REF, token_a)) == {"tip", "neck"}

    unknown = _session(app, 3, _Storage("cd" * 16))  # a token the server has no session for
    ScenesPanel.set_reference(unknown.scenes, REF)
    assert unknown.state.annotation.keypoints == {}

    # A reconnects (its tab closed first), then the server is killed and restarted on the same workspace
    for fresh_app in (app, _fake_app(tmp_path / "ws")):
        fresh_app.sessions.pop(1, None)
        a2 = _session(fresh_app, 11, browser_a)
        assert a2.restored and a2.state.token == token_a and a2.state.reference == REF
        ScenesPanel.set_reference(a2.scenes, REF)
        assert set(a2.state.annotation.keypoints) == {"tip", "neck"}
        assert np.allclose(a2.state.annotation.keypoints["tip"], [40, 50])
        fresh_app.sessions.pop(11)
    # with its session file lost, A still gets its own per-reference autosave back, B still nothing of A's
    (tmp_path / "ws" / "sessions" / f"{token_a}.json").unlink()
    a3 = _session(_fake_app(tmp_path / "ws"), 21, browser_a)
    ScenesPanel.set_reference(a3.scenes, REF)
    assert set(a3.state.annotation.keypoints) == {"tip", "neck"}


# --------------------------------------------------------------------------- uploads


def _zip(members: dict[str, bytes], compression: int = zipfile.ZIP_DEFLATED) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return buf.getvalue()


def _frame_files(tmp_path: Path) -> dict[str, bytes]:
    d = make_frame_dir(tmp_path / "src")
    return {n: (d / n).read_bytes() for n in ("color.png", "depth.png", "camera.json")}


@pytest.mark.parametrize("name", ["../evil/color.png", "/etc/color.png", "a/../../color.png", "C:/x/color.png"])
def test_zip_traversal_and_absolute_members_are_refused(tmp_path: Path, name: str) -> None:
    files = _frame_files(tmp_path)
    data = _zip({name: files["color.png"], "camera.json": files["camera.json"]})
    with pytest.raises(UploadError, match=r"\.\.|absolute"):
        PendingFrame().add("frame.zip", data)
    assert not (tmp_path.parent / "evil").exists()


def test_zip_bomb_is_refused_before_inflating() -> None:
    bomb = _zip({"depth.npy": b"\x93NUMPY" + b"\0" * (50 * 1024 * 1024)})
    assert len(bomb) < 200_000
    with pytest.raises(UploadError, match="zip bomb"):
        read_zip(bomb)


def test_zip_of_frame_dir_is_stored_inside_the_workspace(tmp_path: Path) -> None:
    files = _frame_files(tmp_path)
    data = _zip({f"myframe/{n}": b for n, b in files.items()} | {"myframe/notes.txt": b"hi"})
    pending = PendingFrame()
    assert pending.add("../../myframe.zip", data) == ["camera.json", "color.png", "depth.png"]
    ws = tmp_path / "ws"
    dest, frame = store_frame(pending.files, ws, label="../../myframe")
    assert ws.resolve() / "uploads" in dest.parents
    assert sorted(p.name for p in dest.iterdir()) == ["camera.json", "color.png", "depth.png"]
    assert frame.has_depth and frame.width == 160


def test_single_files_accumulate_and_types_are_checked(tmp_path: Path) -> None:
    files = _frame_files(tmp_path)
    p = PendingFrame()
    p.add("photo.png", files["color.png"])
    assert not p.complete and p.missing() == ["camera.json"]
    p.add("camera.json", files["camera.json"])
    assert p.complete
    with pytest.raises(UploadError, match="not a PNG"):
        check_type("color.png", b"GIF89a....")
    with pytest.raises(UploadError, match="unsupported"):
        check_type("evil.pkl", b"\x80\x04")
    with pytest.raises(UploadError, match="limit"):
        check_type("color.png", b"\x89PNG\r\n\x1a\n" + b"\0" * MAX_UPLOAD_BYTES)


def test_pickled_npy_depth_is_refused(tmp_path: Path) -> None:
    files = _frame_files(tmp_path)
    buf = io.BytesIO()
    np.save(buf, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(FrameError, match="npy"):
        store_frame(
            {"color.png": files["color.png"], "camera.json": files["camera.json"], "depth.npy": buf.getvalue()},
            tmp_path,
        )
    assert not any((tmp_path / "uploads").glob("*")) if (tmp_path / "uploads").exists() else True


def test_bad_camera_json_is_a_frame_error(tmp_path: Path) -> None:
    files = _frame_files(tmp_path)
    cam = json.loads(files["camera.json"])
    cam["K"] = [[0, 0, 0], [0, 0, 0], [0, 0, 1]]
    with pytest.raises(FrameError, match="singular"):
        store_frame({"color.png": files["color.png"], "camera.json": json.dumps(cam).encode()}, tmp_path)


# --------------------------------------------------------------------------- picking


def test_pick_cloud_returns_the_front_point_on_the_ray() -> None:
    pts = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.5], [0.2, 0.0, 0.5], [0.0, 0.001, 0.3]])
    idx = pick_cloud(np.array([0, 0, 1.0]), np.array([0, 0, -1.0]), pts)
    assert idx == 1
    assert pick_cloud(np.array([1.0, 1.0, 1.0]), np.array([0, 0, -1.0]), pts) is None
    assert pick_cloud(np.array([0, 0, 1.0]), np.array([0, 0, 1.0]), pts) is None  # behind the origin


@settings(max_examples=50, deadline=None)
@given(st.floats(0, 159), st.floats(0, 119))
def test_pick_image_inverts_pixel_to_scene(u: float, v: float) -> None:
    plane = image_plane(160, 120, np.array([0.3, 0.1, 0.0]), np.array([0.5, 0.25, 0.02]))
    p = plane.pixel_to_scene(np.array([u, v]))[0]
    origin = np.array([1.0, 0.3, 0.8])
    uv = pick_image(origin, p - origin, plane)
    assert uv is not None and np.allclose(uv, [u, v], atol=1e-6)


def test_image_quaternion_matches_rotation() -> None:
    from scipy.spatial.transform import Rotation

    w, x, y, z = rot_to_wxyz(R_IMAGE)
    assert np.allclose(Rotation.from_quat([x, y, z, w]).as_matrix(), R_IMAGE, atol=1e-9)


def test_click_deduper_lets_one_copy_of_a_node_click_through_in_either_order() -> None:
    d = ClickDeduper()
    o, r = (0.1, 0.2, 0.3), (0.0, 0.0, -1.0)
    # the node's copy first, then the scene's; and the scene's first, then the node's: one gets through each time
    assert d.first(o, r) and not d.first(o, r)
    assert d.first(o, r) and not d.first(o, r)
    # viser's node and scene copies of one click differ by about 1 mrad: still one click
    assert d.first(o, (-0.40330, -0.33744, -0.85058)) and not d.first(o, (-0.40303, -0.33664, -0.85102))
    # another ray is another click
    assert d.first(o, r) and d.first(o, (0.0, 0.1, -1.0))
    late = ClickDeduper(window_s=0.0)
    assert late.first(o, r) and late.first(o, r)  # past the window: a new click on the same spot
