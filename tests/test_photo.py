"""Photo references: an image file (no depth, no camera) as a reference, in the library, the CLI, tasks and uploads."""

from __future__ import annotations

import io
import json
import struct
import zlib
from collections import OrderedDict
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from app.cli import main
from app.web.uploads import PendingFrame, store_frame
from gta_core.correspondence import transfer
from gta_core.errors import FrameError, KeypointsError
from gta_core.evaluation import real_pairs as rp
from gta_core.features.photo import segment_photo, silhouette_frame
from gta_core.scene import Camera, Frame, load_frame, load_keypoints, save_frame
from gta_core.skills.task_schema import load_task
from tests.conftest import SAMPLE_DATA

REF = SAMPLE_DATA / "spatula" / "reference_1"
TARGET = SAMPLE_DATA / "spatula" / "target_v1_c0"


def _save(img: np.ndarray, path: Path, **kw: object) -> Path:
    Image.fromarray(img).save(path, **kw)
    return path


def _reference_rgb() -> np.ndarray:
    return np.asarray(Image.open(REF / "color.png").convert("RGB"))


# --------------------------------------------------------------------------- loading


@pytest.mark.parametrize("suffix", [".png", ".jpg", ".webp"])
def test_an_image_file_is_a_photo_frame(tmp_path: Path, suffix: str) -> None:
    rgb = _reference_rgb()
    f = load_frame(_save(rgb, tmp_path / f"photo{suffix}"))
    assert f.is_photo and not f.has_camera and not f.has_depth
    assert f.color.shape == rgb.shape and f.color.dtype == np.uint8
    assert np.abs(f.color.astype(int) - rgb).mean() < 4  # lossy formats stay close
    kps = load_keypoints(REF / "keypoints.json", f.camera)  # pixels of the photo
    assert set(kps) == {"handle", "neck", "tip"}


def test_a_folder_with_only_a_colour_image_is_a_photo(tmp_path: Path) -> None:
    (tmp_path / "photo").mkdir()
    _save(_reference_rgb(), tmp_path / "photo" / "color.jpg")
    f = load_frame(tmp_path / "photo")
    assert f.is_photo and f.name == "photo" and f.path == tmp_path / "photo"
    # depth without a camera is still an error
    (tmp_path / "d").mkdir()
    _save(_reference_rgb(), tmp_path / "d" / "color.png")
    np.save(tmp_path / "d" / "depth.npy", np.ones((480, 640)))
    with pytest.raises(FrameError, match="camera.json"):
        load_frame(tmp_path / "d")


def test_exif_orientation_is_applied(tmp_path: Path) -> None:
    img = np.zeros((40, 80, 3), np.uint8)
    img[:, :20] = (255, 0, 0)  # red on the left of the stored image
    exif = Image.Exif()
    exif[0x0112] = 6  # stored image must be turned 90 degrees clockwise to be shown upright
    Image.fromarray(img).save(tmp_path / "p.jpg", exif=exif, quality=95)
    f = load_frame(tmp_path / "p.jpg")
    assert f.color.shape == (80, 40, 3)  # shown upright: portrait
    assert f.color[5, 20, 0] > 200 and f.color[75, 20, 0] < 60  # the stored left edge is now the top


def test_transparent_background_becomes_white(tmp_path: Path) -> None:
    rgba = np.zeros((32, 32, 4), np.uint8)
    rgba[8:24, 8:24] = (0, 0, 255, 255)
    f = load_frame(_save(rgba, tmp_path / "p.png"))
    assert tuple(f.color[0, 0]) == (255, 255, 255) and tuple(f.color[16, 16]) == (0, 0, 255)


def _png_header(w: int, h: int) -> bytes:
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    chunk = struct.pack(">I", 13) + b"IHDR" + ihdr + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
    return b"\x89PNG\r\n\x1a\n" + chunk + b"\0" * 64


