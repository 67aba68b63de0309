"""Roll a grounded skill out on the GP4 at a fixed control period.

Each control step: forward kinematics -> :class:`~gta_core.skills.base.WorldState`
(every object keypoint, moved with the gripper once attached, plus
``"gripper.tcp"``; object axes, ``"gripper.x|y|z"`` and ``"world.x|y|z"``; the
contact force; the step time) -> each controller's task rows -> the QP cascade
by priority (``gta_core.robot.qp``) -> ``q += qd dt``.

A step ends when every controller is ``done`` (converged, force reached,
waypoints done), then runs its gripper action: a grasp closes the fingers
(animated at the Hand-E's 0.15 m/s) and attaches the object rigidly at
``T_tcp_object`` (recorded at grasp time); a release opens them and detaches it.
A step fails on a timeout or a stall (over ``stall_time`` s the TCP moved less
than ``stall_motion`` and no controller's error shrank by ``stall_progress``,
while not converged); a failure is a *result* (the step's
``success`` is false, ``reason`` says why) and the rollout stops there.

Point and axis names: ``"<object>.<keypoint>"`` / ``"<object>.<axis>"`` for object
features, ``"gripper.tcp"``, ``"gripper.x"`` (tool0 x), ``"gripper.y"`` (the
finger direction), ``"gripper.z"`` (the approach axis), ``"world.x|y|z"``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gta_core.errors import RobotError, StepFailedError, UnreachableTargetError
from gta_core.robot.contact import CloudContact, ContactSpec, PlaneContact, force_along
from gta_core.robot.model import RobotModel, load_robot
from gta_core.robot.qp import QPConfig, joint_velocity_bounds, posture_level, solve_levels, task_levels
from gta_core.skills.base import Controller, TaskRows, WorldState

WORLD_AXES = {"world.x": np.eye(3)[0], "world.y": np.eye(3)[1], "world.z": np.eye(3)[2]}
FINGER_OPEN = 0.025  # m per finger
FINGER_SPEED = 0.15  # m/s


@dataclass
class RolloutObject:
    """An object of the scene at its grounded pose (world frame).

    Attributes:
        name: object name used as the prefix of its points and axes.
        points: keypoint name -> (3,) world point, m.
        axes: axis name -> (3,) world unit vector.
        cloud: optional (N, 3) world points (for the grasp width and the display).
    """

    name: str
    points: dict[str, np.ndarray] = field(default_factory=dict)
    axes: dict[str, np.ndarray] = field(default_factory=dict)
    cloud: np.ndarray | None = None


@dataclass
class RolloutStep:
    """One skill step as the rollout needs it.

    Attributes:
        name: step name.
        controllers: grounded controllers (``priority`` 0 highest; equal priorities are stacked).
        grasp: object to grasp once the controllers converge (close the fingers, attach it), or None.
        release: open the fingers and detach the held object once the controllers converge.
        contact: the surface the tool touches in this step, or None.
        timeout: s.
        hold: s to keep running after convergence (e.g. to show a force held).
        done: the step's termination test; default: every controller is ``done``.
    """

    name: str
    controllers: list[Controller]
    grasp: str | None = None
    release: bool = False
    contact: ContactSpec | None = None
    timeout: float = 20.0
    hold: float = 0.0
    done: Callable[[WorldState], bool] | None = None

    def finished(self, state: WorldState) -> bool:
        if self.done is not None:
            return bool(self.done(state))
        return all(c.done(state) for c in self.controllers)


@dataclass
class RolloutConfig:
    """Rollout settings: ``dt`` (s), the QP settings, stall detection, force tolerance (fraction)."""

    dt: float = 0.01
    qp: QPConfig = field(default_factory=QPConfig)
    stall_time: float = 1.5
    stall_motion: float = 0.005  # m of TCP motion over the stall window that counts as moving
    stall_progress: float = 0.01  # relative error decrease over the window that counts as progress
    force_tolerance: float = 0.15
    force_hold: float = 0.5  # s a force step keeps running once it is done, so the hold is shown (and measured)
    reset_force_integral_on_contact: bool = True  # contact onset resets the ForceAlign integral (no approach windup)
    contact_surface: str = "plane"  # "plane" (the grounded plane) or "cloud" (the target's local point cloud)

    def __post_init__(self) -> None:
        if self.contact_surface not in ("plane", "cloud"):
            raise RobotError(f"contact_surface {self.contact_surface!r} is not one of plane, cloud")
        if not (self.force_hold >= 0 and math.isfinite(self.force_hold)):
            raise RobotError(f"force_hold must be a non-negative number of seconds, got {self.force_hold}")

    grasp_width: float = 0.01  # m per finger when the object width cannot be measured


@dataclass
class StepResult:
    """What happened in one step (the trajectory.json per-step schema)."""

    name: str
    start: int
    end: int
    success: bool
    controllers: list[dict[str, Any]]
    force: list[float] | None = None
    force_target: float | None = None
    force_hold_error: float | None = None
    reason: str = ""
    error_type: str | None = None
    qp_time_ms: float = 0.0

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "start": self.start,
            "end": self.end,
            "success": self.success,
            "controllers": self.controllers,
            "force": self.force,
            "force_target": self.force_target,
            "force_hold_error": self.force_hold_error,
            "reason": self.reason,
            "error_type": self.error_type,
            "qp_time_ms": self.qp_time_ms,
        }


def _pose7(T: np.ndarray) -> list[float]:
    """[x, y, z, qw, qx, qy, qz] of a (4, 4) pose."""
    import pinocchio as pin

    quat = pin.Quaternion(np.ascontiguousarray(T[:3, :3]))
    return [round(float(v), 6) for v in (*T[:3, 3], quat.w, quat.x, quat.y, quat.z)]


@dataclass
class Trajectory:
    """A rollout's samples and per-step results.

    Attributes:
        joint_names: (6,) arm joint names.
        t: (T,) s.   q: (T, 6) rad.   gripper: (T,) finger position (m per finger, 0 closed, 0.025 open).
        tcp: (T, 4, 4) TCP poses.   objects: name -> (T, 4, 4) T_world_object (identity = as grounded).
        steps: per-step results.   q_min, q_max, v_max: (6,) the limits used.
        force: (T,) measured push along the active ForceAlign axis (N), 0 outside force steps.
    """

    joint_names: list[str]
    dt: float
    t: np.ndarray
    q: np.ndarray
    gripper: np.ndarray
    tcp: np.ndarray
    objects: dict[str, np.ndarray]
    steps: list[StepResult]
    q_min: np.ndarray
    q_max: np.ndarray
    v_max: np.ndarray
    force: np.ndarray
    solver: str = "daqp"
    mode: str = "strict"
    attachments: list[dict[str, Any]] = field(default_factory=list)

    @property
    def success(self) -> bool:
        return bool(self.steps) and all(s.success for s in self.steps)

    @property
    def failed_step(self) -> StepResult | None:
        return next((s for s in self.steps if not s.success), None)

    def joint_velocities(self) -> np.ndarray:
        """(T-1, 6) finite-difference joint velocities, rad/s."""
        return np.diff(self.q, axis=0) / self.dt if len(self.q) > 1 else np.zeros((0, self.q.shape[1]))

    def limit_report(self) -> dict[str, float]:
        """Worst use of the limits: max over samples of position overshoot (rad) and |qd| / v_max."""
        over = np.maximum(self.q - self.q_max, self.q_min - self.q).max() if len(self.q) else 0.0
        qd = self.joint_velocities()
        vr = float((np.abs(qd) / self.v_max).max()) if len(qd) else 0.0
        return {"max_position_overshoot_rad": float(max(over, 0.0)), "max_velocity_ratio": vr}

    def to_json(self) -> dict[str, Any]:
        return {
            "joint_names": list(self.joint_names),
            "dt": self.dt,
            "t": [round(float(v), 6) for v in self.t],
            "q": np.round(self.q, 6).tolist(),
            "gripper": np.round(self.gripper, 6).tolist(),
            "tcp": [_pose7(T) for T in self.tcp],
            "objects": {n: [_pose7(T) for T in Ts] for n, Ts in self.objects.items()},
            "object_pose_format": "[x, y, z, qw, qx, qy, qz] of T_world_object; identity = the grounded pose",
            "attachments": self.attachments,
            "force": np.round(self.force, 4).tolist(),
            "steps": [s.to_json() for s in self.steps],
            "success": self.success,
            "limits": {"q_min": self.q_min.tolist(), "q_max": self.q_max.tolist(), "v_max": self.v_max.tolist()},
            "limit_report": self.limit_report(),
            "solver": self.solver,
            "mode": self.mode,
        }

    def save(self, path: str | Path) -> Path:
        from gta_core.io import write_json

        return write_json(path, self.to_json(), indent=None)


class _Scene:
    """Mutable world during a rollout: objects, what is held, the gripper opening."""

    def __init__(self, objects: Sequence[RolloutObject], world_axes: dict[str, np.ndarray]) -> None:
        self.world_axes = {**WORLD_AXES, **world_axes}
        self.objects = {o.name: o for o in objects}
        self.pose = {o.name: np.eye(4) for o in objects}  # T_world_object (world = as grounded)
        self.held: str | None = None
        self.T_tcp_held = np.eye(4)
        self.finger = FINGER_OPEN

    def update_held(self, T_world_tcp: np.ndarray) -> None:
        if self.held is not None:
            self.pose[self.held] = T_world_tcp @ self.T_tcp_held

    def state(self, T_world_tcp: np.ndarray, force: np.ndarray, t: float) -> WorldState:
        points: dict[str, np.ndarray] = {"gripper.tcp": T_world_tcp[:3, 3].copy()}
        axes: dict[str, np.ndarray] = dict(self.world_axes)
        for i, a in enumerate("xyz"):
            axes[f"gripper.{a}"] = T_world_tcp[:3, i].copy()
        for name, obj in self.objects.items():
            T = self.pose[name]
            R, p = T[:3, :3], T[:3, 3]
            for k, v in obj.points.items():
                points[f"{name}.{k}"] = R @ v + p
            for k, v in obj.axes.items():
                axes[f"{name}.{k}"] = R @ v
        return WorldState(T_world_tcp=T_world_tcp.copy(), points=points, axes=axes, force=force.copy(), t=t)


def _group_rows(controllers: Sequence[Controller], rows: Sequence[TaskRows]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Stack rows of equal priority; levels sorted by priority (0 first)."""
    levels: dict[int, list[TaskRows]] = {}
    for c, r in zip(controllers, rows, strict=True):
        if r.A.shape[0]:
            levels.setdefault(int(c.priority), []).append(r)
    return [(np.vstack([r.A for r in levels[k]]), np.concatenate([r.b for r in levels[k]])) for k in sorted(levels)]


