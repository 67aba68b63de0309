"""The app's panels, each built on its own against a real viser server and a small fake client.

A :class:`viser.ViserServer` on a free port gives the panels real GUI handles (values, options,
callbacks) and a real scene; the fake client adds what only a browser has: an id, a camera,
notifications and downloads. Its scene records the nodes the panels draw. Background work runs
inline, and an error in a guarded handler fails the test instead of becoming a notification.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from app.web.panels import (
    AnnotatePanel,
    EventBus,
    FrameView,
    GroundingDone,
    GroundingPanel,
    HeatmapPanel,
    KeypointsChanged,
    PanelContext,
    PreviewPanel,
    ReferenceChanged,
    SceneGroups,
    ScenesPanel,
    StatusBar,
    TargetChanged,
)
from app.web.server import AppConfig, ClientSession, GTAApp
from gta_core.errors import GTAError
from tests.conftest import SAMPLE_DATA
from tests.test_app_util import make_frame_dir


class RecordingScene:
    """A viser scene that also remembers the handle of every node added (and forgets removed ones)."""

    def __init__(self, scene: Any) -> None:
        self._scene = scene
        self.nodes: dict[str, Any] = {}

    def __getattr__(self, attr: str) -> Any:
        fn = getattr(self._scene, attr)
        if not attr.startswith("add_"):
            return fn

        def add(name: str, *args: Any, **kwargs: Any) -> Any:
            handle = fn(name, *args, **kwargs)
            self.nodes[name] = handle
            return handle

        return add

    def remove_by_name(self, name: str) -> None:
        self._scene.remove_by_name(name)
        for n in [n for n in self.nodes if n == name or n.startswith(name + "/")]:
            del self.nodes[n]

    def under(self, prefix: str) -> list[str]:
        return sorted(n for n in self.nodes if n.startswith(prefix + "/"))


class FakeClient:
    """What the panels use of a :class:`viser.ClientHandle`, on a real server's GUI and scene."""

    def __init__(self, server: Any, client_id: int = 1) -> None:
        self.client_id = client_id
        self.gui = server.gui
        self.scene = RecordingScene(server.scene)
        self.camera = SimpleNamespace(
            position=(1.0, 0.0, 0.5),
            look_at=(0.0, 0.0, 0.0),
            up_direction=(0.0, 0.0, 1.0),
            wxyz=(1.0, 0.0, 0.0, 0.0),
            fov=1.0,
            aspect=1.5,
            on_update=lambda cb: cb,
        )
        self.notes: list[tuple[str, str, str]] = []
        self.downloads: list[tuple[str, bytes]] = []
        self.local_storage = SimpleNamespace(get_item=lambda key, timeout=0.0: None, set_item=lambda key, value: None)

    def add_notification(self, title: str, body: str, color: str = "blue", **_: Any) -> Any:
        self.notes.append((title, body, color))
        return SimpleNamespace(remove=lambda: None)

    def send_file_download(self, name: str, content: bytes) -> None:
        self.downloads.append((name, content))


def _raise(what: str, fn: Any, *args: Any) -> Any:
    return fn(*args)


@pytest.fixture
def app(tmp_path: Path) -> Iterator[GTAApp]:
    """An app with no sample data, no task, and two references and two targets of a box 'tool'."""
    (tmp_path / "empty").mkdir()
    gta = GTAApp(AppConfig(port=0, sample_root=tmp_path / "empty", workspace=tmp_path / "ws", backbone="geometry"))
    for key, centre, yaw in (
        ("ref_a", (0.40, 0.18), 0.0),
        ("ref_b", (0.42, 0.20), 0.5),
        ("tgt_a", (0.45, 0.05), 0.3),
        ("tgt_b", (0.40, 0.00), -0.4),
    ):
        role = "reference" if key.startswith("ref") else "target"
        gta.catalog.add_dir(key, make_frame_dir(tmp_path / key, centre=centre, yaw=yaw), role, key)
    yield gta
    gta.server.stop()
    gta.pool.shutdown(wait=False)


