"""Similarity heatmaps: features per (backbone, reference, target), cached; colours and legend.

:class:`FeatureStore` extracts feature pairs once per (backbone, reference, target)
and shares them read-only between clients, within the app's memory budget (extraction runs
as a job of the caller's, on the app's queue). :func:`compute_heatmap` matches one reference keypoint on the
target with :func:`gta_core.correspondence.match` (exact fast heatmap) and times it;
:func:`colorize` maps cosine values to uint8 colours for the cloud and the image.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.web.memory import DEFAULT_CACHE_MB, MIB, ByteBudget
from gta_core.errors import BackboneError, GroundingError, GTAError
from gta_core.scene import Frame


def _turbo_lut() -> np.ndarray:
    try:
        from matplotlib import colormaps

        lut = colormaps["turbo"](np.linspace(0, 1, 256))[:, :3]
    except Exception:  # noqa: BLE001 - matplotlib is a dependency; a gradient keeps the app alive anyway
        x = np.linspace(0, 1, 256)
        lut = np.stack([x, 1 - np.abs(2 * x - 1), 1 - x], axis=1)
    return (lut * 255).round().astype(np.uint8)


LUT = _turbo_lut()


def colorize(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Map values (...) to uint8 RGB (..., 3) through the colormap, clipped to [lo, hi]."""
    span = max(hi - lo, 1e-6)
    idx = np.clip((np.asarray(values, dtype=np.float32) - lo) / span * 255.0, 0, 255).astype(np.uint8)
    return LUT[idx]


def legend_html(lo: float, hi: float, label: str = "cosine similarity") -> str:
    """A horizontal colour bar with its range, as HTML for a GUI element."""
    stops = ", ".join(f"rgb({r},{g},{b}) {i / 8 * 100:.0f}%" for i, (r, g, b) in enumerate(LUT[::32].tolist()))
    return (
        '<div style="font-size:0.8em;padding:2px 0">'
        f'<div style="height:12px;border-radius:3px;background:linear-gradient(to right, {stops})"></div>'
        f'<div style="display:flex;justify-content:space-between"><span>{lo:.2f}</span>'
        f"<span>{label}</span><span>{hi:.2f}</span></div></div>"
    )


@dataclass
class FeaturePair:
    ref: Any  # FeatureMap
    tgt: Any  # FeatureMap
    backbone: str
    reason: str
    seconds: float


class FeatureStore:
    """Feature pairs keyed by (backbone, reference key, target key); thread-safe, shared between clients.

    The pairs live in the app's one :class:`~app.web.memory.ByteBudget` (``--cache-mb``) under
    ``("features", backbone, reference key, target key)``, least recently used out first; an
    evicted pair is extracted again on its next use.
    """

    def __init__(self, budget: ByteBudget | None = None) -> None:
        self.budget = budget if budget is not None else ByteBudget(DEFAULT_CACHE_MB * MIB)
        self._lock = threading.Lock()
        self._building: dict[tuple[str, str, str], threading.Event] = {}

    def cached(self, backbone: str, ref_key: str, tgt_key: str) -> FeaturePair | None:
        return self.budget.get(("features", backbone, ref_key, tgt_key))

    def get(self, backbone: str, ref_key: str, ref: Frame, tgt_key: str, tgt: Frame) -> FeaturePair:
        """Extract (or reuse) the pair; concurrent callers for one key wait for one extraction."""
        key = (backbone, ref_key, tgt_key)
        while True:
            with self._lock:
                pair = self.cached(*key)
                if pair is not None:
                    return pair
                ev = self._building.get(key)
                if ev is None:
                    ev = threading.Event()
                    self._building[key] = ev
                    break
            ev.wait(timeout=600)
        try:
            return self.budget.put(("features", *key), _extract(backbone, ref, tgt))
        finally:
            with self._lock:
                self._building.pop(key, None)
            ev.set()


def _extract(backbone: str, ref: Frame, tgt: Frame) -> FeaturePair:
    try:
        from gta_core.correspondence import resolve_backbone
    except ImportError as e:
        raise BackboneError(f"feature matching is not available yet ({e})") from None
    t0 = time.perf_counter()
    bb, name, reason = resolve_backbone(backbone)
    rfm, tfm = bb.extract_pair(ref, tgt)
    return FeaturePair(rfm, tfm, name, reason, time.perf_counter() - t0)


@dataclass
class HeatmapResult:
    """One keypoint's heatmap on the target.

    Attributes:
        heatmap: (H, W) float32 cosine similarity (masked pixels at -1).
        pixel: (2,) predicted target pixel; point: (3,) world metres or None.
        score: peak cosine; low_confidence: the matcher's flag; spread: metres.
        ms: server-side time of the match and heatmap, milliseconds.
    """

    name: str
    heatmap: np.ndarray
    pixel: np.ndarray
    point: np.ndarray | None
    score: float
    low_confidence: bool
    spread: float
    ms: float