def _tool_point(points: dict[str, np.ndarray], step: RolloutStep) -> np.ndarray:
    assert step.contact is not None
    if step.contact.tool_point not in points:
        raise RobotError(
            f"step {step.name!r}: contact tool_point {step.contact.tool_point!r} is not a known point; "
            f"known: {', '.join(sorted(points))}"
        )
    return points[step.contact.tool_point]


def _make_contact(step: RolloutStep, scene: _Scene, cfg: RolloutConfig) -> PlaneContact | None:
    """The step's contact model: the grounded plane, or (``contact_surface="cloud"``) the target's cloud.

    The cloud is taken at the target's pose at the start of the step (a target does not move while touched).
    A target without a cloud falls back to the plane.
    """
    spec = step.contact
    if spec is None:
        return None
    if cfg.contact_surface == "cloud" and spec.object is not None:
        obj = scene.objects.get(spec.object)
        if obj is not None and obj.cloud is not None and len(obj.cloud):
            T = scene.pose[spec.object]
            cloud = np.asarray(obj.cloud, dtype=np.float64).reshape(-1, 3) @ T[:3, :3].T + T[:3, 3]
            return CloudContact(spec, cloud)
    return PlaneContact(spec)


def _reset(c: Controller) -> None:
    reset = getattr(c, "reset", None)
    if callable(reset):
        reset()


