"""`gta preview` and the rollout of a grounded task built from the skills layer's real controllers."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import SAMPLE_DATA

from app.cli import main
from app.cli_args import parse_targets
from gta_core.errors import SchemaError
from gta_core.grounding import GroundedAxis, GroundedKeypoint
from gta_core.robot.rollout import rollout_task
from gta_core.skills.controllers import AxisAlign, ForceAlign, PosAlign
from gta_core.skills.grounded import GroundedObject, GroundedStep, GroundedTask


def _kp(name, p):
    return GroundedKeypoint(name, np.zeros(2), np.asarray(p, dtype=float))


def _task() -> GroundedTask:
    tool = GroundedObject(
        "spatula", "spatula", "tool", "f0",
        {"handle": _kp("handle", [0.40, 0.18, 0.02]), "tip": _kp("tip", [0.40, 0.34, 0.02])},
        {"tip_dir": GroundedAxis("tip_dir", np.array([0.0, 1.0, 0.0]))},
    )  # fmt: skip
    pan = GroundedObject(
        "pan", "pan", "target", "f1",
        {"center": _kp("center", [0.42, -0.06, 0.015])},
        {"surface_normal": GroundedAxis("surface_normal", np.array([0.0, 0.0, 1.0]))},
    )  # fmt: skip
    conv = {"converged": {}}
    steps = [
        GroundedStep(
            "grasp",
            [PosAlign("gripper.tcp", "spatula.handle", priority=0), AxisAlign("gripper.z", "world.down", priority=1),
             AxisAlign("gripper.x", "spatula.tip_dir", priority=2)],
            grasp={"object": "spatula", "at": "handle"}, termination=conv,
        ),
        GroundedStep(
            "above",
            [PosAlign("spatula.tip", "pan.center", theta=0.03, alpha="world.up", priority=0),
             AxisAlign("gripper.z", "world.down", priority=1)],
            termination=conv,
        ),
        GroundedStep(
            "press",
            # kp/ki: a well-damped admittance on a 2000 N/m contact (the defaults overshoot ~20% once the force is held)
            [ForceAlign("world.down", 4.0, at="spatula.tip", kp=0.004, ki=0.002, priority=0),
             AxisAlign("gripper.z", "world.down", priority=1)],
            contact={"tool_point": "spatula.tip", "point": [0.42, -0.06, 0.015], "normal": [0, 0, 1],
                     "stiffness": 2000.0, "damping": 30.0},
            termination={"force": {}, "timeout": 15},
        ),
    ]  # fmt: skip
    return GroundedTask("mini", {"spatula": tool, "pan": pan}, steps)


def test_grounded_task_rolls_out_with_the_skills_controllers():
    traj = rollout_task(_task())
    assert traj.success, [(s.name, s.reason) for s in traj.steps]
    press = traj.steps[2]
    assert press.force_target == 4.0 and press.force_hold_error <= 0.15
    assert traj.limit_report()["max_velocity_ratio"] <= 1.0
    for s in traj.steps:
        for c in s.controllers:
            if c["unit"] == "m":
                assert c["final_error"] <= 0.005
            elif c["unit"] == "rad":
                assert c["final_error"] <= np.deg2rad(2.0)


def test_parse_targets_named_and_positional(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    assert parse_targets([str(a), str(b)], ["spatula", "pan"], "t.yaml") == {"spatula": str(a), "pan": str(b)}
    assert parse_targets([f"pan={a}"], ["spatula", "pan"], "t.yaml") == {"pan": str(a)}
    with pytest.raises(SchemaError, match="unknown object"):
        parse_targets([f"bowl={a}"], ["spatula", "pan"], "t.yaml")
    with pytest.raises(SchemaError, match="given twice"):
        parse_targets([str(a), f"spatula={b}"], ["spatula", "pan"], "t.yaml")
    with pytest.raises(SchemaError, match="not a folder"):
        parse_targets([str(tmp_path / "nope")], ["spatula", "pan"], "t.yaml")


def test_preview_bad_input_exits_2(tmp_path, capsys):
    assert main(["preview", "--task", str(tmp_path / "none.yaml"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:")


@pytest.mark.slow
@pytest.mark.parametrize("task", ["scraping", "pouring", "screwing"])
def test_preview_sample_task_end_to_end(task, tmp_path, capsys):
    path = SAMPLE_DATA / "tasks" / f"{task}.yaml"
    if not path.is_file():
        pytest.skip(f"{path} not present yet")
    rc = main(["preview", "--task", str(path), "--backbone", "geometry", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    d = json.loads((tmp_path / "trajectory.json").read_text())
    assert (tmp_path / "grounding.json").is_file() and (tmp_path / "trajectory.png").is_file()
    assert rc == 0, out
    assert d["success"] and d["limit_report"]["max_position_overshoot_rad"] == 0.0
    assert d["limit_report"]["max_velocity_ratio"] <= 1.0
