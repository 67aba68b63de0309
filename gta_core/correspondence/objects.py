"""The reference object and the target object of a transfer, in scenes of several objects.

Real frames hold several objects on a table (:mod:`gta_core.parsing`). A transfer needs two of them:

- **the reference object** is the one under the reference keypoints (:func:`focus_reference`), whatever the
  parser made of the rest; keypoints on several parsed parts make them one object (the user clicked it as one). A keypoint on the table, the background or a depth-less pixel off every object is a
  per-keypoint failure that names the pixel and the nearest object; the other keypoints still transfer.
- **the target object** is pointed at (a pixel on it, ``--target-object U,V`` or a click in the app), or else
  the object whose *signature* best matches the reference object's (:func:`choose_target`): its colour
  (a Hellinger kernel of Lab histograms; the reference's over its focus pixels that stand above the table,
  :func:`~gta_core.features.appearance.standing_pixels`, as a target object's parse mask holds them) and its
  metric size (the three principal extents of its points, and its height above the support plane, which a turn
  on the table leaves alone). Objects whose height is within :data:`HEIGHT_GATE` of the reference object's rank
  before the others, and a taller or lower object that matched better is named in the choice's warnings. A
  re-ranking of the few best by how well the reference object's points align onto theirs (coloured ICP) is
  available (``W_SHAPE``) but off: on the development pairs (parser of stop 21) it picked the annotated object
  for 14 of 24 pairs, against 18 of 24 without it. A best match that is a fragment of another object (below)
  brings the object that holds it. The choice and the runner-up's score are reported, and a choice whose
  runner-up scores within :data:`CLOSE_CALL` of it is flagged in its warnings (point at the object instead).
- **fragments** are the parts the parser cut from an object (:func:`focus_region`): thin parts that touch it
  (a pan's handle), and parts that stand in the air attached to it (a mug's handle, a whisk's wires). They are
  in its focus; a click on one makes the object that holds it the reference object.

Either way the frame comes back *focused* (:attr:`gta_core.scene.Frame.focus`): the object's mask, its parsed
support plane, and the depth of its depth-less parts estimated from the nearest valid surface of the same
object. Backbones that segment describe that object; matching searches only in it, for every backbone.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import cv2
import numpy as np

from gta_core.errors import GroundingError
from gta_core.features.appearance import colour_histogram, standing_pixels
from gta_core.features.geometry_segment import fill_holes, off_depth, plane_heights
from gta_core.parsing import (
    DEFAULT_PARSE,
    SceneObject,
    SceneParse,
    nearest_in_window,
    nearest_pixels,
    parse_scene,
)
from gta_core.scene import Frame

#: Object signature weights: colour and size.
W_COLOR = 0.6
W_SIZE = 0.4
#: Size kernel width, in natural-log units of the extents' ratio.
SIZE_SIGMA = 0.35
#: RGB-D references: the best REFINE_TOP objects by signature are re-ranked by adding W_SHAPE times the quality
#: of the reference object's rigid alignment onto each (:mod:`gta_core.features.registration`); 0 turns it off.
REFINE_TOP = 3
W_SHAPE = 0.0
#: A best match whose runner-up scores within this of it is a close call, said in the choice's warnings. On the
#: development real pairs (stop 28) the choice was wrong for 5 of 24 RGB-D references and 12 of 24 photos; this
#: margin holds 3 of those 5 and 5 of those 12, against 2 of the 19 right RGB-D choices and 2 of the 12 right
#: photo choices.
CLOSE_CALL = 0.02
#: An object standing on the table keeps its height whatever its turn, and objects of one kind differ in height by
#: less than this factor: a candidate whose height differs from the reference object's by more ranks after every
#: candidate within it (when there is one). On the development real pairs, any factor from 1.5 to 1.8 took the
#: choice from 19 to 20 of 24 (a white mug's scene: the white bowl, half its height, and a can on a tin, twice it,
#: came first by colour; the dark blue mug is 1.2 times it) and moved no other choice; 2.0 and more changed nothing.
HEIGHT_GATE = 1.6


@dataclass
class ObjectChoice:
    """Which object of a frame a transfer used, and why.

    Attributes:
        index: the object's index in the frame's parse (None: the whole frame).
        how: ``"keypoints"`` (under the reference keypoints), ``"pointed"`` (a pixel on it was given),
            ``"best match"`` (the best signature), ``"only object"``, or ``"whole frame"``.
        center_px: (2,) [u, v] the mean pixel of the object.
        bbox: (u0, v0, u1, v1) pixel box.
        score: the match to the reference object (``best match``): the signature similarity in [0, 1], plus
            ``W_SHAPE`` times the alignment quality in [0, 1] for the re-ranked RGB-D candidates.
        runner_up: the second-best object and its score (the second in the ranking, where objects of the
            reference object's height come first: :data:`HEIGHT_GATE`).
        n_objects: how many objects the frame's parse found.
        warnings: what could not be done as asked.
        extent: (3,) metres, the object's principal extents (its size, for matching objects by signature).
        height: metres, its highest point above the support plane (with the extents, its size).
        estimated: (H, W) bool the object's pixels whose depth was estimated (depth-less parts).
    """

    index: int | None
    how: str
    center_px: np.ndarray | None = None
    bbox: tuple[int, int, int, int] | None = None
    score: float | None = None
    runner_up: tuple[int, float] | None = None
    n_objects: int = 0
    warnings: list[str] = field(default_factory=list)
    extent: np.ndarray | None = None
    height: float | None = None
    estimated: np.ndarray | None = None

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"index": self.index, "how": self.how, "objects_in_scene": self.n_objects}
        if self.center_px is not None:
            out["center_px"] = [round(float(x), 1) for x in self.center_px]
        if self.bbox is not None:
            out["bbox"] = list(self.bbox)
        if self.score is not None:
            out["score"] = round(self.score, 4)
        if self.runner_up is not None:
            out["runner_up"] = {"index": self.runner_up[0], "score": round(self.runner_up[1], 4)}
        if self.warnings:
            out["warnings"] = list(self.warnings)
        return out


def _support(frame: Frame, parse: SceneParse) -> tuple[np.ndarray, float]:
    """The parsed support plane; without one, a plane facing the camera behind the farthest object point."""
    if parse.normal is not None:
        return np.asarray(parse.normal, dtype=np.float64), float(parse.offset)
    cam = frame.camera
    n = -(cam.T_world_camera[:3, :3] @ np.array([0.0, 0.0, 1.0]))  # toward the camera
    pts = frame.points_map()[frame.valid]
    d = -float(np.min(pts @ n)) if len(pts) else 0.0
    return n, d


#: Pixels around an object that no other object claims, up to this far (px), belong to its focus: the low,
#: thin parts (a flat blade a millimetre above the table) that the parser's height threshold left out.
FOCUS_MARGIN_PX = 25
#: A reference keypoint on the background at most this far (px) past its object's outline is moved onto it
#: (:func:`focus_reference`); the parse counts pixels within 4 px of an object as on it.
OUTLINE_SNAP_PX = 6
#: ... unless their depth lies farther than this (m) from the object's nearest pixel's: that is the
#: background seen past the object's outline, or another object in front of it, not a part of it.
FOCUS_DEPTH_GAP_M = 0.05


#: Smaller objects that touch an object in the image (within this many px) *and* in depth (within
#: FRAGMENT_GAP_M) are its fragments: a whisk's wires, cut from its handle where wires cross at other depths.
FRAGMENT_PX = 4
FRAGMENT_GAP_M = 0.01
#: ... and that are thin: no pixel farther than FRAGMENT_HALF_WIDTH_PX from their outline, or a metric width
#: of at most FRAGMENT_WIDTH_M at FRAGMENT_ELONGATION times that length (a pan's handle, cut at the concave
#: crease where it meets the pan). A can beside a can is not a fragment of it.
FRAGMENT_HALF_WIDTH_PX = 5.0
FRAGMENT_WIDTH_M = 0.03
FRAGMENT_ELONGATION = 3.0
#: A smaller part that stands in the air is a fragment too, thin or not: its lowest points
#: (:attr:`~gta_core.parsing.SceneObject.base`) at least FLOAT_BASE_M above the table, at most FLOAT_FRACTION of
#: the object's pixels, and *attached* to it: at least FLOAT_CONTACT_PX of its pixels within FRAGMENT_PX of the
#: object's and within FLOAT_GAP_M of that pixel's depth. A mug's handle, cut at the crease where it meets the
#: body, stands in the air and meets the body where it joins (its root lies 1.7 to 3 cm off the depth of the
#: body's outline beside it, seen from the side); a can beside a can stands on the table.
FLOAT_BASE_M = 0.015
FLOAT_FRACTION = 0.25
FLOAT_CONTACT_PX = 5
FLOAT_GAP_M = 0.03


def _touches(parse: SceneParse, region: np.ndarray, other: np.ndarray, kernel: np.ndarray) -> bool:
    """Whether ``other`` comes within the kernel of ``region`` in the image at a depth within the gap."""
    near = cv2.dilate(region.astype(np.uint8), kernel).astype(bool) & other
    zo = parse.depth[near]
    zo = zo[zo > 0]
    if not len(zo):
        return False
    ring = cv2.dilate(other.astype(np.uint8), kernel).astype(bool) & region
    zring = parse.depth[ring]
    zring = zring[zring > 0]
    return bool(len(zring)) and abs(float(np.median(zo)) - float(np.median(zring))) <= FRAGMENT_GAP_M


def _attached(parse: SceneParse, region: np.ndarray, other: np.ndarray, kernel: np.ndarray) -> bool:
    """Whether ``other`` holds :data:`FLOAT_CONTACT_PX` pixels within the kernel of ``region`` in the image whose
    depth is within :data:`FLOAT_GAP_M` of the nearest ``region`` pixel's: the two meet in 3-D somewhere,
    not only where one is seen in front of the other (which :func:`_touches`'s medians cannot tell apart)."""
    near = cv2.dilate(region.astype(np.uint8), kernel).astype(bool) & other & (parse.depth > 0)
    if int(near.sum()) < FLOAT_CONTACT_PX:
        return False
    x, y, w, h = cv2.boundingRect(near.view(np.uint8))
    r = kernel.shape[0] // 2 + 1
    win = (slice(max(y - r, 0), y + h + r), slice(max(x - r, 0), x + w + r))
    held = region[win] & (parse.depth[win] > 0)
    if not held.any():
        return False
    _, ny, nx = nearest_pixels(held)
    sub = near[win]
    z = parse.depth[win]
    dz = np.abs(z[sub] - z[ny[sub], nx[sub]])
    return int(np.sum(dz <= FLOAT_GAP_M)) >= FLOAT_CONTACT_PX


def _fragment(parse: SceneParse, region: np.ndarray, o: SceneObject, main_pixels: int, kernel: np.ndarray) -> bool:
    """Whether parsed object ``o`` (smaller than the object of ``main_pixels``) is a fragment of ``region``: thin
    and touching it (a pan's handle), or standing in the air, attached to it, and thin or small (a mug's handle,
    a whisk's wires where they cross the handle at another depth). A part on the table beside it is not, thin or
    not: the ghost of table that a sensor's smoothed depth leaves along an object's outline is thin too."""
    thin = _thin(o.mask, o.extent)
    if thin and _touches(parse, region, o.mask, kernel):
        return True
    return (
        o.base >= FLOAT_BASE_M
        and (thin or o.n_pixels <= FLOAT_FRACTION * main_pixels)
        and _attached(parse, region, o.mask, kernel)
    )


def _thin(mask: np.ndarray, extent: np.ndarray | None = None) -> bool:
    """Whether a part is thin: in metres (``extent``, its sorted principal extents) or in pixels."""
    if extent is not None and len(extent) >= 2:
        if extent[1] <= FRAGMENT_WIDTH_M and extent[0] >= FRAGMENT_ELONGATION * extent[1]:
            return True
    x, y, w, h = cv2.boundingRect(mask.view(np.uint8))
    sub = np.pad(mask[y : y + h, x : x + w], 1).astype(np.uint8)
    return float(cv2.distanceTransform(sub, cv2.DIST_L2, 3).max()) <= FRAGMENT_HALF_WIDTH_PX


def focus_region(
    parse: SceneParse, index: int, margin_px: int = FOCUS_MARGIN_PX, depth: np.ndarray | None = None
) -> np.ndarray:
    """(H, W) bool: object ``index`` with its fragments, and the unclaimed pixels near it or enclosed by it.

    Fragments are the smaller, thin (:func:`_thin`) objects that touch it within
    :data:`FRAGMENT_PX` in the image and :data:`FRAGMENT_GAP_M` in depth, and the smaller objects that stand in
    the air attached to it (:func:`_fragment`), transitively; the unclaimed pixels
    are those no object holds within ``margin_px`` of it, less those whose ``depth`` (default: the parse's;
    give the frame's own to catch the mixed pixels the parser dropped at depth edges) lies
    :data:`FOCUS_DEPTH_GAP_M` from its nearest pixel's: the background past its outline, or what stands in front.
    """
    main = parse.objects[index]
    obj = main.mask.copy()
    size = {o.index: o.n_pixels for o in parse.objects}  # each a sum over the whole frame
    kf = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * FRAGMENT_PX + 1, 2 * FRAGMENT_PX + 1))
    taken = {index}
    grown = True
    while grown:
        grown = False
        for o in parse.objects:
            if o.index not in taken and size[o.index] < size[index] and _fragment(parse, obj, o, size[index], kf):
                obj |= o.mask
                taken.add(o.index)
                grown = True
    # The rest happens in the object's box grown by the margin: nothing beyond it is near the object.
    x, y, w, h = cv2.boundingRect(obj.view(np.uint8))
    m = margin_px + 2
    win = (slice(max(y - m, 0), y + h + m), slice(max(x - m, 0), x + w + m))
    ob = obj[win]
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * margin_px + 1, 2 * margin_px + 1))
    near = cv2.dilate(ob.astype(np.uint8), k).astype(bool)
    enclosed = fill_holes(ob) & ~ob  # a pan's flat bottom inside its rim
    free = (near | enclosed) & (parse.labels[win] < 0)
    z = parse.depth[win] if depth is None else np.where(parse.estimated[win], parse.depth[win], depth[win])
    if (free & (z > 0)).any():
        free &= ~off_depth(ob, z, FOCUS_DEPTH_GAP_M)
    region = obj.copy()
    region[win] |= free
    for o in parse.objects:  # small fragments inside it (bits of that bottom) are its own
        if o.index in taken or size[o.index] >= 0.1 * size[index]:
            continue
        part = o.mask[win]
        if not (part & ~enclosed).any() and int(part.sum()) == size[o.index]:
            region |= o.mask
    return region