def _force_axis(controllers: Sequence[Controller]) -> tuple[Controller | None, float | None]:
    for c in controllers:
        if c.type == "ForceAlign":
            target = getattr(c, "theta", None)
            if target is None:
                target = getattr(c, "force", None)
            return c, (float(np.asarray(target).reshape(-1)[0]) if target is not None else None)
    return None, None


def _measured_force(c: Controller, state: WorldState) -> float:
    """The push (N) a ForceAlign controller sees: its own ``measured(state)`` if it has one, else along its axis."""
    meas = getattr(c, "measured", None)
    if callable(meas):
        return float(meas(state))
    a = getattr(c, "a1", None)
    if isinstance(a, str):
        a = state.axes.get(a)
    if a is None:
        return float(np.linalg.norm(state.force))
    return force_along(state.force, np.asarray(a, dtype=np.float64).reshape(3))


class _Recorder:
    def __init__(self, robot: RobotModel, scene: _Scene) -> None:
        self.robot, self.scene = robot, scene
        self.t: list[float] = []
        self.q: list[np.ndarray] = []
        self.grip: list[float] = []
        self.tcp: list[np.ndarray] = []
        self.force: list[float] = []
        self.obj: dict[str, list[np.ndarray]] = {n: [] for n in scene.objects}

    def add(self, t: float, q: np.ndarray, T_tcp: np.ndarray, force: float) -> int:
        self.t.append(t)
        self.q.append(q.copy())
        self.grip.append(self.scene.finger)
        self.tcp.append(T_tcp.copy())
        self.force.append(force)
        for n in self.obj:
            self.obj[n].append(self.scene.pose[n].copy())
        return len(self.t) - 1


