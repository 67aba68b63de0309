"""The paper's evaluation protocol: grounded controllers against ground truth, per class and backbone.

The protocol (the paper's Figure B), on a dataset written by ``gta synth``:

- per class, every target frame (``role: target``) is paired with every reference frame
  (``role: reference``) of the same class: 9 targets x 6 references = 54 pairs with
  ``--variants 3 --configs 3 --references 6``;
- for each pair, the class's canonical controllers (:data:`CANONICAL`) are grounded from the
  reference keypoints transferred to the target (features -> :func:`gta_core.correspondence.match`
  -> 3D points -> axes from keypoints or from the target's local geometry), and the same controllers
  are grounded from the target's ground truth (``gt.json`` points and ``gt.json`` axes);
- a positional controller (``PosAlign`` on a keypoint) scores the distance between the two points in
  centimetres (:func:`position_error_cm`); a rotational one (``AxisAlign`` on an axis) scores the angle
  between the two unit vectors in degrees (:func:`rotation_error_deg`; axes are directed, so an
  axis grounded backwards is 180 degrees off).

The cross-object experiment grounds the spatula's controllers in spatula targets from *whisk*
references (the two classes share keypoint names), next to the spatula references' own result.

:func:`run_eval` runs it all: features are extracted once per frame and cached on disk, finished
pairs are kept in a partial results file so that an interrupted run resumes, and the output is
deterministic (rows sorted, no randomness). :func:`write_summary` and :func:`write_plot` turn rows
into the Markdown tables and the Figure-B-like plot.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from gta_core.errors import BackboneError, GroundingError, GTAError, KeypointsError, WeightsNotFoundError
from gta_core.features.base import Backbone, BaseBackbone, FeatureMap
from gta_core.grounding import (
    GroundedAxis,
    axis_from_keypoints,
    principal_direction,
    project_onto_plane,
    surface_normal,
)
from gta_core.io import atomic_write_bytes, atomic_write_text, write_json
from gta_core.scene import Frame, load_frame

ControllerType = Literal["position", "rotation"]

#: Version of the partial-results format; a different version starts afresh.
STATE_VERSION = 1

#: The cross-object experiment: (reference class, target class).
CROSS_OBJECT = ("whisk", "spatula")

#: Goals of the protocol (issue 7): medians at or below these.
GOAL_POSITION_CM = 1.0
GOAL_ROTATION_DEG = 3.0


# --------------------------------------------------------------------------- error metrics


def position_error_cm(grounded: Sequence[float] | np.ndarray, truth: Sequence[float] | np.ndarray) -> float:
    """Euclidean distance between two world points given in metres, in centimetres.

    Raises:
        GroundingError: when either point is not a finite (3,) vector.
    """
    a = _finite3(grounded, "grounded point")
    b = _finite3(truth, "ground-truth point")
    return float(100.0 * np.linalg.norm(a - b))


def rotation_error_deg(grounded: Sequence[float] | np.ndarray, truth: Sequence[float] | np.ndarray) -> float:
    """Angle in degrees, in [0, 180], between two *directed* axes (any non-zero length).

    Computed as ``atan2(|a x b|, a . b)``, accurate for tiny angles too. Opposite vectors are
    180 degrees apart: an AxisAlign controller rotates its tool axis onto the target axis with its sign.

    Raises:
        GroundingError: when either vector is not finite or has zero length.
    """
    a = _finite3(grounded, "grounded axis")
    b = _finite3(truth, "ground-truth axis")
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    if na < 1e-12 or nb < 1e-12:
        raise GroundingError(f"rotation error: an axis has zero length (|grounded| = {na:.3g}, |truth| = {nb:.3g})")
    a, b = a / na, b / nb
    return float(math.degrees(math.atan2(float(np.linalg.norm(np.cross(a, b))), float(a @ b))))


def _finite3(x: Any, what: str) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise GroundingError(f"{what}: expected 3 numbers, got {x!r}") from None
    if a.shape != (3,) or not np.isfinite(a).all():
        raise GroundingError(f"{what}: expected 3 finite numbers, got {np.asarray(x).tolist()!r}")
    return a


# --------------------------------------------------------------------------- canonical controllers


RecipeKind = Literal["keypoints", "normal", "on_plane", "cross", "principal"]
NormalSource = Literal["surface", "support"]


@dataclass(frozen=True)
class AxisRecipe:
    """How a rotational controller's axis is grounded from transferred keypoints.

    Attributes:
        kind: ``"keypoints"``: ``unit(b - a)`` (``args = (a, b)``);
            ``"normal"``: a normal at keypoint ``args[0]`` (see ``normal``), oriented to the camera;
            ``"on_plane"``: ``unit(b - a)`` projected onto the plane normal to the normal at ``args[2]``
            (``args = (a, b, at)``);
            ``"cross"``: ``unit(normal(at) x unit(b - a))`` (``args = (at, a, b)``);
            ``"principal"``: the principal (largest-variance) direction of the target's points within
            ``radius`` m of a centre, signed toward ``unit(b - a)``: ``args = (a, b)`` centres it on the
            midpoint of ``a`` and ``b``, ``args = (at, a, b)`` on keypoint ``at``
            (:func:`gta_core.grounding.principal_direction`).
        args: keypoint names, as above.
        radius: neighbourhood radius (metres) of the local-geometry kinds.
        normal: where the normal of ``"normal"``/``"on_plane"``/``"cross"`` comes from: ``"surface"``, the
            PCA normal of the target's surface within ``radius`` of the keypoint
            (:func:`gta_core.grounding.surface_normal`); ``"support"``, the normal of the dominant plane
            (RANSAC) among the target's points within ``radius`` of the keypoint, i.e. the table or shelf the
            object stands on when ``radius`` reaches past the object (:func:`support_normal`).
        min_height: for ``"principal"``: ignore points lower than this (metres) above the table plane z = 0,
            so a thin object lying on the table is measured without the table.
    """

    kind: RecipeKind
    args: tuple[str, ...]
    radius: float = 0.015
    normal: NormalSource = "surface"
    min_height: float | None = None

    @property
    def keypoints(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(self.args))


@dataclass(frozen=True)
class ControllerSpec:
    """One canonical controller of a class.

    Attributes:
        name: display name, e.g. ``"PosAlign(tip)"`` or ``"AxisAlign(tip_dir)"``.
        type: ``"position"`` (scored in cm) or ``"rotation"`` (scored in degrees).
        target: the keypoint (position) or the ``gt.json`` axis name (rotation) it is compared against.
        recipe: for rotations, how the axis is grounded from keypoints.
    """

    name: str
    type: ControllerType
    target: str
    recipe: AxisRecipe | None = None

    @property
    def keypoints(self) -> tuple[str, ...]:
        """The keypoints this controller needs transferred."""
        return (self.target,) if self.type == "position" else self.recipe.keypoints if self.recipe else ()


def _pos(kp: str) -> ControllerSpec:
    return ControllerSpec(f"PosAlign({kp})", "position", kp)


def _rot(axis: str, kind: RecipeKind, *args: str, **options: Any) -> ControllerSpec:
    return ControllerSpec(f"AxisAlign({axis})", "rotation", axis, AxisRecipe(kind, tuple(args), **options))


#: Height (m) above the table below which points are ignored when a thin object's principal direction is
#: measured: the table's depth noise stays out, the upper half of a 5 mm shaft stays in.
THIN_MIN_HEIGHT = 0.003

#: The canonical controllers per class: what each class's skills align (the paper's Figure B rows).
#: Positional ones sit on a keypoint; rotational ones on an axis from keypoints or from the target's local
#: geometry (the paper's "axes from local geometry": surface normals and principal directions).
#:
#: The recipe of each axis is what one would write for a new object of the class, not a fit to the numbers;
#: the grounded axis is compared with the object's true axis (``gt.json`` ``axes``):
#:
#: - spatula, whisk ``tip_dir``: ``unit(tip - neck)``, two keypoints on the blade/wires' centre line.
#: - pan ``surface_normal``: the surface normal at the scrape point ``center`` (the flat inner bottom);
#:   ``scrape_dir``: ``unit(center - handle)`` projected onto that bottom plane.
#: - mug ``up``: the normal of the support plane around the mug (RANSAC over the points within 15 cm of the
#:   ``rim`` keypoint: the table ring around the base dominates). The mug's own inner bottom is hidden from
#:   most viewpoints (the ``bottom`` keypoint is often not annotated), its walls are curved and the rim is a
#:   5 mm band, so a mug standing on a table is best measured by what it stands on. ``pour_axis``:
#:   ``cross(up, unit(rim - handle))``; the rim point is opposite the handle, so within the plane normal to
#:   ``up`` this is the direction of ``rim - center`` (the definition of the truth) from two *surface*
#:   keypoints (``center``, the centre of the opening, is a point in the air that depth cannot lift).
#: - bowl ``up``: the surface normal at the inner bottom centre ``center``.
#: - screw ``screw_axis``: the principal direction of the screw's points within 3 cm of the midpoint of
#:   ``head`` and ``tip`` (the 6-8 cm shank), above :data:`THIN_MIN_HEIGHT`, signed head -> tip. A keypoint
#:   pair 6 cm apart turns a 5 mm transfer error into ~5 degrees; the shank's line is measured directly.
#: - screwdriver ``shaft_dir``: the principal direction of the points within 3 cm of ``tip`` (the metal
#:   shaft, 7-15 cm long, ahead of the handle), above :data:`THIN_MIN_HEIGHT`, signed handle -> tip.
#: - plate_hole ``hole_axis``: the surface normal of the plate's top around the ``hole`` (3 cm).
CANONICAL: dict[str, tuple[ControllerSpec, ...]] = {
    "spatula": (_pos("tip"), _rot("tip_dir", "keypoints", "neck", "tip")),
    "whisk": (_pos("tip"), _rot("tip_dir", "keypoints", "neck", "tip")),
    "pan": (
        _pos("center"),
        _rot("surface_normal", "normal", "center"),
        _rot("scrape_dir", "on_plane", "handle", "center", "center"),
    ),
    "mug": (
        _pos("rim"),
        _pos("handle"),
        _rot("up", "normal", "rim", radius=0.15, normal="support"),
        _rot("pour_axis", "cross", "rim", "handle", "rim", radius=0.15, normal="support"),
    ),
    "bowl": (_pos("center"), _rot("up", "normal", "center")),
    "screw": (
        _pos("tip"),
        _pos("head"),
        _rot("screw_axis", "principal", "head", "tip", radius=0.03, min_height=THIN_MIN_HEIGHT),
    ),
    "screwdriver": (
        _pos("tip"),
        _rot("shaft_dir", "principal", "tip", "handle", "tip", radius=0.03, min_height=THIN_MIN_HEIGHT),
    ),
    "plate_hole": (_pos("hole"), _rot("hole_axis", "normal", "hole", radius=0.03)),
}


def controllers_for(cls: str) -> tuple[ControllerSpec, ...]:
    """The canonical controllers of ``cls``.

    Raises:
        GTAError: for a class without a table entry.
    """
    if cls not in CANONICAL:
        raise GTAError(f"no canonical controllers for class '{cls}': known classes are {', '.join(CANONICAL)}")
    return CANONICAL[cls]


def required_keypoints(specs: Iterable[ControllerSpec]) -> list[str]:
    """Keypoint names the controllers need, in first-use order."""
    out: list[str] = []
    for s in specs:
        out.extend(k for k in s.keypoints if k not in out)
    return out


#: RANSAC settings of :func:`support_normal`: inlier distance (m), hypotheses, and the fewest inliers.
SUPPORT_TOLERANCE = 0.003
SUPPORT_ITERATIONS = 100
#: Points the RANSAC hypotheses are scored on (a fixed-seed subsample; the refit uses every inlier).
SUPPORT_SAMPLE = 2000
SUPPORT_MIN_INLIERS = 50


def support_normal(
    frame: Frame, point: np.ndarray, radius: float = 0.15, name: str = "up", at: str = "point"
) -> GroundedAxis:
    """Normal of the dominant plane among the target's points within ``radius`` m of ``point``.

    With ``radius`` reaching past the object, the dominant plane is the support it stands on (the table).
    The plane is found by RANSAC (:data:`SUPPORT_ITERATIONS` three-point hypotheses scored on a subsample of
    :data:`SUPPORT_SAMPLE` points, all from a fixed seed, so it is deterministic; inliers within
    :data:`SUPPORT_TOLERANCE` m), refined by PCA on its inliers and
    oriented toward the camera.

    Raises:
        GroundingError: fewer than :data:`SUPPORT_MIN_INLIERS` points, or no plane with that many inliers.
    """
    from gta_core.grounding import neighbourhood

    p = _finite3(point, f"axis '{name}': point at {at}")
    if not (math.isfinite(radius) and radius > 0):
        raise GroundingError(f"axis '{name}': radius must be a positive number of metres, got {radius}")
    pts, _ = neighbourhood(frame, p, radius)
    if len(pts) < SUPPORT_MIN_INLIERS:
        raise GroundingError(
            f"axis '{name}': only {len(pts)} target points within {radius:g} m of {at}; the support plane needs "
            f"{SUPPORT_MIN_INLIERS} (a depth hole, or a radius too small)"
        )
    rng = np.random.default_rng(0)
    sample = pts if len(pts) <= SUPPORT_SAMPLE else pts[rng.choice(len(pts), SUPPORT_SAMPLE, replace=False)]
    best_n, best_count = None, 0
    for _ in range(SUPPORT_ITERATIONS):
        a, b, c = sample[rng.choice(len(sample), 3, replace=False)]
        n = np.cross(b - a, c - a)
        nn = float(np.linalg.norm(n))
        if nn < 1e-9:
            continue
        n = n / nn
        count = int((np.abs((sample - a) @ n) <= SUPPORT_TOLERANCE).sum())
        if count > best_count:
            best_n, best_count, best_a = n, count, a
    if best_n is None or best_count < SUPPORT_MIN_INLIERS:
        raise GroundingError(
            f"axis '{name}': no plane with {SUPPORT_MIN_INLIERS} points within {radius:g} m of {at} "
            f"(best {best_count} of {len(sample)}); is the support in view?"
        )
    inl = pts[np.abs((pts - best_a) @ best_n) <= SUPPORT_TOLERANCE]
    if len(inl) < SUPPORT_MIN_INLIERS:  # pragma: no cover - the subsample's inliers are among them
        raise GroundingError(f"axis '{name}': the support plane near {at} has only {len(inl)} inliers")
    c = inl - inl.mean(axis=0)
    _, v = np.linalg.eigh(c.T @ c)
    n = v[:, 0]
    n = n if n @ (frame.camera.position - p) >= 0 else -n
    return GroundedAxis(name, n, p.copy(), f"support@{at} (RANSAC plane, r={radius:g} m, {len(inl)} pts)")


def _normal(recipe: AxisRecipe, frame: Frame, points: dict[str, np.ndarray], at: str, name: str) -> GroundedAxis:
    if recipe.normal == "support":
        return support_normal(frame, points[at], recipe.radius, name=name, at=at)
    return surface_normal(frame, points[at], recipe.radius, name=name, at=at)


def ground_axis(recipe: AxisRecipe, points: dict[str, np.ndarray], frame: Frame, name: str) -> GroundedAxis:
    """Ground one axis recipe from world ``points`` ``{keypoint: (3,)}`` on the target ``frame``.

    Raises:
        GroundingError: a keypoint is missing, or the local geometry is degenerate.
    """
    for k in recipe.args:
        if k not in points:
            raise GroundingError(f"axis '{name}' needs keypoint '{k}', which was not grounded")
    if recipe.kind == "keypoints":
        a, b = recipe.args
        return axis_from_keypoints(name, a, points[a], b, points[b])
    if recipe.kind == "normal":
        (at,) = recipe.args
        return _normal(recipe, frame, points, at, name)
    if recipe.kind == "on_plane":
        a, b, at = recipe.args
        n = _normal(recipe, frame, points, at, f"{name}.normal")
        return project_onto_plane(axis_from_keypoints(name, a, points[a], b, points[b]), n, name)
    if recipe.kind == "cross":
        at, a, b = recipe.args
        n = _normal(recipe, frame, points, at, f"{name}.normal")
        d = axis_from_keypoints(name, a, points[a], b, points[b])
        return GroundedAxis(name, np.cross(n.vector, d.vector), points[a], f"cross({n.provenance}, {d.provenance})")
    if recipe.kind == "principal":
        if len(recipe.args) == 2:
            a, b = recipe.args
            centre, label = 0.5 * (points[a] + points[b]), f"mid({a},{b})"
        elif len(recipe.args) == 3:
            at, a, b = recipe.args
            centre, label = points[at], at
        else:
            raise GroundingError(f"axis '{name}': a 'principal' recipe takes (a, b) or (at, a, b), got {recipe.args}")
        sign = axis_from_keypoints(f"{name}.sign", a, points[a], b, points[b]).vector
        return principal_direction(
            frame, centre, recipe.radius, name=name, at=label, toward=sign, min_height=recipe.min_height
        )
    raise GroundingError(f"axis '{name}': unknown recipe kind '{recipe.kind}'")  # pragma: no cover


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
    """

    path: str
    cls: str
    role: Literal["reference", "target"]
    has_depth: bool
    variant: int | None = None
    config: int | None = None

    @property
    def name(self) -> str:
        return self.path.rstrip("/").split("/")[-1]


