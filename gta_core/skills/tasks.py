"""Lifted tasks (YAML) and their grounding.

A task file (``yaml.safe_load`` only) bundles::

    name: scraping
    description: ...
    objects:                      # one reference per object; paths are relative to this file
      spatula:
        class: spatula
        role: tool                # tool (grasped, carried) | target (stays put)
        reference: {frame: ../spatula/reference_0, keypoints: ../spatula/reference_0/keypoints.json}
        target: ../spatula/target_v1_c0     # default target frame (overridable at grounding)
    axes:                         # "<object>.<axis>" or "world.<axis>", each one definition:
      world.down:       {global: [0, 0, -1]}
      spatula.tip_dir:  {from_keypoints: [neck, tip]}             # unit(tip - neck)
      pan.surface_normal: {normal_at: center, radius: 0.03}       # PCA normal, toward the camera
      pan.scrape_dir:   {from_keypoints: [handle, center], project_onto: surface_normal}
      pan.into:         {axis: surface_normal, negate: true}      # a copy, here flipped
      pan.side:         {cross: [surface_normal, scrape_dir]}     # unit(a x b)
      spatula.blade:    {principal_at: tip, radius: 0.02}         # largest-variance direction
    steps:
      - name: align
        controllers:              # highest priority first; the translational/rotational split is derived
          - AxisAlign: {a1: spatula.tip_dir, a2: pan.into, theta: [0, 0, 45], ref: pan.scrape_dir}
          - PosAlign: {g1: spatula.tip, g2: pan.center, theta: 0.03, alpha: world.up}
        grasp: {object: spatula, at: handle}     # close and attach at the END of the step
        release: false
        contact: {tool_point: spatula.tip, surface_point: pan.center, surface_normal: pan.surface_normal,
                  stiffness: 2000, damping: 30}  # N/m, N s/m: the preview's spring for force phases
        termination: {converged: {position: 0.003, rotation: 1}, force: {tolerance: 0.1}, waypoints: true,
                      timeout: 20}

Any axis definition may add ``negate: true`` and ``project_onto: <axis>``. Keypoint names in
definitions are the object's own, or ``"<object>.<keypoint>"``; axes referenced by
``project_onto``/``axis``/``cross`` must be defined above. A step may instead be
``{use: skill.yaml, bind: {role: object}}``, expanding a lifted skill (see :func:`load_skill`).

Termination: a step succeeds when every goal it lists (``converged``, ``force``,
``waypoints``) holds; ``timeout`` (s, default 20) is the failure limit, or, when no goal is
listed, simply the step's duration. ``converged``/``force`` tolerances become the default
tolerances of the step's controllers.

Every problem raises :class:`~gta_core.errors.SchemaError` naming the file, the field path
(``steps[2].controllers[0].AxisAlign.a2``), and the fix.
"""

from __future__ import annotations

import inspect
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from gta_core.errors import GroundingError, GTAError, KeypointsError, SchemaError
from gta_core.scene import Frame, load_frame, load_keypoints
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

ROLES = ("tool", "target")
AXIS_KINDS = ("global", "from_keypoints", "normal_at", "principal_at", "axis", "cross")
AXIS_OPTIONS = ("negate", "project_onto", "radius")
TERMINATIONS = ("converged", "force", "waypoints", "timeout")
GRIPPER_POINTS = ("gripper.tcp",)
GRIPPER_AXES = ("gripper.x", "gripper.y", "gripper.z")
MAX_CLOUD_POINTS = 5000
MAX_FILE_BYTES = 1 << 20


# --------------------------------------------------------------------------- lifted values


@dataclass
class ObjectSpec:
    """One object of a lifted task (paths resolved against the task file)."""

    name: str
    cls: str
    role: str
    reference_frame: Path
    reference_keypoints: Path
    target: Path | None
    keypoint_names: list[str]


@dataclass
class AxisSpec:
    """One axis definition: ``kind`` in :data:`AXIS_KINDS` with its ``args`` and options."""

    name: str  # qualified: "pan.scrape_dir" or "world.down"
    kind: str
    args: Any
    negate: bool = False
    project_onto: str | None = None  # qualified axis name
    radius: float | None = None  # m, for normal_at / principal_at


