"""Image registration (SIFT and a homography) and the photo pairs' registered block of ``geometry-sift``."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from gta_core.correspondence import transfer
from gta_core.evaluation import real_pairs as rp
from gta_core.features import get_backbone
from gta_core.features.registration import image_features, register_images
from gta_core.scene import Camera, Frame
from tests.conftest import ROOT


def _texture(h: int, w: int, seed: int) -> np.ndarray:
    """A print-like RGB texture: random coloured blobs and strokes."""
    rng = np.random.default_rng(seed)
    img = np.full((h, w, 3), 235, np.uint8)
    for _ in range(90):
        c = tuple(int(x) for x in rng.integers(0, 255, 3))
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        if rng.random() < 0.5:
            cv2.circle(img, (x, y), int(rng.integers(3, 14)), c, -1)
        else:
            cv2.line(img, (x, y), (int(rng.integers(0, w)), int(rng.integers(0, h))), c, int(rng.integers(1, 4)))
    return img


def _frame(color: np.ndarray, mask: np.ndarray, name: str) -> Frame:
    h, w = color.shape[:2]
    return Frame(color, Camera.nominal(w, h), name=name, focus=mask)


def _scene(H: np.ndarray | None, seed: int = 0) -> tuple[Frame, Frame]:
    """A textured 'box face' on a grey table, and the same scene seen through the homography ``H``."""
    color = np.full((480, 640, 3), 120, np.uint8)
    color[140:340, 200:460] = _texture(200, 260, seed)
    mask = np.zeros((480, 640), bool)
    mask[140:340, 200:460] = True
    ref = _frame(color, mask, "ref")
    if H is None:
        return ref, ref
    warped = cv2.warpPerspective(color, H, (640, 480), borderValue=(120, 120, 120))
    wmask = cv2.warpPerspective(mask.astype(np.uint8), H, (640, 480), flags=cv2.INTER_NEAREST) > 0
    return ref, _frame(warped, wmask, "tgt")


SQUASH = np.array([[1.0, 0.0, 0.0], [0.0, 0.4, 150.0], [0.0, 0.0, 1.0]])
H_VIEW = np.array([[0.8, 0.15, 40.0], [-0.1, 0.75, 70.0], [1e-4, -2e-4, 1.0]])


def test_a_textured_object_seen_twice_registers_to_its_homography() -> None:
    ref, tgt = _scene(H_VIEW)
    reg = register_images(ref, tgt)
    assert reg is not None and reg.inliers >= 50 and reg.quality > 0.99
    ys, xs = np.nonzero(ref.focus)
    uv = np.column_stack([xs, ys])[::97].astype(float)
    p = np.column_stack([uv, np.ones(len(uv))]) @ H_VIEW.T
    truth = p[:, :2] / p[:, 2:]
    assert np.abs(reg.apply(uv) - truth).max() < 1.5  # pixels, over the whole face


def test_features_computed_once_give_the_same_registration() -> None:
    ref, tgt = _scene(H_VIEW)
    a = register_images(ref, tgt)
    b = register_images(ref, tgt, image_features(ref), image_features(replace(tgt, focus=None)))
    assert a is not None and b is not None
    uv = np.array([[300.0, 200.0], [420.0, 300.0]])
    assert np.abs(a.apply(uv) - b.apply(uv)).max() < 1.0


@pytest.mark.parametrize(
    "what",
    ["textureless", "another print", "mirror image", "squashed"],
)
def test_what_is_not_one_object_seen_twice_does_not_register(what: str) -> None:
    if what == "textureless":
        ref, _ = _scene(None)
        ref.color[140:340, 200:460] = 200
        tgt = replace(ref, name="tgt")
    elif what == "another print":
        ref, _ = _scene(None, seed=0)
        tgt, _ = _scene(None, seed=1)
    elif what == "mirror image":
        ref, _ = _scene(None)
        tgt = _frame(np.ascontiguousarray(ref.color[:, ::-1]), np.ascontiguousarray(ref.focus[:, ::-1]), "tgt")
    else:  # a plausible change of view does not squash the object to 0.4 of its height and keep its width
        ref, tgt = _scene(SQUASH)
    assert register_images(ref, tgt) is None


def test_the_squash_is_refused_by_the_view_check_alone() -> None:
    ref, tgt = _scene(SQUASH)
    reg = register_images(ref, tgt, max_anisotropy=3.0)
    assert reg is not None and reg.inliers >= 12  # enough consistent matches: the default limit refused it


def test_a_photo_pair_carries_the_registered_block(realdata: Path) -> None:
    """The same cracker box moved on the table (development pair 8), its reference as a photo, the target pointed."""
    pairs = json.loads((ROOT / "docs" / "realdata" / "dev_pairs.json").read_text())["pairs"]
    p = next(q for q in pairs if q["reference"] == "uoc_0" and q["target"] == "uoc_1" and "cracker" in q["object"])
    frames = rp._Frames(realdata)
    ref, tgt = frames(p["reference"]), frames(p["target"])
    photo, kps = rp.photo_reference(ref, p["reference_keypoints"])
    first = next(iter(p["target_keypoints"].values()))
    errors = {}
    for register in (True, False):
        bb = get_backbone("geometry-sift", register_photo=register)
        res = transfer(photo, kps, tgt, backbone=bb, target_object=first)
        for n, uv in p["target_keypoints"].items():
            truth = rp.lift_pixel(tgt, uv)
            errors[(register, n)] = float(np.linalg.norm(res.matches[n].point - truth))
    on = [errors[(True, n)] for n in p["target_keypoints"]]
    off = [errors[(False, n)] for n in p["target_keypoints"]]
    assert max(on) < 0.015, on  # metres: every keypoint of the printed box within 1.5 cm
    assert np.median(off) > 2 * np.median(on), (on, off)  # the silhouette and dense SIFT alone do worse