@pytest.mark.parametrize(
    ("name", "make", "needle"),
    [
        ("garbage.jpg", lambda p: p.write_bytes(b"\xff\xd8\xff\xe0 not really a jpeg"), "not a readable"),
        ("text.png", lambda p: p.write_text("hello"), "not a png, jpeg or webp"),
        ("empty.png", lambda p: p.write_bytes(b""), "empty"),
        ("bomb.png", lambda p: p.write_bytes(_png_header(60000, 60000)), "pixel limit"),
        ("tiny.png", lambda p: _save(np.zeros((1, 1, 3), np.uint8), p), "1x1"),
        ("long.png", lambda p: _save(np.zeros((20, 20000, 3), np.uint8), p), "20000x20"),
        ("deep.png", lambda p: Image.fromarray(np.zeros((32, 32), np.uint16)).save(p), "8-bit"),
        ("notes.txt", lambda p: p.write_text("x"), "not a frame directory or a photo"),
    ],
)
def test_bad_photos_are_one_clear_error(tmp_path: Path, name: str, make, needle: str, capsys) -> None:  # noqa: ANN001
    p = tmp_path / name
    make(p)
    with pytest.raises(FrameError) as e:
        load_frame(p)
    assert needle in str(e.value).lower() and name in str(e.value)
    rc = main(["ground", "--reference", str(p), "--keypoints", str(REF / "keypoints.json"), "--target", str(TARGET)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("error: ") and needle in err[0].lower()


def test_a_photo_has_no_pose_and_says_so(tmp_path: Path) -> None:
    f = load_frame(_save(_reference_rgb(), tmp_path / "p.jpg"))
    for call in (
        lambda: f.camera.position,
        lambda: f.camera.ray(np.zeros((1, 2))),
        lambda: f.camera.project(np.zeros((1, 3))),
        lambda: f.camera.pixel_to_world(np.zeros((1, 2)), np.ones(1)),
    ):
        with pytest.raises(FrameError, match="photo without a camera"):
            call()
    with pytest.raises(FrameError, match="no depth"):
        f.lift(np.zeros((1, 2)))
    assert f.camera.in_image(np.array([[639.0, 479.0], [640.5, 0]])).tolist() == [True, False]
    (tmp_path / "kp.json").write_text(json.dumps({"keypoints": {"a": {"pixel": [700, 10]}}}))
    with pytest.raises(KeypointsError, match="outside"):
        load_keypoints(tmp_path / "kp.json", f.camera)
    # saved, a photo has no camera.json (a nominal camera would read back as a real one) and stays a photo
    out = save_frame(f, tmp_path / "saved")
    assert sorted(p.name for p in out.iterdir()) == ["color.png"] and load_frame(out).is_photo


def test_a_photo_target_is_refused(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    p = _save(_reference_rgb(), tmp_path / "p.jpg")
    rc = main(["ground", "--reference", str(REF), "--keypoints", str(REF / "keypoints.json"), "--target", str(p)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "depth" in err[0]


# --------------------------------------------------------------------------- the geometry backbone


def test_ground_from_a_photo_with_the_geometry_backbone(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    photo = _save(_reference_rgb(), tmp_path / "spatula.jpg", quality=90)
    out = tmp_path / "g.json"
    args = ["ground", "--reference", str(photo), "--keypoints", str(REF / "keypoints.json"), "--target", str(TARGET)]
    assert main([*args, "--backbone", "geometry", "--out", str(out)]) == 0
    got = json.loads(out.read_text())
    gt = json.loads((TARGET / "gt.json").read_text())["keypoints"]
    err_cm = [100 * np.linalg.norm(np.subtract(got["keypoints"][n]["point"], gt[n]["point"])) for n in gt]
    # another instance in another pose, matched from its image alone, on the target object the transfer chose: the
    # median within 3 cm, the handle's end (where the silhouette frame's extent decides) within 8 cm
    assert got["backbone"] == "geometry" and float(np.median(err_cm)) < 3.0 and max(err_cm) < 8.0, err_cm


def test_silhouette_frame_points_to_the_thin_end() -> None:
    mask = np.zeros((100, 200), bool)
    mask[30:70, 20:100] = True  # a wide body on the left ...
    mask[45:55, 100:180] = True  # ... and a thin handle to the right
    sf = silhouette_frame(mask)
    assert sf.sign_source == "thin-end" and sf.R[0, 0] > 0.99
    u = sf.normalise(np.array([[178.0, 50.0], [21.0, 50.0]]))
    assert u[0, 0] > 0.9 and u[1, 0] < -0.9


def test_photo_segmentation_follows_the_keypoints(tmp_path: Path) -> None:
    img = np.full((200, 300, 3), 235, np.uint8)
    img[60:140, 30:110] = (200, 30, 30)  # red object
    img[50:150, 180:260] = (30, 30, 200)  # blue object, larger
    f = load_frame(_save(img, tmp_path / "two.png"))
    from gta_core.features.geometry import DEFAULT_CONFIG

    m = segment_photo(f, DEFAULT_CONFIG, keypoints=np.array([[70.0, 100.0]]))
    assert m[100, 70] and not m[100, 220]
    m = segment_photo(f, DEFAULT_CONFIG, keypoints=np.array([[220.0, 100.0]]))
    assert m[100, 220] and not m[100, 70]


def test_photo_segmentation_keeps_the_object_not_the_table_it_stands_on() -> None:
    from gta_core.features.geometry import DEFAULT_CONFIG
    from gta_core.features.photo import PHOTO_CONFIG

    img = np.random.default_rng(0).integers(0, 255, (240, 320, 3)).astype(np.uint8)  # a busy room
    img[40:220, 40:290] = (150, 120, 90)  # a wooden table ...
    img[90:150, 130:180] = (235, 235, 235)  # ... and a white mug on it, clicked once
    photo = Frame(img, Camera.nominal(320, 240), None, name="mug-on-table")
    click = np.array([[155.0, 120.0]])
    one = segment_photo(photo, DEFAULT_CONFIG, {**PHOTO_CONFIG, "seed_reaches": (0.15,)}, click)
    assert one[60, 60]  # one seed box: GrabCut's object model learns the table inside it and keeps it
    m = segment_photo(photo, DEFAULT_CONFIG, PHOTO_CONFIG, click)
    assert m[120, 155] and not m[60, 60] and not m[100, 100]
    assert abs(int(m.sum()) - 60 * 50) < 300  # the mug: the cut that holds while the seed box grows


def test_photo_segmentation_keeps_the_clicked_cup_not_the_table_that_holds_over_the_larger_reaches() -> None:
    """A cup on a table that the border band does not show: the seed boxes of the two smallest reaches keep the cup,
    the four larger ones take the table too, and that table, holding over four reaches, was the most stable cut."""
    from gta_core.features.geometry import DEFAULT_CONFIG
    from gta_core.features.photo import PHOTO_CONFIG

    rng = np.random.default_rng(0)
    img = (np.array([40, 60, 110]) + rng.integers(0, 40, (240, 320, 3))).astype(np.uint8)  # a blue carpet ...
    img[50:225, 25:295] = (200, 180, 150)  # ... a pale table with the carpet all around it ...
    img[110:170, 150:175] = (150, 60, 160)  # ... and a purple cup on it, clicked three times
    photo = Frame(img, Camera.nominal(320, 240), None, name="cup-on-table")
    clicks = np.array([[162.0, 115.0], [162.0, 140.0], [162.0, 165.0]])
    most_stable = segment_photo(photo, DEFAULT_CONFIG, {**PHOTO_CONFIG, "stable_iou": 1.01}, clicks)
    assert most_stable[200, 50]  # no two cuts agree that well: the most stable one, the table
    cup = segment_photo(photo, DEFAULT_CONFIG, PHOTO_CONFIG, clicks)
    assert cup[140, 162] and not cup[200, 50] and abs(int(cup.sum()) - 60 * 25) < 60


def test_first_stable_takes_the_first_cut_the_next_reach_keeps() -> None:
    from gta_core.features.photo_segment import first_stable

    def box(n: int) -> np.ndarray:
        m = np.zeros((20, 20), dtype=bool)
        m[:n, :n] = True
        return m

    cuts = [box(3), box(6), box(6), box(12), box(12), box(12)]
    assert first_stable(cuts, 0.9) is cuts[1]
    assert first_stable(cuts, 1.01) is cuts[4]  # none kept that well: the most stable (ties: the smaller reach)
    assert first_stable(cuts[:2], 0.9) is cuts[0]  # two cuts that disagree, no neighbours to weigh: the first


def test_a_photo_is_segmented_once_for_all_its_targets(monkeypatch: pytest.MonkeyPatch) -> None:
    from gta_core.features import photo as photo_mod
    from gta_core.features.geometry import DEFAULT_CONFIG

    monkeypatch.setattr(photo_mod, "_SEGMENTS", OrderedDict())
    calls: list[int] = []
    segment = photo_mod._segment
    monkeypatch.setattr(photo_mod, "_segment", lambda *a: calls.append(1) or segment(*a))
    img = np.full((120, 160, 3), 235, np.uint8)
    img[40:80, 60:100] = (200, 30, 30)
    photo = Frame(img, Camera.nominal(160, 120), None, name="red")
    first = segment_photo(photo, DEFAULT_CONFIG, keypoints=np.array([[80.0, 60.0]]))
    first[:] = False  # a caller's copy: the memo keeps its own
    again = segment_photo(photo, DEFAULT_CONFIG, keypoints=np.array([[80.0, 60.0]]))
    assert len(calls) == 1 and again[60, 80] and again.sum() == 40 * 40
    segment_photo(photo, DEFAULT_CONFIG, keypoints=np.array([[70.0, 50.0]]))  # other clicks: segmented anew
    assert len(calls) == 2


# --------------------------------------------------------------------------- tasks, uploads, evaluation


def test_a_task_reference_may_be_a_photo(tmp_path: Path) -> None:
    photo = _save(_reference_rgb(), tmp_path / "spatula.jpg")
    text = (SAMPLE_DATA / "tasks" / "scraping.yaml").read_text()
    ref_line = "reference: {frame: ../spatula/reference_0, keypoints: ../spatula/reference_0/keypoints.json}"
    assert ref_line in text
    kp = SAMPLE_DATA / "spatula" / "reference_1" / "keypoints.json"
    text = text.replace(ref_line, f"reference: {{frame: {photo}, keypoints: {kp}}}")
    text = text.replace("../", f"{SAMPLE_DATA}/")
    (tmp_path / "task.yaml").write_text(text)
    task = load_task(tmp_path / "task.yaml")
    assert task.objects["spatula"].reference_frame == photo


def test_an_uploaded_lone_image_is_a_photo_reference(tmp_path: Path) -> None:
    buf = io.BytesIO()
    Image.fromarray(_reference_rgb()).save(buf, format="WEBP")
    p = PendingFrame()
    p.add("my spatula.webp", buf.getvalue())
    assert p.complete_for("reference") and not p.complete_for("target") and not p.complete
    dest, frame = store_frame(p.files, tmp_path / "ws", label="my spatula")
    assert frame.is_photo and load_frame(dest).is_photo
    # an image named like a frame file still waits for its camera.json
    q = PendingFrame()
    q.add("color.png", (REF / "color.png").read_bytes())
    assert not q.complete_for("reference")


def test_photo_reference_crops_scales_and_maps_keypoints() -> None:
    ref = load_frame(REF)
    kps = {n: tuple(v) for n, v in load_keypoints(REF / "keypoints.json").items()}
    photo, mapped = rp.photo_reference(ref, kps, margin=0.1, side=300)
    assert photo.is_photo and max(photo.width, photo.height) == 300
    for n, (u, v) in kps.items():
        a = ref.color[int(round(v)), int(round(u))].astype(int)
        b = photo.color[int(round(mapped[n][1])), int(round(mapped[n][0]))].astype(int)
        assert np.abs(a - b).max() < 40, (n, a, b)


def test_eval_pairs_with_photo_references(tmp_path: Path) -> None:
    def px(path: Path, key: str = "keypoints") -> dict[str, list[float]]:
        return {n: v["pixel"] for n, v in json.loads(path.read_text())[key].items()}

    pair = {
        "reference": "reference_0",
        "target": "target_v1_c0",
        "object": "spatula",
        "reference_keypoints": px(SAMPLE_DATA / "spatula" / "reference_0" / "keypoints.json"),
        "target_keypoints": px(TARGET / "gt.json"),
    }
    pf = tmp_path / "pairs.json"
    pf.write_text(json.dumps({"frames_root": str(SAMPLE_DATA / "spatula"), "pairs": [pair]}))
    rc = main(
        ["eval", "--pairs", str(pf), "--backbone", "geometry", "--photo-references", "--out", str(tmp_path / "o")]
    )
    assert rc == 0
    data = json.loads((tmp_path / "o" / "results.json").read_text())
    summ = {s["method"]: s for s in data["summary"]}
    assert set(summ) == {"geometry", "geometry photo", "identity"}
    assert summ["geometry photo"]["n_keypoints"] == 3 and summ["geometry photo"]["refused_pairs"] == 0
    assert summ["geometry photo"]["median_cm"] < 3.0
    assert (tmp_path / "o" / "pairs" / "00-photo.png").is_file()
    assert "geometry photo" in (tmp_path / "o" / "summary.md").read_text()


def test_transfer_with_a_photo_reference_returns_target_points(tmp_path: Path) -> None:
    photo = load_frame(_save(_reference_rgb(), tmp_path / "p.png"))
    kps = load_keypoints(REF / "keypoints.json", photo.camera)
    res = transfer(photo, kps, load_frame(TARGET), backbone="geometry")
    assert set(res.keypoints) == set(kps)
    assert all(np.isfinite(k.point).all() for k in res.keypoints.values())


@pytest.mark.parametrize("backbone", ["geometry-sift", "sift"])
def test_ground_from_a_photo_with_the_other_weights_free_backbones(tmp_path: Path, backbone: str) -> None:
    photo = _save(_reference_rgb(), tmp_path / "spatula.jpg", quality=90)
    out = tmp_path / "g.json"
    args = ["ground", "--reference", str(photo), "--keypoints", str(REF / "keypoints.json"), "--target", str(TARGET)]
    assert main([*args, "--backbone", backbone, "--out", str(out)]) == 0
    got = json.loads(out.read_text())
    assert got["backbone"] == backbone and set(got["keypoints"]) == {"handle", "neck", "tip"}
    assert all(np.isfinite(k["point"]).all() for k in got["keypoints"].values())


@pytest.fixture(scope="module")
def dev_photos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The development seed's pan and plate photos (``gta synth --seed 0``: the set that tuning may look at)."""
    out = tmp_path_factory.mktemp("seed0")
    assert main(["synth", "--out", str(out), "--classes", "plate_hole,pan", "--seed", "0", "--quiet"]) == 0
    return out


@pytest.mark.parametrize(
    "photo",
    [
        "plate_hole/photo_4",  # the colour model takes the grey top for the background's shadow, keeps the side
        "pan/photo_3",  # cropped into the body: GrabCut keeps the handle, the body runs into the border
    ],
)
def test_the_photo_object_holds_every_click(dev_photos: Path, photo: str) -> None:
    from scipy.ndimage import distance_transform_edt

    from gta_core.features.geometry import DEFAULT_CONFIG
    from gta_core.features.photo import PHOTO_CONFIG

    frame = load_frame(dev_photos / photo)
    kps = np.array([v for v in load_keypoints(dev_photos / photo / "keypoints.json").values()], dtype=float)
    mask = segment_photo(frame, DEFAULT_CONFIG, PHOTO_CONFIG, kps)
    off = distance_transform_edt(~mask)[np.round(kps[:, 1]).astype(int), np.round(kps[:, 0]).astype(int)]
    assert np.all(off <= PHOTO_CONFIG["fill_px"]), off
    assert mask.mean() > 0.2  # the object, not a part or a seed disk around one click


@pytest.mark.parametrize(
    "name",
    [
        "pan_b",  # a reach whose cut left the clicks out came first among the cuts that agree
        "arc_cam0",  # clicks on a tote that fills the photo: every cut takes it for the border's background
    ],
)
def test_a_photo_of_a_reserved_frame_holds_its_clicks(realdata: Path, name: str) -> None:
    """Robustness only (reserved frames take no tuning): two clicks on the frame's largest parsed object, its photo
    crop, and every click on the photo's object, so that the transfer refuses none of them."""
    from scipy.ndimage import distance_transform_edt

    from gta_core.features.geometry import DEFAULT_CONFIG
    from gta_core.features.photo import PHOTO_CONFIG
    from gta_core.parsing import parse_scene

    frame = load_frame(realdata / name)
    v, u = np.nonzero(parse_scene(frame).objects[0].mask)
    order = np.argsort(u, kind="stable")
    picks = {"a": order[len(order) // 2], "b": order[len(order) // 5]}
    photo, kps = rp.photo_reference(frame, {k: (float(u[i]), float(v[i])) for k, i in picks.items()})
    uv = np.array(list(kps.values()), dtype=float)
    mask = segment_photo(photo, DEFAULT_CONFIG, PHOTO_CONFIG, uv)
    off = distance_transform_edt(~mask)[np.round(uv[:, 1]).astype(int), np.round(uv[:, 0]).astype(int)]
    assert np.all(off <= PHOTO_CONFIG["on_region_px"]), off


def test_clicks_on_an_object_that_fills_the_photo_keep_it() -> None:
    """GrabCut takes the photo's border band for background: an object that runs into it on every side is cut
    away wherever the seed box reaches, and the colour under the clicks decides."""
    from gta_core.features.geometry import DEFAULT_CONFIG
    from gta_core.features.photo import PHOTO_CONFIG

    rng = np.random.default_rng(1)
    img = (np.array([200, 80, 50]) + rng.integers(0, 10, (240, 320, 3))).astype(np.uint8)  # a red tote ...
    img[:30] = (90, 90, 100)  # ... below a grey shelf
    photo = Frame(img, Camera.nominal(320, 240), None, name="tote")
    clicks = np.array([[100.0, 120.0], [250.0, 200.0]])
    mask = segment_photo(photo, DEFAULT_CONFIG, PHOTO_CONFIG, clicks)
    assert mask[120, 100] and mask[200, 250] and not mask[10, 160]