@dataclass
class ControllerSpec:
    type: str
    params: dict[str, Any]
    where: str  # field path, for grounding-time messages


@dataclass
class StepSpec:
    name: str
    controllers: list[ControllerSpec]
    grasp: dict[str, str] | None = None
    release: bool = False
    contact: dict[str, Any] | None = None
    termination: dict[str, Any] = field(default_factory=dict)


@dataclass
class LiftedTask:
    """A validated task file: objects with references, axis definitions, ordered steps."""

    name: str
    description: str
    objects: dict[str, ObjectSpec]
    axes: dict[str, AxisSpec]
    steps: list[StepSpec]
    path: Path | None = None


@dataclass
class LiftedSkill:
    """A reusable step list over role names (``tool.tip``, ``surface.center``...)."""

    name: str
    roles: list[str]
    steps: list[dict[str, Any]]
    path: Path | None = None


# --------------------------------------------------------------------------- validation helpers


class _Ctx:
    """Where we are in the file, for messages: ``<file>: <path>: <problem>``."""

    def __init__(self, file: str) -> None:
        self.file = file

    def err(self, path: str, msg: str) -> SchemaError:
        return SchemaError(f"{self.file}: {path}: {msg}" if path else f"{self.file}: {msg}")

    def mapping(self, v: Any, path: str, what: str = "a mapping") -> dict[str, Any]:
        if not isinstance(v, dict):
            raise self.err(path, f"expected {what}, got {_kind(v)}")
        for k in v:
            if not isinstance(k, str):
                raise self.err(path, f"keys must be strings, got {k!r}")
        return v

    def keys(self, d: dict[str, Any], path: str, required: tuple[str, ...], optional: tuple[str, ...]) -> None:
        for k in required:
            if k not in d:
                raise self.err(path, f"missing field '{k}'" + (f" (fields: {', '.join(required)})" if required else ""))
        for k in d:
            if k not in required and k not in optional:
                raise self.err(
                    f"{path}.{k}" if path else k, f"unknown field '{k}'; expected one of {_one_of(required + optional)}"
                )

    def string(self, v: Any, path: str) -> str:
        if not isinstance(v, str) or not v.strip():
            raise self.err(path, f"expected a non-empty string, got {_kind(v)}")
        return v

    def number(self, v: Any, path: str, positive: bool = False, unit: str = "") -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
            raise self.err(path, f"expected a number{f' ({unit})' if unit else ''}, got {_kind(v)}")
        if positive and v <= 0:
            raise self.err(path, f"expected a positive number{f' ({unit})' if unit else ''}, got {v}")
        return float(v)

    def choice(self, v: Any, path: str, options: tuple[str, ...]) -> str:
        if v not in options:
            raise self.err(path, f"got {v!r}; expected one of {_one_of(options)}")
        return str(v)


def _kind(v: Any) -> str:
    if v is None:
        return "nothing (null)"
    if isinstance(v, (dict, list)):
        return f"a {type(v).__name__}"
    return f"{type(v).__name__} {v!r}"


def _one_of(options: Any) -> str:
    return ", ".join(str(o) for o in options)


def _read_yaml(path: Path) -> Any:
    if not path.is_file():
        raise SchemaError(f"{path}: no such file")
    if path.stat().st_size > MAX_FILE_BYTES:
        raise SchemaError(f"{path}: larger than {MAX_FILE_BYTES} bytes; a task file is small text")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise SchemaError(f"{path}: cannot read as UTF-8 text ({e})") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(e, "problem", None) or str(e)
        raise SchemaError(f"{path}: not valid YAML{where}: {problem}") from None


# --------------------------------------------------------------------------- loading


def load_task(path: str | Path) -> LiftedTask:
    """Load and validate a task YAML file.

    Raises:
        SchemaError: naming the file, the field path and the fix.
    """
    path = Path(path)
    data = _read_yaml(path)
    return parse_task(data, path)


