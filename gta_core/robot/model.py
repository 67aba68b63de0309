"""The arm model: Pinocchio kinematics, frames, Jacobians and limits, built from a URDF.

By default the bundled description (``sample_data/robot/gp4.urdf``: the GP4's six
revolute joints and the Hand-E's two prismatic fingers); :func:`load_robot_spec`
loads a lab's own ``.urdf`` or ``.xacro`` (:mod:`gta_core.robot.source`). The arm is
the chain of actuated joints from the base link to the TCP link and every other
movable joint is locked (:mod:`gta_core.robot.chain`), so the kinematic model is
Pinocchio's *reduced* model: ``q`` is always the (n,) vector of arm joints (n = 6
for the GP4), in radians (metres for a prismatic arm joint), base first.

Jacobians follow the controller contract (``gta_core/skills/base.py``): the
twist ``[v, w]`` of a frame, ``v`` the linear velocity of the frame origin (m/s)
and ``w`` the angular velocity (rad/s), both in world axes
(``pinocchio.LOCAL_WORLD_ALIGNED``).
"""

from __future__ import annotations

import functools
import math
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from gta_core.errors import RobotDescriptionError, RobotError
from gta_core.robot.chain import Chain, check_dof, kinematic_tree, pinocchio_xml, select_chain
from gta_core.robot.description import FINGER_STROKE, default_urdf_path
from gta_core.robot.source import Description, RobotSpec, read_description

DEG = math.pi / 180.0
_DISPLAY_LOCK = threading.Lock()
# A "ready" posture: TCP pointing straight down, 0.38 m in front of the base and 0.25 m above the table.
Q_HOME = np.array([0.0, 23.5, 2.6, 0.0, -69.1, 0.0]) * DEG


