"""The robot cell of one tab: the loaded arm (``gta app --urdf``, else the bundled GP4) and its table
(the description's own ``table`` link when it has one, as the GP4 cell does; else a plain box).

The arm is drawn from the loaded description's own meshes with viser's URDF support
(:class:`viser.extras.ViserUrdf` of :meth:`gta_core.robot.model.RobotModel.display_urdf`, built once
per process and shared by every tab) under ``/robot``; the table is ``/cell/table``. Joint values map
through :meth:`~gta_core.robot.model.RobotModel.full_configuration` (arm joints plus fingers) onto
the viewer's actuated joints. The description's warnings (a mesh not found...) become one
notification each, the first time the tab shows the arm.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

log = logging.getLogger("gta.app")

#: The table top under the work area (x forward from the robot base, y left), metres.
TABLE_SIZE = (0.9, 1.3, 0.03)
TABLE_CENTRE = (0.35, 0.15)
TABLE_RGB = (205, 190, 165)


def current_robot() -> Any:
    """The robot this process runs on (``--urdf``, the task's ``robot:``, else the bundled GP4)."""
    from gta_core.robot.model import load_robot

    return load_robot()


class RobotCell:
    """The arm and the table in one tab's scene; created on first show."""

    def __init__(self, client: Any, notify: Any) -> None:
        self.client = client
        self.notify = notify
        self.robot: Any = None
        self.view: Any = None
        self.table: Any = None
        self.visible = False

    def ensure(self) -> None:
        """Draw the arm at home and the table (once)."""
        if self.view is not None:
            return
        from viser.extras import ViserUrdf

        robot = current_robot()
        self.robot = robot
        self.view = ViserUrdf(self.client, robot.display_urdf(), root_node_name="/robot")
        if "table" not in getattr(robot.display_urdf(), "link_map", {}):  # the GP4 cell brings its own
            w, d, h = TABLE_SIZE
            self.table = self.client.scene.add_box(
                "/cell/table", color=TABLE_RGB, dimensions=(w, d, h), position=(*TABLE_CENTRE, -h / 2 - 0.001)
            )
        for warning in getattr(robot, "warnings", ()) or ():
            self.notify("Robot description", str(warning), "yellow", 10)
        self.pose(np.asarray(robot.q_home, dtype=np.float64), float(getattr(robot, "finger_max", 0.0)))
        self.visible = True

    def pose(self, q: np.ndarray, finger: float = 0.0) -> None:
        """Put the arm at joint values q (nq,) rad, fingers at ``finger`` m."""
        if self.view is None:
            return
        full = self.robot.full_configuration(q, finger)
        names = list(self.view.get_actuated_joint_names())
        cfg = np.array([float(full.get(n, 0.0)) for n in names])
        self.view.update_cfg(cfg)

    def show(self, on: bool) -> None:
        """Show or hide the arm and the table (drawing them first if needed)."""
        if on:
            self.ensure()
        if self.view is None:
            return
        self.view.show_visual = on
        if self.table is not None:
            self.table.visible = on
        self.visible = on

    def probe(self) -> dict[str, Any]:
        """The arm's meshes as drawn: how many, and the face count of each (sorted)."""
        if self.view is None:
            return {"robot_meshes": 0}
        faces = []
        try:
            for geom in self.robot.display_urdf().scene.geometry.values():
                faces.append(int(len(getattr(geom, "faces", ()))))
        except Exception:  # noqa: BLE001 - a probe must not break the app
            pass
        return {"robot_meshes": len(getattr(self.view, "_meshes", ())), "robot_faces": sorted(faces)}
