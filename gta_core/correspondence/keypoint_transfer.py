"""Keypoint transfer: reference frames and keypoints -> grounded target keypoints (features, match, lift)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gta_core.correspondence.estimators import Match
from gta_core.correspondence.matching import SNAP_PX, KeypointSet, match
from gta_core.correspondence.objects import ObjectChoice, choose_target, focus_reference
from gta_core.errors import GroundingError, KeypointsError
from gta_core.features.base import Backbone, FeatureMap, extract_pair_with_keypoints
from gta_core.features.geometry import DEFAULT_CONFIG as GEOMETRY_CONFIG
from gta_core.features.photo import photo_focus
from gta_core.grounding import GroundedKeypoint
from gta_core.scene import Frame

#: How far (pixels) a reference keypoint on the reference object may be moved to the nearest described cell.
OBJECT_SNAP_PX = 40.0


@dataclass
class Transfer:
    """Result of :func:`transfer`: the grounded keypoints and how they were obtained.

    Attributes:
        keypoints, matches: the keypoints that grounded.
        failures: ``{name: reason}`` of the keypoints that did not (never silently dropped).
        reference_objects: per reference, the object under its keypoints (None: RGB-only or unparsed).
        target_object: the target object the search was limited to, and why it was chosen.
        target: the target frame as matched (focused on the target object).
    """

    keypoints: dict[str, GroundedKeypoint]
    matches: dict[str, Match]
    backbone: str
    backbone_reason: str
    estimator: str
    failures: dict[str, str] = field(default_factory=dict)
    reference_objects: list[ObjectChoice | None] = field(default_factory=list)
    target_object: ObjectChoice | None = None
    target: Frame | None = None

    def objects_json(self) -> dict[str, Any]:
        """The reference and target objects, for the CLI's and the app's outputs."""
        return {
            "reference": [None if c is None else c.to_json() for c in self.reference_objects],
            "target": None if self.target_object is None else self.target_object.to_json(),
        }


@dataclass
class FocusedPair:
    """The frames of a transfer focused on their objects (:func:`focus_objects`).

    Attributes:
        references, keypoints: each reference focused on the object under its keypoints, and its keypoints
            (moved onto the object where a click lies just past its outline; those off it left out).
        target: the target focused on the target object.
        reference_objects, target_object: which objects, and why.
        failures: ``{name: reason}`` of the keypoints that no reference holds on its object.
    """

    references: list[Frame]
    keypoints: list[KeypointSet]
    target: Frame
    reference_objects: list[ObjectChoice | None]
    target_object: ObjectChoice | None
    failures: dict[str, str]

    @property
    def snap_px(self) -> float:
        """How far a reference keypoint may move to a described cell: :data:`OBJECT_SNAP_PX` when a reference
        was focused on an object, else :func:`match`'s default."""
        return OBJECT_SNAP_PX if any(c is not None for c in self.reference_objects) else SNAP_PX


def focus_objects(
    references: Sequence[Frame],
    keypoints: Sequence[KeypointSet],
    target: Frame,
    target_object: Sequence[float] | np.ndarray | None = None,
) -> FocusedPair:
    """The object step of :func:`transfer` (and of ``gta eval --objects``): each reference focused on the
    object under its keypoints (an RGB-only one on the object under them in its image), then the target on the
    object at ``target_object`` or the one that best matches the first reference object
    (:mod:`gta_core.correspondence.objects`).

    Raises:
        GroundingError: ``target_object`` is not on an object of the target.
    """
    failures: dict[str, str] = {}
    refs, kept, choices = [], [], []
    for ref, kps in zip(references, keypoints, strict=True):
        if ref.depth is None and ref.focus is None:  # an RGB-only object: the one under its keypoints
            ref = photo_focus(ref, kps, GEOMETRY_CONFIG)
        moved: dict[str, np.ndarray] = {}
        fref, choice, fails = focus_reference(ref, kps, moved)
        refs.append(fref)
        choices.append(choice)
        kept.append({n: moved.get(n, uv) for n, uv in kps.items() if n not in fails})
        for n, why in fails.items():
            failures.setdefault(n, why)
    first = next((i for i, c in enumerate(choices) if c is not None), 0)
    ftarget, tchoice = choose_target(refs[first], target, target_object, choices[first])
    for n in [n for n in failures if any(n in k for k in kept)]:
        failures.pop(n)  # another reference has it
    return FocusedPair(refs, kept, ftarget, choices, tchoice, failures)


def resolve_backbone(backbone: str | Backbone, **options: Any) -> tuple[Backbone, str, str]:
    """A backbone instance, its registry name, and why it was chosen (``auto`` explains itself)."""
    from gta_core.features.registry import get_backbone_with_reason

    if not isinstance(backbone, str):
        return backbone, str(getattr(backbone, "name", type(backbone).__name__)), "given"
    # The registry drops the neural-only options (weights_dir, device, ...) when auto falls back to geometry.
    bb, reason = get_backbone_with_reason(backbone, **options)
    name = str(getattr(bb, "registry_name", getattr(bb, "name", backbone))) if backbone == "auto" else backbone
    return bb, name, reason if backbone == "auto" else "asked for"


