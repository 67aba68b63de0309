"""Scoring one pair: transfer the reference keypoints, ground the class's controllers, compare with the truth.

A positional controller (``PosAlign`` on a keypoint) scores the distance between the grounded point and
the ``gt.json`` point in centimetres (:func:`position_error_cm`); a rotational one (``AxisAlign`` on an
axis) the angle between the grounded axis and the ``gt.json`` axis in degrees (:func:`rotation_error_deg`;
axes are directed, so an axis grounded backwards is 180 degrees off). :func:`stat` and
:func:`class_goals` summarise rows.
"""

from __future__ import annotations

import json
import math
import os
import zlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gta_core.errors import GroundingError, KeypointsError
from gta_core.evaluation.protocol import (
    ClassProtocol,
    EvalConfig,
    FrameEntry,
    Pair,
    ScoredController,
    load_protocol,
    ordered_classes,
)
from gta_core.features.base import FeatureMap
from gta_core.grounding import GroundedAxis
from gta_core.scene import Frame, load_frame
from gta_core.skills.axes import axis_text, ground_axis

#: Goals of the protocol (issue 7): medians at or below these, a failed grounding counted as an infinite error.
GOAL_POSITION_CM = 1.0
GOAL_ROTATION_DEG = 3.0
#: A pair succeeds when every position controller is within this (cm) and every rotation controller within
#: that (deg); a failed grounding fails its pair.
SUCCESS_POSITION_CM = 2.0
SUCCESS_ROTATION_DEG = 10.0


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


# --------------------------------------------------------------------------- grounding a controller


def controllers_for(cls: str, skills: str | os.PathLike[str] | None = None) -> tuple[ScoredController, ...]:
    """The scored controllers of ``cls`` (its skill file: shipped, or ``skills/<cls>.yaml``).

    Raises:
        GTAError: no skill file for the class; SchemaError: an invalid one.
    """
    return load_protocol(cls, skills).controllers


def required_keypoints(specs: Iterable[ScoredController]) -> list[str]:
    """Keypoint names the controllers need, in first-use order."""
    out: list[str] = []
    for s in specs:
        out.extend(k for k in s.keypoints if k not in out)
    return out


def ground_controller(
    protocol: ClassProtocol, controller: ScoredController, points: dict[str, np.ndarray], frame: Frame
) -> GroundedAxis:
    """Ground a rotational controller's axis from world ``points`` ``{keypoint: (3,)}`` on the target ``frame``.

    Raises:
        GroundingError: a keypoint is missing, or the local geometry is degenerate.
    """
    if controller.axis is None:
        raise GroundingError(f"{controller.name}: a position controller has no axis")
    name = protocol.label(controller.axis)
    for k in controller.keypoints:
        if k not in points:
            raise GroundingError(f"axis '{name}' needs keypoint '{k}', which was not grounded")

    def point(q: str) -> np.ndarray:
        return points[protocol.label(q)]

    return ground_axis(protocol.task.axes, controller.axis, point, lambda _obj: frame, {}, protocol.label)


def recipe_text(protocol: ClassProtocol, controller: ScoredController) -> str:
    """A short human-readable form of a rotational controller's axis, e.g. ``unit(tip - neck)``."""
    return axis_text(protocol.task.axes, controller.axis or "", protocol.label)


# --------------------------------------------------------------------------- one pair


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


def noisy_clicks(kps: dict[str, np.ndarray], reference: str, sigma_px: float, seed: int = 0) -> dict[str, np.ndarray]:
    """The reference clicks as a person makes them: each pixel ``(2,)`` ``[u, v]`` plus a Gaussian of
    ``sigma_px`` pixels per coordinate, seeded by ``seed``, the reference's path and the keypoint's name
    (so a reference's clicks are the same for every target and every run). ``sigma_px`` 0 returns them as they are.
    """
    if sigma_px <= 0:
        return dict(kps)
    out: dict[str, np.ndarray] = {}
    for name, uv in kps.items():
        key = zlib.crc32(f"{reference}|{name}".encode())
        rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, key])
        out[name] = np.asarray(uv, dtype=np.float64) + rng.normal(0.0, float(sigma_px), 2)
    return out


