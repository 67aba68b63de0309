"""Evaluation on annotated real pairs (``gta eval --pairs FILE``).

A pairs file (the format of ``realdata/dev_pairs.json``) lists pairs of frame folders with hand-annotated keypoint
pixels in both: ``{"frames_root": "...", "pairs": [{"reference": "uoc_0", "target": "uoc_1", "object": "white mug",
"reference_keypoints": {"handle": [u, v]}, "target_keypoints": {"handle": [u, v]}}, ...]}``. Frames are named, not
copied: ``frames_root`` (relative to the file) or ``--frames DIR`` says where they are.

Ground truth
    A target keypoint's 3-D point is its annotated pixel back-projected through the target's depth with a robust
    window (:func:`robust_depth`): the median of the valid depths in a ``window`` x ``window`` neighbourhood that lie
    within ``band`` metres of the nearest of them, so a pixel on an object's edge takes the object, not the wall
    behind it. Points are in the target's world frame (:meth:`gta_core.scene.Camera.pixel_to_world`).

Methods, scored in the same run and table
    * the transfer (``backbone``): :func:`gta_core.correspondence.transfer` from the reference keypoints;
    * ``identity``: the reference pixel copied onto the target and lifted the same robust way.

Photo references (``photo_references=True``, ``gta eval --pairs FILE --photo-references``)
    Each reference also becomes a *photo* (:func:`photo_reference`): its colour image cropped around its keypoints
    with a margin (:data:`PHOTO_MARGIN` of the image's shorter side), scaled to a longer side of :data:`PHOTO_SIDE`
    pixels and JPEG-encoded (quality :data:`PHOTO_QUALITY`), decoded back as a photo with no depth and no camera;
    its keypoints are mapped into it. It is scored against the same annotated targets as method
    ``"<backbone> photo"``, beside the RGB-D reference.

Misses are never dropped: a refused pair (any :class:`GTAError`), a keypoint absent from the result, one without a 3-D
point, or an identity pixel without depth in its window counts as a miss with an infinite error and its reason. Medians
are taken with the misses as ``+inf``.

Target object
    Each pair also records the target object the transfer searched (:class:`~gta_core.correspondence.objects.
    ObjectChoice`: which, how chosen, its score and runner-up) and how many annotated target keypoints lie on it as
    searched (its focus, :func:`on_search_region`). A pair whose target does not hold them all cannot reach them: a
    wrong object, or the right one with a part left out of its focus. The method table counts the pairs that hold
    them all, which separates a wrong choice from a wrong match on the right object.

Outputs: ``results.json`` (one row per pair x keypoint x method, and ``target_objects``: one entry per pair x method),
``summary.md`` (a table per method and per pair) and
``pairs/NN.png`` (reference and target side by side: annotated points green, predicted red, identity grey, and the
target heatmap of the pair's first keypoint).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gta_core.correspondence import transfer
from gta_core.correspondence.estimators import TEMPERATURE, check_estimator
from gta_core.errors import BackboneError, FrameError, GroundingError, GTAError, KeypointsError
from gta_core.evaluation.pairs_file import (
    BAND,
    WINDOW,
    AnnotatedPair,
    PairsFile,
    lift_pixel,
    load_pairs,
    parse_pairs,
    robust_depth,
)
from gta_core.io import atomic_write_bytes, atomic_write_text, write_json
from gta_core.photos import PHOTO_MARGIN, PHOTO_QUALITY, PHOTO_SIDE, photo_crop
from gta_core.scene import Frame, load_frame

#: the thresholds reported, centimetres
THRESHOLDS_CM = (3.0, 2.0)
IDENTITY = "identity"


# --------------------------------------------------------------------------- scoring


@dataclass
class Row:
    """One keypoint of one pair under one method; ``error_cm`` None is a miss (see ``reason``)."""

    pair: int
    reference: str
    target: str
    object: str
    keypoint: str
    method: str
    error_cm: float | None
    reason: str = ""
    pixel: list[float] | None = None

    def to_json(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class MethodSummary:
    """Figures of one method over all rows: errors in cm, fractions in [0, 1]."""

    method: str
    n: int
    median_cm: float
    within: dict[float, float]
    misses: int
    refused_pairs: int
    #: pairs whose target object, as searched (its focus), holds every annotated target keypoint, of ``pairs``;
    #: None for a method without a target object (``identity``). A wrong object, or the right one with a part
    #: left out of its focus (a handle the parser cut off), is a pair whose search cannot reach the annotation.
    target_holds: int | None = None
    pairs: int = 0

    def to_json(self) -> dict[str, Any]:
        return {
            "method": self.method,
            "n_keypoints": self.n,
            "median_cm": None if math.isinf(self.median_cm) else self.median_cm,
            **{f"within_{t:g}cm": f for t, f in self.within.items()},
            "misses": self.misses,
            "refused_pairs": self.refused_pairs,
            "target_holds_annotations": self.target_holds,
            "pairs": self.pairs,
        }


def errors_with_misses(rows: Iterable[Row]) -> np.ndarray:
    """(N,) errors in cm, misses as +inf."""
    return np.array([math.inf if r.error_cm is None else r.error_cm for r in rows], dtype=np.float64)


def median_with_misses(rows: Iterable[Row]) -> float:
    """Median error in cm with misses as +inf (inf when half or more are misses); NaN for no rows."""
    e = errors_with_misses(rows)
    if e.size == 0:
        return math.nan
    s = np.sort(e)
    mid = len(s) // 2
    return float(s[mid]) if len(s) % 2 else float((s[mid - 1] + s[mid]) / 2)


def summarise(
    rows: Sequence[Row], method: str, refused_pairs: int = 0, outcomes: Sequence[PairOutcome] | None = None
) -> MethodSummary:
    """A method's figures over its rows; with ``outcomes`` (its pairs), how many targets hold the annotations."""
    sel = [r for r in rows if r.method == method]
    e = errors_with_misses(sel)
    within = {t: float(np.mean(e <= t)) if e.size else 0.0 for t in THRESHOLDS_CM}
    misses = int(np.sum(np.isinf(e)))
    held = None if outcomes is None else sum(o.target_holds for o in outcomes)
    n_pairs = len({r.pair for r in sel}) if outcomes is None else len(outcomes)
    return MethodSummary(method, len(sel), median_with_misses(sel), within, misses, refused_pairs, held, n_pairs)