def _holder(parse: SceneParse, index: int) -> int:
    """The object that holds object ``index`` as one of its fragments (:func:`_fragment`), through fragments of
    fragments; ``index`` itself when none does."""
    kf = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * FRAGMENT_PX + 1, 2 * FRAGMENT_PX + 1))
    seen = {index}
    while True:
        part = parse.objects[index]
        up = next(
            (
                o.index
                for o in parse.objects  # largest first
                if o.index not in seen and o.n_pixels > part.n_pixels and _fragment(parse, o.mask, part, o.n_pixels, kf)
            ),
            None,
        )
        if up is None:
            return index
        seen.add(up)
        index = up


#: Thin structures above the table that no object holds and that reach out from an object belong to it: a whisk's
#: wires, whose depth the parser's flying-pixel filter drops (each wire is a pixel or two wide, against the table
#: behind it). A structure is a connected set of unclaimed pixels at least WIRE_MIN_HEIGHT_M above the table, no
#: pixel of it farther than WIRE_HALF_WIDTH_PX from its outline, touching the object's region and reaching at least
#: WIRE_REACH_PX beyond it. The ghost of table along an outline, which smoothed depth lifts, is thin too but hugs it.
WIRE_MIN_HEIGHT_M = 0.01
WIRE_HALF_WIDTH_PX = 2.5
WIRE_REACH_PX = 20.0