@dataclass(frozen=True)
class Pair:
    """One reference-target pair of the protocol.

    Attributes:
        experiment: ``"main"`` (same class) or ``"cross"`` (whisk references on spatula targets).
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
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise GTAError(f"{p}: not readable JSON ({e})") from None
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
            )
        )
    return out


def _opt_int(x: Any) -> int | None:
    return None if x is None or isinstance(x, bool) or not isinstance(x, (int, float)) else int(x)


def make_pairs(
    index: Sequence[FrameEntry], classes: Sequence[str] | None = None, cross_object: bool = True
) -> list[Pair]:
    """All protocol pairs, sorted: per class every target x every reference of that class, then the
    cross-object pairs (whisk references x spatula targets) when both classes are selected.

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
        pairs.extend(Pair("main", r, t) for t in targets for r in refs)
    rc, tc = CROSS_OBJECT
    if cross_object and rc in chosen and tc in chosen:
        pairs.extend(
            Pair("cross", r, t) for t in by_role.get((tc, "target"), []) for r in by_role.get((rc, "reference"), [])
        )
    return pairs


# --------------------------------------------------------------------------- features (cached per frame)


class FeatureStore:
    """Per-frame features through the disk cache (:class:`gta_core.features.cache.FeatureCache`).

    Each frame's features are extracted once per backbone configuration and kept on disk (keyed by
    the frame's content and the backbone's config, so a regenerated dataset never reuses stale
    features) and in memory for the run, keyed by the frame directory.
    """

    def __init__(self, backbone: Backbone, cache_dir: Path) -> None:
        from gta_core.features.cache import FeatureCache

        self.backbone = backbone
        self.cache = FeatureCache(Path(cache_dir), memory_items=0, progress=False)
        self._mem: dict[str, FeatureMap] = {}

    def get(self, frame_dir: Path, frame: Frame | None = None) -> FeatureMap:
        """The frame's features: from memory, from disk, or extracted (and saved)."""
        key = str(frame_dir)
        if key not in self._mem:
            self._mem[key] = self.cache.extract(self.backbone, frame if frame is not None else load_frame(frame_dir))
        return self._mem[key]

    def get_pair(self, reference: Frame, target: Frame) -> tuple[FeatureMap, FeatureMap]:
        """Pair features for backbones that build a pair jointly (not cached on disk: one map per pair).

        The per-frame work inside such a backbone is memoised for the run where the backbone exposes it
        (see :func:`memoize_frame_work`), so each frame is still analysed once.
        """
        return self.backbone.extract_pair(reference, target)

    def clear(self) -> None:
        """Forget the in-memory maps (and any memoised per-frame work)."""
        self._mem.clear()
        memo = getattr(self.backbone, "_gta_eval_memo", None)
        if memo is not None:
            for m in memo:
                m.clear()