def parse_task(data: Any, path: str | Path) -> LiftedTask:
    """Validate an already-parsed task document (``path`` names it in messages and anchors relative paths)."""
    path = Path(path)
    cx = _Ctx(str(path))
    doc = cx.mapping(data, "", "a mapping with name, objects, axes, steps")
    cx.keys(doc, "", ("name", "objects", "steps"), ("description", "axes", "robot"))  # robot: see robot/source.py
    name = cx.string(doc["name"], "name")
    description = doc.get("description") or ""
    if not isinstance(description, str):
        raise cx.err("description", f"expected a string, got {_kind(description)}")

    objects = _parse_objects(cx, doc["objects"], path.parent)
    axes = _parse_axes(cx, doc.get("axes") or {}, objects)
    raw_steps = doc["steps"]
    if not isinstance(raw_steps, list) or not raw_steps:
        raise cx.err("steps", f"expected a non-empty list of steps, got {_kind(raw_steps)}")
    raw_steps = _expand_skills(cx, raw_steps, path.parent)
    steps: list[StepSpec] = []
    held: str | None = None
    names: set[str] = set()
    for i, s in enumerate(raw_steps):
        step = _parse_step(cx, s, f"steps[{i}]", objects, axes, held)
        if step.name in names:
            raise cx.err(f"steps[{i}].name", f"duplicate step name '{step.name}'; step names must be unique")
        names.add(step.name)
        if step.grasp is not None:
            held = step.grasp["object"]
        if step.release:
            held = None
        steps.append(step)
    return LiftedTask(name, description, objects, axes, steps, path)


def _parse_objects(cx: _Ctx, raw: Any, base: Path) -> dict[str, ObjectSpec]:
    objs = cx.mapping(raw, "objects", "a mapping {name: {class, role, reference, target}}")
    if not objs:
        raise cx.err("objects", "no objects; a task needs at least one object with a reference")
    out: dict[str, ObjectSpec] = {}
    for name, o in objs.items():
        p = f"objects.{name}"
        if not name.isidentifier() or name in ("world", "gripper"):
            raise cx.err(p, f"object name '{name}' must be a plain identifier other than 'world' and 'gripper'")
        o = cx.mapping(o, p)
        cx.keys(o, p, ("class", "role", "reference"), ("target",))
        cls = cx.string(o["class"], f"{p}.class")
        role = cx.choice(o["role"], f"{p}.role", ROLES)
        ref = cx.mapping(o["reference"], f"{p}.reference", "a mapping {frame: DIR, keypoints: FILE}")
        cx.keys(ref, f"{p}.reference", ("frame", "keypoints"), ())
        frame = base / cx.string(ref["frame"], f"{p}.reference.frame")
        kp_file = base / cx.string(ref["keypoints"], f"{p}.reference.keypoints")
        if not frame.is_dir():
            raise cx.err(f"{p}.reference.frame", f"'{ref['frame']}' is not a frame directory (resolved to {frame})")
        if not kp_file.is_file():
            raise cx.err(f"{p}.reference.keypoints", f"'{ref['keypoints']}' does not exist (resolved to {kp_file})")
        try:
            kps = load_keypoints(kp_file)
        except KeypointsError as e:
            raise cx.err(f"{p}.reference.keypoints", str(e)) from None
        target = None
        if o.get("target") is not None:
            target = base / cx.string(o["target"], f"{p}.target")
            if not target.is_dir():
                raise cx.err(f"{p}.target", f"'{o['target']}' is not a frame directory (resolved to {target})")
        out[name] = ObjectSpec(name, cls, role, frame, kp_file, target, sorted(kps))
    return out


def _split(name: str) -> tuple[str, str]:
    head, _, tail = name.partition(".")
    return head, tail


def _check_keypoint(cx: _Ctx, ref: Any, path: str, objects: dict[str, ObjectSpec], owner: str | None) -> str:
    """A keypoint name (own object's or ``obj.kp``) -> qualified ``obj.kp``."""
    s = cx.string(ref, path)
    obj, kp = _split(s) if "." in s else (owner or "", s)
    if obj not in objects:
        raise cx.err(path, f"unknown object '{obj}' in '{s}'; known objects: {_one_of(objects)}")
    if kp not in objects[obj].keypoint_names:
        raise cx.err(path, f"unknown keypoint '{kp}' for object {obj}; known: {_one_of(objects[obj].keypoint_names)}")
    return f"{obj}.{kp}"


