"""Matching: many reference keypoints -> :class:`Match` es in one target, in one batched call."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from gta_core.correspondence.estimators import (
    LOW_CONFIDENCE_SCORE,
    LOW_CONFIDENCE_SPREAD,
    TEMPERATURE,
    Match,
    check_estimator,
    estimate,
    prepare_search,
)
from gta_core.correspondence.heatmap import MASKED_VALUE, cosine_heatmap, reference_descriptors
from gta_core.errors import BackboneError, GroundingError, KeypointsError
from gta_core.features.base import FeatureMap
from gta_core.grounding import lift_off_surface, lift_pixels
from gta_core.scene import Frame


def _combined_heatmaps(
    fms: list[FeatureMap],
    kpss: list[Mapping[str, np.ndarray]],
    tgt_fms: list[FeatureMap],
    names: list[str],
    combine: str,
    descriptor_window: int,
    snap_px: float = 0.0,
    snaps: dict[str, list[tuple[np.ndarray, np.ndarray, float]]] | None = None,
    failures: dict[str, str] | None = None,
) -> tuple[np.ndarray, list[str]]:
    """(K, H, W) cosine maps, one per matched name, combining the references that have it, and those names.

    A reference keypoint whose descriptor is all zeros is moved to the nearest reference cell with a
    descriptor within ``snap_px`` pixels (:func:`snap_to_valid`), recorded in ``snaps`` as
    ``{name: [(original uv, snapped uv, distance px), ...]}``. When none is near, the keypoint is an error;
    with a ``failures`` dict it is recorded there instead (``{name: reason}``) and left out.
    """
    shared = all(t is tgt_fms[0] for t in tgt_fms)
    per_ref: list[tuple[FeatureMap, list[str], np.ndarray]] = []  # (target map, names, unit descriptors)
    for fm, kps, tfm in zip(fms, kpss, tgt_fms, strict=True):
        if fm.channels != tfm.channels:
            raise BackboneError(f"reference features have {fm.channels} channels but the target's have {tfm.channels}")
        present = [n for n in names if n in kps]
        if not present:
            continue
        uv = np.stack([np.asarray(kps[n], dtype=np.float64).reshape(2) for n in present])
        desc = reference_descriptors(fm, uv, descriptor_window).astype(np.float64)
        dn = np.linalg.norm(desc, axis=1)
        for i, (n, nn) in enumerate(zip(present, dn, strict=True)):
            if nn > 0:
                continue
            snapped = snap_to_valid(fm, uv[i], snap_px)
            if snapped is None:
                why = (
                    f"reference keypoint '{n}' at {np.round(uv[i], 1).tolist()} has an all-zero descriptor and no "
                    f"reference cell with a descriptor lies within {snap_px:g} px (a featureless pixel, off the "
                    "object?); move it onto the object"
                )
                if failures is None:
                    raise GroundingError(why)
                failures[n] = why
                continue
            desc[i] = reference_descriptors(fm, snapped[None], descriptor_window)[0]
            dn[i] = np.linalg.norm(desc[i])
            if not dn[i] > 0:  # pragma: no cover - a valid cell has a non-zero descriptor
                raise GroundingError(f"reference keypoint '{n}': snapped descriptor is still all zeros")
            if snaps is not None:
                snaps.setdefault(n, []).append((uv[i].copy(), snapped, float(np.linalg.norm(snapped - uv[i]))))
        ok = [i for i, n in enumerate(present) if dn[i] > 0]
        if ok:
            per_ref.append((tfm, [present[i] for i in ok], desc[ok] / dn[ok, None]))
    names = [n for n in names if any(n in r for _, r, _ in per_ref)]
    if failures is not None:
        for n in names:
            failures.pop(n, None)  # another reference has it
    if not names:
        return np.zeros((0, *tgt_fms[0].image_size), dtype=np.float32), names
    if combine == "mean" and shared:
        descs = np.stack([np.mean([d[r.index(name)] for _, r, d in per_ref if name in r], axis=0) for name in names])
        return cosine_heatmap(tgt_fms[0], descs.astype(np.float32)), names
    acc: dict[str, list[np.ndarray]] = {n: [] for n in names}
    for tfm, present, d in per_ref:
        for n, m in zip(present, cosine_heatmap(tfm, d.astype(np.float32)), strict=True):
            acc[n].append(m)
    reduce = np.mean if combine == "mean" else np.max
    return np.stack([reduce(np.stack(acc[n]), axis=0).astype(np.float32) for n in names]), names


#: match(lift_openings=True): radius (m) of the surface ring around a pixel that looks through a hole ...
OPENING_RADIUS = 0.02

#: ... and the height (m) above the world table z = 0 below which the pixel's own point is the table ...
OPENING_SUPPORT_HEIGHT = 0.003

#: ... or how far (m, along the ray) behind the surrounding surface a point above the table may lie and
#: still be lifted: the wall of a shallow through-hole (a plate is 1-2 cm thick), never a container's inside.
OPENING_WALL_GAP = 0.025

#: How far (pixels) a reference keypoint with an all-zero descriptor is moved to the nearest cell with one.
SNAP_PX = 8.0


def snap_to_valid(fm: FeatureMap, uv: np.ndarray, max_px: float = SNAP_PX) -> np.ndarray | None:
    """The centre pixel (2,) ``[u, v]`` of the reference cell nearest to ``uv`` whose descriptor is non-zero.

    A cell counts when it is marked valid (``fm.valid``, when the map has one) and its feature is not all
    zeros. Distances are measured in pixels from ``uv`` to the cell centres; ties go to the first cell in
    row-major order. Returns None when no such cell lies within ``max_px`` pixels.
    """
    if not max_px > 0:
        return None
    g = np.asarray(fm.grid)
    ok = np.any(g != 0, axis=0)
    if fm.valid is not None and np.shape(fm.valid) == ok.shape:
        ok &= np.asarray(fm.valid, dtype=bool)
    gy, gx = np.nonzero(ok)
    if not len(gy):
        return None
    centres = fm.grid_to_pixel(np.stack([gx, gy], axis=1).astype(np.float64))
    d = np.linalg.norm(centres - np.asarray(uv, dtype=np.float64).reshape(1, 2), axis=1)
    k = int(np.argmin(d))
    if d[k] > max_px:
        return None
    h, w = fm.image_size
    return np.array([np.clip(centres[k, 0], 0, w - 1), np.clip(centres[k, 1], 0, h - 1)])


KeypointSet = Mapping[str, np.ndarray]


def match(
    ref_fm: FeatureMap | Sequence[FeatureMap],
    ref_keypoints: KeypointSet | Sequence[KeypointSet],
    tgt_fm: FeatureMap | Sequence[FeatureMap],
    tgt_frame: Frame | None = None,
    estimator: str = "soft-argmax",
    temperature: float = TEMPERATURE,
    window: int = 5,
    return_heatmaps: bool = False,
    combine: str = "mean",
    descriptor_window: int = 3,
    min_score: float = LOW_CONFIDENCE_SCORE,
    max_spread: float = LOW_CONFIDENCE_SPREAD,
    snap_px: float = SNAP_PX,
    lift_openings: bool = True,
    failures: dict[str, str] | None = None,
) -> dict[str, Match]:
    """Match many keypoints in one call (one batched descriptor-grid product).

    Args:
        ref_fm: the reference feature map, or several (one per reference image).
        ref_keypoints: ``{name: (2,) [u, v]}`` in the reference, or one dict per reference map.
            With several references a keypoint may be present in only some of them.
        tgt_fm: the target feature map, or one per reference (backbones that fit jointly on each
            reference-target pair, e.g. co-PCA, give a different target map per pair).
        tgt_frame: the target frame; its valid depth is the search mask and its 3D points feed the
            estimators. Without it (or without depth) every pixel is searched and points are None.
        estimator: one of :data:`ESTIMATORS`.
        temperature: soft-argmax temperature (cosine units; the paper's 0.01).
        window: windowed estimators search +-``window`` grid cells around the argmax.
        return_heatmaps: attach each (H, W) cosine map to its match.
        combine: with several references, ``"mean"`` averages the unit-normalised descriptors
            (each reference weighs the same) into one when all references share one target map, and
            averages the references' cosine maps when each has its own; ``"max"`` takes the per-pixel
            maximum of the references' cosine maps.
        descriptor_window: the reference averaging window in pixels (3 = 3x3).
        min_score, max_spread: low-confidence thresholds (cosine; metres).
        snap_px: a reference keypoint whose descriptor is all zeros (just off the segmented object) is moved
            to the nearest reference cell with a descriptor within this many pixels (recorded in
            ``Match.snapped_px``); 0 disables the snap. Only when no such cell is near is it an error.
        lift_openings: a matched pixel whose own point lies on the table (z < :data:`OPENING_SUPPORT_HEIGHT`),
            or on a hole's wall at most :data:`OPENING_WALL_GAP` behind the surrounding surface, while that
            surface surrounds it nearer the camera, looks *through a hole* of the object (a plate's
            hole): its point becomes the pixel's ray cut with that surface's plane
            (:func:`gta_core.grounding.lift_off_surface`, radius :data:`OPENING_RADIUS`) and ``Match.lift``
            says ``"surface-ring"``. Openings whose inside is a surface (a mug's inner bottom) are kept.
        failures: when given, a keypoint that cannot be matched (an all-zero descriptor, nothing within
            ``snap_px``) is recorded here as ``{name: reason}`` and left out, instead of failing the call.

    Raises:
        GroundingError: a reference keypoint has an all-zero descriptor and nothing valid within ``snap_px``
            (without ``failures``).

    Returns:
        ``{name: Match}`` in the order of first appearance.
    """
    check_estimator(estimator, temperature)
    if window < 0:
        raise GroundingError(f"window must be a non-negative number of grid cells, got {window}")
    if combine not in ("mean", "max"):
        raise GroundingError(f"combine must be 'mean' or 'max', got '{combine}'")
    fms = [ref_fm] if isinstance(ref_fm, FeatureMap) else list(ref_fm)
    kpss = [ref_keypoints] if isinstance(ref_keypoints, Mapping) else list(ref_keypoints)
    if len(fms) != len(kpss) or not fms:
        raise GroundingError(f"got {len(fms)} reference feature maps but {len(kpss)} keypoint sets")
    tgt_fms = [tgt_fm] * len(fms) if isinstance(tgt_fm, FeatureMap) else list(tgt_fm)
    if len(tgt_fms) != len(fms):
        raise GroundingError(f"got {len(fms)} reference feature maps but {len(tgt_fms)} target feature maps")
    if any(t.image_size != tgt_fms[0].image_size for t in tgt_fms):
        raise GroundingError("the target feature maps describe images of different sizes")
    tgt_fm = tgt_fms[0]
    if tgt_frame is not None and (tgt_frame.height, tgt_frame.width) != tuple(tgt_fm.image_size):
        raise GroundingError(
            f"target feature map is for a {tgt_fm.image_size[1]}x{tgt_fm.image_size[0]} image but the target "
            f"frame is {tgt_frame.width}x{tgt_frame.height}"
        )
    names: list[str] = []
    for kps in kpss:
        names.extend(n for n in kps if n not in names)
    if not names:
        raise KeypointsError("no reference keypoints to match")

    snaps: dict[str, list[tuple[np.ndarray, np.ndarray, float]]] = {}
    maps, names = _combined_heatmaps(
        fms, kpss, tgt_fms, names, combine, descriptor_window, float(snap_px), snaps, failures
    )
    if not names:
        return {}

    searched = prepare_search(tgt_frame, tgt_fm)
    has_depth = searched.has_depth
    win_px = (window * tgt_fm.scale[0] + 0.5, window * tgt_fm.scale[1] + 0.5)
    results: dict[str, Match] = {}
    to_lift: list[tuple[str, np.ndarray]] = []
    for i, name in enumerate(names):
        pix, pt, score, spread, needs_lift = estimate(maps[i], searched, estimator, temperature, win_px)
        if pt is not None and tgt_frame is not None and not estimator == "argmax":
            proj, z = tgt_frame.camera.project(pt.reshape(1, 3))
            if np.isfinite(proj).all() and z[0] > 0:
                pix = proj[0]
        heat = None
        if return_heatmaps:
            heat = maps[i]  # a fresh map of this call: masked in place, after the estimator read it
            if searched.outside is not None:
                heat[searched.outside] = MASKED_VALUE
        low = score < min_score or (has_depth and not estimator.endswith("-2d") and spread > max_spread)
        moved = max((d for _, _, d in snaps.get(name, [])), default=0.0)
        results[name] = Match(
            name, np.asarray(pix, dtype=np.float64), pt, score, bool(low), estimator, spread, heat, moved
        )
        results[name].lift = estimator if pt is not None else ""
        if needs_lift is not None and has_depth:
            to_lift.append((name, needs_lift))
    if to_lift and tgt_frame is not None:
        pts, _ = lift_pixels(tgt_frame, np.stack([p for _, p in to_lift]))
        for (name, _), p in zip(to_lift, pts, strict=True):
            results[name].point = p
            results[name].lift = "depth"
    if lift_openings and has_depth and tgt_frame is not None:
        for m in results.values():
            if m.point is None:
                continue
            cut = lift_off_surface(
                tgt_frame,
                m.pixel,
                OPENING_RADIUS,
                support_height=OPENING_SUPPORT_HEIGHT,
                max_wall_gap=OPENING_WALL_GAP,
            )
            if cut is not None:
                m.point, m.lift = cut.point, "surface-ring"
    return results
