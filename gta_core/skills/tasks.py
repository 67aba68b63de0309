"""Grounding lifted tasks: keypoints transferred to the targets, axes built, controllers instantiated.

The task files themselves (YAML) are parsed and validated by :mod:`gta_core.skills.task_schema`; its
names are re-exported here, so ``from gta_core.skills.tasks import load_task, ground_task`` keeps working.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np

from gta_core.errors import GroundingError, GTAError, SchemaError
from gta_core.scene import Frame, load_frame, load_keypoints
from gta_core.skills.axes import ground_axis
from gta_core.skills.controllers import (
    CONTROLLER_TYPES,
    WORLD_AXES,
    ForceAlign,
    PosAlign,
    PosWaypoint,
    TaskAxisController,
)
from gta_core.skills.grounded import (
    DEFAULT_FORCE_TOL,
    DEFAULT_POSITION_TOL,
    DEFAULT_ROTATION_TOL,
    GroundedObject,
    GroundedStep,
    GroundedTask,
)
from gta_core.skills.projection import DegenerateAxisWarning, project_axes
from gta_core.skills.schema_base import one_of
from gta_core.skills.task_schema import (
    AxisSpec,
    ControllerSpec,
    LiftedSkill,
    LiftedTask,
    ObjectSpec,
    StepSpec,
    bind_skill,
    load_skill,
    load_task,
    parse_task,
)

MAX_CLOUD_POINTS = 5000


def ground_task(
    task: LiftedTask | str | Path,
    targets: dict[str, str | Path | Frame] | None = None,
    backbone: Any = "auto",
    progress: bool = True,
    target_objects: dict[str, Any] | None = None,
    **match_options: Any,
) -> GroundedTask:
    """Ground a lifted task on target frames.

    For each object: load its reference frame and keypoints, transfer the keypoints to its
    target frame (``targets[name]``, else the file's default) with
    :func:`gta_core.correspondence.transfer`, build its axes (with provenance) and a point
    cloud; then instantiate every step's controllers (priority = list position) and project
    the world-fixed controller axes of each step into the null space of the higher ones,
    translational and rotational separately (dropped ones are reported in ``warnings``).

    Args:
        task: a :class:`LiftedTask` or a task file path.
        targets: ``{object: frame dir | Frame}`` overriding the default targets.
        backbone: a backbone name (``auto``, ``geometry``...) or instance; shared by all objects.
        progress: show a progress bar per object.
        target_objects: ``{object: [u, v]}``, a pixel on that object in its target frame, for scenes of several
            objects (default: the target object that best matches the reference object).
        match_options: passed to the matcher (estimator, temperature...).

    Raises:
        SchemaError: an unknown object in ``targets`` or an object without any target.
        GroundingError: a keypoint or axis cannot be grounded (names the object and axis).
    """
    from gta_core.correspondence import resolve_backbone, transfer

    lt = task if isinstance(task, LiftedTask) else load_task(task)
    where = str(lt.path) if lt.path else lt.name
    targets = dict(targets or {})
    for k in [*targets, *(target_objects or {})]:
        if k not in lt.objects:
            raise SchemaError(f"{where}: targets: unknown object '{k}'; known objects: {one_of(lt.objects)}")
    bb, bb_name, bb_reason = resolve_backbone(backbone)
    warn_list: list[str] = []
    objects: dict[str, GroundedObject] = {}
    frames: dict[str, Frame] = {}
    names = list(lt.objects)
    it: Any = names
    if progress:
        try:
            from tqdm import tqdm

            it = tqdm(names, desc=f"grounding {lt.name}", unit="object", leave=False)
        except ImportError:  # pragma: no cover
            pass
    for name in it:
        spec = lt.objects[name]
        tgt = targets.get(name, spec.target)
        if tgt is None:
            raise SchemaError(
                f"{where}: objects.{name}: no target frame; add 'target:' or pass targets={{'{name}': DIR}}"
            )
        frame = tgt if isinstance(tgt, Frame) else load_frame(tgt)
        ref = load_frame(spec.reference_frame)
        kps = load_keypoints(spec.reference_keypoints, ref.camera)
        pick = (target_objects or {}).get(name)
        try:
            tr = transfer(ref, kps, frame, bb, target_object=pick, **match_options)
        except GroundingError as e:
            raise GroundingError(f"{where}: object {name}: {e}") from None
        if tr.failures:  # the controllers need every keypoint of the object
            kn, why = next(iter(tr.failures.items()))
            raise GroundingError(f"{where}: object {name}: keypoint '{kn}' did not ground: {why}")
        if tr.target_object is not None:  # a close call between two target objects, for one
            warn_list.extend(f"{name}: {w}" for w in tr.target_object.warnings)
        for kn, kp in tr.keypoints.items():
            if kp.low_confidence:
                warn_list.append(f"{name}.{kn}: low-confidence match (score {kp.score:.2f}) in {frame.name}")
        cloud, colors = _object_cloud(frame, np.array([k.point for k in tr.keypoints.values()]))
        objects[name] = GroundedObject(
            name,
            spec.cls,
            spec.role,
            frame.name,
            dict(tr.keypoints),
            {},
            cloud,
            colors,
            None if frame.path is None else str(frame.path),
        )
        frames[name] = frame

    world_axes = _ground_axes(lt, objects, frames, where)
    gt = GroundedTask(
        lt.name,
        objects,
        [],
        bb_name,
        bb_reason,
        warn_list,
        world_axes,
        lt.description,
        None if lt.path is None else str(lt.path),
    )
    state0 = gt.world_state()
    tools = gt.tools()
    for step in lt.steps:
        gt.steps.append(_ground_step(step, state0, tools, warn_list))
    return gt


def _object_cloud(frame: Frame, kp_points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points of the object: above the table (z > 3 mm) and near its keypoints, at most 5000."""
    pts, cols, _ = frame.point_cloud(stride=1)
    if len(pts) == 0:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8)
    spread = float(np.max(np.linalg.norm(kp_points[:, None] - kp_points[None], axis=-1))) if len(kp_points) > 1 else 0.0
    reach = 0.5 * spread + 0.04
    centre = kp_points.mean(axis=0)
    near = np.linalg.norm(pts - centre, axis=1) <= reach
    keep = near & (pts[:, 2] > 0.003)
    pts, cols = pts[keep], cols[keep]
    if len(pts) > MAX_CLOUD_POINTS:
        idx = np.linspace(0, len(pts) - 1, MAX_CLOUD_POINTS).astype(int)
        pts, cols = pts[idx], cols[idx]
    return pts.astype(np.float32), cols.astype(np.uint8)