def _grasp_width(scene: _Scene, name: str, T_world_tcp: np.ndarray, default: float) -> float:
    obj = scene.objects[name]
    if obj.cloud is None or len(obj.cloud) == 0:
        return default
    pts = (scene.pose[name][:3, :3] @ np.asarray(obj.cloud, dtype=np.float64).T).T + scene.pose[name][:3, 3]
    rel = pts - T_world_tcp[:3, 3]
    near = rel[np.linalg.norm(rel, axis=1) < 0.02]
    if len(near) < 5:
        return default
    w = float(np.ptp(near @ T_world_tcp[:3, 1]))
    return float(np.clip(w / 2.0, 0.0, FINGER_OPEN))


def rollout(
    steps: Sequence[RolloutStep],
    objects: Sequence[RolloutObject] = (),
    robot: RobotModel | None = None,
    q0: np.ndarray | None = None,
    config: RolloutConfig | None = None,
    raise_on_failure: bool = False,
    world_axes: dict[str, np.ndarray] | None = None,
) -> Trajectory:
    """Execute ``steps`` from ``q0`` (default: the home posture) and record the trajectory.

    Raises:
        NoSolutionFound: a QP had no solution (never a NaN).
        StepFailedError / UnreachableTargetError: only with ``raise_on_failure``; otherwise the failure is
            recorded in the step's result and the rollout stops.
    """
    robot = robot or load_robot()
    cfg = config or RolloutConfig()
    dt = cfg.dt
    if not (dt > 0 and math.isfinite(dt)):
        raise RobotError(f"rollout: dt must be a positive number of seconds, got {dt}")
    q = robot.check_q(robot.q_home if q0 is None else q0).copy()
    if not robot.within_limits(q):
        raise RobotError(f"rollout: start configuration {q.tolist()} is outside the joint limits")
    scene = _Scene(objects, world_axes or {})
    rec = _Recorder(robot, scene)
    T = robot.fk(q)
    rec.add(0.0, q, T, 0.0)
    t_global = 0.0
    results: list[StepResult] = []
    attachments: list[dict[str, Any]] = []
    window = max(2, int(round(cfg.stall_time / dt)))

    for step in steps:
        start = len(rec.t) - 1
        for c in step.controllers:
            _reset(c)
        contact = _make_contact(step, scene, cfg)
        fctl, ftarget = _force_axis(step.controllers)
        hold = max(step.hold, cfg.force_hold) if fctl is not None else step.hold
        force = np.zeros(3)
        tool_prev: np.ndarray | None = None
        in_contact = False
        if contact is not None:  # a step that starts in contact (scrape after press) sees that force at once
            T = robot.fk(q)
            scene.update_held(T)
            tool_prev = _tool_point(scene.state(T, force, 0.0).points, step)
            force = contact.force(tool_prev, np.zeros(3))
            in_contact = bool(force @ force > 0.0)
        forces: list[float] = []
        t_step = 0.0
        qp_time = 0.0
        n_solves = 0
        reason = ""
        err_type: str | None = None
        success = False
        last_rows: list[TaskRows] = []
        hist_p: list[np.ndarray] = []
        hist_e: list[list[float]] = []
        done_since: float | None = None
        while True:
            T = robot.fk(q)
            scene.update_held(T)
            state = scene.state(T, force, t_step)
            rows = [c.rows(state, dt) for c in step.controllers]
            last_rows = rows
            fmeas = _measured_force(fctl, state) if fctl is not None else 0.0
            if step.finished(state):
                done_since = t_step if done_since is None else done_since
                if t_step - done_since >= hold - 1e-9:
                    success = True
                    break
            else:
                done_since = None
            if t_step >= step.timeout - 1e-9:
                reason = f"timeout after {step.timeout:g} s: " + _error_summary(step.controllers, rows)
                err_type = "StepFailedError"
                break
            hist_p.append(T[:3, 3].copy())
            hist_e.append([float(r.error) for r in rows])
            if len(hist_p) > window and _stalled(hist_p, hist_e, rows, window, cfg):
                reason, err_type = _stall_reason(robot, q, step.controllers, rows, cfg.stall_time)
                break
            J = robot.jacobian(q)
            levels = task_levels(_group_rows(step.controllers, rows), J) + [posture_level(q, robot.q_home, cfg.qp)]
            lb, ub = joint_velocity_bounds(q, robot.q_min, robot.q_max, robot.v_max, dt, cfg.qp)
            res = solve_levels(levels, lb, ub, cfg.qp)
            qp_time += res.solve_time
            n_solves += 1
            q = np.clip(q + res.qd * dt, robot.q_min, robot.q_max)
            t_step += dt
            t_global += dt
            T = robot.fk(q)
            scene.update_held(T)
            if contact is not None:
                p_tool = _tool_point(scene.state(T, force, t_step).points, step)
                v_tool = (p_tool - tool_prev) / dt if tool_prev is not None else np.zeros(3)
                tool_prev = p_tool
                force = contact.force(p_tool, v_tool)
                if not in_contact and float(force @ force) > 0.0:
                    in_contact = True
                    if cfg.reset_force_integral_on_contact and fctl is not None:
                        _reset(fctl)  # the free-space approach wound the integral up: start the contact phase clean
            if fctl is not None:
                fmeas = _measured_force(fctl, scene.state(T, force, t_step))
                forces.append(fmeas)
            rec.add(t_global, q, T, fmeas)

        if success and (step.grasp or step.release):
            t_global = _gripper_action(robot, scene, rec, q, step, cfg, t_global, attachments)
        hold_err = _hold_error(forces, ftarget, cfg.force_tolerance) if ftarget else None
        if success and hold_err is not None and hold_err > cfg.force_tolerance:
            success = False
            reason = f"force left the {cfg.force_tolerance:.0%} band around {ftarget:g} N (worst {hold_err:.0%})"
            err_type = "StepFailedError"
        ctl_json = [
            {"type": c.type, "priority": int(c.priority), "final_error": float(r.error), "unit": r.unit}
            for c, r in zip(step.controllers, last_rows, strict=True)
        ]
        results.append(
            StepResult(
                name=step.name,
                start=start,
                end=len(rec.t) - 1,
                success=success,
                controllers=ctl_json,
                force=[round(f, 4) for f in forces] if fctl is not None else None,
                force_target=ftarget,
                force_hold_error=hold_err,
                reason=reason or "converged",
                error_type=err_type,
                qp_time_ms=1e3 * qp_time / max(n_solves, 1),
            )
        )
        if not success:
            if raise_on_failure:
                cls = UnreachableTargetError if err_type == "UnreachableTargetError" else StepFailedError
                raise cls(f"step {step.name!r} failed: {reason}")
            break

    return Trajectory(
        joint_names=list(robot.joint_names),
        dt=dt,
        t=np.array(rec.t),
        q=np.array(rec.q),
        gripper=np.array(rec.grip),
        tcp=np.array(rec.tcp),
        objects={n: np.array(v) for n, v in rec.obj.items()},
        steps=results,
        q_min=robot.q_min.copy(),
        q_max=robot.q_max.copy(),
        v_max=robot.v_max.copy(),
        force=np.array(rec.force),
        solver=cfg.qp.solver,
        mode=cfg.qp.mode,
        attachments=attachments,
    )


