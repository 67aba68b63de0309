"""The shipped sample tasks: they load, and scraping grounds end to end with the geometry backbone."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gta_core.skills.grounded import GroundedTask
from gta_core.skills.tasks import ground_task, load_task
from tests.conftest import SAMPLE_DATA

TASKS = SAMPLE_DATA / "tasks"
CLASSES = {
    "scraping": ("spatula", "pan"),
    "pouring": ("mug", "bowl", "whisk"),
    "screwing": ("screw", "plate_hole", "screwdriver"),
}


def _need(task: str) -> None:
    missing = [c for c in CLASSES[task] if not (SAMPLE_DATA / c / "reference_0" / "keypoints.json").is_file()]
    if missing:
        pytest.skip(f"sample data for {', '.join(missing)} is not present yet")


@pytest.mark.parametrize("task", sorted(CLASSES))
def test_sample_task_loads(task):
    _need(task)
    t = load_task(TASKS / f"{task}.yaml")
    assert t.name == task and len(t.steps) >= 4
    assert any(s.grasp for s in t.steps)


def test_scraping_grounds_with_geometry():
    _need("scraping")
    g = ground_task(TASKS / "scraping.yaml", backbone="geometry", progress=False)
    assert g.backbone == "geometry"
    pan = g.objects["pan"]
    gt = json.loads((SAMPLE_DATA / "pan" / pan.frame_name / "gt.json").read_text())
    assert np.degrees(np.arccos(np.clip(pan.axes["surface_normal"].vector @ gt["axes"]["surface_normal"], -1, 1))) < 5
    align = next(s for s in g.steps if s.name == "align")
    tgt = align.controllers[0].fixed_axes["a2"]
    # 45 deg between the tip target and the pan bottom's normal
    assert abs(np.degrees(np.arccos(-tgt @ pan.axes["surface_normal"].vector)) - 45) < 1e-6
    back = GroundedTask.from_json(json.loads(json.dumps(g.to_json())))
    assert [s.name for s in back.steps] == [s.name for s in g.steps]
