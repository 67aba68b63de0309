"""The GP4 arm model: Pinocchio kinematics, frames, Jacobians and limits.

The URDF (``sample_data/robot/gp4.urdf``) holds the arm's six revolute joints and
the Hand-E's two prismatic fingers. The fingers do not move the TCP, so the
kinematic model is Pinocchio's *reduced* model with the fingers locked: ``q`` is
always the (6,) vector of arm joints in radians, in ``ARM_JOINT_NAMES`` order.

Jacobians follow the controller contract (``gta_core/skills/base.py``): the
twist ``[v, w]`` of a frame, ``v`` the linear velocity of the frame origin (m/s)
and ``w`` the angular velocity (rad/s), both in world axes
(``pinocchio.LOCAL_WORLD_ALIGNED``).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from gta_core.errors import RobotError
from gta_core.robot.description import (
    ARM_JOINT_NAMES,
    FINGER_JOINT_NAMES,
    FINGER_STROKE,
    default_urdf_path,
)

DEG = math.pi / 180.0
# A "ready" posture: TCP pointing straight down, 0.38 m in front of the base and 0.25 m above the table.
Q_HOME = np.array([0.0, 23.5, 2.6, 0.0, -69.1, 0.0]) * DEG


@dataclass
class RobotModel:
    """Pinocchio model of the GP4 arm (fingers locked) plus its joint limits.

    Attributes:
        urdf_path: the URDF it was loaded from.
        model, data: the reduced Pinocchio model (nq = 6) and its data.
        joint_names: (6,) arm joint names.
        q_min, q_max: (6,) position limits, rad.
        v_max: (6,) velocity limits, rad/s.
        q_home: (6,) rest posture, rad (the posture level's target).
    """

    urdf_path: Path
    model: pin.Model
    data: pin.Data = field(repr=False)
    joint_names: tuple[str, ...]
    q_min: np.ndarray
    q_max: np.ndarray
    v_max: np.ndarray
    q_home: np.ndarray
    finger_names: tuple[str, ...] = FINGER_JOINT_NAMES
    finger_max: float = FINGER_STROKE

    @property
    def nq(self) -> int:
        return int(self.model.nq)

    def frame_id(self, frame: str) -> int:
        """Pinocchio frame index of ``frame``; raises RobotError naming the known frames."""
        if not self.model.existFrame(frame):
            known = ", ".join(f.name for f in self.model.frames if not f.name.startswith("joint"))
            raise RobotError(f"robot model {self.urdf_path.name}: no frame {frame!r}; known frames: {known}")
        return int(self.model.getFrameId(frame))

    def check_q(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=np.float64).reshape(-1)
        if q.shape != (self.nq,):
            raise RobotError(f"joint vector should have shape ({self.nq},) but got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise RobotError(f"joint vector has non-finite values: {q.tolist()}")
        return q

    def frame_pose(self, q: np.ndarray, frame: str = "tcp") -> np.ndarray:
        """(4, 4) world pose of ``frame`` at joints ``q`` (6,) rad."""
        q = self.check_q(q)
        fid = self.frame_id(frame)
        pin.forwardKinematics(self.model, self.data, q)
        return np.array(pin.updateFramePlacement(self.model, self.data, fid).homogeneous)

    def fk(self, q: np.ndarray) -> np.ndarray:
        """(4, 4) world pose of the TCP."""
        return self.frame_pose(q, "tcp")

    def frame_poses(self, q: np.ndarray, frames: list[str]) -> dict[str, np.ndarray]:
        """World poses (4, 4) of several frames at once."""
        q = self.check_q(q)
        pin.framesForwardKinematics(self.model, self.data, q)
        return {f: np.array(self.data.oMf[self.frame_id(f)].homogeneous) for f in frames}

    def jacobian(self, q: np.ndarray, frame: str = "tcp") -> np.ndarray:
        """(6, 6) Jacobian of ``frame``'s twist ``[v, w]`` (world axes, at the frame origin) w.r.t. ``q``."""
        q = self.check_q(q)
        fid = self.frame_id(frame)
        J = pin.computeFrameJacobian(self.model, self.data, q, fid, pin.LOCAL_WORLD_ALIGNED)
        return np.array(J)

    def within_limits(self, q: np.ndarray, tol: float = 1e-9) -> bool:
        q = self.check_q(q)
        return bool(np.all(q >= self.q_min - tol) and np.all(q <= self.q_max + tol))

    def random_q(self, rng: np.random.Generator, margin: float = 0.0) -> np.ndarray:
        """A uniformly random configuration inside the limits (shrunk by ``margin`` rad)."""
        return rng.uniform(self.q_min + margin, self.q_max - margin)

    def full_configuration(self, q: np.ndarray, finger: float = 0.0) -> dict[str, float]:
        """Joint name -> value for the whole URDF (arm plus both fingers at ``finger`` m)."""
        q = self.check_q(q)
        out = {n: float(v) for n, v in zip(self.joint_names, q, strict=True)}
        for n in self.finger_names:
            out[n] = float(np.clip(finger, 0.0, self.finger_max))
        return out


def load_robot(urdf_path: str | Path | None = None) -> RobotModel:
    """Load the GP4 description into a :class:`RobotModel` (cached per path)."""
    return _load_robot(str(Path(urdf_path or default_urdf_path()).resolve()))


@functools.lru_cache(maxsize=4)
def _load_robot(path: str) -> RobotModel:
    p = Path(path)
    if not p.is_file():
        raise RobotError(f"robot description {p} not found; regenerate it with `python -m gta_core.robot.description`")
    try:
        full = pin.buildModelFromXML(p.read_text())
    except Exception as e:  # pinocchio raises plain RuntimeError/ValueError on bad XML
        raise RobotError(f"robot description {p}: Pinocchio could not parse it: {e}") from e
    lock = [full.getJointId(n) for n in FINGER_JOINT_NAMES if full.existJointName(n)]
    model = pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full
    names = tuple(model.names[i] for i in range(1, model.njoints))
    if names != ARM_JOINT_NAMES:
        raise RobotError(f"robot description {p}: expected arm joints {ARM_JOINT_NAMES}, found {names}")
    return RobotModel(
        urdf_path=p,
        model=model,
        data=model.createData(),
        joint_names=names,
        q_min=np.array(model.lowerPositionLimit, dtype=np.float64),
        q_max=np.array(model.upperPositionLimit, dtype=np.float64),
        v_max=np.array(model.velocityLimit, dtype=np.float64),
        q_home=Q_HOME.copy(),
    )


def load_urdf_display(urdf_path: str | Path | None = None):
    """The same URDF loaded with yourdfpy (for the viser display); returns a ``yourdfpy.URDF``."""
    import yourdfpy

    p = Path(urdf_path or default_urdf_path())
    if not p.is_file():
        raise RobotError(f"robot description {p} not found")
    return yourdfpy.URDF.load(str(p), build_collision_scene_graph=False, load_collision_meshes=False)