def _check_axis(
    cx: _Ctx,
    ref: Any,
    path: str,
    objects: dict[str, ObjectSpec],
    axes: dict[str, Any],
    owner: str | None,
    gripper: bool = False,
) -> str:
    """An axis name -> qualified name; must be built in, a gripper axis (if allowed) or defined."""
    s = cx.string(ref, path)
    q = s if "." in s else f"{owner}.{s}"
    builtin = {f"world.{k}" for k in WORLD_AXES}
    if q in axes or q in builtin or (gripper and q in GRIPPER_AXES):
        return q
    obj, _ = _split(q)
    known = sorted({*axes, *builtin, *(GRIPPER_AXES if gripper else ())})
    if obj not in objects and obj not in ("world", "gripper"):
        raise cx.err(path, f"unknown object '{obj}' in axis '{s}'; known axes: {_one_of(known)}")
    raise cx.err(path, f"unknown axis '{s}'; define it under 'axes' (above this use), or use one of: {_one_of(known)}")


def _parse_axes(cx: _Ctx, raw: Any, objects: dict[str, ObjectSpec]) -> dict[str, AxisSpec]:
    defs = cx.mapping(raw, "axes", "a mapping {object.axis: definition}")
    out: dict[str, AxisSpec] = {}
    for name, d in defs.items():
        p = f"axes.{name}"
        obj, ax = _split(name)
        if not ax or not ax.isidentifier():
            raise cx.err(p, f"axis names are '<object>.<axis>' or 'world.<axis>', got '{name}'")
        if obj != "world" and obj not in objects:
            raise cx.err(p, f"unknown object '{obj}'; known objects: {_one_of(objects)} (or 'world' for global axes)")
        if name in {f"world.{k}" for k in WORLD_AXES}:
            raise cx.err(p, f"'{name}' is built in; pick another name")
        d = cx.mapping(d, p, f"a mapping with one of {_one_of(AXIS_KINDS)}")
        kinds = [k for k in d if k in AXIS_KINDS]
        if len(kinds) != 1:
            raise cx.err(p, f"expected exactly one of {_one_of(AXIS_KINDS)}, got {_one_of(kinds) or 'none'}")
        kind = kinds[0]
        cx.keys(d, p, (kind,), AXIS_OPTIONS)
        owner = None if obj == "world" else obj
        a = d[kind]
        if obj == "world" and kind not in ("global", "cross", "axis"):
            raise cx.err(f"{p}.{kind}", "a world axis is global (or built from other axes); attach it to an object")
        if kind == "global":
            if not isinstance(a, list) or len(a) != 3:
                raise cx.err(f"{p}.global", f"expected a list of 3 numbers, got {_kind(a)}")
            vec = [cx.number(x, f"{p}.global[{i}]") for i, x in enumerate(a)]
            if np.linalg.norm(vec) < 1e-9:
                raise cx.err(f"{p}.global", "the vector has zero length; give a direction such as [0, 0, -1]")
            args: Any = vec
        elif kind == "from_keypoints":
            if not isinstance(a, list) or len(a) != 2:
                raise cx.err(f"{p}.from_keypoints", f"expected [from, to] (two keypoint names), got {_kind(a)}")
            args = [_check_keypoint(cx, k, f"{p}.from_keypoints[{i}]", objects, owner) for i, k in enumerate(a)]
            if args[0] == args[1]:
                raise cx.err(f"{p}.from_keypoints", "the two keypoints are the same; the direction is undefined")
        elif kind in ("normal_at", "principal_at"):
            args = _check_keypoint(cx, a, f"{p}.{kind}", objects, owner)
        elif kind == "axis":
            args = _check_axis(cx, a, f"{p}.axis", objects, out, owner)
        else:  # cross
            if not isinstance(a, list) or len(a) != 2:
                raise cx.err(f"{p}.cross", f"expected [a, b] (two axis names), got {_kind(a)}")
            args = [_check_axis(cx, k, f"{p}.cross[{i}]", objects, out, owner) for i, k in enumerate(a)]
        negate = d.get("negate", False)
        if not isinstance(negate, bool):
            raise cx.err(f"{p}.negate", f"expected true or false, got {_kind(negate)}")
        proj = d.get("project_onto")
        if proj is not None:
            proj = _check_axis(cx, proj, f"{p}.project_onto", objects, out, owner)
        radius = d.get("radius")
        if radius is not None:
            if kind not in ("normal_at", "principal_at"):
                raise cx.err(f"{p}.radius", "radius only applies to normal_at and principal_at")
            radius = cx.number(radius, f"{p}.radius", positive=True, unit="m")
        out[name] = AxisSpec(name, kind, args, negate, proj, radius)
    return out