def _describe_method(backbone: Backbone) -> tuple[str, Callable[..., FeatureMap]] | None:
    """The backbone's per-frame describe step, public name first, if it has the expected signature
    ``(frame, analysis, planar_local=None, fill_px=0)``; None otherwise."""
    import inspect

    for attr in ("describe", "_describe"):
        fn = getattr(backbone, attr, None)
        if not callable(fn):
            continue
        try:
            params = inspect.signature(fn).parameters
        except (TypeError, ValueError):
            continue
        positional = [p for p in params.values() if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
        if len(positional) >= 2 and "planar_local" in params and "fill_px" in params:
            return attr, fn
    return None


def memoize_frame_work(backbone: Backbone) -> bool:
    """Memoise a pair-building backbone's per-frame steps on this instance, keyed by the frame object.

    The ``geometry`` backbone builds pair features from ``analyze(frame)`` (segmentation and canonical
    frame) and its describe step ``(frame, analysis, planar_local=None, fill_px=0)`` (public ``describe``
    if it has one, else ``_describe``); only a describe with replacement planar coordinates (an RGB-only
    reference's virtual view) depends on the pair. So ``analyze`` runs once per frame and describe once
    per frame and role; the pair's own work is all that repeats. Frames must stay alive while memoised
    (:meth:`FeatureStore.clear` forgets them).

    This relies on the backbone's internals, so it is guarded: a step that is missing or has another
    signature is left alone (the backbone's own ``extract_pair`` then does that work per pair: slower,
    same rows), and a call the memo does not recognise (other keywords) goes straight through.

    Returns:
        whether anything was memoised.
    """
    if getattr(backbone, "_gta_eval_memo", None) is not None:
        return True
    memo_a: dict[int, Any] = {}
    memo_d: dict[tuple[Any, ...], FeatureMap] = {}
    an = getattr(backbone, "analyze", None)
    found = _describe_method(backbone)
    if not callable(an) or found is None:
        return False

    def analyze(frame: Frame, *args: Any, **kw: Any) -> Any:
        if args or kw:
            return an(frame, *args, **kw)
        k = id(frame)
        if k not in memo_a:
            memo_a[k] = an(frame)
        return memo_a[k]

    attr, de = found

    def describe(frame: Frame, geo: Any, planar_local: Any = None, fill_px: int = 0, **kw: Any) -> FeatureMap:
        if planar_local is not None or kw:
            return de(frame, geo, planar_local=planar_local, fill_px=fill_px, **kw)
        k = (id(frame), id(geo), fill_px)
        if k not in memo_d:
            memo_d[k] = de(frame, geo, fill_px=fill_px)
        return memo_d[k]

    backbone.analyze = analyze  # type: ignore[attr-defined]
    setattr(backbone, attr, describe)
    backbone._gta_eval_memo = (memo_a, memo_d)  # type: ignore[attr-defined]
    return True


def per_frame_features(backbone: Backbone) -> bool:
    """Whether the backbone's pair features are its per-frame features (so they can be cached per frame).

    Backbones that fit something jointly on the pair (SD-DINO's co-PCA) override ``extract_pair``;
    they are extracted per pair instead.
    """
    own = getattr(type(backbone), "extract_pair", None)
    return own is None or own is BaseBackbone.extract_pair or bool(getattr(backbone, "per_frame", False))


# --------------------------------------------------------------------------- one pair


@dataclass
class EvalConfig:
    """Everything that changes the rows (stored with partial results; a change starts afresh)."""

    estimator: str = "soft-argmax"
    temperature: float = 0.01
    lift_radius_px: int = 25


def _gt(frame_dir: Path) -> dict[str, Any]:
    p = frame_dir / "gt.json"
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except OSError as e:
        raise KeypointsError(f"{p}: cannot read ({e.strerror})") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise KeypointsError(f"{p}: not valid JSON ({e})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("keypoints"), dict):
        raise KeypointsError(f"{p}: expected an object with a 'keypoints' field")
    return doc


def reference_keypoints(frame_dir: Path) -> dict[str, np.ndarray]:
    """The reference's annotated pixels: ``keypoints.json`` if present, else the visible ``gt.json`` ones."""
    from gta_core.scene import load_keypoints

    kp = frame_dir / "keypoints.json"
    if kp.is_file():
        return load_keypoints(kp)
    gt = _gt(frame_dir)
    out = {
        n: np.asarray(v["pixel"], dtype=np.float64)
        for n, v in gt["keypoints"].items()
        if isinstance(v, dict) and "pixel" in v and v.get("visible", True)
    }
    if not out:
        raise KeypointsError(f"{frame_dir}: no keypoints.json and no visible keypoint in gt.json")
    return out


def truth_controllers(specs: Sequence[ControllerSpec], gt: dict[str, Any], where: str) -> dict[str, np.ndarray]:
    """Ground-truth value of each controller: ``gt.json`` keypoint points (m) and ``gt.json`` axes (unit)."""
    out: dict[str, np.ndarray] = {}
    for s in specs:
        if s.type == "position":
            entry = gt["keypoints"].get(s.target)
            if not isinstance(entry, dict) or "point" not in entry:
                raise KeypointsError(f"{where}/gt.json: keypoints.{s.target}.point is missing")
            out[s.name] = _finite3(entry["point"], f"{where}/gt.json keypoints.{s.target}.point")
        else:
            axes = gt.get("axes") or {}
            if s.target not in axes:
                raise KeypointsError(f"{where}/gt.json: axes.{s.target} is missing")
            out[s.name] = _finite3(axes[s.target], f"{where}/gt.json axes.{s.target}")
    return out


def _row_head(pair: Pair, backbone: str, config: EvalConfig, s: ControllerSpec) -> dict[str, Any]:
    return {
        "experiment": pair.experiment,
        "class": pair.cls,
        "reference_class": pair.reference.cls,
        "reference": pair.reference.path,
        "reference_has_depth": pair.reference.has_depth,
        "target": pair.target.path,
        "backbone": backbone,
        "estimator": config.estimator,
        "controller": s.name,
        "controller_type": s.type,
    }


def evaluate_pair(
    pair: Pair,
    ref_fm: FeatureMap,
    ref_kps: dict[str, np.ndarray],
    tgt_fm: FeatureMap,
    tgt_frame: Frame,
    truth: dict[str, np.ndarray],
    backbone: str,
    config: EvalConfig,
) -> list[dict[str, Any]]:
    """Rows (one per controller) for one pair: transfer, ground, compare with the truth.

    A controller that cannot be grounded (a keypoint missing in the reference, degenerate local
    geometry) gets a row with its error ``None`` and a ``failure`` message, never a NaN.
    """
    from gta_core.correspondence import match

    specs = controllers_for(pair.cls)
    needed = [k for k in required_keypoints(specs) if k in ref_kps]
    matches = match(
        ref_fm,
        {k: ref_kps[k] for k in needed},
        tgt_fm,
        tgt_frame,
        estimator=config.estimator,
        temperature=config.temperature,
    )
    points = {n: m.point for n, m in matches.items() if m.point is not None}
    rows: list[dict[str, Any]] = []
    for s in specs:
        row = _row_head(pair, backbone, config, s)
        kps = [k for k in s.keypoints if k in matches]
        row["score"] = round(float(min(matches[k].score for k in kps)), 4) if kps else None
        row["low_confidence"] = any(matches[k].low_confidence for k in kps)
        err_key = "position_error_cm" if s.type == "position" else "rotation_error_deg"
        try:
            missing = [k for k in s.keypoints if k not in points]
            if missing:
                raise GroundingError(f"keypoint(s) {', '.join(missing)} not annotated in {pair.reference.path}")
            if s.type == "position":
                err = position_error_cm(points[s.target], truth[s.name])
            else:
                assert s.recipe is not None
                axis = ground_axis(s.recipe, points, tgt_frame, s.target)
                err = rotation_error_deg(axis.vector, truth[s.name])
            row[err_key] = round(err, 4)
        except GroundingError as e:
            row[err_key] = None
            row["failure"] = " ".join(str(e).split())
        rows.append(row)
    return rows


def recipe_text(recipe: AxisRecipe) -> str:
    """A short human-readable form of an axis recipe, e.g. ``principal(mid(head,tip), r=3 cm, z>3 mm), head->tip``."""
    a = recipe.args
    r = f"r={100 * recipe.radius:g} cm"
    nrm = "support" if recipe.normal == "support" else "normal"
    if recipe.kind == "keypoints":
        return f"unit({a[1]} - {a[0]})"
    if recipe.kind == "normal":
        return f"{nrm}({a[0]}, {r})"
    if recipe.kind == "on_plane":
        return f"unit({a[1]} - {a[0]}) on the plane normal to {nrm}({a[2]}, {r})"
    if recipe.kind == "cross":
        return f"{nrm}({a[0]}, {r}) x unit({a[2]} - {a[1]})"
    centre = f"mid({a[0]},{a[1]})" if len(a) == 2 else a[0]
    ab = a[-2:]
    z = f", z>{1000 * recipe.min_height:g} mm" if recipe.min_height is not None else ""
    return f"principal({centre}, {r}{z}), {ab[0]}->{ab[1]}"


def recipe_floor(
    data: str | os.PathLike[str], index: Sequence[FrameEntry], classes: Sequence[str] | None = None
) -> list[dict[str, Any]]:
    """Each rotational recipe applied to the targets' *true* keypoints (``gt.json`` points), against the true axes.

    This is the error a recipe has with a perfect keypoint transfer: the floor under the protocol's rotation
    errors (0 for a keypoint-pair recipe that defines its axis; the measurement error of the local-geometry
    ones). One row per target and rotational controller, ``rotation_error_deg`` None with a ``failure``
    when the recipe cannot be grounded even there.
    """
    root = Path(data)
    out: list[dict[str, Any]] = []
    for e in sorted(index, key=lambda e: e.path):
        if e.role != "target" or (classes is not None and e.cls not in classes) or e.cls not in CANONICAL:
            continue
        specs = [s for s in CANONICAL[e.cls] if s.type == "rotation" and s.recipe is not None]
        gt = _gt(root / e.path)
        frame = load_frame(root / e.path)
        truth = truth_controllers(specs, gt, str(root / e.path))
        pts = {
            n: np.asarray(v["point"], dtype=np.float64)
            for n, v in gt["keypoints"].items()
            if isinstance(v, dict) and "point" in v
        }
        for s in specs:
            assert s.recipe is not None
            row: dict[str, Any] = {
                "class": e.cls,
                "target": e.path,
                "controller": s.name,
                "controller_type": "rotation",
                "recipe": recipe_text(s.recipe),
            }
            try:
                axis = ground_axis(s.recipe, pts, frame, s.target)
                row["rotation_error_deg"] = round(rotation_error_deg(axis.vector, truth[s.name]), 4)
            except GroundingError as ex:
                row["rotation_error_deg"] = None
                row["failure"] = " ".join(str(ex).split())
            out.append(row)
    return out


# --------------------------------------------------------------------------- the run


@dataclass
class EvalResult:
    """What :func:`run_eval` produced.

    Attributes:
        rows: every row, sorted by (backbone, experiment, class, target, reference, controller).
        backbones_run: backbones that produced rows.
        notes: human-readable notes (skipped backbones, resumed pairs, ...).
        seconds: wall time per backbone (this run only: resumed pairs cost nothing).
        pairs: number of pairs per backbone.
        paths: the files written.
        floor: :func:`recipe_floor` rows (each axis recipe on the targets' true keypoints).
    """

    rows: list[dict[str, Any]]
    backbones_run: list[str]
    notes: list[str] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)
    pairs: int = 0
    resumed: int = 0
    paths: dict[str, str] = field(default_factory=dict)
    floor: list[dict[str, Any]] = field(default_factory=list)


# Process-pool worker state (set by _init_worker).
_W: dict[str, Any] = {}


def _init_worker(
    root: str, backbone_name: str, cache_dir: str, config: dict[str, Any], backbone: Backbone | None = None
) -> None:
    from gta_core.features import get_backbone

    bb = backbone if backbone is not None else get_backbone(backbone_name)
    if not per_frame_features(bb):
        memoize_frame_work(bb)
    _W.update(
        frames={},
        cls=None,
        root=Path(root),
        store=FeatureStore(bb, Path(cache_dir)),
        config=EvalConfig(**config),
        name=backbone_name,
    )


def _extract_one(rel: str) -> str:
    try:
        _W["store"].get(_W["root"] / rel)
    except WeightsNotFoundError:
        raise
    except GTAError:  # this frame's pairs fail again when scored, and are recorded as failed rows
        pass
    return rel


def _run_target(pairs: list[Pair]) -> list[tuple[str, list[dict[str, Any]]]]:
    """All pairs sharing one target (worker side): the target is loaded and prepared once."""
    root: Path = _W["root"]
    store: FeatureStore = _W["store"]
    config: EvalConfig = _W["config"]
    name: str = _W["name"]
    frames: dict[str, Frame] = _W["frames"]
    if _W["cls"] != pairs[0].cls:  # keep one class's frames (and memoised work) in memory at a time
        frames.clear()
        store.clear()
        _W["cls"] = pairs[0].cls

    def frame(rel: str) -> Frame:
        if rel not in frames:
            frames[rel] = load_frame(root / rel)
        return frames[rel]

    tgt_dir = root / pairs[0].target.path
    tgt_frame = frame(pairs[0].target.path)
    specs = controllers_for(pairs[0].cls)
    truth = truth_controllers(specs, _gt(tgt_dir), str(tgt_dir))
    per_frame = per_frame_features(store.backbone)
    out: list[tuple[str, list[dict[str, Any]]]] = []
    for p in pairs:
        ref_dir = root / p.reference.path
        try:
            if per_frame:
                ref_fm, t_fm = store.get(ref_dir), store.get(tgt_dir, tgt_frame)
            else:
                ref_fm, t_fm = store.get_pair(frame(p.reference.path), tgt_frame)
            rows = evaluate_pair(p, ref_fm, reference_keypoints(ref_dir), t_fm, tgt_frame, truth, name, config)
        except WeightsNotFoundError:
            raise
        except GTAError as e:  # this pair failed (features or matching): every controller is a failed row
            rows = failed_rows(p, specs, name, config, f"{type(e).__name__}: {' '.join(str(e).split())}")
        out.append((p.key(name), rows))
    return out


def failed_rows(
    pair: Pair, specs: Sequence[ControllerSpec], backbone: str, config: EvalConfig, why: str
) -> list[dict[str, Any]]:
    """Rows for a pair whose features or matches could not be computed (errors None, ``failure`` set)."""
    return [
        {
            **_row_head(pair, backbone, config, s),
            "score": None,
            "low_confidence": True,
            ("position_error_cm" if s.type == "position" else "rotation_error_deg"): None,
            "failure": why,
        }
        for s in specs
    ]


def _load_state(path: Path, config: dict[str, Any]) -> dict[str, list[dict[str, Any]]]:
    if not path.is_file():
        return {}
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return {}
    if not isinstance(doc, dict) or doc.get("version") != STATE_VERSION or doc.get("config") != config:
        return {}
    pairs = doc.get("pairs")
    return pairs if isinstance(pairs, dict) else {}


def _save_state(path: Path, config: dict[str, Any], done: dict[str, list[dict[str, Any]]]) -> None:
    write_json(path, {"version": STATE_VERSION, "config": config, "pairs": done})


def _row_sort_key(r: dict[str, Any]) -> tuple[Any, ...]:
    return (r["backbone"], r["experiment"], r["class"], r["target"], r["reference"], r["controller"])


def run_eval(
    data: str | os.PathLike[str],
    out: str | os.PathLike[str],
    backbones: Sequence[str] = ("geometry",),
    classes: Sequence[str] | None = None,
    config: EvalConfig | None = None,
    workers: int = 1,
    cache_dir: str | os.PathLike[str] | None = None,
    cross_object: bool = True,
    fresh: bool = False,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> EvalResult:
    """Run the protocol and write ``results.json``, ``eval_summary.md`` and ``eval.png`` into ``out``.

    Args:
        data: a dataset written by ``gta synth`` (``index.json`` at its root).
        out: output folder. ``out/.eval_state/partial.json`` keeps finished pairs (resume state).
        backbones: registry names; those whose weights are missing are skipped with a note.
        classes: restrict to these classes (default: all in the index).
        config: estimator and temperature.
        workers: processes for extraction and matching (1 = in this process).
        cache_dir: feature cache (default ``out/.eval_state/features``).
        cross_object: also run whisk references on spatula targets.
        fresh: ignore earlier partial results.
        progress: show tqdm progress bars.
        log: where notes are printed.

    Raises:
        GTAError: bad dataset or backbone names; nothing is skipped silently.
    """
    from gta_core.features import get_backbone
    from gta_core.features.registry import BACKBONES

    root, outdir = Path(data), Path(out)
    cfg = config or EvalConfig()
    state_dir = outdir / ".eval_state"
    cache = Path(cache_dir) if cache_dir is not None else state_dir / "features"
    state_path = state_dir / "partial.json"
    cfg_json = {**asdict(cfg), "data": str(root.resolve())}
    index = load_index(root)
    pairs = make_pairs(index, classes, cross_object)
    for name in backbones:
        if name not in BACKBONES:
            raise BackboneError(f"unknown backbone '{name}': choose from {', '.join(BACKBONES)}")
    if cfg.estimator not in _estimators():
        raise GroundingError(f"unknown estimator '{cfg.estimator}': choose one of {', '.join(_estimators())}")
    done = {} if fresh else _load_state(state_path, cfg_json)
    result = EvalResult([], [], pairs=len(pairs))
    tqdm = _tqdm(progress)

    for name in backbones:
        todo = [p for p in pairs if p.key(name) not in done]
        result.resumed += len(pairs) - len(todo)
        if len(todo) < len(pairs):
            log(f"note: {name}: {len(pairs) - len(todo)} of {len(pairs)} pairs already done; resuming")
        t0 = time.perf_counter()
        try:
            bb = get_backbone(name)
            _check_backbone(bb)
            if todo:
                _run_backbone(bb, name, todo, root, cache, cfg, cfg_json, state_path, done, workers, tqdm)
        except WeightsNotFoundError as e:
            note = f"skipped backbone '{name}': its weights are missing ({' '.join(str(e).split())})"
            log(f"note: {note}")
            result.notes.append(note)
            continue
        except BackboneError as e:
            note = f"skipped backbone '{name}': {' '.join(str(e).split())}"
            log(f"note: {note}")
            result.notes.append(note)
            continue
        result.seconds[name] = round(time.perf_counter() - t0, 2)
        result.backbones_run.append(name)
        result.rows.extend(r for p in pairs for r in done.get(p.key(name), []))

    result.rows.sort(key=_row_sort_key)
    result.floor = recipe_floor(root, index, sorted({p.cls for p in pairs}))
    outdir.mkdir(parents=True, exist_ok=True)
    result.paths["results"] = str(write_json(outdir / "results.json", result.rows))
    result.paths["floor"] = str(write_json(outdir / "recipe_floor.json", result.floor))
    result.paths["summary"] = str(write_summary(result.rows, outdir / "eval_summary.md", _meta(root, cfg, result)))
    if result.rows:
        result.paths["plot"] = str(write_plot(result.rows, outdir / "eval.png"))
    return result


def _run_backbone(
    bb: Backbone,
    name: str,
    todo: list[Pair],
    root: Path,
    cache: Path,
    cfg: EvalConfig,
    cfg_json: dict[str, Any],
    state_path: Path,
    done: dict[str, list[dict[str, Any]]],
    workers: int,
    tqdm: Callable[..., Any],
) -> None:
    """Extract every frame's features once, then score the pairs grouped by target; save progress per target."""
    groups: dict[str, list[Pair]] = {}
    for p in todo:
        groups.setdefault(f"{p.experiment}|{p.target.path}", []).append(p)
    init_args = (str(root), name, str(cache), asdict(cfg))
    frames = sorted({p.reference.path for p in todo} | {p.target.path for p in todo}) if per_frame_features(bb) else []
    bar = tqdm(total=len(todo), desc=f"eval {name}", unit="pair")
    try:
        if workers <= 1:
            _init_worker(*init_args, backbone=bb)
            for rel in tqdm(frames, desc=f"features {name}", unit="frame", leave=False):
                _extract_one(rel)
            for g in groups.values():
                for key, rows in _run_target(g):
                    done[key] = rows
                    bar.update(1)
                _save_state(state_path, cfg_json, done)
            return
        with ProcessPoolExecutor(workers, initializer=_init_worker, initargs=init_args) as ex:
            for _ in tqdm(ex.map(_extract_one, frames), total=len(frames), desc=f"features {name}", leave=False):
                pass
            for res in ex.map(_run_target, list(groups.values())):
                for key, rows in res:
                    done[key] = rows
                    bar.update(1)
                _save_state(state_path, cfg_json, done)
    finally:
        bar.close()


def _estimators() -> tuple[str, ...]:
    from gta_core.correspondence import ESTIMATORS

    return ESTIMATORS


def _check_backbone(bb: Backbone) -> None:
    """Fail early (WeightsNotFoundError) for a backbone that cannot load: ask for its weights if it says how."""
    for attr in ("check_weights", "load", "ensure_loaded"):
        fn = getattr(bb, attr, None)
        if callable(fn):
            fn()
            return


def _tqdm(enabled: bool) -> Callable[..., Any]:
    from tqdm.auto import tqdm

    def make(it: Any = None, **kw: Any) -> Any:
        return tqdm(it, disable=not enabled, dynamic_ncols=True, **kw)

    return make


def _meta(root: Path, cfg: EvalConfig, result: EvalResult) -> dict[str, Any]:
    return {
        "data": str(root),
        "estimator": cfg.estimator,
        "temperature": cfg.temperature,
        "backbones": result.backbones_run,
        "notes": result.notes,
        "seconds": result.seconds,
        "pairs": result.pairs,
        "resumed": result.resumed,
        "floor": result.floor,
    }


# --------------------------------------------------------------------------- summary and plot


def _err(r: dict[str, Any]) -> float | None:
    v = r.get("position_error_cm") if r["controller_type"] == "position" else r.get("rotation_error_deg")
    return None if v is None else float(v)


@dataclass(frozen=True)
class Stat:
    """Median and quartiles of a set of errors, with the count and the number of failed groundings."""

    median: float | None
    q25: float | None
    q75: float | None
    n: int
    failed: int

    def cell(self, digits: int = 2) -> str:
        if self.median is None:
            return f"n/a ({self.failed} failed)" if self.failed else "n/a"
        s = f"{self.median:.{digits}f} [{self.q25:.{digits}f}, {self.q75:.{digits}f}]"
        return s + (f" ({self.failed} failed)" if self.failed else "")


def stat(rows: Iterable[dict[str, Any]]) -> Stat:
    """:class:`Stat` of the rows' errors (failed rows counted, not included)."""
    vals, failed = [], 0
    for r in rows:
        e = _err(r)
        if e is None:
            failed += 1
        else:
            vals.append(e)
    if not vals:
        return Stat(None, None, None, 0, failed)
    q25, med, q75 = np.percentile(np.asarray(vals), [25, 50, 75])
    return Stat(float(med), float(q25), float(q75), len(vals), failed)


def _sel(rows: Sequence[dict[str, Any]], **kw: Any) -> list[dict[str, Any]]:
    return [r for r in rows if all(r.get(k) == v for k, v in kw.items())]


def class_goals(rows: Sequence[dict[str, Any]], backbone: str) -> dict[str, tuple[Stat, Stat, bool]]:
    """Per class (main experiment): position stat, rotation stat, and whether both goals are met."""
    out: dict[str, tuple[Stat, Stat, bool]] = {}
    main = _sel(rows, experiment="main", backbone=backbone)
    for c in _classes(main):
        sp = stat(_sel(main, **{"class": c, "controller_type": "position"}))
        sr = stat(_sel(main, **{"class": c, "controller_type": "rotation"}))
        ok = (sp.median is None or sp.median <= GOAL_POSITION_CM) and (
            sr.median is None or sr.median <= GOAL_ROTATION_DEG
        )
        ok = ok and (sp.median is not None or sr.median is not None)
        out[c] = (sp, sr, ok)
    return out


def _classes(rows: Iterable[dict[str, Any]]) -> list[str]:
    seen = {r["class"] for r in rows}
    return [c for c in CANONICAL if c in seen] + sorted(seen - set(CANONICAL))


def summary_markdown(rows: Sequence[dict[str, Any]], meta: dict[str, Any] | None = None) -> str:
    """The Markdown summary: per class x controller type x backbone medians [IQR], overall, depth vs RGB-only
    references, per controller, and the cross-object table."""
    meta = meta or {}
    backbones = sorted(
        {r["backbone"] for r in rows},
        key=lambda b: list(meta.get("backbones", [])).index(b) if b in meta.get("backbones", []) else 99,
    )
    lines = ["# Grounded task axes: evaluation", ""]
    lines.append(
        "Errors of controllers grounded from reference keypoints against the same controllers grounded from "
        "the target's ground truth: position error in cm (PosAlign), angle error in degrees (AxisAlign). "
        "Cells are **median [25th, 75th percentile]** over all pairs of the class."
    )
    lines.append("")
    if meta:
        lines.append(
            f"- data: `{meta.get('data')}`; estimator `{meta.get('estimator')}` (T = {meta.get('temperature')})"
        )
        lines.append(f"- backbones run: {', '.join(backbones) or 'none'}")
        for n in meta.get("notes", []):
            lines.append(f"- {n}")
        secs = meta.get("seconds") or {}
        if secs:
            lines.append("- wall time this run: " + ", ".join(f"{b} {s:.0f} s" for b, s in secs.items()))
        if meta.get("resumed"):
            lines.append(f"- pairs taken from an earlier run's partial results: {meta['resumed']}")
    n_pairs = len({(r["backbone"], r["reference"], r["target"]) for r in _sel(rows, experiment="main")})
    lines.append(f"- main pairs scored: {n_pairs} (over all backbones)")
    lines.append("")
    for b in backbones:
        goals = class_goals(rows, b)
        met = sum(1 for _, _, ok in goals.values() if ok)
        lines += [f"## Backbone `{b}`", ""]
        lines.append(
            f"Goal (median position <= {GOAL_POSITION_CM:g} cm and rotation <= {GOAL_ROTATION_DEG:g} deg): "
            f"**met for {met} of {len(goals)} classes**."
        )
        lines += ["", "| class | pairs | position error (cm) | rotation error (deg) | goal |", "|---|---|---|---|---|"]
        main = _sel(rows, experiment="main", backbone=b)
        for c, (sp, sr, ok) in goals.items():
            npairs = len({(r["reference"], r["target"]) for r in _sel(main, **{"class": c})})
            lines.append(f"| {c} | {npairs} | {sp.cell()} | {sr.cell()} | {'yes' if ok else 'no'} |")
        for label, sub in (
            ("**all classes**", main),
            ("references with depth", _sel(main, reference_has_depth=True)),
            ("RGB-only references", _sel(main, reference_has_depth=False)),
        ):
            sp = stat(_sel(sub, controller_type="position"))
            sr = stat(_sel(sub, controller_type="rotation"))
            npairs = len({(r["reference"], r["target"]) for r in sub})
            lines.append(f"| {label} | {npairs} | {sp.cell()} | {sr.cell()} | |")
        lines += [
            "",
            "Per controller:",
            "",
            "| class | controller | error | depth refs | RGB-only refs |",
            "|---|---|---|---|---|",
        ]
        for c in goals:
            sub = _sel(main, **{"class": c})
            for ctrl in dict.fromkeys(r["controller"] for r in sub):
                cs = _sel(sub, controller=ctrl)
                unit = "cm" if cs[0]["controller_type"] == "position" else "deg"
                lines.append(
                    f"| {c} | {ctrl} | {stat(cs).cell()} {unit} | {stat(_sel(cs, reference_has_depth=True)).cell()} | "
                    f"{stat(_sel(cs, reference_has_depth=False)).cell()} |"
                )
        cross = _sel(rows, experiment="cross", backbone=b)
        if cross:
            rc, tc = CROSS_OBJECT
            same = _sel(main, **{"class": tc})
            lines += [
                "",
                f"Cross-object: {tc} controllers grounded in {tc} targets from {rc} references vs {tc} references:",
                "",
                "| references | pairs | controller | error |",
                "|---|---|---|---|",
            ]
            for label, sub in ((f"{rc} (cross-object)", cross), (f"{tc} (same class)", same)):
                npairs = len({(r["reference"], r["target"]) for r in sub})
                for ctrl in dict.fromkeys(r["controller"] for r in sub):
                    cs = _sel(sub, controller=ctrl)
                    unit = "cm" if cs[0]["controller_type"] == "position" else "deg"
                    lines.append(f"| {label} | {npairs} | {ctrl} | {stat(cs).cell()} {unit} |")
        lines.append("")
    floor = meta.get("floor") or []
    if floor:
        lines += [
            "## Axis recipes on the targets' true keypoints",
            "",
            "Each rotational controller's recipe applied to the targets' ground-truth keypoints, against the true "
            "axes: the error left with a perfect keypoint transfer (the floor under the rotation errors above). "
            "Recipes from local geometry measure the target's depth, so their floor is the measurement's error.",
            "",
            "| class | controller | recipe | targets | error (deg) |",
            "|---|---|---|---|---|",
        ]
        for c in _classes(floor):
            sub = _sel(floor, **{"class": c})
            for ctrl in dict.fromkeys(r["controller"] for r in sub):
                cs = _sel(sub, controller=ctrl)
                lines.append(f"| {c} | {ctrl} | `{cs[0]['recipe']}` | {len(cs)} | {stat(cs).cell()} |")
        lines.append("")
    failures = [r for r in rows if r.get("failure")]
    if failures:
        lines += ["## Failed groundings", ""]
        counts: dict[tuple[str, str, str], int] = {}
        for r in failures:
            k = (r["backbone"], f"{r.get('reference_class', r['class'])}->{r['class']}", r["controller"])
            counts[k] = counts.get(k, 0) + 1
        for (b, c, ctrl), n in sorted(counts.items()):
            example = next(
                r["failure"]
                for r in failures
                if (r["backbone"], f"{r.get('reference_class', r['class'])}->{r['class']}", r["controller"])
                == (b, c, ctrl)
            )
            lines.append(f"- `{b}` {c} {ctrl}: {n} failed, e.g. {example}")
        lines.append("")
    return "\n".join(lines)


def write_summary(
    rows: Sequence[dict[str, Any]], path: str | os.PathLike[str], meta: dict[str, Any] | None = None
) -> Path:
    """Write :func:`summary_markdown` to ``path`` (atomically)."""
    return atomic_write_text(path, summary_markdown(rows, meta))


def write_plot(rows: Sequence[dict[str, Any]], path: str | os.PathLike[str]) -> Path:
    """Figure-B-like plot: per class, the distributions of position (cm) and rotation (deg) errors, a box per
    backbone, on a scale linear up to the goal and logarithmic above it; the goals are dashed lines, and each
    class label carries its number of scored and failed rows."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FixedLocator, NullLocator

    main = _sel(rows, experiment="main")
    classes = _classes(main)
    backbones = list(dict.fromkeys(r["backbone"] for r in main))
    colors = ["#4C72B0", "#DD8452", "#55A868", "#C44E52"]
    fig, axes = plt.subplots(1, 2, figsize=(14, 5.6), dpi=100)
    panels = (
        (axes[0], "position", "position error (cm)", GOAL_POSITION_CM, "cm", (0, 0.5, 1, 2, 5, 10, 20, 50)),
        (axes[1], "rotation", "rotation error (degrees)", GOAL_ROTATION_DEG, "deg", (0, 1, 3, 10, 30, 90, 180)),
    )
    for ax, ctype, ylabel, goal, unit, ticks in panels:
        width = 0.8 / max(len(backbones), 1)
        top = goal * 2
        for bi, b in enumerate(backbones):
            data, pos = [], []
            for ci, c in enumerate(classes):
                vals = [
                    e
                    for r in _sel(main, backbone=b, controller_type=ctype, **{"class": c})
                    if (e := _err(r)) is not None
                ]
                if vals:
                    data.append(vals)
                    pos.append(ci + (bi - (len(backbones) - 1) / 2) * width)
                    top = max(top, max(vals))
            if not data:
                continue
            bp = ax.boxplot(
                data,
                positions=pos,
                widths=width * 0.9,
                patch_artist=True,
                showfliers=True,
                flierprops={"markersize": 2, "alpha": 0.4},
                medianprops={"color": "black"},
            )
            for patch in bp["boxes"]:
                patch.set_facecolor(colors[bi % len(colors)])
                patch.set_alpha(0.75)
            ax.plot([], [], "s", color=colors[bi % len(colors)], label=f"backbone: {b}")
        ax.axhline(goal, color="crimson", ls="--", lw=1.2, label=f"goal: median <= {goal:g} {unit}")
        labels = []
        for c in classes:
            sub = _sel(main, controller_type=ctype, **{"class": c})
            failed = sum(1 for r in sub if _err(r) is None)
            labels.append(f"{c}\nn={len(sub) - failed}" + (f"\n{failed} failed" if failed else ""))
        ax.set_xticks(range(len(classes)))
        ax.set_xticklabels(labels, fontsize=8)
        ax.set_xlim(-0.6, len(classes) - 0.4)
        ax.set_ylabel(ylabel, fontsize=10)
        ax.set_yscale("symlog", linthresh=goal, linscale=1.0)
        ax.set_ylim(0, top * 1.6)
        ax.yaxis.set_major_locator(FixedLocator([t for t in ticks if t <= top * 1.6]))
        ax.yaxis.set_minor_locator(NullLocator())
        ax.yaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}"))
        ax.grid(axis="y", alpha=0.3)
        ax.set_title(
            "position controllers (PosAlign): keypoint distance"
            if ctype == "position"
            else "rotation controllers (AxisAlign): angle between axes",
            fontsize=10,
        )
    handles, names = axes[0].get_legend_handles_labels()
    h2, n2 = axes[1].get_legend_handles_labels()
    fig.legend(
        handles + h2[-1:],
        names + n2[-1:],
        loc="upper center",
        ncol=len(names) + 1,
        fontsize=9,
        bbox_to_anchor=(0.5, 0.94),
        frameon=False,
    )
    n_pairs = len({(r["backbone"], r["reference"], r["target"]) for r in main})
    fig.suptitle(
        f"Grounded vs ground-truth controllers per class ({n_pairs} pairs; linear scale up to the goal, log above)",
        fontsize=11,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.91))
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


__all__ = [
    "CANONICAL",
    "CROSS_OBJECT",
    "AxisRecipe",
    "ControllerSpec",
    "EvalConfig",
    "EvalResult",
    "FeatureStore",
    "FrameEntry",
    "Pair",
    "Stat",
    "class_goals",
    "controllers_for",
    "evaluate_pair",
    "ground_axis",
    "load_index",
    "make_pairs",
    "position_error_cm",
    "reference_keypoints",
    "recipe_floor",
    "recipe_text",
    "rotation_error_deg",
    "run_eval",
    "stat",
    "support_normal",
    "summary_markdown",
    "truth_controllers",
    "write_plot",
    "write_summary",
]