def transfer(
    reference: Frame | Sequence[Frame],
    keypoints: KeypointSet | Sequence[KeypointSet],
    target: Frame,
    backbone: str | Backbone = "auto",
    backbone_options: dict[str, Any] | None = None,
    target_object: Sequence[float] | np.ndarray | None = None,
    objects: bool = True,
    **kw: Any,
) -> Transfer:
    """Find the objects, extract features (``extract_pair`` per reference), :func:`match`, and lift to 3D.

    With ``objects`` (the default) every RGB-D frame is parsed into its objects
    (:mod:`gta_core.correspondence.objects`): each reference is focused on the object under its keypoints,
    and the target on the object at ``target_object`` (a pixel ``[u, v]`` on it) or else on the one that best
    matches the reference object. The search is limited to that object for every backbone. A keypoint that
    cannot be grounded (off the reference object, an all-zero descriptor) is listed in
    :attr:`Transfer.failures` and the others are still returned; only when none grounds is it an error.

    ``kw`` goes to :func:`match` (estimator, temperature, window, combine, ...). Points from the
    3-D soft-argmax estimators are the expectation itself; the others are lifted at their pixel,
    holes taking the nearest valid depth.

    Raises:
        GroundingError: the target has no depth, ``target_object`` is not on an object, or no keypoint
            grounds. KeypointsError: a keypoint is outside its reference.
    """
    if target.depth is None:
        raise GroundingError(f"{target.name}: the target needs depth to ground keypoints in 3D")
    refs = [reference] if isinstance(reference, Frame) else list(reference)
    kpss = [keypoints] if isinstance(keypoints, Mapping) else list(keypoints)
    if len(refs) != len(kpss):
        raise GroundingError(f"got {len(refs)} reference frames but {len(kpss)} keypoint sets")
    for ref, kps in zip(refs, kpss, strict=True):
        for n, uv in kps.items():
            if not ref.camera.in_image(np.asarray(uv, dtype=np.float64))[0]:
                raise KeypointsError(
                    f"{ref.name}: keypoint '{n}' at {np.asarray(uv).tolist()} is outside the "
                    f"{ref.width}x{ref.height} reference image"
                )
    bb, name, reason = resolve_backbone(backbone, **(backbone_options or {}))
    if not refs:
        raise GroundingError("transfer needs at least one reference frame")
    failures: dict[str, str] = {}
    choices: list[ObjectChoice | None] = []
    tchoice: ObjectChoice | None = None
    if objects:
        focus = focus_objects(refs, kpss, target, target_object)
        refs, kpss, target = focus.references, focus.keypoints, focus.target
        choices, tchoice, failures = focus.reference_objects, focus.target_object, focus.failures
        kw.setdefault("snap_px", focus.snap_px)
    elif target_object is not None:
        raise GroundingError("target_object needs object parsing (objects=True)")
    if not any(kpss):
        raise GroundingError("no keypoint could be matched: " + "; ".join(failures.values()))
    ref_fms: list[FeatureMap] = []
    tgt_fms: list[FeatureMap] = []
    for ref, kps in zip(refs, kpss, strict=True):
        rfm, tfm = extract_pair_with_keypoints(bb, ref, target, kps)
        ref_fms.append(rfm)
        tgt_fms.append(tfm)
    live = [i for i, k in enumerate(kpss) if k]
    match_fails: dict[str, str] = {}
    matches = match(
        [ref_fms[i] for i in live],
        [kpss[i] for i in live],
        [tgt_fms[i] for i in live] if len(live) > 1 else tgt_fms[live[0]],
        target,
        failures=match_fails,
        **kw,
    )
    failures.update(match_fails)
    if not matches:
        raise GroundingError("no keypoint could be matched: " + "; ".join(failures.values()))
    estimated = None if tchoice is None else tchoice.estimated
    for m in matches.values():
        if estimated is not None and m.point is not None:
            u, v = int(round(float(m.pixel[0]))), int(round(float(m.pixel[1])))
            if 0 <= v < target.height and 0 <= u < target.width and estimated[v, u]:
                m.lift = "estimated"  # a depth-less part: its point is the nearest valid surface along it
    grounded = {n: m.to_grounded() for n, m in matches.items()}
    return Transfer(
        grounded,
        matches,
        name,
        reason,
        str(kw.get("estimator", "soft-argmax")),
        failures,
        choices,
        tchoice,
        target,
    )


def transfer_keypoints(
    reference: Frame | Sequence[Frame],
    keypoints: KeypointSet | Sequence[KeypointSet],
    target: Frame,
    backbone: str | Backbone = "auto",
    **kw: Any,
) -> dict[str, GroundedKeypoint]:
    """Reference keypoints ``{name: (2,) [u, v]}`` -> grounded target keypoints (see :func:`transfer`)."""
    return transfer(reference, keypoints, target, backbone, **kw).keypoints