def _parse_step(
    cx: _Ctx, raw: Any, p: str, objects: dict[str, ObjectSpec], axes: dict[str, AxisSpec], held: str | None
) -> StepSpec:
    s = cx.mapping(raw, p, "a step mapping {name, controllers, ...}")
    cx.keys(s, p, ("name", "controllers"), ("grasp", "release", "contact", "termination"))
    name = cx.string(s["name"], f"{p}.name")
    raw_cs = s["controllers"]
    if not isinstance(raw_cs, list) or not raw_cs:
        raise cx.err(f"{p}.controllers", f"expected a non-empty list (highest priority first), got {_kind(raw_cs)}")
    cs = [_parse_controller(cx, c, f"{p}.controllers[{j}]", objects, axes, held) for j, c in enumerate(raw_cs)]

    grasp = None
    if s.get("grasp") is not None:
        g = cx.mapping(s["grasp"], f"{p}.grasp", "a mapping {object, at}")
        cx.keys(g, f"{p}.grasp", ("object", "at"), ())
        obj = cx.string(g["object"], f"{p}.grasp.object")
        if obj not in objects:
            raise cx.err(f"{p}.grasp.object", f"unknown object '{obj}'; known objects: {_one_of(objects)}")
        if objects[obj].role != "tool":
            tools = [n for n, o in objects.items() if o.role == "tool"]
            raise cx.err(f"{p}.grasp.object", f"'{obj}' has role target; only tools can be grasped ({_one_of(tools)})")
        if held is not None:
            raise cx.err(f"{p}.grasp", f"the gripper still holds '{held}'; add release: true to an earlier step")
        at = _check_keypoint(cx, g["at"], f"{p}.grasp.at", objects, obj)
        if _split(at)[0] != obj:
            raise cx.err(f"{p}.grasp.at", f"grasp at a keypoint of '{obj}' itself, got '{g['at']}'")
        grasp = {"object": obj, "at": _split(at)[1]}
    release = s.get("release", False)
    if not isinstance(release, bool):
        raise cx.err(f"{p}.release", f"expected true or false, got {_kind(release)}")
    if release and held is None and grasp is None:
        raise cx.err(f"{p}.release", "nothing is held at this step; remove release or grasp a tool first")

    contact = None
    if s.get("contact") is not None:
        c = cx.mapping(s["contact"], f"{p}.contact")
        cx.keys(c, f"{p}.contact", ("tool_point", "surface_point", "surface_normal"), ("stiffness", "damping"))
        tp = c["tool_point"]
        if tp not in GRIPPER_POINTS:
            tp = _check_keypoint(cx, tp, f"{p}.contact.tool_point", objects, None)
        contact = {
            "tool_point": tp,
            "surface_point": _check_keypoint(cx, c["surface_point"], f"{p}.contact.surface_point", objects, None),
            "surface_normal": _check_axis(cx, c["surface_normal"], f"{p}.contact.surface_normal", objects, axes, None),
            "stiffness": cx.number(c.get("stiffness", 2000.0), f"{p}.contact.stiffness", positive=True, unit="N/m"),
            "damping": cx.number(c.get("damping", 30.0), f"{p}.contact.damping", unit="N s/m"),
        }
        if contact["damping"] < 0:
            raise cx.err(f"{p}.contact.damping", "expected a non-negative number (N s/m)")

    term: dict[str, Any] = {"converged": {}}
    if s.get("termination") is not None:
        t = cx.mapping(s["termination"], f"{p}.termination", f"a mapping with any of {_one_of(TERMINATIONS)}")
        if not t:
            raise cx.err(f"{p}.termination", f"empty; give any of {_one_of(TERMINATIONS)}")
        cx.keys(t, f"{p}.termination", (), TERMINATIONS)
        term = {}
        if "converged" in t:
            cv = t["converged"] if t["converged"] is not None else {}
            cv = cx.mapping(cv, f"{p}.termination.converged", "a mapping {position: m, rotation: deg}")
            cx.keys(cv, f"{p}.termination.converged", (), ("position", "rotation"))
            term["converged"] = {
                k: cx.number(v, f"{p}.termination.converged.{k}", positive=True, unit="m" if k == "position" else "deg")
                for k, v in cv.items()
            }
        if "force" in t:
            fv = t["force"] if t["force"] is not None else {}
            fv = cx.mapping(fv, f"{p}.termination.force", "a mapping {tolerance: fraction}")
            cx.keys(fv, f"{p}.termination.force", (), ("tolerance",))
            if "tolerance" in fv:
                tol = cx.number(fv["tolerance"], f"{p}.termination.force.tolerance", positive=True, unit="fraction")
                if tol >= 1:
                    raise cx.err(
                        f"{p}.termination.force.tolerance", f"a fraction of the force below 1 (0.1 = 10 %), got {tol}"
                    )
                fv = {"tolerance": tol}
            term["force"] = dict(fv)
            if not any(c.type == "ForceAlign" for c in cs):
                raise cx.err(
                    f"{p}.termination.force", "this step has no ForceAlign controller; add one or remove 'force'"
                )
        if "waypoints" in t:
            if t["waypoints"] is not True:
                raise cx.err(f"{p}.termination.waypoints", f"expected true, got {_kind(t['waypoints'])}")
            if not any(c.type == "PosWaypoint" for c in cs):
                raise cx.err(f"{p}.termination.waypoints", "this step has no PosWaypoint controller")
            term["waypoints"] = True
        if "timeout" in t:
            term["timeout"] = cx.number(t["timeout"], f"{p}.termination.timeout", positive=True, unit="s")
    if any(c.type == "ForceAlign" for c in cs) and contact is None:
        raise cx.err(
            f"{p}.contact", "a step with ForceAlign needs a contact {tool_point, surface_point, surface_normal}"
        )
    return StepSpec(name, cs, grasp, release, contact, term)


