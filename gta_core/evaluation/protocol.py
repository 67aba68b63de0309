"""The protocol's inputs: the dataset index, the reference-target pairs, and each class's controllers.

Each class's controllers are a lifted skill (``gta_core/protocol/<class>.yaml``, the task schema of
:mod:`gta_core.skills.task_schema`) over one role: its ``PosAlign`` controllers are scored on their goal
keypoint ``g2``, its ``AxisAlign`` controllers on their goal axis ``a2``, grounded through
:mod:`gta_core.skills.axes` like any task's. ``gta eval --skills DIR`` reads ``DIR/<class>.yaml`` instead.

Pairs come from the synthetic datasets' ``index.json``; a real dataset with the same index (frames with
``gt.json`` truth) pairs the same way.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Literal

from gta_core.errors import GTAError, SchemaError
from gta_core.io import read_json
from gta_core.skills.axes import axis_keypoints, qualified_label
from gta_core.skills.task_schema import LiftedSkill, LiftedTask, ObjectSpec, bind_skill, load_skill

ControllerType = Literal["position", "rotation"]

#: The cross-object experiment: (reference class, target class).
CROSS_OBJECT = ("whisk", "spatula")

#: The shipped per-class skill definitions.
PROTOCOL_DIR = Path(__file__).resolve().parent.parent / "protocol"

#: The classes of the shipped protocol, in the order of the paper's Figure B (reports list them so).
CLASS_ORDER = ("spatula", "whisk", "pan", "mug", "bowl", "screw", "screwdriver", "plate_hole")


# --------------------------------------------------------------------------- per-class controllers


@dataclass(frozen=True)
class ScoredController:
    """One scored controller of a class's skill.

    Attributes:
        name: display name, e.g. ``"PosAlign(tip)"`` or ``"AxisAlign(tip_dir)"``.
        type: ``"position"`` (scored in cm) or ``"rotation"`` (scored in degrees).
        target: the keypoint (position) or the axis (rotation), as named in ``gt.json``.
        keypoints: the keypoints it is grounded from.
        axis: the skill's qualified axis name (rotations), e.g. ``"object.tip_dir"``.
    """

    name: str
    type: ControllerType
    target: str
    keypoints: tuple[str, ...]
    axis: str | None = None


@dataclass(frozen=True)
class ClassProtocol:
    """A class's skill, bound to one object (its single role), and the controllers it scores."""

    cls: str
    task: LiftedTask
    role: str
    controllers: tuple[ScoredController, ...]

    def label(self, qualified: str) -> str:
        """A qualified name as the rows name it (``object.tip`` -> ``tip``)."""
        return qualified_label(self.role)(qualified)

    @property
    def rotations(self) -> tuple[ScoredController, ...]:
        return tuple(c for c in self.controllers if c.type == "rotation")


def skill_path(cls: str, skills: str | os.PathLike[str] | None = None) -> Path:
    """The skill file of ``cls``: ``skills/<cls>.yaml``, or the shipped one.

    Raises:
        GTAError: no such file.
    """
    root = Path(skills) if skills is not None else PROTOCOL_DIR
    p = root / f"{cls}.yaml"
    if not p.is_file():
        have = sorted(f.stem for f in root.glob("*.yaml")) if root.is_dir() else []
        raise GTAError(
            f"no skill definition for class '{cls}': {p} is missing"
            + (f" (that folder defines {', '.join(have)})" if have else "")
            + "; add it, or choose classes with --classes"
        )
    return p


def load_protocol(cls: str, skills: str | os.PathLike[str] | None = None) -> ClassProtocol:
    """Load and check the skill of ``cls`` (see the module docstring); cached per file.

    Raises:
        GTAError: no file for the class.
        SchemaError: the file is not a valid one-role skill, or scores something other than a ``PosAlign``
            goal keypoint or an ``AxisAlign`` goal axis of its object.
    """
    p = skill_path(cls, skills)
    return _load(str(p), cls, p.stat().st_mtime_ns)


@lru_cache(maxsize=64)
def _load(path: str, cls: str, _mtime: int) -> ClassProtocol:
    return protocol_from_skill(load_skill(path), cls)


