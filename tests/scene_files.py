"""Frames made by the tests: a generated target scene with two objects side by side (no real data needed)."""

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