def _context(app: GTAApp, client: FakeClient) -> PanelContext:
    state = app.store.get(client.client_id)
    state.heatmap.backbone = "geometry"
    state.token = "ab" * 16
    return PanelContext(
        app=app,
        client=client,  # type: ignore[arg-type]
        state=state,
        events=EventBus(),
        lock=threading.RLock(),
        frames=FrameView(),
        groups=SceneGroups(client.scene),
        status=StatusBar(client.gui),
        notify=lambda title, body, color="red", seconds=8.0: client.notes.append((title, body, color)),
        guarded=_raise,
        background=_raise,
        autosave=lambda: (app.store.autosave(state), app.store.save_session(state)) and None,
        update_probe=lambda: None,
    )


@pytest.fixture
def ctx(app: GTAApp) -> PanelContext:
    return _context(app, FakeClient(app.server))


def _pixel(ctx: PanelContext, name: str) -> np.ndarray:
    """Where the reference's own keypoints.json puts ``name`` (on the box, so it has features)."""
    return np.asarray(ctx.frames.ref.gt["keypoints"][name]["pixel"], dtype=np.float64)


def _ray_at_pixel(plane: Any, uv: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """A ray straight down onto image pixel uv of a plane lying on the table."""
    p = plane.pixel_to_scene(np.asarray(uv, dtype=np.float64))[0]
    return p + np.array([0.0, 0.0, 0.5]), np.array([0.0, 0.0, -1.0])


# --------------------------------------------------------------------------- events


def test_event_bus_delivers_each_event_to_its_own_subscribers_in_order() -> None:
    bus, got = EventBus(), []
    bus.subscribe(KeypointsChanged, lambda e: got.append(("first", e)))
    bus.subscribe(TargetChanged, lambda e: got.append(("target", e)))
    bus.subscribe(KeypointsChanged, lambda e: got.append(("second", e)))
    bus.emit(KeypointsChanged(moved=False))
    bus.emit(ReferenceChanged("nobody listens"))
    assert got == [("first", KeypointsChanged(False)), ("second", KeypointsChanged(False))]
    bus.emit(TargetChanged("t"))
    assert got[-1] == ("target", TargetChanged("t"))


# --------------------------------------------------------------------------- annotate


def test_keypoints_changed_event_updates_the_annotate_list_and_markers(ctx: PanelContext) -> None:
    panel = AnnotatePanel(ctx)
    ctx.frames.ref = ctx.app.catalog.get("ref_a")
    ctx.frames.ref_plane = SimpleNamespace(pixel_to_scene=lambda uv: np.array([[0.5, 0.3, 0.0]]))
    assert panel.kp_dd.options == ("(none)",)
    for name, uv in (("tip", [120.0, 60.0]), ("neck", [80.0, 60.0])):
        ctx.state.annotation.set(name, uv)
        ctx.state.selected = name
        ctx.events.emit(KeypointsChanged())
    assert panel.kp_dd.options == ("tip", "neck") and panel.kp_dd.value == "neck"
    assert "`tip`: [120.0, 60.0]" in panel.kp_md.content
    # the reference's keypoints.json requires handle, neck, tip: handle is next
    assert "[x] `tip`" in panel.required_md.content and "**[next]** `handle`" in panel.required_md.content
    nodes = ctx.client.scene.under("/reference/kps")
    assert {"/reference/kps/img_tip", "/reference/kps/pt_tip", "/reference/kps/lbl_neck"} <= set(nodes)
    ctx.state.annotation.delete("tip")
    ctx.events.emit(KeypointsChanged())
    assert panel.kp_dd.options == ("neck",)
    assert not any("tip" in n for n in ctx.client.scene.under("/reference/kps"))


def _three_panels(ctx: PanelContext) -> tuple[ScenesPanel, AnnotatePanel, HeatmapPanel]:
    scenes, annotate, heatmap = ScenesPanel(ctx), AnnotatePanel(ctx), HeatmapPanel(ctx)
    scenes.reference_image_click = annotate.on_image_click
    scenes.add_groups()
    scenes.set_reference("ref_a")
    scenes.set_target("tgt_a")
    return scenes, annotate, heatmap


def test_click_on_the_reference_image_places_the_next_keypoint_and_the_heatmap_follows(ctx: PanelContext) -> None:
    _scenes, annotate, heatmap = _three_panels(ctx)
    assert heatmap.count == 0
    uv = _pixel(ctx, "tip")
    o, d = _ray_at_pixel(ctx.frames.ref_plane, uv)
    annotate._click_ray(o, d)
    kps = ctx.state.annotation.keypoints
    assert list(kps) == ["handle"] and np.allclose(kps["handle"], uv, atol=1.0)
    assert ctx.state.selected == "handle" and annotate.kp_dd.value == "handle"
    saved = json.loads(ctx.app.store.autosave_path("ref_a", ctx.state.token).read_text())
    assert set(saved["keypoints"]) == {"handle"}
    assert heatmap.count == 1 and "**handle** -> pixel" in heatmap.heat_md.content
    assert "/target/pred" in ctx.client.scene.nodes
    o, d = _ray_at_pixel(ctx.frames.tgt_plane, (80.0, 60.0))  # a click on the target is not an annotation
    annotate._click_ray(o, d)
    assert list(ctx.state.annotation.keypoints) == ["handle"] and heatmap.count == 1


def test_a_click_ray_goes_to_the_cloud_in_front(ctx: PanelContext) -> None:
    """A ray through a target point and on to the reference cloud behind it selects on the target."""
    from app.web.panels.target_pick import TargetPicker

    _scenes, annotate, _heatmap = _three_panels(ctx)
    picker = TargetPicker(ctx)
    picked: list[np.ndarray] = []
    annotate.target_click, annotate.target_hit = (lambda o, d: picked.append(o)), picker.hit
    ref_cloud = ctx.frames.ref.cloud
    p_ref = (ref_cloud.points + ctx.frames.ref_offset)[
        np.argmin(np.linalg.norm(ref_cloud.pixels - _pixel(ctx, "tip"), axis=1))
    ]
    p_tgt = ctx.frames.tgt.cloud.points[len(ctx.frames.tgt.cloud.points) // 2]
    d = (p_ref - p_tgt) / np.linalg.norm(p_ref - p_tgt)
    o = p_tgt - 0.3 * d  # in front of the target, looking through it at the reference
    assert annotate.reference_hit(o, d) is not None and picker.hit(o, d) is not None
    annotate._click_ray(o, d)
    assert len(picked) == 1 and ctx.state.annotation.keypoints == {}
    annotate._click_ray(p_ref - 0.05 * d, d)  # the same line from just before the reference: it is in front
    assert len(picked) == 1 and len(ctx.state.annotation.keypoints) == 1


def test_rename_updates_the_list_without_recomputing_the_heatmap(ctx: PanelContext) -> None:
    _scenes, annotate, heatmap = _three_panels(ctx)
    annotate.place_keypoint(_pixel(ctx, "handle"))
    assert heatmap.count == 1
    annotate.name_txt.value = "grip"
    annotate._rename()
    assert annotate.kp_dd.options == ("grip",) and ctx.state.selected == "grip"
    assert heatmap.count == 1
    annotate._undo()
    assert annotate.kp_dd.options == ("handle",) and heatmap.count == 2


def test_reference_change_restores_its_own_work_and_clears_the_target_heat(ctx: PanelContext) -> None:
    scenes, annotate, heatmap = _three_panels(ctx)
    plain = np.asarray(ctx.client.scene.nodes["/target/cloud"].colors).copy()
    annotate.place_keypoint(_pixel(ctx, "handle"))
    annotate.place_keypoint(_pixel(ctx, "neck"))
    heat = np.asarray(ctx.client.scene.nodes["/target/cloud"].colors)
    assert not np.array_equal(heat, plain)  # the target cloud is coloured by the heatmap
    seen: list[str] = []
    ctx.events.subscribe(ReferenceChanged, lambda e: seen.append(e.key))
    scenes.set_reference("ref_b")
    assert seen == ["ref_b"]
    assert ctx.state.annotation.keypoints == {} and ctx.state.selected is None
    assert annotate.kp_dd.options == ("(none)",) and annotate.kp_md.content == "_no keypoints_"
    assert np.array_equal(np.asarray(ctx.client.scene.nodes["/target/cloud"].colors), plain)
    count = heatmap.count
    scenes.set_reference("ref_a")  # back: this session's work on ref_a, the first keypoint selected again
    assert list(ctx.state.annotation.keypoints) == ["handle", "neck"]
    assert annotate.kp_dd.options == ("handle", "neck") and ctx.state.selected == "handle"
    assert heatmap.count == count + 1
    assert ("Restored", "2 autosaved keypoints restored", "green") in ctx.client.notes


def test_target_change_recomputes_the_selected_keypoints_heatmap(ctx: PanelContext) -> None:
    scenes, annotate, heatmap = _three_panels(ctx)
    annotate.place_keypoint(_pixel(ctx, "handle"))
    before = heatmap.heat_md.content
    scenes.set_target("tgt_b")
    assert heatmap.count == 2 and ctx.state.target == "tgt_b"
    assert heatmap.heat_md.content != before
    # cached under the objects the heatmap's object step focused (gta ground's): ref_a's and tgt_b's own
    keys = [k for k in ctx.app.features.budget._items if k[:2] == ("features", "geometry")]
    assert any(k[2].startswith("ref_a") and k[3].startswith("tgt_b") for k in keys), keys


def test_heatmap_settings_update_the_state_and_the_backbone_line(ctx: PanelContext) -> None:
    _scenes, annotate, heatmap = _three_panels(ctx)
    annotate.place_keypoint(_pixel(ctx, "handle"))
    heatmap.est_dd.value = "argmax"  # a real GUI update: its callback runs
    assert ctx.state.heatmap.estimator == "argmax" and heatmap.count == 2
    assert "argmax" in heatmap.heat_md.content
    heatmap.show_backbone()
    assert ctx.status.status_md.content == "**Active backbone:** `geometry`"
    assert "Geometry fallback in use" in ctx.status.banner_md.content


def test_scenes_probe_places_the_reference_on_screen_once_the_camera_is_known(ctx: PanelContext) -> None:
    scenes, _annotate, _heatmap = _three_panels(ctx)
    camera = ctx.client.camera
    camera.position, camera.wxyz = (0.4, 0.3, 1.0), (0.0, 1.0, 0.0, 0.0)  # above the reference, looking down
    info = scenes.probe()
    assert info["target"] == "tgt_a" and len(info["ref_point"]) == 3
    assert info["ref_screen"] is not None and all(0.0 < x < 1.0 for x in info["ref_screen"])
    del camera.wxyz  # a browser that has not reported its camera yet
    assert scenes.probe()["ref_screen"] is None


# --------------------------------------------------------------------------- grounding and preview


def test_grounding_done_reaches_the_preview_panel(ctx: PanelContext) -> None:
    _scenes, annotate, _heatmap = _three_panels(ctx)
    grounding = GroundingPanel(ctx)
    preview = PreviewPanel(ctx, ground=grounding.ground)
    with pytest.raises(GTAError, match="annotate at least one"):
        grounding.ground()
    annotate._load_bundled()  # the reference's keypoints.json: handle, neck, tip
    done: list[GroundingDone] = []
    ctx.events.subscribe(GroundingDone, done.append)
    data = grounding.ground()
    assert done == [GroundingDone(data)] and preview.grounding is data
    assert {k.name for k in data.keypoints} == {"handle", "neck", "tip"}
    assert grounding.probe() == {"axes": len(data.axes)}
    assert len(ctx.client.scene.under("/grounding")) >= 6  # a marker and a label per keypoint
    assert "**Source:**" in grounding.ground_md.content
    assert any("showing keypoint transfer" in body for _t, body, _c in ctx.client.notes)
    with pytest.raises(GTAError, match="run the rollout first"):
        preview._toggle_play()


def test_scene_groups_hide_and_show_the_camera_frames(ctx: PanelContext) -> None:
    scenes, _annotate, _heatmap = _three_panels(ctx)
    preview = PreviewPanel(ctx, ground=lambda: None)  # type: ignore[arg-type, return-value]
    preview.frames_cb.value = True
    preview.frames_cb.value = False  # the checkbox hides /target, /reference and /context
    assert all(not ctx.client.scene.nodes[g].visible for g in ("/target", "/reference", "/context"))
    scenes.layout()
    assert all(ctx.client.scene.nodes[g].visible for g in ("/target", "/reference", "/context"))


# --------------------------------------------------------------------------- the session


def test_session_builds_the_panels_and_opens_the_sample_scene(tmp_path: Path) -> None:
    if not (SAMPLE_DATA / "tasks" / "scraping.yaml").is_file():
        pytest.skip("sample_data is missing")
    gta = GTAApp(AppConfig(port=0, workspace=tmp_path / "ws", backbone="geometry", max_points=4000, test_hooks=True))
    try:
        client = FakeClient(gta.server, client_id=5)
        sess = ClientSession(gta, client)  # type: ignore[arg-type]
        gta.sessions[5] = sess
        names = [type(p).__name__ for p in sess.panels]
        assert names == ["ScenesPanel", "AnnotatePanel", "HeatmapPanel", "GroundingPanel", "PreviewPanel"]
        probe = json.loads(sess.probe_md.content.split("PROBE ", 1)[1])
        assert "spatula" in probe["target"] and probe["keypoints"] == [] and probe["heatmaps"] == 0
        assert len(probe["ref_point"]) == 3 and probe["axes"] == 0 and probe["playing"] is False
        assert client.scene.under("/context"), "the task's other object (the pan) is drawn"
        annotate = sess.panels[1]
        assert isinstance(annotate, AnnotatePanel)
        ref = sess.ctx.frames.ref
        assert ref is not None and "spatula" in ref.entry.label
        name, kp = next(iter(ref.gt["keypoints"].items()))
        assert annotate.place_keypoint(np.asarray(kp["pixel"], dtype=np.float64)) == name
        gta.pool.shutdown(wait=True)  # the features are extracted in the background, then the heatmap drawn
        probe = json.loads(sess.probe_md.content.split("PROBE ", 1)[1])
        assert len(probe["keypoints"]) == 1 and probe["heatmaps"] == 1
        assert not [n for n in client.notes if n[2] == "red"], client.notes
    finally:
        gta.sessions.clear()
        gta.pool.shutdown(wait=True)
        gta.server.stop()


def test_the_heatmap_names_its_best_match_target_object_once_and_a_close_call(ctx: PanelContext) -> None:
    from app.web.heatmap_view import HeatmapFrames
    from gta_core.correspondence.objects import ObjectChoice

    _scenes, _annotate, heatmap = _three_panels(ctx)
    choice = ObjectChoice(3, "best match", score=0.436, runner_up=(5, 0.429), n_objects=13, warnings=["a close call"])
    hf = HeatmapFrames(ctx.frames.ref.frame, ctx.frames.tgt.frame, "#object1", "#object3", np.zeros(2), choice)
    before = len(ctx.client.notes)
    heatmap._say_choice(hf, ("ref_a#object1", "tgt_a#object3"))
    heatmap._say_choice(hf, ("ref_a#object1", "tgt_a#object3"))  # the same objects: said once
    said = ctx.client.notes[before:]
    assert [n[0] for n in said] == ["Target object", "Target object"], said
    assert (
        "#3 of 13" in said[0][1]
        and "runner-up #5" in said[0][1]
        and said[1] == ("Target object", "a close call", "yellow")
    )
    pointed = HeatmapFrames(hf.reference, hf.target, "#object1", "#object5", np.zeros(2), ObjectChoice(5, "pointed"))
    heatmap._say_choice(pointed, ("ref_a#object1", "tgt_a#object5"))  # a clicked object needs no word
    assert len(ctx.client.notes) == before + 2
