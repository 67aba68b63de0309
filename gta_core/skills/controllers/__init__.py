"""The four task-axis controllers: PosAlign, PosWaypoint, AxisAlign, ForceAlign.

Every controller turns a :class:`~gta_core.skills.base.WorldState` into task rows
``A xi = b`` on the TCP twist ``xi = [v, w]`` (world frame at the TCP, m/s and
rad/s; see :mod:`gta_core.skills.base`).

Names (``g1``, ``a1``...) are resolved in the world state at every step:

- ``"gripper.tcp"``: the TCP position; ``"gripper.x|y|z"``: the TCP frame axes in the
  world (``y`` is the finger axis of the Hand-E, ``z`` the approach axis); both fall
  back to ``T_world_tcp`` when the state does not list them;
- ``"world.<name>"``: global axes (``world.up``, ``world.down``, ``world.x|y|z`` are built in);
- ``"<object>.<keypoint>"`` (points) and ``"<object>.<axis>"`` (axes).

Kinematics used by the rows. A point ``p`` rigidly attached to the TCP moves at

    p_dot = v + w x r = v - [r]x w,        r = p - p_tcp,

so the row asking ``a . p_dot = s`` is ``[a^T, (r x a)^T] xi = s``. An attached
axis moves as ``a_dot = w x a``. The moving names (``g1``, ``a1``, ForceAlign's
``at``) must therefore be gripper frames or keypoints/axes of the grasped tool.

Controllers are stateful within a step (PosAlign fixes its approach direction,
PosWaypoint walks its waypoints, ForceAlign integrates): call :meth:`reset` when
a step starts; the first :meth:`rows` call after a reset latches the step-start values.

Static projection. At grounding, :func:`gta_core.skills.tasks.ground_task` projects
the world-fixed axes of a step's controllers (see :meth:`TaskAxisController.task_axis`)
into the null space of the higher ones. A projected axis is stored in
``fixed_axes`` and used instead of the name; the higher-priority translational
axes are stored in ``null_axes`` and removed from a position controller's rows,
so e.g. a PosWaypoint under a ForceAlign never fights the force direction.
"""

from gta_core.skills.controllers.axis_align import AxisAlign
from gta_core.skills.controllers.base import TaskAxisController
from gta_core.skills.controllers.force_align import ForceAlign
from gta_core.skills.controllers.pos_align import PosAlign
from gta_core.skills.controllers.pos_waypoint import PosWaypoint
from gta_core.skills.controllers.registry import CONTROLLER_TYPES, controller_from_json
from gta_core.skills.controllers.world import (
    WORLD_AXES,
    angle_between,
    any_perpendicular,
    axis_frame,
    is_moving_name,
    offset_rotation,
    point_rows,
    resolve_axis,
    resolve_point,
    saturate,
    skew,
    unit,
)

__all__ = [
    "CONTROLLER_TYPES",
    "WORLD_AXES",
    "AxisAlign",
    "ForceAlign",
    "PosAlign",
    "PosWaypoint",
    "TaskAxisController",
    "angle_between",
    "any_perpendicular",
    "axis_frame",
    "controller_from_json",
    "is_moving_name",
    "offset_rotation",
    "point_rows",
    "resolve_axis",
    "resolve_point",
    "saturate",
    "skew",
    "unit",
]