def _ground_axes(
    lt: LiftedTask, objects: dict[str, GroundedObject], frames: dict[str, Frame], where: str
) -> dict[str, Any]:
    from gta_core import grounding as gr

    builtin = {f"world.{k}" for k in WORLD_AXES}
    done: dict[str, gr.GroundedAxis] = {f"world.{k}": gr.axis_global(f"world.{k}", v) for k, v in WORLD_AXES.items()}

    def point(q: str) -> np.ndarray:
        obj, k = q.split(".", 1)
        return objects[obj].keypoints[k].point

    for q in lt.axes:
        try:
            a = ground_axis(lt.axes, q, point, frames.__getitem__, done)
        except GroundingError as e:
            raise GroundingError(f"{where}: axes.{q}: {e}") from None
        obj, _, ax = q.partition(".")
        if obj != "world":
            objects[obj].axes[ax] = a
    return {k: v for k, v in done.items() if k.startswith("world.") and k not in builtin}


def _ground_step(step: StepSpec, state0: Any, tools: list[str], warn_list: list[str]) -> GroundedStep:
    term = step.termination
    pos_tol = term.get("converged", {}).get("position")
    rot_tol = term.get("converged", {}).get("rotation")
    f_tol = term.get("force", {}).get("tolerance")
    controllers: list[TaskAxisController] = []
    for prio, cs in enumerate(step.controllers):
        params = dict(cs.params)
        cls = CONTROLLER_TYPES[cs.type]
        if "tolerance" not in params:
            if cs.type in ("PosAlign", "PosWaypoint"):
                params["tolerance"] = pos_tol or DEFAULT_POSITION_TOL
            elif cs.type == "AxisAlign":
                params["tolerance"] = rot_tol or DEFAULT_ROTATION_TOL
            else:
                params["tolerance"] = f_tol or DEFAULT_FORCE_TOL
        controllers.append(cls(**params, priority=prio))

    dropped: list[str] = []
    keep = set(range(len(controllers)))
    for translational in (True, False):
        group = [c for c in controllers if c.translational == translational]
        raw = [c.task_axis(state0, tools) for c in group]
        labels = [f"step '{step.name}': {c.type} (priority {c.priority}) {c.PROJECTED_PARAM}" for c in group]
        with warnings.catch_warnings(record=True) as rec:
            warnings.simplefilter("always", DegenerateAxisWarning)
            proj = project_axes(raw, names=labels)
        for w in rec:
            warn_list.append(str(w.message))
        force_axes: list[np.ndarray] = []
        for c, r, q in zip(group, raw, proj, strict=True):
            if r is None:
                pass
            elif q is None:
                dropped.append(f"{c.type} (priority {c.priority}): {c.describe()}")
                keep.discard(c.priority)
                continue
            else:
                c.set_projected(q)
                c.grounded["projected_axis"] = q.tolist()
                c.grounded["raw_axis"] = np.asarray(r).tolist()
            if translational and isinstance(c, (PosAlign, PosWaypoint)) and force_axes:
                c.null_axes = [a.copy() for a in force_axes]
            if isinstance(c, ForceAlign) and q is not None:
                force_axes.append(q)
    controllers = [c for c in controllers if c.priority in keep]
    for c in controllers:
        c.grounded = {**_grounded_values(c, state0), **c.grounded}

    grasp = None
    if step.grasp is not None:
        pt = state0.points[f"{step.grasp['object']}.{step.grasp['at']}"]
        grasp = {**step.grasp, "point": pt.tolist()}
    contact = None
    if step.contact is not None:
        contact = dict(step.contact)
        contact["point"] = state0.points[contact["surface_point"]].tolist()
        contact["normal"] = state0.axes[contact["surface_normal"]].tolist()
    return GroundedStep(step.name, controllers, grasp, step.release, contact, dict(term), dropped)


def _grounded_values(c: TaskAxisController, state: Any) -> dict[str, Any]:
    """Values of the controller's names at grounding (gripper names are only known at run time)."""
    out: dict[str, Any] = {}
    for k, name in c.refs().items():
        if name.startswith("gripper."):
            continue
        src = state.points if k in c.POINT_PARAMS else state.axes
        if name in src:
            out[k] = np.asarray(src[name]).tolist()
    try:
        if c.type == "AxisAlign" and not c.a2.startswith("gripper."):  # type: ignore[attr-defined]
            out["target"] = c.target(state).tolist()  # type: ignore[attr-defined]
        if c.type == "PosWaypoint":
            out["waypoints"] = c.waypoints(state).tolist()  # type: ignore[attr-defined]
            c.reset()
    except GTAError:
        pass
    return out


__all__ = [
    "AxisSpec",
    "ControllerSpec",
    "LiftedSkill",
    "LiftedTask",
    "ObjectSpec",
    "StepSpec",
    "bind_skill",
    "ground_task",
    "load_skill",
    "load_task",
    "parse_task",
]
