"""Grounding axis definitions (the skill YAML's) in tests, through the evaluation's own path."""

from __future__ import annotations

from typing import Any

import numpy as np

from gta_core import evaluation as ev
from gta_core.grounding import GroundedAxis
from gta_core.scene import Frame
from gta_core.skills.task_schema import LiftedSkill


def one_object_protocol(definitions: dict[str, Any], cls: str = "test") -> ev.ClassProtocol:
    """A one-role skill whose AxisAlign controllers score every axis in ``definitions`` (names without ``object.``)."""
    steps = [
        {"name": "align", "controllers": [{"AxisAlign": {"a1": "gripper.z", "a2": f"object.{k}"}} for k in definitions]}
    ]
    axes = {f"object.{k}": v for k, v in definitions.items()}
    return ev.protocol_from_skill(LiftedSkill("test", ["object"], steps, None, axes), cls)


def ground_def(definitions: dict[str, Any], name: str, points: dict[str, np.ndarray], frame: Frame) -> GroundedAxis:
    """Ground axis ``name`` of one object's ``definitions`` from world ``points`` on ``frame``."""
    proto = one_object_protocol(definitions)
    c = next(c for c in proto.rotations if c.target == name)
    return ev.ground_controller(proto, c, points, frame)