def _parse_controller(
    cx: _Ctx, raw: Any, p: str, objects: dict[str, ObjectSpec], axes: dict[str, AxisSpec], held: str | None
) -> ControllerSpec:
    c = cx.mapping(raw, p, f"a one-key mapping {{Type: {{params}}}} with Type one of {_one_of(CONTROLLER_TYPES)}")
    if len(c) != 1:
        raise cx.err(p, f"expected one controller type per entry, got {_one_of(c) or 'none'}")
    ((typ, params),) = c.items()
    if typ not in CONTROLLER_TYPES:
        raise cx.err(f"{p}.{typ}", f"unknown controller '{typ}'; expected one of {_one_of(CONTROLLER_TYPES)}")
    cls = CONTROLLER_TYPES[typ]
    pp = f"{p}.{typ}"
    params = cx.mapping(params if params is not None else {}, pp, "a mapping of parameters")
    sig = inspect.signature(cls.__init__)
    allowed = tuple(k for k in sig.parameters if k not in ("self", "priority"))
    required = tuple(k for k in allowed if sig.parameters[k].default is inspect.Parameter.empty)
    cx.keys(params, pp, required, allowed)
    moving = ("g1", "a1") if typ != "ForceAlign" else ("at",)
    out = dict(params)
    for k in cls.POINT_PARAMS:
        if k not in params:
            continue
        v = cx.string(params[k], f"{pp}.{k}")
        if v not in GRIPPER_POINTS:
            v = _check_keypoint(cx, v, f"{pp}.{k}", objects, None)
        if k in moving:
            _check_moving(cx, v, f"{pp}.{k}", objects, held, point=True)
        elif held is not None and _split(v)[0] == held:
            raise cx.err(
                f"{pp}.{k}", f"'{v}' is on the held tool '{held}', so the goal would move with it; use a target point"
            )
        out[k] = v
    for k in cls.AXIS_PARAMS:
        if params.get(k) is None:
            continue
        v = _check_axis(cx, params[k], f"{pp}.{k}", objects, axes, None, gripper=True)
        if k in moving:
            _check_moving(cx, v, f"{pp}.{k}", objects, held, point=False)
        elif held is not None and _split(v)[0] == held and not (typ == "ForceAlign" and k == "a1"):
            raise cx.err(
                f"{pp}.{k}", f"'{v}' is on the held tool '{held}', so the goal would move with it; use a target axis"
            )
        out[k] = v
    try:
        cls(**out)  # numbers, shapes and signs
    except SchemaError as e:
        msg = str(e)
        head, _, tail = msg.partition(": ")
        field_ = head.split(".", 1)[1] if "." in head else ""
        raise cx.err(f"{pp}.{field_}" if field_ else pp, tail or msg) from None
    return ControllerSpec(typ, out, pp)


