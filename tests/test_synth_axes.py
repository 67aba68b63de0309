"""Ground-truth shaft axes are the physical centreline, not the line between top-surface keypoints."""

from __future__ import annotations

import numpy as np
import pytest

from gta_core.synth import make_object


@pytest.mark.parametrize(("cls", "axis"), [("screw", "screw_axis"), ("screwdriver", "shaft_dir")])
@pytest.mark.parametrize("seed", [0, 1, 2, 5])
def test_shaft_axis_is_the_shafts_principal_direction(cls: str, axis: str, seed: int) -> None:
    obj = make_object(cls, seed)
    shaft = np.concatenate([p.vertices for p in obj.parts if p.name == "shaft"])
    c = shaft - shaft.mean(axis=0)
    w, v = np.linalg.eigh(c.T @ c)
    d = v[:, 2]
    gt = obj.axes()[axis]
    angle = np.degrees(np.arccos(min(1.0, abs(float(d @ gt)))))
    assert angle < 0.5, f"{cls} seed {seed}: ground-truth {axis} is {angle:.2f} deg off the shaft"
    # and it points from head/handle to tip
    start = obj.keypoints["head" if cls == "screw" else "handle"]
    assert float(gt @ (obj.keypoints["tip"] - start)) > 0
