"""The paper's evaluation protocol: grounded controllers against ground truth, per class and backbone.

The protocol (the paper's Figure B), on a dataset written by ``gta synth``:

- per class, every target frame (``role: target``) is paired with every reference frame
  (``role: reference``) of the same class: 9 targets x 6 references = 54 pairs with
  ``--variants 3 --configs 3 --references 6`` (:mod:`.protocol`);
- for each pair, the class's controllers, a lifted skill per class (``gta_core/protocol/<class>.yaml``,
  or a folder of the user's own with ``gta eval --skills DIR``), are grounded through
  :mod:`gta_core.skills` from the reference keypoints transferred to the target (features ->
  :func:`gta_core.correspondence.match` -> 3D points -> axes from keypoints or from the target's local
  geometry), and compared with the target's ground truth (``gt.json`` points and axes): positions in
  centimetres, axes in degrees (:mod:`.scoring`);
- the cross-object experiment grounds the spatula's controllers in spatula targets from *whisk*
  references (the two classes share keypoint names), next to the spatula references' own result.

:func:`run_eval` runs it all (:mod:`.run`: features cached per frame on disk, a worker pool, resumable
partial results, deterministic rows); :func:`write_summary` and :func:`write_plot` turn rows into the
Markdown tables and the Figure-B-like plot (:mod:`.report`).
"""

from gta_core.evaluation.protocol import (
    CLASS_ORDER,
    CROSS_OBJECT,
    PROTOCOL_DIR,
    ClassProtocol,
    FrameEntry,
    Pair,
    ScoredController,
    load_index,
    load_protocol,
    make_pairs,
    protocol_from_skill,
)
from gta_core.evaluation.report import summary_markdown, write_plot, write_summary
from gta_core.evaluation.run import (
    EvalConfig,
    EvalResult,
    FeatureStore,
    memoize_frame_work,
    per_frame_features,
    run_eval,
)
from gta_core.evaluation.scoring import (
    GOAL_POSITION_CM,
    GOAL_ROTATION_DEG,
    SUCCESS_POSITION_CM,
    SUCCESS_ROTATION_DEG,
    Stat,
    class_goals,
    controllers_for,
    evaluate_pair,
    failed_rows,
    ground_controller,
    noisy_clicks,
    pair_outcomes,
    percentile_with_failures,
    position_error_cm,
    recipe_floor,
    recipe_text,
    reference_keypoints,
    required_keypoints,
    rotation_error_deg,
    stat,
    success_rate,
    truth_controllers,
)

__all__ = [
    "CLASS_ORDER",
    "CROSS_OBJECT",
    "GOAL_POSITION_CM",
    "GOAL_ROTATION_DEG",
    "SUCCESS_POSITION_CM",
    "SUCCESS_ROTATION_DEG",
    "PROTOCOL_DIR",
    "ClassProtocol",
    "EvalConfig",
    "EvalResult",
    "FeatureStore",
    "FrameEntry",
    "Pair",
    "ScoredController",
    "Stat",
    "class_goals",
    "controllers_for",
    "evaluate_pair",
    "failed_rows",
    "ground_controller",
    "noisy_clicks",
    "pair_outcomes",
    "percentile_with_failures",
    "load_index",
    "load_protocol",
    "make_pairs",
    "memoize_frame_work",
    "per_frame_features",
    "protocol_from_skill",
    "position_error_cm",
    "recipe_floor",
    "recipe_text",
    "reference_keypoints",
    "required_keypoints",
    "rotation_error_deg",
    "run_eval",
    "stat",
    "success_rate",
    "summary_markdown",
    "truth_controllers",
    "write_plot",
    "write_summary",
]
