"""Lifted tasks and skills (YAML): parsing and validation (grounding: :mod:`gta_core.skills.tasks`).

A task file (``yaml.safe_load`` only) bundles::

    name: scraping
    description: ...
    objects:                      # one reference per object; paths are relative to this file
      spatula:
        class: spatula
        role: tool                # tool (grasped, carried) | target (stays put)
        reference: {frame: ../spatula/reference_0, keypoints: ../spatula/reference_0/keypoints.json}  # or a photo.jpg
        target: ../spatula/target_v1_c0     # default target frame (overridable at grounding)
    axes:                         # "<object>.<axis>" or "world.<axis>", each one definition:
      world.down:       {global: [0, 0, -1]}
      spatula.tip_dir:  {from_keypoints: [neck, tip]}             # unit(tip - neck)
      pan.surface_normal: {normal_at: center, radius: 0.03}       # PCA normal, toward the camera
      pan.scrape_dir:   {from_keypoints: [handle, center], project_onto: surface_normal}
      pan.into:         {axis: surface_normal, negate: true}      # a copy, here flipped
      pan.side:         {cross: [surface_normal, scrape_dir]}     # unit(a x b)
      spatula.blade:    {principal_at: tip, radius: 0.02}         # largest-variance direction
      screw.axis:       {principal_at: [head, tip], toward: [head, tip], min_height: 0.003}  # centred mid-way
      mug.up:           {support_at: rim, radius: 0.15}           # normal of the plane it stands on (RANSAC)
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
``{use: skill.yaml, bind: {role: object}}``, expanding a lifted skill (see :func:`load_skill`);
a skill's own ``axes`` (over its roles) join the task's.

``principal_at`` takes a keypoint or two (centred mid-way), ``toward: [a, b]`` signs it along
``b - a`` and ``min_height`` (m) ignores points lower than that above the table plane z = 0;
``support_at`` measures the dominant plane within ``radius`` (default 0.15 m) of a keypoint.

Termination: a step succeeds when every goal it lists (``converged``, ``force``,
``waypoints``) holds; ``timeout`` (s, default 20) is the failure limit, or, when no goal is
listed, simply the step's duration. ``converged``/``force`` tolerances become the default
tolerances of the step's controllers.

Every problem raises :class:`~gta_core.errors.SchemaError` naming the file, the field path
(``steps[2].controllers[0].AxisAlign.a2``), and the fix.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gta_core.errors import KeypointsError, SchemaError
from gta_core.photos import PHOTO_SUFFIXES
from gta_core.scene import load_keypoints
from gta_core.skills.controllers import CONTROLLER_TYPES, WORLD_AXES
from gta_core.skills.schema_base import Ctx, kind_of, one_of, read_yaml

ROLES = ("tool", "target")
AXIS_KINDS = ("global", "from_keypoints", "normal_at", "support_at", "principal_at", "axis", "cross")
AXIS_OPTIONS = ("negate", "project_onto", "radius", "toward", "min_height")
#: Axis kinds measured on the target's local geometry (they take a ``radius``).
LOCAL_KINDS = ("normal_at", "support_at", "principal_at")
TERMINATIONS = ("converged", "force", "waypoints", "timeout")
GRIPPER_POINTS = ("gripper.tcp",)
GRIPPER_AXES = ("gripper.x", "gripper.y", "gripper.z")


# --------------------------------------------------------------------------- lifted values


@dataclass
class ObjectSpec:
    """One object of a lifted task (paths resolved against the task file)."""

    name: str
    cls: str
    role: str
    reference_frame: Path | None  # None: bound without references (a skill validated on its own)
    reference_keypoints: Path | None
    target: Path | None
    keypoint_names: list[str] | None  # None: not known yet, any name is accepted


@dataclass
class AxisSpec:
    """One axis definition: ``kind`` in :data:`AXIS_KINDS` with its ``args`` and options."""

    name: str  # qualified: "pan.scrape_dir" or "world.down"
    kind: str
    args: Any
    negate: bool = False
    project_onto: str | None = None  # qualified axis name
    radius: float | None = None  # m, for the local-geometry kinds (LOCAL_KINDS)
    toward: tuple[str, str] | None = None  # principal_at: qualified keypoints (a, b), sign along b - a
    min_height: float | None = None  # principal_at: m above the table plane z = 0


@dataclass
class ControllerSpec:
    """One controller of a step: its type (:data:`CONTROLLER_TYPES`) and qualified parameters."""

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
    axes: dict[str, Any] = field(default_factory=dict)  # raw definitions over roles ("tool.tip_dir": {...})
    description: str = ""


# --------------------------------------------------------------------------- loading


def load_task(path: str | Path) -> LiftedTask:
    """Load and validate a task YAML file.

    Raises:
        SchemaError: naming the file, the field path and the fix.
    """
    path = Path(path)
    data = read_yaml(path)
    return parse_task(data, path)


def parse_task(data: Any, path: str | Path) -> LiftedTask:
    """Validate an already-parsed task document (``path`` names it in messages and anchors relative paths)."""
    path = Path(path)
    cx = Ctx(str(path))
    doc = cx.mapping(data, "", "a mapping with name, objects, axes, steps")
    cx.keys(doc, "", ("name", "objects", "steps"), ("description", "axes", "robot"))  # robot: see robot/source.py
    name = cx.string(doc["name"], "name")
    description = doc.get("description") or ""
    if not isinstance(description, str):
        raise cx.err("description", f"expected a string, got {kind_of(description)}")

    objects = _parse_objects(cx, doc["objects"], path.parent)
    raw_steps = doc["steps"]
    if not isinstance(raw_steps, list) or not raw_steps:
        raise cx.err("steps", f"expected a non-empty list of steps, got {kind_of(raw_steps)}")
    raw_steps, skill_axes = _expand_skills(cx, raw_steps, path.parent)
    own = cx.mapping(doc.get("axes") or {}, "axes", "a mapping {object.axis: definition}")
    for k in own:
        if k in skill_axes and skill_axes[k] != own[k]:
            raise cx.err(f"axes.{k}", f"'{k}' is also defined, differently, by a skill this task uses; rename one")
    return _build_task(cx, name, description, objects, {**skill_axes, **own}, raw_steps, path)


def _build_task(
    cx: Ctx,
    name: str,
    description: str,
    objects: dict[str, ObjectSpec],
    raw_axes: dict[str, Any],
    raw_steps: list[Any],
    path: Path | None,
) -> LiftedTask:
    axes = _parse_axes(cx, raw_axes, objects)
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


def _parse_objects(cx: Ctx, raw: Any, base: Path) -> dict[str, ObjectSpec]:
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
        if not (frame.is_dir() or (frame.is_file() and frame.suffix.lower() in PHOTO_SUFFIXES)):
            raise cx.err(
                f"{p}.reference.frame",
                f"'{ref['frame']}' is not a frame directory or a photo (.png/.jpg/.webp) (resolved to {frame})",
            )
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


def _check_keypoint(cx: Ctx, ref: Any, path: str, objects: dict[str, ObjectSpec], owner: str | None) -> str:
    """A keypoint name (own object's or ``obj.kp``) -> qualified ``obj.kp``."""
    s = cx.string(ref, path)
    obj, kp = _split(s) if "." in s else (owner or "", s)
    if obj not in objects:
        raise cx.err(path, f"unknown object '{obj}' in '{s}'; known objects: {one_of(objects)}")
    known = objects[obj].keypoint_names
    if known is not None and kp not in known:
        raise cx.err(path, f"unknown keypoint '{kp}' for object {obj}; known: {one_of(known)}")
    return f"{obj}.{kp}"


def _check_axis(
    cx: Ctx,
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
        raise cx.err(path, f"unknown object '{obj}' in axis '{s}'; known axes: {one_of(known)}")
    raise cx.err(path, f"unknown axis '{s}'; define it under 'axes' (above this use), or use one of: {one_of(known)}")


def _parse_axes(cx: Ctx, raw: Any, objects: dict[str, ObjectSpec]) -> dict[str, AxisSpec]:
    defs = cx.mapping(raw, "axes", "a mapping {object.axis: definition}")
    out: dict[str, AxisSpec] = {}
    for name, d in defs.items():
        p = f"axes.{name}"
        obj, ax = _split(name)
        if not ax or not ax.isidentifier():
            raise cx.err(p, f"axis names are '<object>.<axis>' or 'world.<axis>', got '{name}'")
        if obj != "world" and obj not in objects:
            raise cx.err(p, f"unknown object '{obj}'; known objects: {one_of(objects)} (or 'world' for global axes)")
        if name in {f"world.{k}" for k in WORLD_AXES}:
            raise cx.err(p, f"'{name}' is built in; pick another name")
        d = cx.mapping(d, p, f"a mapping with one of {one_of(AXIS_KINDS)}")
        kinds = [k for k in d if k in AXIS_KINDS]
        if len(kinds) != 1:
            raise cx.err(p, f"expected exactly one of {one_of(AXIS_KINDS)}, got {one_of(kinds) or 'none'}")
        kind = kinds[0]
        cx.keys(d, p, (kind,), AXIS_OPTIONS)
        owner = None if obj == "world" else obj
        a = d[kind]
        if obj == "world" and kind not in ("global", "cross", "axis"):
            raise cx.err(f"{p}.{kind}", "a world axis is global (or built from other axes); attach it to an object")
        if kind == "global":
            if not isinstance(a, list) or len(a) != 3:
                raise cx.err(f"{p}.global", f"expected a list of 3 numbers, got {kind_of(a)}")
            vec = [cx.number(x, f"{p}.global[{i}]") for i, x in enumerate(a)]
            if np.linalg.norm(vec) < 1e-9:
                raise cx.err(f"{p}.global", "the vector has zero length; give a direction such as [0, 0, -1]")
            args: Any = vec
        elif kind == "from_keypoints":
            if not isinstance(a, list) or len(a) != 2:
                raise cx.err(f"{p}.from_keypoints", f"expected [from, to] (two keypoint names), got {kind_of(a)}")
            args = [_check_keypoint(cx, k, f"{p}.from_keypoints[{i}]", objects, owner) for i, k in enumerate(a)]
            if args[0] == args[1]:
                raise cx.err(f"{p}.from_keypoints", "the two keypoints are the same; the direction is undefined")
        elif kind == "principal_at" and isinstance(a, list):
            if len(a) != 2:
                raise cx.err(f"{p}.principal_at", f"expected a keypoint or two (centred mid-way), got {kind_of(a)}")
            args = [_check_keypoint(cx, k, f"{p}.principal_at[{i}]", objects, owner) for i, k in enumerate(a)]
        elif kind in LOCAL_KINDS:
            args = _check_keypoint(cx, a, f"{p}.{kind}", objects, owner)
        elif kind == "axis":
            args = _check_axis(cx, a, f"{p}.axis", objects, out, owner)
        else:  # cross
            if not isinstance(a, list) or len(a) != 2:
                raise cx.err(f"{p}.cross", f"expected [a, b] (two axis names), got {kind_of(a)}")
            args = [_check_axis(cx, k, f"{p}.cross[{i}]", objects, out, owner) for i, k in enumerate(a)]
        negate = d.get("negate", False)
        if not isinstance(negate, bool):
            raise cx.err(f"{p}.negate", f"expected true or false, got {kind_of(negate)}")
        proj = d.get("project_onto")
        if proj is not None:
            proj = _check_axis(cx, proj, f"{p}.project_onto", objects, out, owner)
        radius = d.get("radius")
        if radius is not None:
            if kind not in LOCAL_KINDS:
                raise cx.err(f"{p}.radius", f"radius only applies to {one_of(LOCAL_KINDS)}")
            radius = cx.number(radius, f"{p}.radius", positive=True, unit="m")
        toward, min_height = d.get("toward"), d.get("min_height")
        for opt in ("toward", "min_height"):
            if d.get(opt) is not None and kind != "principal_at":
                raise cx.err(f"{p}.{opt}", f"{opt} only applies to principal_at")
        if toward is not None:
            if not isinstance(toward, list) or len(toward) != 2:
                raise cx.err(f"{p}.toward", f"expected [from, to] (two keypoint names), got {kind_of(toward)}")
            toward = tuple(_check_keypoint(cx, k, f"{p}.toward[{i}]", objects, owner) for i, k in enumerate(toward))
            if toward[0] == toward[1]:
                raise cx.err(f"{p}.toward", "the two keypoints are the same; the sign is undefined")
        if min_height is not None:
            min_height = cx.number(min_height, f"{p}.min_height", unit="m")
        out[name] = AxisSpec(name, kind, args, negate, proj, radius, toward, min_height)
    return out


def _parse_step(
    cx: Ctx, raw: Any, p: str, objects: dict[str, ObjectSpec], axes: dict[str, AxisSpec], held: str | None
) -> StepSpec:
    s = cx.mapping(raw, p, "a step mapping {name, controllers, ...}")
    cx.keys(s, p, ("name", "controllers"), ("grasp", "release", "contact", "termination"))
    name = cx.string(s["name"], f"{p}.name")
    raw_cs = s["controllers"]
    if not isinstance(raw_cs, list) or not raw_cs:
        raise cx.err(f"{p}.controllers", f"expected a non-empty list (highest priority first), got {kind_of(raw_cs)}")
    cs = [_parse_controller(cx, c, f"{p}.controllers[{j}]", objects, axes, held) for j, c in enumerate(raw_cs)]

    grasp = None
    if s.get("grasp") is not None:
        g = cx.mapping(s["grasp"], f"{p}.grasp", "a mapping {object, at}")
        cx.keys(g, f"{p}.grasp", ("object", "at"), ())
        obj = cx.string(g["object"], f"{p}.grasp.object")
        if obj not in objects:
            raise cx.err(f"{p}.grasp.object", f"unknown object '{obj}'; known objects: {one_of(objects)}")
        if objects[obj].role != "tool":
            tools = [n for n, o in objects.items() if o.role == "tool"]
            raise cx.err(f"{p}.grasp.object", f"'{obj}' has role target; only tools can be grasped ({one_of(tools)})")
        if held is not None:
            raise cx.err(f"{p}.grasp", f"the gripper still holds '{held}'; add release: true to an earlier step")
        at = _check_keypoint(cx, g["at"], f"{p}.grasp.at", objects, obj)
        if _split(at)[0] != obj:
            raise cx.err(f"{p}.grasp.at", f"grasp at a keypoint of '{obj}' itself, got '{g['at']}'")
        grasp = {"object": obj, "at": _split(at)[1]}
    release = s.get("release", False)
    if not isinstance(release, bool):
        raise cx.err(f"{p}.release", f"expected true or false, got {kind_of(release)}")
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
        t = cx.mapping(s["termination"], f"{p}.termination", f"a mapping with any of {one_of(TERMINATIONS)}")
        if not t:
            raise cx.err(f"{p}.termination", f"empty; give any of {one_of(TERMINATIONS)}")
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
                raise cx.err(f"{p}.termination.waypoints", f"expected true, got {kind_of(t['waypoints'])}")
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
    cx: Ctx, raw: Any, p: str, objects: dict[str, ObjectSpec], axes: dict[str, AxisSpec], held: str | None
) -> ControllerSpec:
    c = cx.mapping(raw, p, f"a one-key mapping {{Type: {{params}}}} with Type one of {one_of(CONTROLLER_TYPES)}")
    if len(c) != 1:
        raise cx.err(p, f"expected one controller type per entry, got {one_of(c) or 'none'}")
    ((typ, params),) = c.items()
    if typ not in CONTROLLER_TYPES:
        raise cx.err(f"{p}.{typ}", f"unknown controller '{typ}'; expected one of {one_of(CONTROLLER_TYPES)}")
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


def _check_moving(cx: Ctx, name: str, path: str, objects: dict[str, ObjectSpec], held: str | None, point: bool) -> None:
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
    cx = Ctx(str(path))
    d = cx.mapping(read_yaml(path), "", "a mapping {skill, roles, steps}")
    cx.keys(d, "", ("skill", "roles", "steps"), ("description", "axes"))
    roles = d["roles"]
    if not isinstance(roles, list) or not roles or not all(isinstance(r, str) and r.isidentifier() for r in roles):
        raise cx.err("roles", f"expected a list of role names (identifiers), got {kind_of(roles)}")
    steps = d["steps"]
    if not isinstance(steps, list) or not steps:
        raise cx.err("steps", f"expected a non-empty list of steps, got {kind_of(steps)}")
    axes = cx.mapping(d.get("axes") or {}, "axes", "a mapping {role.axis: definition}")
    for k in axes:
        if _split(k)[0] not in roles:
            raise cx.err(f"axes.{k}", f"a skill's axes are '<role>.<axis>' with a role of {one_of(roles)}, got '{k}'")
    description = d.get("description") or ""
    if not isinstance(description, str):
        raise cx.err("description", f"expected a string, got {kind_of(description)}")
    return LiftedSkill(cx.string(d["skill"], "skill"), list(roles), steps, path, dict(axes), description)


def bind_skill(skill: LiftedSkill, objects: dict[str, ObjectSpec]) -> LiftedTask:
    """Validate a skill on its own, bound to ``objects`` named as its roles (e.g. ``{tool: ObjectSpec(...)}``).

    The objects need no reference files (``keypoint_names=None`` accepts any keypoint); the result is a
    :class:`LiftedTask` with the skill's axes and steps, as a task using it would get them.

    Raises:
        SchemaError: a role without an object, or any problem in the skill's axes or steps.
    """
    cx = Ctx(str(skill.path) if skill.path else skill.name)
    missing = [r for r in skill.roles if r not in objects]
    if missing:
        raise cx.err("roles", f"no object bound to role(s) {one_of(missing)}")
    return _build_task(cx, skill.name, skill.description, objects, skill.axes, skill.steps, skill.path)


def _rename(o: Any, bind: dict[str, str]) -> Any:
    if isinstance(o, str):
        head, dot, tail = o.partition(".")
        return f"{bind[head]}{dot}{tail}" if head in bind else o
    if isinstance(o, list):
        return [_rename(x, bind) for x in o]
    if isinstance(o, dict):
        return {k: _rename(v, bind) if k != "name" else v for k, v in o.items()}
    return o


def _expand_skills(cx: Ctx, steps: list[Any], base: Path) -> tuple[list[Any], dict[str, Any]]:
    """The steps with every ``use:`` expanded, and the used skills' axes renamed to the bound objects."""
    out: list[Any] = []
    axes: dict[str, Any] = {}
    for i, s in enumerate(steps):
        if isinstance(s, dict) and "use" in s:
            p = f"steps[{i}]"
            cx.keys(s, p, ("use", "bind"), ("prefix",))
            sk = load_skill(base / cx.string(s["use"], f"{p}.use"))
            bind = cx.mapping(s["bind"], f"{p}.bind", "a mapping {role: object}")
            missing = [r for r in sk.roles if r not in bind]
            if missing:
                raise cx.err(
                    f"{p}.bind", f"skill '{sk.name}' needs roles {one_of(sk.roles)}; missing {one_of(missing)}"
                )
            prefix = s.get("prefix", sk.name)
            names = {k: cx.string(v, f"{p}.bind.{k}") for k, v in bind.items()}
            for k, v in sk.axes.items():
                q = _rename(k, names)
                if q in axes and axes[q] != _rename(v, names):
                    raise cx.err(f"{p}.use", f"axis '{q}' is defined differently by two skills; bind other objects")
                axes[q] = _rename(v, names)
            for st in sk.steps:
                st2 = _rename(st, names)
                if isinstance(st2, dict) and isinstance(st2.get("name"), str):
                    st2 = {**st2, "name": f"{prefix}.{st2['name']}"}
                if isinstance(st2, dict) and isinstance(st2.get("grasp"), dict):
                    st2["grasp"] = {k: bind.get(v, v) if k == "object" else v for k, v in st2["grasp"].items()}
                out.append(st2)
        else:
            out.append(s)
    return out, axes


__all__ = [
    "AXIS_KINDS",
    "AxisSpec",
    "ControllerSpec",
    "LiftedSkill",
    "LiftedTask",
    "ObjectSpec",
    "StepSpec",
    "bind_skill",
    "load_skill",
    "load_task",
    "parse_task",
]
