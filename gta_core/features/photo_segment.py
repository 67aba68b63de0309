"""Photo references: GrabCut under the clicks, at several seed reaches, and the cut that holds.

The pieces of :func:`gta_core.features.photo.segment_photo` (which documents the method): GrabCut's cuts, one
per seed reach (:func:`grabcut_cuts`), the choice among cuts with growing seed reaches (:func:`first_stable`,
:func:`most_stable`), the colour under the clicks where no cut holds them (:func:`flood_under`), the connected
part under the clicks (:func:`component_under`), how many clicks a silhouette holds (:func:`clicks_held`), and
whether the photo's border is plain (:func:`plain_border`). Every setting comes in ``cfg``,
:data:`~gta_core.features.photo.PHOTO_CONFIG`.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from gta_core.errors import BackboneError
from gta_core.features.geometry_segment import _select_component, fill_holes
from gta_core.scene import Frame


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean masks of one shape (0 when both are empty)."""
    return float((a & b).sum() / max(1, (a | b).sum()))


def most_stable(masks: list[np.ndarray]) -> np.ndarray:
    """Of masks cut with growing seed reaches, the one that agrees best (the smaller IoU) with both its
    neighbours: too small a reach keeps the clicked part (a can's lid), too large takes the table around the
    object, and in between the object's own outline holds while the reach grows. Ties go to the smaller
    reach; fewer than three masks: the first."""
    if len(masks) < 3:
        return masks[0]
    agree = [min(mask_iou(masks[i], masks[i - 1]), mask_iou(masks[i], masks[i + 1])) for i in range(1, len(masks) - 1)]
    return masks[1 + int(np.argmax(agree))]


def first_stable(masks: list[np.ndarray], min_iou: float) -> np.ndarray:
    """Of masks cut with growing seed reaches, the first that the next reach keeps (IoU at least ``min_iou``):
    the object under the clicks holds from a small reach on, and what a larger reach adds (the table under a
    cup, the box behind a bottle) can hold over the larger reaches too, where :func:`most_stable` would take
    it. No such pair: :func:`most_stable`."""
    for a, b in zip(masks, masks[1:], strict=False):
        if mask_iou(a, b) >= min_iou:
            return a
    return most_stable(masks)