def protocol_from_skill(sk: LiftedSkill, cls: str) -> ClassProtocol:
    """Check a loaded one-role skill as the protocol of ``cls`` (see :func:`load_protocol`).

    Raises:
        SchemaError: as :func:`load_protocol`.
    """
    path = str(sk.path) if sk.path is not None else sk.name
    if len(sk.roles) != 1:
        raise SchemaError(f"{path}: roles: an evaluation skill has one role (the object), got {', '.join(sk.roles)}")
    role = sk.roles[0]
    task = bind_skill(sk, {role: ObjectSpec(role, cls, "target", None, None, None, None)})
    label = qualified_label(role)
    out: dict[str, ScoredController] = {}
    for i, step in enumerate(task.steps):
        for j, c in enumerate(step.controllers):
            where = f"{path}: steps[{i}].controllers[{j}].{c.type}"
            if c.type == "PosAlign":
                goal = c.params["g2"]
                if not goal.startswith(f"{role}."):
                    raise SchemaError(f"{where}.g2: the evaluation scores a keypoint of '{role}', got '{goal}'")
                sc = ScoredController(f"PosAlign({label(goal)})", "position", label(goal), (label(goal),))
            elif c.type == "AxisAlign":
                goal = c.params["a2"]
                if goal not in task.axes or not goal.startswith(f"{role}."):
                    raise SchemaError(f"{where}.a2: the evaluation scores an axis defined on '{role}', got '{goal}'")
                kps = tuple(label(k) for k in axis_keypoints(task.axes, goal))
                sc = ScoredController(f"AxisAlign({label(goal)})", "rotation", label(goal), kps, goal)
            else:
                raise SchemaError(f"{where}: the evaluation scores PosAlign and AxisAlign controllers only")
            out.setdefault(sc.name, sc)
    return ClassProtocol(cls, task, role, tuple(out.values()))


def skills_digest(classes: Sequence[str], skills: str | os.PathLike[str] | None = None) -> str:
    """A digest of the classes' skill files (part of the resume state: editing one starts afresh)."""
    h = hashlib.sha256()
    for c in classes:
        h.update(c.encode() + b"\0" + skill_path(c, skills).read_bytes() + b"\0")
    return h.hexdigest()[:16]


# --------------------------------------------------------------------------- dataset index and pairing


@dataclass(frozen=True)
class FrameEntry:
    """One frame of a dataset index.

    Attributes:
        path: frame directory relative to the dataset root (POSIX separators).
        cls: object class.
        role: ``"reference"`` or ``"target"``.
        has_depth: whether the frame carries depth.
        variant, config: the target's object variant and configuration indices (None for references).
        photo: a pose-free photo reference (no camera: ``photo_<k>`` of ``gta synth``).
    """

    path: str
    cls: str
    role: Literal["reference", "target"]
    has_depth: bool
    variant: int | None = None
    config: int | None = None
    photo: bool = False

    @property
    def name(self) -> str:
        return self.path.rstrip("/").split("/")[-1]


@dataclass(frozen=True)
class Pair:
    """One reference-target pair of the protocol.

    Attributes:
        experiment: ``"main"`` (same class), ``"photo"`` (same class, from pose-free photo references) or
            ``"cross"`` (whisk references on spatula targets).
        reference, target: the two frames.
        cls: the class whose controllers are grounded (the target's).
    """

    experiment: str
    reference: FrameEntry
    target: FrameEntry

    @property
    def cls(self) -> str:
        return self.target.cls

    def key(self, backbone: str) -> str:
        return f"{self.experiment}|{backbone}|{self.reference.path}|{self.target.path}"