def _gripper_action(robot, scene: _Scene, rec: _Recorder, q, step: RolloutStep, cfg, t_global, attachments) -> float:
    T = robot.fk(q)
    if step.release:
        target = FINGER_OPEN
        if scene.held is not None:
            attachments.append({"object": scene.held, "event": "release", "sample": len(rec.t) - 1})
        scene.held = None
    else:
        assert step.grasp is not None
        if step.grasp not in scene.objects:
            raise RobotError(f"step {step.name!r}: grasp object {step.grasp!r} is not in the scene")
        target = _grasp_width(scene, step.grasp, T, cfg.grasp_width)
    n = max(1, int(math.ceil(abs(scene.finger - target) / (FINGER_SPEED * cfg.dt))))
    start = scene.finger
    for i in range(1, n + 1):
        scene.finger = start + (target - start) * i / n
        t_global += cfg.dt
        rec.add(t_global, q, T, rec.force[-1] if rec.force else 0.0)
    if step.grasp and not step.release:
        scene.held = step.grasp
        scene.T_tcp_held = np.linalg.inv(T) @ scene.pose[step.grasp]
        attachments.append(
            {"object": step.grasp, "event": "grasp", "sample": len(rec.t) - 1, "T_tcp_object": scene.T_tcp_held}
        )
    return t_global


