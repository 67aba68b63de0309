"""References as a person makes them: every keypoint the class's references need is visible in the reference view."""

from __future__ import annotations

import pytest

from gta_core.evaluation import load_protocol, required_keypoints
from gta_core.synth import CLASSES, REFERENCE_KEYPOINTS
from gta_core.synth.dataset import _rng, make_frame, variant_seed


@pytest.mark.parametrize("cls", CLASSES)
def test_the_protocol_needs_only_annotated_keypoints(cls: str) -> None:
    assert set(required_keypoints(load_protocol(cls).controllers)) <= set(REFERENCE_KEYPOINTS[cls])


# References whose first 30 camera draws all hid a needed keypoint (the screw's head; the whisk's tip):
# the generator keeps drawing until the view shows them.
@pytest.mark.parametrize(("seed", "cls", "k"), [(0, "screw", 2), (1, "whisk", 2)])
def test_reference_view_shows_every_needed_keypoint(seed: int, cls: str, k: int) -> None:
    sf = make_frame(
        cls, "reference", 3 + k, 0, variant_seed(seed, cls, "reference", k), _rng(seed, cls, "reference", k),
        True, "reference",
    )  # fmt: skip
    kps = sf.gt["keypoints"]
    assert all(kps[n]["visible"] for n in REFERENCE_KEYPOINTS[cls]), {n: v["visible"] for n, v in kps.items()}