def _error_cm(pred: np.ndarray, gt: np.ndarray) -> float:
    return float(np.linalg.norm(np.asarray(pred, dtype=np.float64) - gt) * 100.0)


# --------------------------------------------------------------------------- the run


@dataclass
class PairOutcome:
    """What happened to one pair: the transfer's matches (or why it was refused) and the lifted points."""

    pair: AnnotatedPair
    gt: dict[str, np.ndarray]
    predicted: dict[str, tuple[float, float]] = field(default_factory=dict)
    identity_ok: dict[str, bool] = field(default_factory=dict)
    heatmap: np.ndarray | None = None
    refused: str = ""
    seconds: float = 0.0
    #: the target object the search was limited to (:meth:`ObjectChoice.to_json`), None without one
    target_object: dict[str, Any] | None = None
    #: how many annotated target keypoints lie on it (its focus, the region the search covers)
    on_target: int = 0

    @property
    def target_holds(self) -> bool:
        """Whether the transfer searched where every annotated target keypoint is (a refused pair: no)."""
        return not self.refused and self.on_target == len(self.pair.target_keypoints)

    def target_json(self, method: str) -> dict[str, Any]:
        return {
            "pair": self.pair.index,
            "method": method,
            "target_object": self.target_object,
            "annotated_on_target_object": self.on_target,
            "annotated": len(self.pair.target_keypoints),
            "holds_annotations": self.target_holds,
        }


@dataclass
class RealPairsResult:
    rows: list[Row]
    summaries: list[MethodSummary]
    method: str
    backbone_reason: str
    paths: dict[str, Path]
    seconds: float