def _hold_error(forces: list[float], target: float, tol: float) -> float | None:
    """Worst relative deviation from ``target`` once the force has converged.

    The hold phase starts at the first sample within 5% of the target (or, failing that, within ``tol``);
    if the force never gets within ``tol`` the smallest deviation is returned (so it reads as a failure).
    """
    if not forces or target == 0:
        return None
    f = np.asarray(forces)
    dev = np.abs(f - target) / abs(target)
    for band in (0.05, tol):
        inside = np.flatnonzero(dev <= band)
        if inside.size:
            return float(np.max(dev[inside[0] :]))
    return float(np.min(dev))


def _error_summary(controllers: Sequence[Controller], rows: Sequence[TaskRows]) -> str:
    return ", ".join(
        f"{c.type}[p{c.priority}] error {r.error:.4g} {r.unit}" for c, r in zip(controllers, rows, strict=True)
    )


_ABS_PROGRESS = {"m": 1e-4, "rad": 1e-3, "N": 0.05}


def _stalled(hist_p, hist_e, rows, window: int, cfg: RolloutConfig) -> bool:
    """No progress over the window: the TCP barely moved and no controller's error shrank noticeably."""
    if float(np.linalg.norm(hist_p[-1] - hist_p[-1 - window])) >= cfg.stall_motion:
        return False
    for k, r in enumerate(rows):
        before, now = hist_e[-1 - window][k], hist_e[-1][k]
        if before - now > max(cfg.stall_progress * before, _ABS_PROGRESS.get(r.unit, 1e-4)):
            return False
    return True