def truth_controllers(specs: Sequence[ScoredController], gt: dict[str, Any], where: str) -> dict[str, np.ndarray]:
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


def _row_head(pair: Pair, backbone: str, config: EvalConfig, s: ScoredController) -> dict[str, Any]:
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
    protocol: ClassProtocol | None = None,
    snap_px: float | None = None,
) -> list[dict[str, Any]]:
    """Rows (one per controller) for one pair: transfer, ground, compare with the truth.

    ``protocol`` is the target class's (default: the shipped skill). A controller that cannot be grounded
    (a keypoint missing in the reference, degenerate local geometry) gets a row with its error ``None``
    and a ``failure`` message, never a NaN. ``snap_px``: how far a reference keypoint may move to a described
    cell (default :func:`~gta_core.correspondence.match`'s; the object step's is larger).
    """
    from gta_core.correspondence import match

    proto = protocol if protocol is not None else load_protocol(pair.cls)
    specs = proto.controllers
    needed = [k for k in required_keypoints(specs) if k in ref_kps]
    matches = match(
        ref_fm,
        {k: ref_kps[k] for k in needed},
        tgt_fm,
        tgt_frame,
        estimator=config.estimator,
        temperature=config.temperature,
        **({} if snap_px is None else {"snap_px": snap_px}),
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
                axis = ground_controller(proto, s, points, tgt_frame)
                err = rotation_error_deg(axis.vector, truth[s.name])
            row[err_key] = round(err, 4)
        except GroundingError as e:
            row[err_key] = None
            row["failure"] = " ".join(str(e).split())
        rows.append(row)
    return rows


def failed_rows(
    pair: Pair, specs: Sequence[ScoredController], backbone: str, config: EvalConfig, why: str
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


def recipe_floor(
    data: str | os.PathLike[str],
    index: Sequence[FrameEntry],
    classes: Sequence[str] | None = None,
    skills: str | os.PathLike[str] | None = None,
) -> list[dict[str, Any]]:
    """Each rotational axis applied to the targets' *true* keypoints (``gt.json`` points), against the true axes.

    This is the error an axis definition has with a perfect keypoint transfer: the floor under the protocol's
    rotation errors (0 for a keypoint-pair axis that defines its truth; the measurement error of the
    local-geometry ones). One row per target and rotational controller, ``rotation_error_deg`` None with a
    ``failure`` when the axis cannot be grounded even there. Classes without a skill file are left out.
    """
    from gta_core.errors import GTAError
    from gta_core.evaluation.protocol import skill_path

    root = Path(data)
    out: list[dict[str, Any]] = []
    for e in sorted(index, key=lambda e: e.path):
        if e.role != "target" or (classes is not None and e.cls not in classes):
            continue
        try:
            skill_path(e.cls, skills)
        except GTAError:
            continue
        proto = load_protocol(e.cls, skills)
        specs = proto.rotations
        gt = _gt(root / e.path)
        frame = load_frame(root / e.path)
        truth = truth_controllers(specs, gt, str(root / e.path))
        pts = {
            n: np.asarray(v["point"], dtype=np.float64)
            for n, v in gt["keypoints"].items()
            if isinstance(v, dict) and "point" in v
        }
        for s in specs:
            row: dict[str, Any] = {
                "class": e.cls,
                "target": e.path,
                "controller": s.name,
                "controller_type": "rotation",
                "recipe": recipe_text(proto, s),
            }
            try:
                axis = ground_controller(proto, s, pts, frame)
                row["rotation_error_deg"] = round(rotation_error_deg(axis.vector, truth[s.name]), 4)
            except GroundingError as ex:
                row["rotation_error_deg"] = None
                row["failure"] = " ".join(str(ex).split())
            out.append(row)
    return out


# --------------------------------------------------------------------------- statistics


def _err(r: dict[str, Any]) -> float | None:
    v = r.get("position_error_cm") if r["controller_type"] == "position" else r.get("rotation_error_deg")
    return None if v is None else float(v)


@dataclass(frozen=True)
class Stat:
    """Median and quartiles of a set of errors, a failed grounding counted as an infinite error.

    Attributes:
        median, q25, q75: the percentiles (``inf`` where failures reach them; None for no rows).
        n: rows with a finite error.
        failed: rows whose grounding failed.
    """

    median: float | None
    q25: float | None
    q75: float | None
    n: int
    failed: int

    def cell(self, digits: int = 2) -> str:
        if self.median is None:
            return "n/a"
        s = f"{_num(self.median, digits)} [{_num(self.q25, digits)}, {_num(self.q75, digits)}]"
        return s + (f" ({self.failed} failed)" if self.failed else "")


def _num(x: float | None, digits: int) -> str:
    return "n/a" if x is None else ("inf" if math.isinf(x) else f"{x:.{digits}f}")


def percentile_with_failures(values: Sequence[float], q: float) -> float:
    """The ``q``-th percentile (0-100, linear interpolation as numpy's default) of ``values`` that may hold
    ``inf`` (a failed pair): a percentile that interpolates towards an ``inf`` is ``inf``."""
    v = np.sort(np.asarray(values, dtype=np.float64))
    if v.size == 0:
        raise ValueError("no values")
    pos = q / 100.0 * (v.size - 1)
    lo, hi = int(math.floor(pos)), int(math.ceil(pos))
    frac = pos - lo
    if frac == 0.0 or v[lo] == v[hi]:
        return float(v[lo])
    if math.isinf(v[hi]):
        return math.inf
    return float(v[lo] + frac * (v[hi] - v[lo]))


def stat(rows: Iterable[dict[str, Any]]) -> Stat:
    """:class:`Stat` of the rows' errors; a failed row is an infinite error (it counts, and it is a miss)."""
    vals, failed = [], 0
    for r in rows:
        e = _err(r)
        if e is None:
            failed += 1
            vals.append(math.inf)
        else:
            vals.append(e)
    if not vals:
        return Stat(None, None, None, 0, 0)
    q25, med, q75 = (percentile_with_failures(vals, q) for q in (25, 50, 75))
    return Stat(med, q25, q75, len(vals) - failed, failed)


def _sel(rows: Sequence[dict[str, Any]], **kw: Any) -> list[dict[str, Any]]:
    return [r for r in rows if all(r.get(k) == v for k, v in kw.items())]


def _classes(rows: Iterable[dict[str, Any]]) -> list[str]:
    return ordered_classes({r["class"] for r in rows})


def row_ok(r: dict[str, Any]) -> bool:
    """Whether a row is within the success thresholds (a failed row is not)."""
    e = _err(r)
    if e is None:
        return False
    return e <= (SUCCESS_POSITION_CM if r["controller_type"] == "position" else SUCCESS_ROTATION_DEG)


def pair_outcomes(rows: Iterable[dict[str, Any]]) -> dict[tuple[str, str, str, str, str], bool]:
    """Per pair ``(backbone, experiment, class, reference, target)``: whether every controller of it succeeded
    (position <= :data:`SUCCESS_POSITION_CM`, rotation <= :data:`SUCCESS_ROTATION_DEG`, none failed)."""
    out: dict[tuple[str, str, str, str, str], bool] = {}
    for r in rows:
        k = (r["backbone"], r["experiment"], r["class"], r["reference"], r["target"])
        out[k] = out.get(k, True) and row_ok(r)
    return out


def success_rate(rows: Iterable[dict[str, Any]]) -> tuple[int, int]:
    """``(successful pairs, pairs)`` of the rows (see :func:`pair_outcomes`)."""
    oc = pair_outcomes(rows)
    return sum(oc.values()), len(oc)


def class_goals(rows: Sequence[dict[str, Any]], backbone: str) -> dict[str, tuple[Stat, Stat, bool]]:
    """Per class (main experiment): position stat, rotation stat (failures as infinite errors), and whether
    both medians meet the goals."""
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