def grabcut_cuts(
    photo: Frame,
    geometry_cfg: dict[str, Any],
    cfg: dict[str, Any],
    keypoints: np.ndarray | None,
    cand: np.ndarray,
    tried: list[np.ndarray],
    seed_reaches: tuple[float, ...],
) -> list[tuple[np.ndarray, int]]:
    """:func:`segment_photo`'s GrabCut, one (silhouette, clicks it holds) per seed reach; ``cand``: the colour
    model's candidates, ``tried``: the silhouettes already in competition for the clicks. What does not depend on
    the reach (the small copies, the border band, the colour model's parts under the clicks) is prepared once."""
    h, w = photo.height, photo.width
    k = min(1.0, float(cfg["grabcut_side"]) / max(h, w))
    sw, sh = max(8, round(w * k)), max(8, round(h * k))
    img = cv2.resize(photo.color[..., ::-1], (sw, sh), interpolation=cv2.INTER_AREA)
    small = cv2.resize(cand.astype(np.uint8), (sw, sh), interpolation=cv2.INTER_NEAREST) > 0
    kp = None if keypoints is None or not len(keypoints) else (np.asarray(keypoints, float).reshape(-1, 2) + 0.5) * k
    b = max(1, round(float(cfg["grabcut_border"]) * min(sw, sh)))
    border = np.zeros((sh, sw), dtype=bool)
    border[:b], border[-b:], border[:, :b], border[:, -b:] = True, True, True, True
    # GrabCut takes the object for background where it runs into the photo's border (a crop into a pan's body):
    # the colour model's parts under the clicks compete, and the silhouette holding most clicks wins
    colour = None if kp is None else component_under(cand, keypoints, cfg, geometry_cfg, union=True)
    # (silhouette, clicks it holds) of the rivals that every reach shares, counted once
    before = [(m, clicks_held(m, keypoints, cfg)) for m in tried]
    after = [] if colour is None else [(colour, clicks_held(colour, keypoints, cfg))]
    cuts = []
    for reach in seed_reaches:
        gc = np.full((sh, sw), cv2.GC_PR_FGD, dtype=np.uint8)
        if kp is not None:
            side = min(sw, sh)
            grow = float(reach) * side
            gc[:] = cv2.GC_PR_BGD
            lo = np.maximum(np.floor(kp.min(axis=0) - grow), 0).astype(int)
            hi = np.minimum(np.ceil(kp.max(axis=0) + grow), [sw, sh]).astype(int)
            gc[lo[1] : hi[1], lo[0] : hi[0]] = cv2.GC_PR_FGD
            for u, v in kp:
                cv2.circle(gc, (int(u), int(v)), max(1, round(float(cfg["seed_radius"]) * side)), int(cv2.GC_FGD), -1)
        gc[border & (gc != cv2.GC_FGD)] = cv2.GC_BGD
        fg = small
        try:
            cv2.setRNGSeed(0)
            bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
            cv2.grabCut(img, gc, None, bgd, fgd, int(cfg["grabcut_iterations"]), cv2.GC_INIT_WITH_MASK)
            cut = (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)
            fg = cut if cut.sum() >= 0.01 * cut.size else small
        except cv2.error:  # pragma: no cover - degenerate colour models: keep the colour candidates
            pass
        full = cv2.resize(fg.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
        # every part under a click: GrabCut may cut a pan's handle from its body at their junction
        picked = component_under(full, keypoints, cfg, geometry_cfg, union=True)
        rivals = []
        if kp is not None:
            mine = [] if picked is None else [(picked, clicks_held(picked, keypoints, cfg))]
            rivals = before + mine + after
        if rivals:
            cuts.append(max(rivals, key=lambda rival: rival[1]))  # ties: the earlier
        elif picked is not None:  # no clicks
            cuts.append((picked, 0))
        elif kp is not None:  # nothing under the clicks at this reach (segment_photo's fallback decides)
            cuts.append((np.zeros((h, w), dtype=bool), 0))
        else:
            min_px = max(int(geometry_cfg["min_pixels"]), int(0.002 * w * h))
            why = "no pixel unlike the background"
            whole = _select_component(full, min_px, int(geometry_cfg["open_px"]), photo.name, why)
            cuts.append((fill_holes(whole), 0))
    return cuts


def flood_under(photo: Frame, keypoints: np.ndarray, cfg: dict[str, Any]) -> np.ndarray | None:
    """(H, W) bool the pixels whose colour joins a click's (:func:`cv2.floodFill`, within ``flood_delta`` Lab
    units of the click's own, on a smoothed copy), holes filled: the object under the clicks where every cut
    left them out (an object that fills the photo and runs into its border, which GrabCut takes for
    background). None when that is a speck (under 1% of the photo) or the whole photo (over 95%: one colour,
    nothing to tell an object from)."""
    lab = cv2.cvtColor(cv2.GaussianBlur(photo.color, (5, 5), 0), cv2.COLOR_RGB2LAB)
    h, w = lab.shape[:2]
    out = np.zeros((h, w), dtype=bool)
    d = (float(cfg["flood_delta"]),) * 3
    for u, v in np.clip(np.round(np.asarray(keypoints, float).reshape(-1, 2)).astype(int), 0, [w - 1, h - 1]):
        ff = np.zeros((h + 2, w + 2), np.uint8)
        flags = 8 | cv2.FLOODFILL_FIXED_RANGE | cv2.FLOODFILL_MASK_ONLY | (1 << 8)
        cv2.floodFill(lab, ff, (int(u), int(v)), (0, 0, 0), d, d, flags)  # MASK_ONLY: lab stays as it is
        out |= ff[1:-1, 1:-1] > 0
    out = fill_holes(out)
    return out if 0.01 * h * w <= out.sum() <= 0.95 * h * w else None


def n_clicks(keypoints: np.ndarray | None) -> int:
    return 0 if keypoints is None else len(np.asarray(keypoints).reshape(-1, 2))


def clicks_held(mask: np.ndarray, keypoints: np.ndarray | None, cfg: dict[str, Any]) -> int:
    """How many keypoints lie on ``mask`` (within ``on_region_px`` of it)."""
    if not n_clicks(keypoints):
        return 0
    from scipy.ndimage import distance_transform_edt

    h, w = mask.shape
    uv = np.clip(np.round(np.asarray(keypoints, float).reshape(-1, 2)).astype(int), 0, [w - 1, h - 1])
    dist = distance_transform_edt(~mask)
    return int(np.sum(dist[uv[:, 1], uv[:, 0]] <= float(cfg["on_region_px"])))


def plain_border(photo: Frame, geometry_cfg: dict[str, Any], max_spread: float) -> bool:
    """Whether the border band is close to one colour (robust Lab spread below ``max_spread`` per channel)."""
    lab = cv2.cvtColor(photo.color, cv2.COLOR_RGB2LAB).astype(np.float64)
    b = int(geometry_cfg["border_px"])
    band = np.concatenate([lab[:b].reshape(-1, 3), lab[-b:].reshape(-1, 3), lab[:, :b].reshape(-1, 3)])
    band = np.concatenate([band, lab[:, -b:].reshape(-1, 3)])
    mad = 1.4826 * np.median(np.abs(band - np.median(band, axis=0)), axis=0)
    return bool(np.all(mad < max_spread))


def component_under(
    mask: np.ndarray,
    keypoints: np.ndarray | None,
    cfg: dict[str, Any],
    geometry_cfg: dict[str, Any],
    union: bool = False,
) -> np.ndarray | None:
    """The connected part of ``mask`` under most keypoints (each snapped within ``snap_frac``; ``union``: every
    part under one), holes filled; without keypoints the best part (large, central); None when there is none."""
    h, w = mask.shape
    if not mask.any():
        return None
    if keypoints is None or not len(keypoints):
        try:
            min_px = max(int(geometry_cfg["min_pixels"]), int(0.002 * w * h))
            return fill_holes(_select_component(mask, min_px, int(geometry_cfg["open_px"]), "photo", "none"))
        except BackboneError:
            return None
    from scipy.ndimage import distance_transform_edt

    n, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    uv = np.clip(np.round(np.asarray(keypoints, float).reshape(-1, 2)).astype(int), 0, [w - 1, h - 1])
    dist, (iy, ix) = distance_transform_edt(labels == 0, return_indices=True)
    near = dist[uv[:, 1], uv[:, 0]] <= float(cfg["snap_frac"]) * min(w, h)
    hit = labels[iy[uv[:, 1], uv[:, 0]], ix[uv[:, 1], uv[:, 0]]][near]
    if not len(hit):
        return None
    if union:
        # the parts under the clicks, but not a bare seed disk (GrabCut keeps a click's disk as object)
        seed_px = np.pi * (float(cfg["seed_radius"]) * min(w, h)) ** 2
        sizes = np.bincount(labels.ravel())
        hit = [c for c in np.unique(hit) if sizes[c] >= max(4.0 * seed_px, float(geometry_cfg["min_pixels"]))]
        if not hit:
            return None
        part = np.isin(labels, hit)
    else:
        part = labels == np.bincount(hit).argmax()
    return fill_holes(part) if part.sum() >= int(geometry_cfg["min_pixels"]) else None


__all__ = [
    "clicks_held",
    "component_under",
    "first_stable",
    "flood_under",
    "grabcut_cuts",
    "mask_iou",
    "most_stable",
    "n_clicks",
    "plain_border",
]
