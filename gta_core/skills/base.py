"""The controller contract shared by skills and the robot layer.

Every grounded controller turns the current world state into *task rows* on the
tool-centre-point (TCP) twist. The twist ``xi = [v, w]`` is expressed in the
world frame at the TCP: ``v`` (m/s) is the TCP's linear velocity, ``w`` (rad/s)
its angular velocity. A controller returns ``A`` (k, 6) and ``b`` (k,) asking for

    A @ xi = b

The robot layer maps this to joints with the TCP Jacobian ``J(q)`` (6, n):
``A J(q) dq = b``, stacked into a strict-priority cascade of QPs by
``priority`` (0 is highest). A point ``p`` rigidly attached to the TCP moves at
``v + w x (p - p_tcp)``, so attached tool keypoints are expressible this way.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

Unit = Literal["m", "rad", "N"]


@dataclass
class TaskRows:
    """A controller's request on the TCP twist at one control step.

    Attributes:
        A: (k, 6) rows acting on ``[v (m/s), w (rad/s)]``, world frame at the TCP.
        b: (k,) desired values of ``A @ xi`` (m/s or rad/s).
        error: the controller's scalar error now (metres, radians or newtons).
        unit: the unit of ``error``.
    """

    A: np.ndarray
    b: np.ndarray
    error: float
    unit: Unit

    def __post_init__(self) -> None:
        self.A = np.asarray(self.A, dtype=np.float64).reshape(-1, 6)
        self.b = np.asarray(self.b, dtype=np.float64).reshape(-1)
        if self.A.shape[0] != self.b.shape[0]:
            raise ValueError(f"TaskRows: A has {self.A.shape[0]} rows but b has {self.b.shape[0]}")


@dataclass
class WorldState:
    """What controllers may look at during a rollout.

    Attributes:
        T_world_tcp: (4, 4) current TCP pose.
        points: named world points (m), already moved with the gripper if attached,
            e.g. ``"spatula.tip"``, ``"gripper.tcp"``.
        axes: named world unit axes, e.g. ``"pan.surface_dir"``, ``"gripper.z"``.
        force: (3,) contact force on the tool, in newtons, world frame.
        t: time since the step started, in seconds.
    """

    T_world_tcp: np.ndarray
    points: dict[str, np.ndarray] = field(default_factory=dict)
    axes: dict[str, np.ndarray] = field(default_factory=dict)
    force: np.ndarray = field(default_factory=lambda: np.zeros(3))
    t: float = 0.0

    @property
    def tcp(self) -> np.ndarray:
        return self.T_world_tcp[:3, 3]


class Controller(ABC):
    """A grounded task-axis controller (PosAlign, PosWaypoint, AxisAlign, ForceAlign).

    Subclasses set ``type`` and ``translational`` and implement :meth:`rows` and
    :meth:`done`. ``priority`` orders controllers in a step (0 highest).
    """

    type: str = "Controller"
    translational: bool = True

    priority: int = 0

    @abstractmethod
    def rows(self, state: WorldState, dt: float) -> TaskRows:
        """Task rows for this control step (see module docstring)."""

    @abstractmethod
    def done(self, state: WorldState) -> bool:
        """Whether this controller has met its goal (converged, force reached...)."""
