"""`gta ground --reference photo.jpg` with the neural backbones, through their real loading code (tiny random models
saved with ``save_pretrained``, as in tests/test_features.py): features on the image, nothing new needed."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

pytest.importorskip("diffusers")

from app.cli import main  # noqa: E402
from tests.conftest import SAMPLE_DATA  # noqa: E402
from tests.test_features import save_tiny_dinov2, save_tiny_sd  # noqa: E402

REF = SAMPLE_DATA / "spatula" / "reference_1"
TARGET = SAMPLE_DATA / "spatula" / "target_v1_c0"


@pytest.fixture(scope="module")
def weights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("photo-weights")
    save_tiny_dinov2(d / "dinov2-base")
    save_tiny_sd(d / "stable-diffusion-v1-5")
    return d


@pytest.fixture(scope="module", autouse=True)
def _one_thread():  # noqa: ANN202
    """Tiny models gain nothing from threads (and threads oversubscribe a shared machine)."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.mark.parametrize("backbone", ["dinov2", "sd", "sd-dino", "auto"])
def test_ground_from_a_photo_with_a_neural_backbone(
    backbone: str, weights: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("GTA_WEIGHTS_DIR", str(weights))
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "empty-hub"))
    photo = tmp_path / "spatula.jpg"
    Image.open(REF / "color.png").convert("RGB").save(photo, quality=90)
    out = tmp_path / "g.json"
    args = ["ground", "--reference", str(photo), "--keypoints", str(REF / "keypoints.json"), "--target", str(TARGET)]
    assert main([*args, "--backbone", backbone, "--out", str(out)]) == 0
    got = json.loads(out.read_text())
    assert got["backbone"] == ("sd-dino" if backbone == "auto" else backbone)
    assert set(got["keypoints"]) == {"handle", "neck", "tip"}
    for k in got["keypoints"].values():  # random weights: no accuracy, but real target pixels and points
        assert 0 <= k["pixel"][0] < 640 and 0 <= k["pixel"][1] < 480 and np.isfinite(k["point"]).all()