def _wires(frame: Frame, parse: SceneParse, region: np.ndarray) -> np.ndarray:
    """(H, W) bool the thin unclaimed structures that reach out from ``region`` (:data:`WIRE_REACH_PX`)."""
    out = np.zeros_like(region)
    if parse.normal is None or frame.depth is None:
        return out
    h = plane_heights(frame, parse.normal, parse.offset)
    with np.errstate(invalid="ignore"):
        cand = (parse.labels < 0) & (h > WIRE_MIN_HEIGHT_M) & (h < float(DEFAULT_PARSE["max_height"]))
    n, comp, stats, _ = cv2.connectedComponentsWithStats(cand.view(np.uint8), connectivity=8)
    touching = np.unique(comp[cv2.dilate(region.view(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & cand])
    far = None
    for c in touching[touching > 0]:
        x, y, w, hh = stats[c, :4]
        part = comp[y : y + hh, x : x + w] == c
        if cv2.distanceTransform(np.pad(part, 1).view(np.uint8), cv2.DIST_L2, 3).max() > WIRE_HALF_WIDTH_PX:
            continue
        if far is None:
            far = cv2.distanceTransform((~region).view(np.uint8), cv2.DIST_L2, 3)
        if float(far[y : y + hh, x : x + w][part].max()) >= WIRE_REACH_PX:
            out[y : y + hh, x : x + w] |= part
    return out


def object_region(frame: Frame, parse: SceneParse, index: int, also: tuple[int, ...] = ()) -> np.ndarray:
    """(H, W) bool the focus regions (:func:`focus_region`, on the frame's own depth) of object ``index`` and
    the parts ``also``, together, with the thin structures that reach out from them (:func:`_wires`)."""
    region = focus_region(parse, index, depth=frame.depth)
    for j in also:
        region |= focus_region(parse, j, depth=frame.depth)
    return region | _wires(frame, parse, region)


def focused(
    frame: Frame, parse: SceneParse, index: int, also: tuple[int, ...] = (), region: np.ndarray | None = None
) -> Frame:
    """The frame focused on object ``index`` (and the parts ``also``): their regions (``region`` when it is
    already known, from :func:`object_region`), the support plane, and their estimated depths filled."""
    depth = frame.depth
    if region is None:
        region = object_region(frame, parse, index, also)
    est = np.zeros_like(region)
    for j in (index, *also):
        est |= parse.objects[j].estimated
    if depth is not None and est.any():
        depth = depth.copy()
        depth[est] = parse.depth[est]
    return replace(frame, depth=depth, focus=region, support=_support(frame, parse))


def _choice(parse: SceneParse, index: int, how: str, **kw: Any) -> ObjectChoice:
    o = parse.objects[index]
    return ObjectChoice(
        index,
        how,
        o.center_px,
        o.bbox,
        n_objects=len(parse.objects),
        extent=o.extent,
        height=o.height,
        estimated=o.estimated,
        **kw,
    )


def _where(parse: SceneParse, uv: np.ndarray) -> str:
    k, d = parse.nearest_object(uv)
    if k is None:
        return "no object was found in the frame"
    c = parse.objects[k].center_px
    return f"the nearest object is #{k}, {d:.0f} px away (centre [{c[0]:.0f}, {c[1]:.0f}])"


def focus_reference(
    frame: Frame, keypoints: Mapping[str, np.ndarray], moved: dict[str, np.ndarray] | None = None
) -> tuple[Frame, ObjectChoice | None, dict[str, str]]:
    """Focus a reference on the object under its keypoints.

    A keypoint clicked on the object's outline, whose own pixel is the background behind it (its depth is
    past the object's, so the focus leaves it out), is moved to the nearest parsed pixel of the object, at most
    :data:`OUTLINE_SNAP_PX` away: a descriptor taken on the background matches the background's position. With
    ``moved`` given, the moves go there (``{name: (2,) [u, v]}``, for the caller to take the descriptors at)
    and into the choice's warnings.

    Returns:
        (the focused frame, the choice, ``{keypoint: reason}`` for keypoints off that object). RGB-only
        frames, and frames whose parse finds no object, come back unchanged with no choice.
    """
    if frame.depth is None or frame.focus is not None:
        return frame, None, {}
    parse = parse_scene(frame)
    if not parse.objects:
        return frame, None, {}
    kps = {n: np.asarray(uv, dtype=np.float64).reshape(2) for n, uv in keypoints.items()}
    k = parse.object_of_keypoints(kps)
    if k is None:  # no keypoint on a parsed object: the nearest object, when they all lie beside it
        near = [parse.nearest_object(uv) for uv in kps.values()]
        if near and all(j == near[0][0] and d <= FOCUS_MARGIN_PX for j, d in near):
            k = near[0][0]
    failures: dict[str, str] = {}
    on = {n: parse.object_at(uv) for n, uv in kps.items()}
    # Keypoints on other parts: the parser cut the clicked object in parts (a whisk's cage from its handle).
    parts = {o for o in on.values() if o is not None}
    if k is not None:
        # Clicks on a fragment (a handle the parser cut from its mug): the object is what holds it.
        held = k
        k = _holder(parse, k)
        parts.add(held)
    also = sorted(parts - {k})
    region = None if k is None else object_region(frame, parse, k, tuple(also))
    notes: list[str] = []
    for n, uv in kps.items():
        v, u = int(round(uv[1])), int(round(uv[0]))
        if moved is not None and on[n] is not None and region is not None and not region[v, u]:
            inside = nearest_in_window(np.isin(parse.labels, (k, *also)), (u, v), OUTLINE_SNAP_PX)
            if inside is not None and (inside[0] - u) ** 2 + (inside[1] - v) ** 2 <= OUTLINE_SNAP_PX**2:
                moved[n] = np.array(inside, dtype=np.float64)
                notes.append(
                    f"reference keypoint '{n}' at [{uv[0]:.0f}, {uv[1]:.0f}] is on the background just past the "
                    f"object's outline; its descriptor is taken at [{inside[0]:.0f}, {inside[1]:.0f}], on the object"
                )
        if on[n] is not None:
            continue
        if region is not None and region[v, u]:
            continue  # a low, thin part of the reference object, beside what the parser kept
        what = "has no depth and is off every object" if frame.depth[v, u] <= 0 else "is on the table or background"
        failures[n] = (
            f"reference keypoint '{n}' at [{uv[0]:.0f}, {uv[1]:.0f}] {what}; {_where(parse, uv)}: click on the object"
        )
    if k is None:
        return frame, None, failures
    warn = list(parse.warnings) + notes
    if also:
        warn.append(f"{frame.name}: the keypoints lie on {len(also) + 1} parsed parts; they are taken as one object")
    return focused(frame, parse, k, tuple(also), region), _choice(parse, k, "keypoints", warnings=warn), failures


def _size(extent: np.ndarray | None, height: float | None) -> np.ndarray | None:
    """An object's size for its signature: its three principal extents and its height above the support plane.

    The extents of the visible points change with the view (a can seen from above or from the side); the
    height of an object standing on the table does not, and it alone tells a soup can from a cereal box of the
    same colour: on the development pairs the target choice went from 17 to 20 of 24 with it.
    """
    if extent is None:
        return None
    return np.append(extent, height) if height is not None else np.asarray(extent)


def _signature(
    frame: Frame, mask: np.ndarray, size: np.ndarray | None, lab: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray | None]:
    """(colour histogram (:func:`~gta_core.features.appearance.colour_histogram`), size (:func:`_size`) or None)
    of an object's pixels.

    ``lab``: the frame's colour in Lab, when it is already converted (one conversion for a scene's objects).
    """
    if lab is None:
        lab = cv2.cvtColor(frame.color, cv2.COLOR_RGB2LAB)
    return colour_histogram(lab, mask), size


def _similarity(a: tuple[np.ndarray, np.ndarray | None], b: tuple[np.ndarray, np.ndarray | None]) -> float:
    col = float(a[0] @ b[0])
    if a[1] is None or b[1] is None:
        return col
    n = min(len(a[1]), len(b[1]))  # a size without its height compares extents only
    r = np.log(np.maximum(a[1][:n], 0.005) / np.maximum(b[1][:n], 0.005))
    size = float(np.exp(-0.5 * float(np.mean(r**2)) / SIZE_SIGMA**2))
    return W_COLOR * col + W_SIZE * size


def _height_apart(reference: float | None, height: float | None) -> bool:
    """Whether an object's height differs from the reference object's by more than :data:`HEIGHT_GATE` (False
    when either is unknown or not above the table)."""
    if reference is None or height is None or reference <= 0 or height <= 0:
        return False
    return abs(float(np.log(height / reference))) > float(np.log(HEIGHT_GATE))


def _holders_first(order: list[int], parse: SceneParse, scores: list[float]) -> list[int]:
    """Objects best first, each fragment (:func:`_fragment`) replaced by the object that holds it
    (:func:`_holder`), which takes the fragment's score when that is higher: the best match may be a whisk's cage
    that the parser cut from its handle, and the transfer needs the whole whisk. Only the first two places are
    resolved (the choice and its runner-up)."""
    out: list[int] = []
    for i in order:
        j = _holder(parse, i) if len(out) < 2 else i
        scores[j] = max(scores[j], scores[i])
        if j not in out:
            out.append(j)
    return out


def choose_target(
    reference: Frame,
    target: Frame,
    target_object: np.ndarray | list[float] | None = None,
    reference_choice: ObjectChoice | None = None,
) -> tuple[Frame, ObjectChoice | None]:
    """Focus a target on the object pointed at, or on the one that best matches the reference object.

    Args:
        reference: the (focused) reference frame; its focus is the reference object.
        target: the target RGB-D frame.
        target_object: optional ``[u, v]``, a pixel on the target object.
        reference_choice: the reference object (:func:`focus_reference`), for its size.

    Raises:
        GroundingError: ``target_object`` is not on an object of the target.
    """
    if target.depth is None or target.focus is not None:
        return target, None
    parse = parse_scene(target)
    if target_object is not None:
        uv = np.asarray(target_object, dtype=np.float64).reshape(2)
        if not (0 <= uv[0] <= target.width - 1 and 0 <= uv[1] <= target.height - 1):
            raise GroundingError(
                f"target object pixel [{uv[0]:g}, {uv[1]:g}] is outside the {target.width}x{target.height} target"
            )
        k = parse.object_at(uv, radius=6)
        if k is None:
            raise GroundingError(
                f"target object pixel [{uv[0]:.0f}, {uv[1]:.0f}] of {target.name} is not on an object; "
                f"{_where(parse, uv)}"
            )
        k = _holder(parse, k)  # a pixel on a mug's handle points at the mug
        return focused(target, parse, k), _choice(parse, k, "pointed", warnings=list(parse.warnings))
    if not parse.objects:
        return target, ObjectChoice(None, "whole frame", warnings=list(parse.warnings) or ["no object found"])
    if len(parse.objects) == 1:
        return focused(target, parse, 0), _choice(parse, 0, "only object", warnings=list(parse.warnings))
    ref_sig = None
    if reference.focus is not None:
        size = None if reference_choice is None else _size(reference_choice.extent, reference_choice.height)
        ref_sig = _signature(reference, standing_pixels(reference), size)
    if ref_sig is None:
        # An RGB-only reference without an object mask: the largest object.
        return focused(target, parse, 0), _choice(parse, 0, "largest object", warnings=list(parse.warnings))
    lab = cv2.cvtColor(target.color, cv2.COLOR_RGB2LAB)
    scores = [_similarity(ref_sig, _signature(target, o.mask, _size(o.extent, o.height), lab)) for o in parse.objects]
    ref_h = None if reference_choice is None else reference_choice.height
    apart = [_height_apart(ref_h, o.height) for o in parse.objects]
    if all(apart):  # nothing of the reference's height: the gate says nothing
        apart = [False] * len(apart)
    ranked = sorted(range(len(scores)), key=lambda i: (apart[i], -scores[i]))  # within the gate first, best first
    order = _holders_first(ranked, parse, scores)
    frames = {order[0]: focused(target, parse, order[0])}
    if reference.depth is not None and REFINE_TOP > 1 and W_SHAPE > 0:
        # Shape decides among the few best-looking objects: how well the reference object aligns onto each.
        from gta_core.features.registration import register_objects

        for i in order[:REFINE_TOP]:
            frames.setdefault(i, focused(target, parse, i))
            reg = register_objects(reference, frames[i], yaw_steps=6, iterations=15)
            scores[i] += W_SHAPE * (0.0 if reg is None else reg.quality)
        order = sorted(order[:REFINE_TOP], key=lambda i: -scores[i]) + order[REFINE_TOP:]
    best = order[0]
    if len(order) < 2:  # the other objects are all its fragments
        return frames[best], _choice(parse, best, "only object", warnings=list(parse.warnings))
    second = order[1]
    warnings = list(parse.warnings)
    if scores[best] - scores[second] < CLOSE_CALL:
        warnings.append(
            f"{target.name}: the target object is a close call (object #{best} scored {scores[best]:.3f}, "
            f"#{second} {scores[second]:.3f}); if #{best} is not the one, point at it (--target-object U,V, or a "
            "click on it in the app)"
        )
    passed = [i for i in order if apart[i] and scores[i] > scores[best]]
    if passed and not apart[best]:
        k = max(passed, key=lambda i: scores[i])
        warnings.append(
            f"{target.name}: object #{k} matched the reference object better by colour and size ({scores[k]:.3f}, "
            f"against {scores[best]:.3f}) but stands {parse.objects[k].height / ref_h:.2f} times its height, so "
            f"#{best} was taken; if #{k} is the one, point at it (--target-object U,V, or a click on it in the app)"
        )
    return frames[best], _choice(
        parse,
        best,
        "best match",
        score=float(scores[best]),
        runner_up=(second, float(scores[second])),
        warnings=warnings,
    )


__all__ = ["ObjectChoice", "choose_target", "focus_reference", "focused"]