def target_search(target: Frame, fm: Any) -> Any:
    """The target's cached search space (:func:`gta_core.correspondence.prepare_search`), or None if unavailable.

    It holds the searched pixels with their depths and ``outside`` (the pixels painted MASKED_VALUE);
    cached by the matcher, keyed by the frame object and its depth array.
    """
    try:
        from gta_core.correspondence import prepare_search
    except ImportError:
        return None
    return prepare_search(target, fm)


def _fast_match(
    pair: FeaturePair,
    name: str,
    uv: np.ndarray,
    target: Frame,
    estimator: str,
    temperature: float,
    search: Any,
) -> Any:
    """One keypoint through the matcher's public pieces, reusing the cached per-target work.

    Same result as ``correspondence.match(..., return_heatmaps=True)`` for the app's 3-D
    estimators (tests/test_app_heatmap.py checks this); only the descriptor, one grid
    matrix-vector product, its upsampling and the estimator run per click.
    """
    from gta_core import correspondence as corr

    desc = corr.reference_descriptors(pair.ref, np.asarray(uv, dtype=np.float64).reshape(1, 2), 3)
    if not np.linalg.norm(desc) > 0:
        raise GroundingError(
            f"reference keypoint '{name}' has an all-zero descriptor (a featureless pixel?); move it onto the object"
        )
    heat = corr.cosine_heatmap(pair.tgt, desc)[0]
    fm = pair.tgt
    win_px = (5 * fm.scale[0] + 0.5, 5 * fm.scale[1] + 0.5)
    pix, pt, score, spread, _ = corr.estimate(heat, search, estimator, temperature, win_px)
    if pt is not None and estimator != "argmax":
        proj, z = target.camera.project(np.asarray(pt).reshape(1, 3))
        if np.isfinite(proj).all() and z[0] > 0:
            pix = proj[0]
    if search.outside is not None:
        heat[search.outside] = corr.MASKED_VALUE
    low = score < corr.LOW_CONFIDENCE_SCORE or (search.has_depth and spread > corr.LOW_CONFIDENCE_SPREAD)
    return corr.Match(name, np.asarray(pix, dtype=np.float64), pt, score, bool(low), estimator, spread, heat)


def warm_target(pair: FeaturePair, target: Frame) -> None:
    """Do the per-target work of a heatmap ahead of the first click (Gram terms, norm map, search mask)."""
    try:
        from gta_core.correspondence import prepare_target
    except ImportError:
        return
    prepare_target(pair.tgt)
    target_search(target, pair.tgt)


#: Estimators with a cached fast path (the 2-D ones go through ``match``).
FAST_ESTIMATORS = ("argmax", "soft-argmax", "windowed")


def compute_heatmap(
    pair: FeaturePair,
    name: str,
    uv: np.ndarray,
    target: Frame,
    estimator: str = "soft-argmax",
    temperature: float = 0.01,
    fast: bool = True,
) -> HeatmapResult:
    """Match reference keypoint ``name`` at pixel ``uv`` on ``target`` (timed).

    With ``fast`` (default) the per-target work (searched pixels, mask; the matcher caches the
    Gram terms and norm map itself) is reused between clicks; ``fast=False`` calls
    :func:`gta_core.correspondence.match` in full.
    """
    try:
        from gta_core.correspondence import match
    except ImportError as e:
        raise GTAError(f"feature matching is not available yet ({e})") from None
    if not (np.isfinite(temperature) and temperature > 0):
        raise GTAError(f"temperature must be a positive number, got {temperature}")
    t0 = time.perf_counter()
    search = target_search(target, pair.tgt) if fast and estimator in FAST_ESTIMATORS else None
    if search is not None:
        m = _fast_match(pair, name, uv, target, estimator, float(temperature), search)
    else:
        m = match(
            pair.ref,
            {name: np.asarray(uv, dtype=np.float64)},
            pair.tgt,
            target,
            estimator=estimator,
            temperature=float(temperature),
            return_heatmaps=True,
        )[name]
    ms = (time.perf_counter() - t0) * 1000.0
    if m.heatmap is None:
        raise GTAError(f"the matcher returned no heatmap for '{name}'")
    return HeatmapResult(
        name,
        m.heatmap,
        np.asarray(m.pixel, dtype=np.float64),
        None if m.point is None else np.asarray(m.point, dtype=np.float64),
        float(m.score),
        bool(m.low_confidence),
        float(m.spread),
        ms,
    )


