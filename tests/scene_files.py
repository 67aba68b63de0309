"""Frames made by the tests: a generated target scene with two objects side by side, and a development seed's
generated mugs (no real data needed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gta_core.scene import save_frame
from gta_core.synth.mesh import rigid, rot_z
from gta_core.synth.objects import make_object
from gta_core.synth.render import Look, SceneObject, orbit_camera, render

#: Where the two objects stand on the table (world x, y metres): one left, one right in the image.
SPOTS = ((0.45, 0.02), (0.45, 0.26))


def two_object_scene(out: Path, cls: str = "mug", seeds: tuple[int, int] = (3, 11)) -> tuple[Path, np.ndarray]:
    """Render two ``cls`` objects side by side on a plain table into frame directory ``out``.

    Returns (the frame directory, (2, H, W) bool masks of the two objects, in :data:`SPOTS` order).
    """
    objs = [
        SceneObject(make_object(cls, seed), rigid(rot_z(np.pi / 4), (x, y, 0.0)))
        for seed, (x, y) in zip(seeds, SPOTS, strict=True)
    ]
    cam = orbit_camera(np.array([0.45, 0.14, 0.03]), 0.55, np.deg2rad(55.0), 0.0, 0.0, 640, 480)
    r = render(objs, cam, Look(table="plain", shadows=False), with_depth=True, seed=1, name=f"two_{cls}s")
    save_frame(r.frame, out)
    masks = np.stack([r.instance == i + 1 for i in range(len(objs))])
    return out, masks


def development_mugs(out: Path, seed: int) -> Path:
    """Development seed ``seed``'s mugs under ``out`` (the frames ``gta synth --seed SEED`` makes; targets of the
    first pose only, no photos): the mug class folder."""
    from gta_core.synth.dataset import generate_dataset

    generate_dataset(out, classes="mug", variants=3, configs=1, seed=seed, progress=False, photos=False)
    return out / "mug"


def keypoint_error_cm(backbone, mugs: Path, reference: str, target: str, keypoint: str = "handle") -> float:
    """How far (cm) ``backbone`` puts a mug's ``keypoint`` from its truth, from exact reference clicks."""
    import json

    from gta_core.correspondence import match
    from gta_core.evaluation.scoring import reference_keypoints
    from gta_core.features.base import extract_pair_with_keypoints
    from gta_core.scene import load_frame

    ref, tgt = load_frame(mugs / reference), load_frame(mugs / target)
    kps = reference_keypoints(mugs / reference)
    fr, ft = extract_pair_with_keypoints(backbone, ref, tgt, kps)
    truth = json.loads((mugs / target / "gt.json").read_text())["keypoints"][keypoint]["point"]
    return float(np.linalg.norm(np.asarray(match(fr, kps, ft, tgt)[keypoint].point) - truth) * 100)
