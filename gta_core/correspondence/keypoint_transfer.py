"""Keypoint transfer: reference frames and keypoints -> grounded target keypoints (features, match, lift)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from gta_core.correspondence.estimators import Match
from gta_core.correspondence.matching import KeypointSet, match
from gta_core.errors import GroundingError, KeypointsError
from gta_core.features.base import Backbone, FeatureMap
from gta_core.grounding import GroundedKeypoint
from gta_core.scene import Frame


@dataclass
class Transfer:
    """Result of :func:`transfer`: the grounded keypoints and how they were obtained."""

    keypoints: dict[str, GroundedKeypoint]
    matches: dict[str, Match]
    backbone: str
    backbone_reason: str
    estimator: str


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
    **kw: Any,
) -> Transfer:
    """Extract features (``extract_pair`` per reference), :func:`match`, and lift to 3D.

    ``kw`` goes to :func:`match` (estimator, temperature, window, combine, ...). Points from the
    3-D soft-argmax estimators are the expectation itself; the others are lifted at their pixel,
    holes taking the nearest valid depth.

    Raises:
        GroundingError: the target has no depth; KeypointsError: a keypoint is outside its reference.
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
    ref_fms: list[FeatureMap] = []
    tgt_fms: list[FeatureMap] = []
    for ref, kps in zip(refs, kpss, strict=True):
        # A backbone that can use the reference keypoints (the geometry backbone, to segment a photo's object) says so.
        hint = getattr(bb.extract_pair, "accepts_keypoints", False)
        rfm, tfm = bb.extract_pair(ref, target, keypoints=kps) if hint else bb.extract_pair(ref, target)
        ref_fms.append(rfm)
        tgt_fms.append(tfm)
    matches = match(ref_fms, kpss, tgt_fms if len(tgt_fms) > 1 else tgt_fms[0], target, **kw)
    grounded = {n: m.to_grounded() for n, m in matches.items()}
    return Transfer(grounded, matches, name, reason, str(kw.get("estimator", "soft-argmax")))


def transfer_keypoints(
    reference: Frame | Sequence[Frame],
    keypoints: KeypointSet | Sequence[KeypointSet],
    target: Frame,
    backbone: str | Backbone = "auto",
    **kw: Any,
) -> dict[str, GroundedKeypoint]:
    """Reference keypoints ``{name: (2,) [u, v]}`` -> grounded target keypoints (see :func:`transfer`)."""
    return transfer(reference, keypoints, target, backbone, **kw).keypoints