def load_index(data: str | os.PathLike[str]) -> list[FrameEntry]:
    """Read ``DIR/index.json`` (a list of frame entries, or an object with a ``"frames"`` list).

    Raises:
        GTAError: when the index is missing or malformed (naming the file and the field).
    """
    root = Path(data)
    p = root / "index.json"
    if not p.is_file():
        raise GTAError(f"{p}: missing; make a dataset with `gta synth --out {root}`")
    doc = read_json(p)
    frames = doc.get("frames") if isinstance(doc, dict) else doc
    if not isinstance(frames, list):
        raise GTAError(f"{p}: expected a list of frames (or an object with a 'frames' list)")
    out: list[FrameEntry] = []
    for i, f in enumerate(frames):
        if not isinstance(f, dict):
            raise GTAError(f"{p}: frames[{i}] must be an object")
        for key in ("path", "class", "role"):
            if not isinstance(f.get(key), str) or not f[key]:
                raise GTAError(f"{p}: frames[{i}] needs a non-empty string '{key}'")
        if f["role"] not in ("reference", "target"):
            raise GTAError(f"{p}: frames[{i}].role must be 'reference' or 'target', got '{f['role']}'")
        has_depth = f.get("has_depth")
        if has_depth is None:
            has_depth = (root / f["path"] / "depth.png").is_file() or (root / f["path"] / "depth.npy").is_file()
        out.append(
            FrameEntry(
                str(f["path"]).replace(os.sep, "/").rstrip("/"),
                f["class"],
                f["role"],
                bool(has_depth),
                _opt_int(f.get("variant")),
                _opt_int(f.get("config")),
                f.get("photo") is True,
            )
        )
    return out


def _opt_int(x: Any) -> int | None:
    return None if x is None or isinstance(x, bool) or not isinstance(x, (int, float)) else int(x)


def make_pairs(
    index: Sequence[FrameEntry], classes: Sequence[str] | None = None, cross_object: bool = True
) -> list[Pair]:
    """All protocol pairs, sorted: per class every target x every reference of that class (``"main"``; photo
    references make ``"photo"`` pairs), then the cross-object pairs (whisk references x spatula targets) when both
    classes are selected.

    Targets without depth cannot be scored and raise; references may be RGB-only.

    Raises:
        GTAError: a selected class has no targets or no references, or a target has no depth.
    """
    present = sorted({e.cls for e in index})
    chosen = list(classes) if classes else present
    for c in chosen:
        if c not in present:
            raise GTAError(f"class '{c}' is not in the dataset: it has {', '.join(present) or 'no classes'}")
    by_role: dict[tuple[str, str], list[FrameEntry]] = {}
    for e in sorted(index, key=lambda e: e.path):
        by_role.setdefault((e.cls, e.role), []).append(e)
    pairs: list[Pair] = []
    for c in chosen:
        targets, refs = by_role.get((c, "target"), []), by_role.get((c, "reference"), [])
        if not targets or not refs:
            raise GTAError(f"class '{c}' has {len(targets)} targets and {len(refs)} references; it needs both")
        for t in targets:
            if not t.has_depth:
                raise GTAError(f"target {t.path} has no depth; targets must be RGB-D to be scored in 3D")
        pairs.extend(Pair("main", r, t) for t in targets for r in refs if not r.photo)
        pairs.extend(Pair("photo", r, t) for t in targets for r in refs if r.photo)
    rc, tc = CROSS_OBJECT
    if cross_object and rc in chosen and tc in chosen:
        pairs.extend(
            Pair("cross", r, t)
            for t in by_role.get((tc, "target"), [])
            for r in by_role.get((rc, "reference"), [])
            if not r.photo
        )
    return pairs


def ordered_classes(seen: set[str]) -> list[str]:
    """Classes in :data:`CLASS_ORDER`, then any others sorted."""
    return [c for c in CLASS_ORDER if c in seen] + sorted(seen - set(CLASS_ORDER))


@dataclass
class EvalConfig:
    """Everything that changes the rows (stored with partial results; a change starts afresh)."""

    estimator: str = "soft-argmax"
    temperature: float = 0.01
    skills: str | None = None  # folder of per-class skill files (None: the shipped protocol)
    #: standard deviation (px) of the Gaussian added to each reference click, as a person clicks a few
    #: pixels off (0: the exact annotated pixels); seeded per reference and keypoint by ``click_seed``.
    click_noise_px: float = 2.0
    click_seed: int = 0
    #: score through ``gta ground``'s object step (:func:`~gta_core.correspondence.keypoint_transfer.focus_objects`):
    #: the reference focused on the parsed object under its clicks, the target on the object chosen to match it,
    #: and the match limited to that object; off, the backbone segments each frame's one object itself.
    objects: bool = False