@dataclass
class RobotModel:
    """Pinocchio model of the arm (every other joint locked) plus its joint limits.

    Attributes:
        urdf_path: the URDF (or xacro) it was loaded from.
        model, data: the reduced Pinocchio model (nq = n, 6 for the GP4) and its data.
        joint_names: (n,) arm joint names, base first.
        q_min, q_max: (n,) position limits, rad (m for a prismatic arm joint), from the URDF.
        v_max: (n,) velocity limits, rad/s (m/s), from the URDF.
        q_home: (n,) rest posture, rad (the posture level's target).
        finger_names: the gripper's finger joints (locked in the model; driven by the display).
        finger_max: the fingers' travel, m.
        tcp_frame: the TCP link (``fk`` and the default ``jacobian`` frame).
        base_frame: the arm chain's first link.
        camera_frame: the wrist camera's optical frame (OpenCV axes), or None.
        locked: joint name -> value of every other movable joint (rad or m).
        warnings: what did not stop the kinematics (a mesh not found...), one line each.
        xml: the URDF text with absolute mesh paths (for a display such as viser's URDF view).
    """

    urdf_path: Path
    model: pin.Model
    data: pin.Data = field(repr=False)
    joint_names: tuple[str, ...]
    q_min: np.ndarray
    q_max: np.ndarray
    v_max: np.ndarray
    q_home: np.ndarray
    finger_names: tuple[str, ...] = ()
    finger_max: float = FINGER_STROKE
    tcp_frame: str = "tcp"
    base_frame: str = "world"
    camera_frame: str | None = None
    locked: dict[str, float] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    xml: str = field(default="", repr=False)
    _display: Any = field(default=None, init=False, repr=False, compare=False)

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

    def frame_pose(self, q: np.ndarray, frame: str | None = None) -> np.ndarray:
        """(4, 4) world pose of ``frame`` (default: the TCP) at joints ``q`` (n,) rad."""
        q = self.check_q(q)
        fid = self.frame_id(frame or self.tcp_frame)
        pin.forwardKinematics(self.model, self.data, q)
        return np.array(pin.updateFramePlacement(self.model, self.data, fid).homogeneous)

    def fk(self, q: np.ndarray) -> np.ndarray:
        """(4, 4) world pose of the TCP."""
        return self.frame_pose(q, self.tcp_frame)

    def camera_pose(self, q: np.ndarray) -> np.ndarray:
        """(4, 4) world pose ``T_world_camera`` of the wrist camera's optical frame (z forward, x right, y down)."""
        if self.camera_frame is None:
            raise RobotError(f"robot model {self.urdf_path.name}: no camera link; name it with --camera-link")
        return self.frame_pose(q, self.camera_frame)

    def frame_poses(self, q: np.ndarray, frames: list[str]) -> dict[str, np.ndarray]:
        """World poses (4, 4) of several frames at once."""
        q = self.check_q(q)
        pin.framesForwardKinematics(self.model, self.data, q)
        return {f: np.array(self.data.oMf[self.frame_id(f)].homogeneous) for f in frames}

    def jacobian(self, q: np.ndarray, frame: str | None = None) -> np.ndarray:
        """(6, n) Jacobian of ``frame``'s (default: the TCP's) twist ``[v, w]`` (world axes, at the frame origin)."""
        q = self.check_q(q)
        fid = self.frame_id(frame or self.tcp_frame)
        J = pin.computeFrameJacobian(self.model, self.data, q, fid, pin.LOCAL_WORLD_ALIGNED)
        return np.array(J)

    def within_limits(self, q: np.ndarray, tol: float = 1e-9) -> bool:
        q = self.check_q(q)
        return bool(np.all(q >= self.q_min - tol) and np.all(q <= self.q_max + tol))

    def random_q(self, rng: np.random.Generator, margin: float = 0.0) -> np.ndarray:
        """A uniformly random configuration inside the limits (shrunk by ``margin`` rad)."""
        return rng.uniform(self.q_min + margin, self.q_max - margin)

    def full_configuration(self, q: np.ndarray, finger: float = 0.0) -> dict[str, float]:
        """Joint name -> value for the whole URDF (arm, fingers at ``finger`` m, the rest at their locked value)."""
        q = self.check_q(q)
        out = dict(self.locked)
        out.update({n: float(v) for n, v in zip(self.joint_names, q, strict=True)})
        for n in self.finger_names:
            out[n] = float(np.clip(finger, 0.0, self.finger_max))
        return out

    def display_urdf(self) -> Any:
        """The description as a ``yourdfpy.URDF`` with its meshes loaded, built once per model (for viser).

        Meshes that could not be found are skipped (they are in :attr:`warnings`). Thread-safe: the app's
        clients share one.
        """
        with _DISPLAY_LOCK:
            if self._display is None:
                import io

                import yourdfpy

                self._display = yourdfpy.URDF.load(
                    io.StringIO(self.xml), build_collision_scene_graph=False, load_collision_meshes=False,
                    filename_handler=lambda fname: fname,
                )  # fmt: skip
            return self._display


def load_robot(urdf_path: str | Path | None = None) -> RobotModel:
    """Load a description (default: the bundled GP4, or the one :func:`set_default_robot` chose).

    A path alone uses the defaults of :class:`~gta_core.robot.source.RobotSpec`; cached per file.
    """
    if urdf_path is None and _DEFAULT[0] is not None:
        return _DEFAULT[0]
    return load_robot_spec(RobotSpec(urdf=Path(urdf_path) if urdf_path is not None else None))


_DEFAULT: list[RobotModel | None] = [None]


def set_default_robot(robot: RobotModel | None) -> None:
    """Make ``robot`` what :func:`load_robot` returns without a path, in this process (None: the bundled one).

    ``gta app --urdf`` uses it, so every rollout the server runs uses the loaded description.
    """
    _DEFAULT[0] = robot


def load_robot_spec(spec: RobotSpec, dof: int = 0) -> RobotModel:
    """Load the description ``spec`` names (cached per spec and file version).

    Args:
        spec: the file, package paths, xacro arguments and links (see :class:`RobotSpec`).
        dof: the actuated joints the caller needs (6 for position and orientation; 0: no check).

    Raises:
        RobotDescriptionError: the file is missing or malformed (URDF or xacro), a link or joint named in
            ``spec`` is not in it, the tree has a loop, an arm joint has no velocity or position limits, or
            the arm has fewer than ``dof`` joints.
    """
    robot = _load_spec(spec.key(), spec)
    if dof:
        check_dof(_chain_of(robot), dof, robot.urdf_path.name)
    return robot