def heat_range(heat: np.ndarray, valid: np.ndarray | None) -> tuple[float, float]:
    """Colour range: from the 5th percentile of the searched pixels (subsampled) to the peak."""
    vals = heat[valid] if valid is not None and valid.any() else heat.reshape(-1)
    if vals.size > 20_000:  # the 5th percentile of an even subsample is plenty for a colour range
        vals = vals[:: vals.size // 20_000]
    vals = vals[np.isfinite(vals)]
    if vals.size == 0:
        return -1.0, 1.0
    lo, hi = float(np.percentile(vals, 5)), float(vals.max())
    if hi - lo < 1e-3:
        lo = hi - 1e-3
    return lo, hi


@dataclass
class HeatmapFrames:
    """The reference and target of one keypoint's heatmap, focused on their objects as `gta ground` focuses them.

    Attributes:
        reference, target: the frames as matched (each focused on its object where it was parsed into objects).
        ref_key, tgt_key: suffixes of the feature cache's keys that name those objects ("" for a whole frame).
        keypoint: the keypoint's pixel on the reference object (a click just past its outline moved onto it).
        choice: how the target object was found (pointed at, best match with its runner-up, ...), or None.
        request: what a queued job found them for (the app's panel checks that it is still on show).
    """

    reference: Frame
    target: Frame
    ref_key: str
    tgt_key: str
    keypoint: np.ndarray
    choice: Any
    request: tuple[Any, ...] | None = None


#: (id(reference), id(target), picked) -> (reference, target, the reference's scene parse, the frames found, by the
#: parsed object under the keypoint and by the pair of objects they focus).
_HEATMAP_FRAMES: dict[tuple[Any, ...], tuple[Frame, Frame, Any, dict[Any, HeatmapFrames]]] = {}


def cached_heatmap_frames(
    reference: Frame, uv: np.ndarray, target: Frame, picked: np.ndarray | None = None
) -> HeatmapFrames | None:
    """:func:`heatmap_frames` for a keypoint on an object whose frames are known already (a click or a drag on
    it, after the first): no parse, no object step. None when they are not known yet."""
    hit = _live_entry(reference, target, picked)
    if hit is None or hit[2] is None:
        return None
    on = hit[2].object_at(uv, radius=0)
    known = None if on is None else hit[3].get(on)
    return None if known is None else dataclasses.replace(known, keypoint=np.asarray(uv, dtype=np.float64))


def _live_entry(
    reference: Frame, target: Frame, picked: np.ndarray | None
) -> tuple[Frame, Frame, Any, dict[Any, HeatmapFrames]] | None:
    """The cache's entry for these frame objects (not for frames built where dropped ones lived), or None."""
    hit = _HEATMAP_FRAMES.get((id(reference), id(target), _pick(picked)))
    return None if hit is None or hit[0] is not reference or hit[1] is not target else hit


def _pick(picked: np.ndarray | None) -> tuple[float, float] | None:
    return None if picked is None else tuple(float(x) for x in np.asarray(picked).reshape(2))  # type: ignore[return-value]


def heatmap_frames(
    reference: Frame, name: str, uv: np.ndarray, target: Frame, picked: np.ndarray | None = None
) -> HeatmapFrames:
    """The object step of :func:`gta_core.correspondence.transfer` for the heatmap of keypoint ``name`` at ``uv``.

    The reference is focused on the object under the keypoint, the target on the object ``picked`` (a clicked
    target pixel) or else on the object that best matches the reference object, so that a weights-free backbone
    describes those two objects of a cluttered scene, as `gta ground` does. The same objects of the same frames
    give the same frame objects (the matcher's per-target caches hold), and :func:`cached_heatmap_frames` finds
    them again without the work.

    Raises:
        GroundingError: the keypoint is off every object of the reference (the reason names the nearest one),
            or ``picked`` is not on an object of the target.
    """
    from gta_core.correspondence.keypoint_transfer import focus_objects
    from gta_core.parsing import parse_scene

    uv = np.asarray(uv, dtype=np.float64).reshape(2)
    known = cached_heatmap_frames(reference, uv, target, picked)
    if known is not None:
        return known
    fp = focus_objects([reference], [{name: uv}], target, target_object=_pick(picked))
    if name in fp.failures or name not in fp.keypoints[0]:
        raise GroundingError(fp.failures.get(name, f"keypoint '{name}' is not on an object of {reference.name}"))
    rc, tc = fp.reference_objects[0], fp.target_object
    ref_key = "" if rc is None or rc.index is None else f"#object{rc.index}"
    tgt_key = "" if tc is None or tc.index is None else f"#object{tc.index}"
    kp = np.asarray(fp.keypoints[0][name], dtype=np.float64)
    hit = _live_entry(reference, target, picked)
    if hit is None:
        hit = (reference, target, parse_scene(reference) if reference.depth is not None else None, {})
        while len(_HEATMAP_FRAMES) >= 8:
            _HEATMAP_FRAMES.pop(next(iter(_HEATMAP_FRAMES)))
        _HEATMAP_FRAMES[(id(reference), id(target), _pick(picked))] = hit
    same = hit[3].get((ref_key, tgt_key))
    out = HeatmapFrames(
        fp.references[0] if same is None else same.reference,
        fp.target if same is None else same.target,
        ref_key,
        tgt_key,
        kp,
        tc,
    )
    hit[3].setdefault((ref_key, tgt_key), out)
    on = None if hit[2] is None else hit[2].object_at(uv, radius=0)
    if on is not None:
        hit[3][on] = out
    return out
