"""Correspondence: reference keypoints -> matched target pixels and 3D points.

The pipeline (the paper's recipe), one module per step:

1. :mod:`~gta_core.correspondence.heatmap`: :func:`reference_descriptors` averages the reference
   features over the 3x3 pixel window around each keypoint (bilinear samples, so RGB-only references
   work: no depth needed); :func:`cosine_heatmap` is the cosine similarity between each descriptor and
   the *bilinearly upsampled* target feature at every pixel, computed exactly from the grid without
   materialising upsampled features.
2. :mod:`~gta_core.correspondence.estimators`: an estimator turns a heatmap into a pixel and a 3D
   point (:data:`ESTIMATORS`: argmax, the paper's soft-argmax, GeoAware-SC's windowed soft-argmax,
   and their pixel-space variants) over the target's searched pixels (:class:`SearchSpace`).
3. :mod:`~gta_core.correspondence.matching`: :func:`match` matches many keypoints from one or
   several references in one call.
4. :mod:`~gta_core.correspondence.keypoint_transfer`: :func:`transfer` extracts the features,
   matches and lifts to 3D.

**Score.** ``Match.score`` is the peak cosine similarity over the searched pixels (in [-1, 1]).
``Match.spread`` is the soft-argmax spread in metres (the weighted RMS distance of the 3D points
from the estimate under ``softmax(sim / T)`` over the searched pixels; pixels when the target has no
depth). A match is ``low_confidence`` when ``score < min_score`` (default
:data:`LOW_CONFIDENCE_SCORE`) or, with depth, ``spread > max_spread`` (default
:data:`LOW_CONFIDENCE_SPREAD` metres).

**Masked pixels.** Pixels outside the search mask (no valid depth) get :data:`MASKED_VALUE` (-1,
the lowest cosine) in returned heatmaps, never NaN; estimators never pick them. A target pixel whose
interpolated feature is zero has cosine 0.
"""

from gta_core.correspondence.estimators import (
    ESTIMATORS,
    LOW_CONFIDENCE_SCORE,
    LOW_CONFIDENCE_SPREAD,
    SOFTMAX_CUTOFF,
    TEMPERATURE,
    Match,
    SearchSpace,
    clear_cache,
    estimate,
    prepare_search,
)
from gta_core.correspondence.heatmap import (
    MASKED_VALUE,
    PreparedTarget,
    cosine_heatmap,
    naive_cosine_heatmap,
    prepare_target,
    reference_descriptors,
)
from gta_core.correspondence.keypoint_transfer import Transfer, resolve_backbone, transfer, transfer_keypoints
from gta_core.correspondence.matching import (
    OPENING_RADIUS,
    OPENING_SUPPORT_HEIGHT,
    OPENING_WALL_GAP,
    SNAP_PX,
    KeypointSet,
    match,
    snap_to_valid,
)

__all__ = [
    "ESTIMATORS",
    "LOW_CONFIDENCE_SCORE",
    "LOW_CONFIDENCE_SPREAD",
    "MASKED_VALUE",
    "OPENING_RADIUS",
    "OPENING_SUPPORT_HEIGHT",
    "OPENING_WALL_GAP",
    "SNAP_PX",
    "SOFTMAX_CUTOFF",
    "TEMPERATURE",
    "KeypointSet",
    "Match",
    "PreparedTarget",
    "SearchSpace",
    "Transfer",
    "clear_cache",
    "cosine_heatmap",
    "estimate",
    "match",
    "naive_cosine_heatmap",
    "prepare_search",
    "prepare_target",
    "reference_descriptors",
    "resolve_backbone",
    "snap_to_valid",
    "transfer",
    "transfer_keypoints",
]