def _stall_reason(robot: RobotModel, q, controllers, rows, stall_time: float) -> tuple[str, str]:
    margin = 1e-3
    at_lim = [
        n
        for n, v, lo, hi in zip(robot.joint_names, q, robot.q_min, robot.q_max, strict=True)
        if v <= lo + margin or v >= hi - margin
    ]
    s = np.linalg.svd(robot.jacobian(q)[:3], compute_uv=False)
    msg = f"stalled: no progress for {stall_time:g} s; " + _error_summary(controllers, rows)
    if at_lim:
        return msg + f"; joints at their limits: {', '.join(at_lim)} (target unreachable for the GP4)", (
            "UnreachableTargetError"
        )
    if s[-1] < 0.02:
        return msg + "; the arm is at a singularity (fully stretched?): target unreachable", "UnreachableTargetError"
    return msg, "StepFailedError"


def from_grounded(task: Any) -> tuple[list[RolloutStep], list[RolloutObject]]:
    """Rollout steps and objects from a :class:`gta_core.skills.grounded.GroundedTask`.

    Each step keeps the grounded step's own termination (``GroundedStep.done``) and timeout; its grasp
    (``{"object", ...}``), release, and contact (``{"tool_point", "point", "normal", "stiffness", "damping"}``)
    become the rollout's gripper action and spring.
    """
    objects = []
    for name, obj in task.objects.items():
        cloud = np.asarray(obj.cloud, dtype=np.float64).reshape(-1, 3) if len(obj.cloud) else None
        objects.append(
            RolloutObject(
                name,
                {k: np.asarray(kp.point, dtype=np.float64) for k, kp in obj.keypoints.items()},
                {k: np.asarray(a.vector, dtype=np.float64) for k, a in obj.axes.items()},
                cloud,
            )
        )
    steps = []
    for gs in task.steps:
        contact = None
        if gs.contact:
            c = gs.contact
            sp = c.get("surface_point")
            contact = ContactSpec(
                str(c["tool_point"]),
                np.asarray(c.get("point", sp), dtype=np.float64),
                np.asarray(c.get("normal", c.get("surface_normal")), dtype=np.float64),
                float(c.get("stiffness", 2000.0)),
                float(c.get("damping", 20.0)),
                object=sp.split(".", 1)[0] if isinstance(sp, str) and "." in sp else None,
            )
        steps.append(
            RolloutStep(
                name=gs.name,
                controllers=list(gs.controllers),
                grasp=(gs.grasp or {}).get("object") if gs.grasp else None,
                release=bool(gs.release),
                contact=contact,
                timeout=float(gs.timeout),
                done=gs.done,
            )
        )
    return steps, objects


def rollout_task(task: Any, config: RolloutConfig | None = None, robot: RobotModel | None = None) -> Trajectory:
    """Roll a grounded task out from the home posture (see :func:`rollout`); world axes come with it."""
    steps, objects = from_grounded(task)
    extra = {k: np.asarray(a.vector, dtype=np.float64) for k, a in getattr(task, "world_axes", {}).items()}
    return rollout(steps, objects, robot=robot, config=config, world_axes=extra)