def _check_moving(
    cx: _Ctx, name: str, path: str, objects: dict[str, ObjectSpec], held: str | None, point: bool
) -> None:
    obj = _split(name)[0]
    if obj == "gripper":
        return
    if objects[obj].role != "tool":
        raise cx.err(
            path,
            f"'{name}' is on target object '{obj}', which never moves; the moving "
            f"{'point' if point else 'axis'} must be on the gripper (gripper.{'tcp' if point else 'x|y|z'}) or a grasped tool",
        )
    if held != obj:
        raise cx.err(
            path,
            f"'{name}' moves only once '{obj}' is grasped; grasp it in an earlier step "
            f"(grasp: {{object: {obj}, at: ...}}) or use a gripper {'point' if point else 'axis'}",
        )


# --------------------------------------------------------------------------- lifted skills


def load_skill(path: str | Path) -> LiftedSkill:
    """Load a lifted skill file: ``{skill: name, roles: [tool, surface], steps: [...]}``.

    Its steps use role names in place of object names (``tool.tip``, ``surface.scrape_dir``);
    a task expands it with ``{use: <file>, bind: {tool: spatula, surface: pan}}``.
    """
    path = Path(path)
    cx = _Ctx(str(path))
    d = cx.mapping(_read_yaml(path), "", "a mapping {skill, roles, steps}")
    cx.keys(d, "", ("skill", "roles", "steps"), ("description",))
    roles = d["roles"]
    if not isinstance(roles, list) or not roles or not all(isinstance(r, str) and r.isidentifier() for r in roles):
        raise cx.err("roles", f"expected a list of role names (identifiers), got {_kind(roles)}")
    steps = d["steps"]
    if not isinstance(steps, list) or not steps:
        raise cx.err("steps", f"expected a non-empty list of steps, got {_kind(steps)}")
    return LiftedSkill(cx.string(d["skill"], "skill"), list(roles), steps, path)


def _rename(o: Any, bind: dict[str, str]) -> Any:
    if isinstance(o, str):
        head, dot, tail = o.partition(".")
        return f"{bind[head]}{dot}{tail}" if head in bind else o
    if isinstance(o, list):
        return [_rename(x, bind) for x in o]
    if isinstance(o, dict):
        return {k: _rename(v, bind) if k != "name" else v for k, v in o.items()}
    return o