class _Frames:
    """Frames by name under one root, loaded once; names must be plain folder names."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self._cache: dict[str, Frame] = {}

    def __call__(self, name: str) -> Frame:
        if name not in self._cache:
            if Path(name).name != name or name in (".", ".."):
                raise FrameError(f"frame '{name}': expected a folder name under {self.root}")
            p = self.root / name
            if not p.is_dir():
                raise FrameError(f"frame '{name}': no such frame folder {p}")
            f = load_frame(p)
            if f.depth is None:
                raise FrameError(f"frame '{name}': has no depth; real-pair evaluation needs RGB-D frames")
            self._cache[name] = f
        return self._cache[name]


def check_pairs(pf: PairsFile, frames: Callable[[str], Frame]) -> dict[tuple[int, str], np.ndarray]:
    """Open every frame, check every pixel is inside its image and every target keypoint has depth.

    Returns the ground-truth world points ``{(pair index, keypoint): (3,)}``.

    Raises:
        FrameError: an unknown or unreadable frame; KeypointsError: a pixel outside its image, or an annotated target
            pixel without depth in its window (the annotation cannot be scored).
    """
    gt: dict[tuple[int, str], np.ndarray] = {}
    for p in pf.pairs:
        ref, tgt = frames(p.reference), frames(p.target)
        for frame, kps in ((ref, p.reference_keypoints), (tgt, p.target_keypoints)):
            for name, uv in kps.items():
                if not frame.camera.in_image(np.asarray(uv))[0]:
                    raise KeypointsError(
                        f"pair {p.index} ({p.reference} -> {p.target}): keypoint '{name}' at [{uv[0]:g}, {uv[1]:g}] "
                        f"is outside the {frame.width}x{frame.height} image of {frame.name}"
                    )
        for name, uv in p.target_keypoints.items():
            point = lift_pixel(tgt, uv)
            if point is None:
                raise KeypointsError(
                    f"pair {p.index} ({p.reference} -> {p.target}): annotated target keypoint '{name}' at "
                    f"[{uv[0]:g}, {uv[1]:g}] has no depth within {WINDOW}x{WINDOW} px; move it onto a surface with depth"
                )
            gt[(p.index, name)] = point
    return gt


def _run_pair(
    p: AnnotatedPair,
    ref: Frame,
    tgt: Frame,
    gt: dict[str, np.ndarray],
    backbone: Any,
    method: str,
    point_target: bool = False,
    match_options: Mapping[str, Any] | None = None,
) -> tuple[list[Row], PairOutcome]:
    out = PairOutcome(p, gt)
    rows: list[Row] = []

    def row(name: str, m: str, err: float | None, reason: str = "", px: Any = None) -> None:
        pix = None if px is None else [float(px[0]), float(px[1])]
        rows.append(Row(p.index, p.reference, p.target, p.object, name, m, err, reason, pix))

    t0 = time.perf_counter()
    matches: dict[str, Any] = {}
    failures: dict[str, str] = {}
    try:
        pick = next(iter(p.target_keypoints.values())) if point_target else None  # one click on the target object
        res = transfer(
            ref,
            dict(p.reference_keypoints),
            tgt,
            backbone=backbone,
            return_heatmaps=True,
            target_object=pick,
            **dict(match_options or {}),
        )
        matches = dict(res.matches)
        failures = {str(k): str(v) for k, v in (getattr(res, "failures", None) or {}).items()}
        choice, searched = getattr(res, "target_object", None), getattr(res, "target", None)
        out.target_object = None if choice is None else choice.to_json()
        out.on_target = on_search_region(tgt if searched is None else searched, p.target_keypoints)
    except GTAError as e:
        out.refused = " ".join(str(e).split()) or type(e).__name__
    out.seconds = time.perf_counter() - t0
    first = next(iter(p.reference_keypoints))
    if first in matches:
        out.heatmap = getattr(matches[first], "heatmap", None)
    for name in p.reference_keypoints:
        m = matches.get(name)
        if out.refused:
            row(name, method, None, f"pair refused: {out.refused}")
        elif m is None:
            row(name, method, None, failures.get(name, "keypoint missing from the transfer result"))
        elif getattr(m, "point", None) is None or not np.all(np.isfinite(m.point)):
            row(name, method, None, failures.get(name, "keypoint not grounded (no 3-D point)"), m.pixel)
            out.predicted[name] = (float(m.pixel[0]), float(m.pixel[1]))
        else:
            row(name, method, _error_cm(m.point, gt[name]), "", m.pixel)
            out.predicted[name] = (float(m.pixel[0]), float(m.pixel[1]))
    ident = score_identity(p, tgt, gt)
    out.identity_ok = {r.keypoint: r.error_cm is not None for r in ident}
    return rows + ident, out


def on_search_region(target: Frame, keypoints: Mapping[str, Sequence[float]], window: int = WINDOW) -> int:
    """How many of the annotated target ``keypoints`` ([u, v]) lie on the target's focus (the object the
    transfer searched): within the ``window`` x ``window`` neighbourhood that their ground truth is lifted from
    (:func:`lift_pixel`; an annotation on an object's outline takes its depth from the object beside it). All of
    them when the target is not focused (the search covers the frame)."""
    if target.focus is None:
        return len(keypoints)
    h, w = target.focus.shape
    r = max(0, int(window) // 2)
    n = 0
    for uv in keypoints.values():
        u, v = int(round(float(uv[0]))), int(round(float(uv[1])))
        n += bool(target.focus[max(v - r, 0) : min(v + r + 1, h), max(u - r, 0) : min(u + r + 1, w)].any())
    return n


def score_identity(p: AnnotatedPair, tgt: Frame, gt: dict[str, np.ndarray]) -> list[Row]:
    """The identity baseline: each reference pixel copied onto the target, lifted by :func:`lift_pixel`.

    ``gt`` maps keypoint names to their ground-truth world points (3,). A pixel outside the target or without depth
    in its window is a miss.
    """
    rows = []
    for name, uv in p.reference_keypoints.items():
        point = lift_pixel(tgt, uv) if tgt.camera.in_image(np.asarray(uv))[0] else None
        err, why = None, f"no target depth within {WINDOW}x{WINDOW} px of [{uv[0]:g}, {uv[1]:g}]"
        if point is not None:
            err, why = _error_cm(point, gt[name]), ""
        rows.append(Row(p.index, p.reference, p.target, p.object, name, IDENTITY, err, why, [uv[0], uv[1]]))
    return rows


def photo_reference(
    frame: Frame,
    keypoints: dict[str, tuple[float, float]],
    margin: float = PHOTO_MARGIN,
    side: int = PHOTO_SIDE,
    quality: int = PHOTO_QUALITY,
) -> tuple[Frame, dict[str, tuple[float, float]]]:
    """A reference frame turned into a photo (:func:`gta_core.photos.photo_crop`), decoded back as a photo frame.

    Returns:
        the photo (no depth, nominal unposed camera) and its keypoints ``{name: (u, v)}``.
    """
    from gta_core.scene import photo_from_bytes

    try:
        jpg, kps = photo_crop(frame.color, keypoints, margin, side, quality)
    except FrameError as e:
        raise GTAError(f"{frame.name}: could not make the photo reference ({e})") from None
    photo = photo_from_bytes(jpg, name=f"{frame.name}-photo", where=f"{frame.name} (photo)")
    return photo, kps


def evaluate_pairs(
    pairs: str | Path | PairsFile,
    out_dir: str | Path,
    backbone: str | Any = "auto",
    frames: str | Path | None = None,
    progress: bool = True,
    images: bool = True,
    photo_references: bool = False,
    point_targets: bool = False,
    backbone_options: Mapping[str, Any] | None = None,
    estimator: str = "soft-argmax",
    temperature: float = TEMPERATURE,
    also_pointed: bool = False,
) -> RealPairsResult:
    """Score the transfer and the identity baseline on every pair of a pairs file; write the outputs.

    Args:
        pairs: the pairs file (or an already loaded one).
        out_dir: where ``results.json``, ``summary.md`` and ``pairs/NN.png`` go.
        backbone: a registry name (``auto`` resolves once, up front) or a backbone instance.
        frames: the frames folder, overriding the file's ``frames_root``.
        progress: a tqdm bar over the pairs.
        images: write the per-pair images.
        photo_references: also score each reference turned into a photo (:func:`photo_reference`), as method
            ``"<backbone> photo"``.
        point_targets: point at each target object (its first annotated pixel) instead of choosing it.
        also_pointed: score each pair a second time with its target object pointed at, as method
            ``"<backbone> (target pointed)"``, beside the automatic choice (what a click on the target in the app
            gives); not with ``point_targets``.
        backbone_options: settings for a backbone given by name (``get_backbone(name, **options)``).
        estimator, temperature: the match estimator (:data:`~gta_core.correspondence.estimators.ESTIMATORS`) and
            the soft-argmax temperature; other than the defaults, they are named in the method.

    Raises:
        SchemaError, FrameError, KeypointsError: bad input, before any pair is run; BackboneError: unknown backbone;
        GroundingError: an unknown estimator or a temperature that is not positive, or ``also_pointed`` with
        ``point_targets``, before any pair is run.
    """
    from tqdm.auto import tqdm

    if also_pointed and point_targets:
        raise GroundingError(
            "also_pointed adds a pointed run to the automatic choice; with point_targets every run is pointed"
        )

    from gta_core.features.registry import get_backbone_with_reason

    t_start = time.perf_counter()
    pf = pairs if isinstance(pairs, PairsFile) else load_pairs(pairs, frames)
    frame_of = _Frames(pf.frames_root)
    gt = check_pairs(pf, frame_of)
    if isinstance(backbone, str):
        bb, reason = get_backbone_with_reason(backbone, **dict(backbone_options or {}))
        method = str(getattr(bb, "registry_name", backbone))
        if backbone_options:
            method += " (" + ", ".join(f"{k}={v}" for k, v in backbone_options.items()) + ")"
    elif backbone_options:
        raise BackboneError("backbone_options apply to a backbone given by name, not to an instance")
    else:
        bb, reason = backbone, "given"
        method = str(getattr(backbone, "registry_name", getattr(backbone, "name", type(backbone).__name__)))
    check_estimator(estimator, temperature)  # before any pair runs: a pair's GroundingError is its own miss
    if (estimator, temperature) != ("soft-argmax", TEMPERATURE):
        method += f" ({estimator}, T={temperature:g})"
    match_options = {"estimator": estimator, "temperature": temperature}
    if point_targets:
        method += " (target pointed)"
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows: list[Row] = []
    photo_method = f"{method} photo"
    pointed_method = f"{method} (target pointed)"
    outcomes: list[PairOutcome] = []
    photo_outcomes: list[PairOutcome] = []
    pointed_outcomes: list[PairOutcome] = []
    for p in tqdm(pf.pairs, desc=f"pairs {method}", unit="pair", disable=not progress, dynamic_ncols=True):
        ref, tgt = frame_of(p.reference), frame_of(p.target)
        truth = {n: gt[(p.index, n)] for n in p.target_keypoints}
        r, o = _run_pair(p, ref, tgt, truth, bb, method, point_targets, match_options)
        rows += r
        outcomes.append(o)
        if images:
            atomic_write_bytes(out / "pairs" / f"{p.index:02d}.png", pair_image(ref, tgt, o, method))
        if also_pointed:
            r, o = _run_pair(p, ref, tgt, truth, bb, pointed_method, True, match_options)
            rows += [x for x in r if x.method == pointed_method]
            pointed_outcomes.append(o)
            if images:
                o.identity_ok = {}
                atomic_write_bytes(
                    out / "pairs" / f"{p.index:02d}-pointed.png", pair_image(ref, tgt, o, pointed_method)
                )
        if photo_references:
            photo, kps = photo_reference(ref, p.reference_keypoints)
            pp = dataclasses.replace(p, reference_keypoints=kps)
            r, o = _run_pair(pp, photo, tgt, truth, bb, photo_method, point_targets, match_options)
            rows += [x for x in r if x.method == photo_method]
            photo_outcomes.append(o)
            if images:
                o.identity_ok = {}
                atomic_write_bytes(out / "pairs" / f"{p.index:02d}-photo.png", pair_image(photo, tgt, o, photo_method))
    runs = [(method, outcomes)]
    if also_pointed:
        runs.append((pointed_method, pointed_outcomes))
    if photo_references:
        runs.append((photo_method, photo_outcomes))
    summaries = [summarise(rows, m, sum(bool(o.refused) for o in outs), outs) for m, outs in runs]
    summaries.append(summarise(rows, IDENTITY, 0))
    seconds = time.perf_counter() - t_start
    paths = {"results": out / "results.json", "summary": out / "summary.md"}
    write_json(
        paths["results"],
        {
            "pairs_file": str(pf.path),
            "frames_root": str(pf.frames_root),
            "backbone": method,
            "backbone_reason": reason,
            "window_px": WINDOW,
            "band_m": BAND,
            "photo_references": {"margin": PHOTO_MARGIN, "side_px": PHOTO_SIDE, "jpeg_quality": PHOTO_QUALITY}
            if photo_references
            else None,
            "seconds": seconds,
            "summary": [s.to_json() for s in summaries],
            "refused": {str(o.pair.index): o.refused for o in outcomes if o.refused},
            "target_objects": [o.target_json(m) for m, outs in runs for o in outs],
            "rows": [r.to_json() for r in rows],
        },
    )
    atomic_write_text(paths["summary"], summary_markdown(summaries, rows, pf, reason, dict(runs)))
    if images:
        paths["pairs"] = out / "pairs"
    return RealPairsResult(rows, summaries, method, reason, paths, seconds)


# --------------------------------------------------------------------------- Markdown


def _cm(x: float) -> str:
    if math.isnan(x):
        return "-"
    return "miss" if math.isinf(x) else f"{x:.1f}"


def _ratio(identity: float, m: float) -> str:
    if math.isnan(identity) or math.isnan(m) or (math.isinf(identity) and math.isinf(m)):
        return "-"
    if m == 0:
        return "inf" if identity > 0 else "-"
    return "inf" if math.isinf(identity) else f"{identity / m:.2f}"


def method_table(summaries: Sequence[MethodSummary]) -> str:
    """The Markdown table of :class:`MethodSummary` rows, with identity median / method median."""
    ident = next((s.median_cm for s in summaries if s.method == IDENTITY), math.nan)
    head = (
        "| method | keypoints | median cm | <=3 cm | <=2 cm | misses | refused pairs | target holds annotations "
        "| identity median / median |"
    )
    lines = [head, "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for s in summaries:
        held = "-" if s.target_holds is None else f"{s.target_holds} of {s.pairs}"
        lines.append(
            f"| {s.method} | {s.n} | {_cm(s.median_cm)} | {100 * s.within[3.0]:.0f}% | {100 * s.within[2.0]:.0f}% "
            f"| {s.misses} | {s.refused_pairs} | {held} | {_ratio(ident, s.median_cm)} |"
        )
    return "\n".join(lines)


def _target_cell(o: PairOutcome | None) -> str:
    """A pair's target object in the per-pair table: which, how chosen, and how many annotations lie on it."""
    if o is None or o.refused:
        return "-"
    t = o.target_object or {}
    which = "whole frame" if t.get("index") is None else f"#{t['index']} {t.get('how', '')}".strip()
    n = len(o.pair.target_keypoints)
    return f"{which}: {f'all {n}' if o.target_holds else f'{o.on_target} of {n}'} on it"


def summary_markdown(
    summaries: Sequence[MethodSummary],
    rows: Sequence[Row],
    pf: PairsFile,
    reason: str,
    targets: Mapping[str, Sequence[PairOutcome]] | None = None,
) -> str:
    """``summary.md``: the method table, a per-pair table and the misses. ``targets``: each method's pair
    outcomes, for the per-pair target object and the annotated target keypoints on it."""
    methods = [s.method for s in summaries]
    by_pair = {m: {o.pair.index: o for o in v} for m, v in (targets or {}).items() if v}
    tcols = [m for m in methods if m in by_pair]
    out = [
        f"# Real-pair evaluation: {pf.path.name}",
        "",
        f"{len(pf.pairs)} pairs, {summaries[0].n} keypoints. Error: 3-D distance to the annotated target pixel "
        f"back-projected through the target depth ({WINDOW}x{WINDOW} px window, surfaces within {BAND * 100:g} cm of "
        "the nearest). Misses (refused pairs, ungrounded keypoints, identity pixels without depth) count as +inf. "
        "The target holds the annotations when every annotated target keypoint lies on the target object as "
        "searched (its focus).",
        f"Backbone: {summaries[0].method} ({reason}).",
        "",
        method_table(summaries),
        "",
        "## Per pair",
        "",
        "| pair | reference -> target | object | keypoints | "
        + " | ".join(f"{m} median cm | {m} misses" for m in methods)
        + "".join(f" | {m} target object" for m in tcols)
        + " |",
        "|---:|---|---|---:|" + "---:|---:|" * len(methods) + "---|" * len(tcols),
    ]
    for p in pf.pairs:
        cells = []
        for m in methods:
            sel = [r for r in rows if r.pair == p.index and r.method == m]
            cells += [_cm(median_with_misses(sel)), str(sum(r.error_cm is None for r in sel))]
        cells += [_target_cell(by_pair[m].get(p.index)) for m in tcols]
        obj = p.object.replace("|", "/")
        n = len(p.target_keypoints)
        out.append(f"| {p.index} | {p.reference} -> {p.target} | {obj} | {n} | " + " | ".join(cells) + " |")
    misses = [r for r in rows if r.error_cm is None]
    if misses:
        out += ["", "## Misses", ""]
        for r in misses:
            out.append(f"- pair {r.pair} `{r.keypoint}` ({r.method}): {r.reason}")
    return "\n".join(out) + "\n"


# --------------------------------------------------------------------------- per-pair images

GREEN, RED, GREY = (40, 200, 40), (230, 40, 40), (150, 150, 150)


def _heat_overlay(img: np.ndarray, heat: np.ndarray) -> np.ndarray:
    """RGB (H, W, 3) with the cosine map (H, W) in [-1, 1] blended over it (turbo colour map)."""
    import cv2

    h = np.nan_to_num(np.asarray(heat, dtype=np.float32), nan=-1.0, neginf=-1.0, posinf=1.0)
    lo = float(np.percentile(h, 50))
    hi = float(h.max())
    norm = np.clip((h - lo) / max(hi - lo, 1e-6), 0, 1)
    colour = cv2.applyColorMap((norm * 255).astype(np.uint8), cv2.COLORMAP_TURBO)[..., ::-1]
    alpha = (0.15 + 0.6 * norm)[..., None]
    return (img * (1 - alpha) + colour * alpha).astype(np.uint8)


def _mark(
    img: np.ndarray, uv: Sequence[float], colour: tuple[int, int, int], label: str = "", cross: bool = False
) -> None:
    import cv2

    c = (int(round(uv[0])), int(round(uv[1])))
    if cross:
        cv2.drawMarker(img, c, colour, cv2.MARKER_TILTED_CROSS, 12, 2)
    else:
        cv2.circle(img, c, 6, colour, 2)
    if label:
        cv2.putText(img, label, (c[0] + 8, c[1] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1, cv2.LINE_AA)


def pair_image(ref: Frame, tgt: Frame, outcome: PairOutcome, method: str) -> bytes:
    """PNG bytes: the reference (annotated keypoints, green) beside the target (annotated green, predicted red,
    identity grey; the first keypoint's heatmap under them)."""
    import cv2

    p = outcome.pair
    left = ref.color.copy()
    right = tgt.color.copy()
    if outcome.heatmap is not None and outcome.heatmap.shape == right.shape[:2]:
        right = _heat_overlay(right, outcome.heatmap)
    for name, uv in p.reference_keypoints.items():
        _mark(left, uv, GREEN, name)
    for name, uv in p.target_keypoints.items():
        if outcome.identity_ok.get(name, False):
            _mark(right, p.reference_keypoints[name], GREY, cross=True)
        if name in outcome.predicted:
            pred = outcome.predicted[name]
            cv2.line(right, tuple(int(round(x)) for x in uv), tuple(int(round(x)) for x in pred), RED, 1)
            _mark(right, pred, RED, cross=True)
        _mark(right, uv, GREEN, name)
    h = max(left.shape[0], right.shape[0])
    pad = [np.zeros((h, 8, 3), np.uint8) + 255]
    canvas = np.hstack(
        [np.pad(left, ((0, h - left.shape[0]), (0, 0), (0, 0)))]
        + pad
        + [np.pad(right, ((0, h - right.shape[0]), (0, 0), (0, 0)))]
    )
    bar = np.full((36, canvas.shape[1], 3), 255, np.uint8)
    title = f"pair {p.index}: {p.reference} -> {p.target}  {p.object}"
    first = next(iter(p.reference_keypoints))
    legend = f"green annotated, red {method}, grey identity; heatmap: {first}"
    if outcome.refused:
        legend = f"REFUSED: {outcome.refused}"[:160]
    cv2.putText(bar, title[:150], (6, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(bar, legend, (6, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (90, 0, 0) if outcome.refused else (60, 60, 60), 1)
    ok, png = cv2.imencode(".png", np.vstack([bar, canvas])[..., ::-1])
    if not ok:  # pragma: no cover - OpenCV cannot fail on a uint8 image
        raise GTAError("could not encode the pair image")
    return png.tobytes()


__all__ = [
    "BAND",
    "IDENTITY",
    "WINDOW",
    "AnnotatedPair",
    "MethodSummary",
    "PairsFile",
    "RealPairsResult",
    "Row",
    "check_pairs",
    "evaluate_pairs",
    "lift_pixel",
    "load_pairs",
    "median_with_misses",
    "pair_image",
    "photo_reference",
    "method_table",
    "parse_pairs",
    "robust_depth",
    "score_identity",
    "summarise",
    "summary_markdown",
]