def _chain_of(robot: RobotModel) -> Chain:
    return Chain(robot.base_frame, robot.tcp_frame, "", robot.camera_frame, tuple(robot.joint_names),
                 robot.finger_names, robot.q_min, robot.q_max, robot.v_max, robot.finger_max)  # fmt: skip


@functools.lru_cache(maxsize=8)
def _load_spec(key: tuple[Any, ...], spec: RobotSpec) -> RobotModel:
    desc = read_description(spec, default_urdf_path())
    return build_robot(desc, spec)


def build_robot(desc: Description, spec: RobotSpec) -> RobotModel:
    """A :class:`RobotModel` from a read description (see :func:`load_robot_spec`)."""
    tree = kinematic_tree(desc.root, desc.path.name)
    chain = select_chain(tree, spec.base_link, spec.tcp_link, spec.camera_link, spec.finger_joints)
    if not chain.arm:
        check_dof(chain, 1, tree.name, "the controller")
    try:
        full = pin.buildModelFromXML(pinocchio_xml(desc.root, chain))
    except Exception as e:  # pinocchio raises plain RuntimeError/ValueError on bad XML
        msg = " ".join(str(e).split())
        raise RobotDescriptionError(f"{desc.path}: malformed URDF, Pinocchio could not build it: {msg}") from e
    q_lock = pin.neutral(full)
    lock = []
    for jid in range(1, full.njoints):  # every joint off the arm (floating or planar ones too) is locked
        jn = full.names[jid]
        if jn in chain.arm:
            continue
        lock.append(jid)
        if jn in chain.locked and full.joints[jid].nq == 1:
            q_lock[full.joints[jid].idx_q] = chain.locked[jn]
    model = pin.buildReducedModel(full, lock, q_lock) if lock else full
    names = tuple(model.names[i] for i in range(1, model.njoints))
    if names != chain.arm or model.nq != len(chain.arm):
        raise RobotDescriptionError(
            f"{desc.path}: Pinocchio's reduced model has joints {names} (nq {model.nq}), expected the arm {chain.arm}"
        )
    model.lowerPositionLimit = chain.q_min.copy()
    model.upperPositionLimit = chain.q_max.copy()
    model.velocityLimit = chain.v_max.copy()
    for frame in (chain.tcp_link, chain.base_link, chain.camera_link):
        if frame is not None and not model.existFrame(frame):
            raise RobotDescriptionError(f"{desc.path}: link '{frame}' has no frame in Pinocchio's model")
    return RobotModel(
        urdf_path=desc.path,
        model=model,
        data=model.createData(),
        joint_names=names,
        q_min=chain.q_min.copy(),
        q_max=chain.q_max.copy(),
        v_max=chain.v_max.copy(),
        q_home=_home(chain),
        finger_names=chain.fingers,
        finger_max=chain.finger_max if chain.finger_max is not None else FINGER_STROKE,
        tcp_frame=chain.tcp_link,
        base_frame=chain.base_link,
        camera_frame=chain.camera_link,
        locked=dict(chain.locked),
        warnings=tuple(desc.warnings + chain.warnings),
        xml=desc.xml(),
    )


def _home(chain: Chain) -> np.ndarray:
    """The GP4's ready posture for a 6-joint arm whose limits hold it; otherwise 0 clipped into the limits."""
    if len(chain.arm) == len(Q_HOME) and np.all(Q_HOME >= chain.q_min) and np.all(Q_HOME <= chain.q_max):
        return Q_HOME.copy()
    return np.clip(np.zeros(len(chain.arm)), chain.q_min, chain.q_max)


def load_urdf_display(urdf_path: str | Path | None = None) -> Any:
    """The description loaded with yourdfpy (for the viser display); returns a ``yourdfpy.URDF``."""
    return load_robot(urdf_path).display_urdf()