def _expand_skills(cx: _Ctx, steps: list[Any], base: Path) -> list[Any]:
    out: list[Any] = []
    for i, s in enumerate(steps):
        if isinstance(s, dict) and "use" in s:
            p = f"steps[{i}]"
            cx.keys(s, p, ("use", "bind"), ("prefix",))
            sk = load_skill(base / cx.string(s["use"], f"{p}.use"))
            bind = cx.mapping(s["bind"], f"{p}.bind", "a mapping {role: object}")
            missing = [r for r in sk.roles if r not in bind]
            if missing:
                raise cx.err(
                    f"{p}.bind", f"skill '{sk.name}' needs roles {_one_of(sk.roles)}; missing {_one_of(missing)}"
                )
            prefix = s.get("prefix", sk.name)
            for st in sk.steps:
                st2 = _rename(st, {k: cx.string(v, f"{p}.bind.{k}") for k, v in bind.items()})
                if isinstance(st2, dict) and isinstance(st2.get("name"), str):
                    st2 = {**st2, "name": f"{prefix}.{st2['name']}"}
                if isinstance(st2, dict) and isinstance(st2.get("grasp"), dict):
                    st2["grasp"] = {k: bind.get(v, v) if k == "object" else v for k, v in st2["grasp"].items()}
                out.append(st2)
        else:
            out.append(s)
    return out


# --------------------------------------------------------------------------- grounding


def ground_task(
    task: LiftedTask | str | Path,
    targets: dict[str, str | Path | Frame] | None = None,
    backbone: Any = "auto",
    progress: bool = True,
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
        match_options: passed to the matcher (estimator, temperature...).

    Raises:
        SchemaError: an unknown object in ``targets`` or an object without any target.
        GroundingError: a keypoint or axis cannot be grounded (names the object and axis).
    """
    from gta_core.correspondence import resolve_backbone, transfer

    lt = task if isinstance(task, LiftedTask) else load_task(task)
    where = str(lt.path) if lt.path else lt.name
    targets = dict(targets or {})
    for k in targets:
        if k not in lt.objects:
            raise SchemaError(f"{where}: targets: unknown object '{k}'; known objects: {_one_of(lt.objects)}")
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
        try:
            tr = transfer(ref, kps, frame, bb, **match_options)
        except GroundingError as e:
            raise GroundingError(f"{where}: object {name}: {e}") from None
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

    world: dict[str, Any] = {f"world.{k}": gr.axis_global(f"world.{k}", v) for k, v in WORLD_AXES.items()}

    def get(q: str) -> Any:
        obj, ax = _split(q)
        return world[q] if obj == "world" else objects[obj].axes[ax]

    def kp(q: str) -> Any:
        obj, k = _split(q)
        return objects[obj].keypoints[k]

    for q, spec in lt.axes.items():
        obj, ax = _split(q)
        try:
            if spec.kind == "global":
                a = gr.axis_global(q, spec.args)
            elif spec.kind == "from_keypoints":
                a = gr.axis_from_keypoints(q, spec.args[0], kp(spec.args[0]), spec.args[1], kp(spec.args[1]))
            elif spec.kind in ("normal_at", "principal_at"):
                frame = frames[_split(spec.args)[0]]
                fn = gr.surface_normal if spec.kind == "normal_at" else gr.principal_direction
                a = fn(frame, kp(spec.args), radius=spec.radius or 0.02, name=q, at=spec.args)
            elif spec.kind == "axis":
                src = get(spec.args)
                a = gr.GroundedAxis(q, src.vector, src.origin, f"copy of {spec.args}")
            else:
                x, y = get(spec.args[0]), get(spec.args[1])
                a = gr.GroundedAxis(q, np.cross(x.vector, y.vector), x.origin, f"cross({spec.args[0]}, {spec.args[1]})")
            if spec.project_onto is not None:
                a = gr.project_onto_plane(a, get(spec.project_onto), q)
            if spec.negate:
                a = gr.GroundedAxis(q, -a.vector, a.origin, f"-({a.provenance})")
        except GroundingError as e:
            raise GroundingError(f"{where}: axes.{q}: {e}") from None
        if obj == "world":
            world[q] = a
        else:
            objects[obj].axes[ax] = a
    return {k: v for k, v in world.items() if k not in {f"world.{n}" for n in WORLD_AXES}}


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
    "ground_task",
    "load_skill",
    "load_task",
    "parse_task",
]
