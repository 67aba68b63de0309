"""The first-ten-minutes pieces of the app, without a browser: the quick start, the task menu, the target
object, the plots, the page bridge, recordings and captures as frame sources, and the scene's plates."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from app.web import rollout_plots, scene_dress, target_object
from app.web.bag_upload import looks_like_bag, store_bag
from app.web.bridge import Bridge, script_html
from app.web.heatmap_view import HeatmapResult
from app.web.panels import ScenesPanel
from app.web.panels.heatmap import on_object
from app.web.panels.quickstart import Progress, card_markdown
from app.web.tasks_menu import NO_TASK, TaskMenu, required_names
from gta_core.errors import CameraError, UploadError
from gta_core.scene import load_frame
from tests.conftest import SAMPLE_DATA
from tests.test_app_panels import FakeClient, _context, app, ctx  # noqa: F401 - fixtures

BAG = SAMPLE_DATA / "recordings" / "spatula_target_v1_c0.bag"


@pytest.fixture(scope="module")
def two(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, np.ndarray]:
    from tests.scene_files import two_object_scene

    return two_object_scene(tmp_path_factory.mktemp("two") / "two_mugs")


# --------------------------------------------------------------------------- quick start


def test_quick_start_names_four_steps_and_marks_the_current_one() -> None:
    assert Progress().step == 0
    text = card_markdown(Progress())
    assert "keypoint" in text.lower() and "**→** 1. **Place keypoints on the reference**" in text
    assert all(s in text for s in ("heatmap", "Ground the task", "Preview the skill"))
    assert Progress(keypoints=2, heatmaps=1).step == 2
    assert "(done) 2." in card_markdown(Progress(keypoints=2, heatmaps=1))
    assert Progress(2, 1, True, True).step == 4


# --------------------------------------------------------------------------- tasks


def test_task_menu_lists_the_samples_and_the_task_file_and_names_the_sample_scene(tmp_path: Path) -> None:
    extra = tmp_path / "mine.yaml"
    extra.write_text((SAMPLE_DATA / "tasks" / "pouring.yaml").read_text())
    menu = TaskMenu(SAMPLE_DATA, extra)
    labels = menu.labels()
    assert labels[0] == NO_TASK and labels[1] == "mine (--task)"
    assert {"scraping (sample)", "screwing (sample)", "pouring (sample)"} <= set(labels)
    assert menu.get(NO_TASK) is None
    assert menu.label_naming(SAMPLE_DATA / "spatula" / "target_v1_c0") == "scraping (sample)"
    assert menu.label_naming(tmp_path) is None  # the user's own frame: no task names it
    lf = SimpleNamespace(entry=SimpleNamespace(cls="spatula"), gt={})
    assert required_names(menu.get("scraping (sample)"), lf) == ["handle", "neck", "tip"]
    assert required_names(None, lf) == []


# --------------------------------------------------------------------------- target object


def test_a_click_selects_the_object_under_it_and_limits_the_heatmap(two: tuple[Path, np.ndarray]) -> None:
    frame = load_frame(two[0])
    masks = two[1]
    picked = []
    for k in (0, 1):
        vv, uu = np.nonzero(masks[k] & frame.valid)
        obj = target_object.object_at(frame, np.array([np.median(uu), np.median(vv)]))
        assert obj is not None and obj.count >= 2
        assert (obj.mask & masks[k]).sum() > 0.5 * obj.mask.sum()  # mostly this object's pixels
        picked.append(obj)
    assert picked[0].index != picked[1].index
    assert target_object.object_at(frame, np.array([5.0, 5.0])) is None  # bare table
    # A heatmap peaking on object 0 moves to object 1's best pixel once object 1 is the target.
    heat = np.full(masks[0].shape, 0.1, np.float32)
    heat[masks[0]] = 0.9
    heat[masks[1]] = 0.5
    vv, uu = np.nonzero(masks[0])
    res = HeatmapResult("kp", heat, np.array([uu[0], vv[0]], float), None, 0.9, False, 0.0, 1.0)
    moved = on_object(res, frame, picked[1])
    assert picked[1].mask[int(moved.pixel[1]), int(moved.pixel[0])]
    assert moved.score == pytest.approx(0.5) and moved.point is not None
    assert (moved.heatmap[~picked[1].mask] == target_object.MASKED).all()
    assert on_object(res, frame, None) is res
    only = target_object.object_frame(frame, picked[1])
    assert only.depth is not None and not only.depth[masks[0]].any() and only.depth[picked[1].mask & frame.valid].all()
    segs = target_object.outline_segments(frame, picked[1])
    assert segs.shape[1:] == (2, 3) and len(segs) > 20


def test_a_selected_object_is_what_the_weights_free_features_describe(two: tuple[Path, np.ndarray]) -> None:
    """The heatmap's frames come from gta ground's object step: the reference focused on the object under the
    keypoint, the target on the clicked object (or the best match); the features then describe those objects."""
    from app.web.heatmap_view import cached_heatmap_frames, heatmap_frames
    from gta_core.errors import GroundingError
    from gta_core.features.geometry import GeometryBackbone

    frame = load_frame(two[0])
    masks = two[1]
    bb = GeometryBackbone()
    described = []
    for k in (0, 1):
        vv, uu = np.nonzero(masks[k] & frame.valid)
        uv = np.array([np.median(uu), np.median(vv)])
        hf = heatmap_frames(frame, "kp", uv, frame, picked=uv)
        assert hf.choice is not None and hf.choice.how == "pointed" and hf.tgt_key == hf.ref_key != ""
        again = heatmap_frames(frame, "kp", uv, frame, picked=uv)
        assert again.target is hf.target and again.reference is hf.reference  # one Frame per object: caches hold
        assert (hf.reference.focus & masks[k]).sum() > 0.9 * (hf.reference.focus & (masks[0] | masks[1])).sum()
        tfm = bb.extract_pair(hf.reference, hf.target)[1]
        on = tfm.pixel_mask if tfm.pixel_mask is not None else np.ones_like(masks[k])
        described.append((on & masks[k]).sum() / max(1, (on & (masks[0] | masks[1])).sum()))
        auto = heatmap_frames(frame, "kp", uv, frame)  # nothing clicked: the best match, the same mug
        assert auto.choice.how == "best match" and auto.tgt_key == hf.tgt_key
        # a drag along the same parsed object: the frames found again without the object step
        from gta_core.parsing import parse_scene

        labels = parse_scene(frame).labels
        lv, lu = np.nonzero((labels == np.bincount(labels[masks[k]][labels[masks[k]] >= 0]).argmax()) & masks[k])
        a, b = np.array([lu[0], lv[0]], float), np.array([lu[-1], lv[-1]], float)
        first = heatmap_frames(frame, "kp", a, frame)
        near = cached_heatmap_frames(frame, b, frame)
        assert near is not None and near.target is first.target and np.allclose(near.keypoint, b)
    assert min(described) > 0.9, described  # each object's features are that object's
    far = np.array([5.0, 5.0])
    assert not (masks[0] | masks[1])[5, 5]
    assert cached_heatmap_frames(frame, far, frame) is None  # off every object: not known, the step says why
    with pytest.raises(GroundingError, match="nearest object"):
        heatmap_frames(frame, "kp", far, frame)


def test_the_heatmap_of_a_real_cluttered_pair_describes_the_clicked_objects(realdata: Path) -> None:
    """uoc_0's white mug to uoc_1's (13 and 11 parsed objects), nothing clicked on the target: the app's heatmap
    takes gta ground's object step, so the handle matches on the mug (the whole frames left every mug click with
    an all-zero descriptor: the backbone described another object)."""
    import json

    from app.web.heatmap_view import _extract, compute_heatmap, heatmap_frames
    from gta_core.evaluation.real_pairs import lift_pixel
    from tests.conftest import ROOT

    pairs = json.loads((ROOT / "docs" / "realdata" / "dev_pairs.json").read_text())["pairs"]
    p = next(q for q in pairs if q["reference"] == "uoc_0" and q["target"] == "uoc_1" and q["object"] == "white mug")
    ref, tgt = load_frame(realdata / "uoc_0"), load_frame(realdata / "uoc_1")
    hf = heatmap_frames(ref, "handle", np.array(p["reference_keypoints"]["handle"], float), tgt)
    assert hf.choice is not None and hf.choice.how == "best match"
    res = compute_heatmap(_extract("geometry-sift", hf.reference, hf.target), "handle", hf.keypoint, hf.target)
    truth = lift_pixel(tgt, p["target_keypoints"]["handle"])
    assert res.point is not None and np.linalg.norm(res.point - truth) < 0.03


# --------------------------------------------------------------------------- plots and the bridge


def _trajectory() -> SimpleNamespace:
    t = np.linspace(0.0, 2.0, 21)
    q = np.stack([np.sin(t + j) * 0.5 for j in range(6)], axis=1)
    steps = [
        SimpleNamespace(
            name="approach", start=0, end=10, success=True, force_target=None,
            controllers=[{"type": "PosAlign", "priority": 0, "final_error": 0.002, "unit": "m"}],
        ),
        SimpleNamespace(
            name="push", start=10, end=20, success=False, force_target=5.0,
            controllers=[{"type": "ForceAlign", "priority": 0, "final_error": 1.5, "unit": "N"}],
        ),
    ]  # fmt: skip
    return SimpleNamespace(
        t=t, q=q, joint_names=[f"j{i}" for i in range(6)], q_min=-np.ones(6), q_max=np.ones(6), v_max=np.ones(6),
        joint_velocities=lambda: np.diff(q, axis=0) / 0.1, steps=steps, force=np.where(t > 1, 5.0, 0.0),
    )  # fmt: skip


def test_rollout_figures_plot_joints_speeds_errors_and_forces_against_their_limits() -> None:
    pos, vel, err, frc = rollout_plots.rollout_figures(_trajectory())
    assert [f.layout.title.text for f in (pos, vel, err, frc)] == list(rollout_plots.TITLES)
    assert len([d for d in pos.data if d.name.startswith("j")]) == 6
    assert len(vel.data[0].x) == 20  # one speed per step of the 21 samples
    steps = [d for d in err.data if d.mode == "markers"]
    assert [d.x[0] for d in steps] == [1.0, 2.0]  # at each step's end time
    assert steps[0].y[0] == pytest.approx(0.4)  # 2 mm of a 5 mm limit
    assert steps[1].y[0] == pytest.approx(1.5 / (0.15 * 5.0)) and "failed" in steps[1].name
    assert any(d.name == "done-when limit" and list(d.y) == [1.0, 1.0] for d in err.data)
    band = next(d for d in frc.data if d.fill == "toself")
    assert max(band.y) == pytest.approx(5.75) and min(band.y) == pytest.approx(4.25)
    lined = rollout_plots.with_time_line(pos, 0.7)
    rollout_plots.with_time_line(lined, 1.2)
    assert len(lined.layout.shapes) == 1 and lined.layout.shapes[0].x0 == 1.2


def test_bridge_turns_page_events_into_times_and_tabs() -> None:
    got: list[tuple[str, object]] = []
    gui = SimpleNamespace(
        add_text=lambda *a, **k: SimpleNamespace(on_update=lambda cb: None, value=""),
        add_html=lambda html: SimpleNamespace(content=html),
    )
    b = Bridge(gui, lambda t: got.append(("t", t)), lambda tab: got.append(("tab", tab)))
    for v in ("t:1.250", "tab:Preview", "0.5", "nonsense", "t:"):
        b.handle(v)
    assert got == [("t", 1.25), ("tab", "Preview"), ("t", 0.5)]
    html = script_html()
    js = html.split('onerror="', 1)[1].rsplit('"', 1)[0]
    assert html.startswith("<img") and '"' not in js  # the script sits inside one attribute
    assert "plotly_click" in js and "plotly_hover" in js and "[role=tab]" in js


# --------------------------------------------------------------------------- frame sources


def test_a_bag_upload_lists_its_frames_and_loads_the_chosen_one(ctx, tmp_path: Path) -> None:  # noqa: F811
    scenes = ScenesPanel(ctx)
    scenes.add_groups()
    content = BAG.read_bytes()
    assert looks_like_bag("rec.bag", content) and not looks_like_bag("frame.zip", b"PK\x03\x04junk")
    src = scenes.sources
    src.upload_btn = SimpleNamespace(value=SimpleNamespace(name="rec.bag", content=content))
    src._on_upload()
    assert src.bag_folder.visible and src.bag_dd.options[0].startswith("0: ")
    src.use_bag_frame()
    assert ctx.state.target.startswith("upload:") and ctx.frames.tgt is not None
    assert ctx.frames.tgt.frame.has_depth and "bag frame 0" in src.md.content
    with pytest.raises(UploadError, match="ROS 1 bag"):
        store_bag("fake.bag", b"not a bag at all", ctx.app.workspace)


def test_a_zipped_ros2_bag_folder_is_stored_with_its_own_files_only(tmp_path: Path) -> None:
    from gta_core.bagwrite import write_frames_bag
    from gta_core.recordings import list_frames

    frame = load_frame(SAMPLE_DATA / "spatula" / "target_v1_c0")
    folder = write_frames_bag([frame, frame], tmp_path / "ros2bag", depth_encoding="32FC1", color="rgb8")
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for p in sorted(Path(folder).iterdir()):
            zf.write(p, f"ros2bag/{p.name}")
        zf.writestr("ros2bag/notes.txt", "ignored")
    data = buf.getvalue()
    assert looks_like_bag("rec.zip", data)
    stored = store_bag("rec.zip", data, tmp_path / "ws")
    assert (stored / "metadata.yaml").is_file() and not (stored / "notes.txt").exists()
    assert len(list_frames(stored)) == 2


def test_capture_loads_the_frame_as_the_target_and_camera_errors_reach_the_user(ctx, monkeypatch) -> None:  # noqa: F811
    import gta_core.capture as capture

    scenes = ScenesPanel(ctx)
    scenes.add_groups()
    frame = load_frame(SAMPLE_DATA / "spatula" / "target_v1_c0")
    monkeypatch.setattr(capture, "capture_frame", lambda config=None, rs=None: frame)
    scenes.sources.capture()
    assert ctx.state.target.startswith("upload:") and "captured" in scenes.sources.md.content

    def no_camera(config=None, rs=None):
        raise CameraError("no RealSense connected")

    monkeypatch.setattr(capture, "capture_frame", no_camera)
    with pytest.raises(CameraError):
        scenes.sources.capture()


# --------------------------------------------------------------------------- the scene


def test_plates_frame_each_side_and_labels_stand_off_the_clouds(ctx) -> None:  # noqa: F811
    scenes = ScenesPanel(ctx)
    scenes.add_groups()
    scenes.set_reference("ref_a")
    scenes.set_target("tgt_a")
    nodes = set(ctx.client.scene.nodes)
    assert {"/reference/plate", "/target/plate", "/reference/label", "/target/label"} <= nodes
    for side, lf in (("target", ctx.frames.tgt), ("reference", ctx.frames.ref)):
        lo, hi = scenes.boxes[side]
        pts = lf.cloud.points + (ctx.frames.ref_offset if side == "reference" else 0)
        assert (pts[:, :2] >= lo[:2] - 1e-6).mean() > 0.98 and (pts[:, :2] <= hi[:2] + 1e-6).mean() > 0.98
        label = ctx.client.scene.nodes[f"/{side}/label"]
        assert label.position[0] < float(np.percentile(pts[:, 0], 1))  # beyond the cloud's far edge
    assert ctx.frames.task is None and "context" not in scenes.boxes  # no task: the frames show alone
    pos, look = scene_dress.frame_camera(ctx.client.camera, *scene_dress.plate_bounds(list(scenes.boxes.values())))
    assert pos[2] > look[2] and pos[0] > look[0]  # in front of the scene, above it


# --------------------------------------------------------------------------- grounding and the robot cell


def test_grounding_keeps_to_the_chosen_object_and_the_cell_view_follows_the_tabs(tmp_path: Path) -> None:
    from app.web.panels import GroundingPanel, PreviewPanel
    from app.web.server import AppConfig, GTAApp

    gta = GTAApp(AppConfig(port=0, workspace=tmp_path / "ws", backbone="geometry", max_points=3000))
    try:
        c = _context(gta, FakeClient(gta.server))
        scenes = ScenesPanel(c)
        scenes.add_groups()
        scenes.set_task("scraping (sample)")
        scenes.set_target("sample:spatula/target_v1_c0")
        assert "context" in scenes.boxes  # the chosen task's pan, under the task's name
        assert "/context/pan_label" in c.client.scene.nodes
        frame = c.frames.tgt.frame
        obj = target_object.object_at(frame, np.array(target_object.peak_pixel(frame.points_map()[..., 2])))
        assert obj is not None
        c.frames.tgt_object = obj
        _task, targets, _notes = GroundingPanel(c)._task_for_grounding()
        depth = targets["spatula"].depth
        assert depth[obj.mask & frame.valid].all()
        grown = target_object.object_frame(frame, obj).depth > 0
        assert (depth > 0).sum() == grown.sum() < frame.valid.sum()  # only the chosen object is left to ground on
        preview = PreviewPanel(c, ground=lambda: None)  # type: ignore[arg-type, return-value]
        preview.on_tab("Grounding")
        nodes = c.client.scene.nodes
        assert preview.cell.visible and preview.cell.view is not None
        assert not nodes["/reference"].visible and nodes["/target"].visible and nodes["/context"].visible
        preview.on_tab("Annotate")
        assert not preview.cell.visible and nodes["/reference"].visible
        scenes.set_task(NO_TASK)
        assert "context" not in scenes.boxes and c.frames.task is None
    finally:
        gta.server.stop()
        gta.pool.shutdown(wait=False)
