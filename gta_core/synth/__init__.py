"""Synthetic RGB-D scenes with ground truth: procedural objects, a ray-cast renderer, datasets.

Public API (stable; other modules and the evaluation import these):

- ``make_object(cls, variant_seed) -> SynthObject``: one instance, with ``parts`` (meshes and
  materials), ``keypoints`` (object frame, metres), ``on_surface``, ``axes(T_world_object)``.
- ``render(objects, camera, look=None, with_depth=True, seed=0) -> Render``: ``frame``
  (a :class:`gta_core.scene.Frame`), ``instance`` mask, ``depth_true``, per-object ``keypoints``.
- ``orbit_camera(target, distance, elevation, azimuth, ...) -> Camera`` and
  ``d405_intrinsics(width, height)``.
- ``place_object(obj, rng) -> (4, 4)``: a resting pose in the class's table band, within reach.
- ``generate_dataset(out, classes, variants, configs, references, seed, ...) -> index dict``.

Conventions: world = robot base frame, z up, table z = 0; see ``objects`` for the
keypoint names and axes of each class, and ``render`` for the camera and depth models.
"""

from gta_core.errors import SynthError
from gta_core.synth.dataset import (
    generate_dataset,
    internet_look,
    make_frame,
    parse_classes,
    place_object,
    target_look,
    variant_seed,
)
from gta_core.synth.objects import (
    AXIS_NAMES,
    CLASSES,
    KEYPOINT_NAMES,
    REFERENCE_KEYPOINTS,
    TOOL_CLASSES,
    SynthObject,
    axes_from_keypoints,
    make_object,
)
from gta_core.synth.render import (
    DEPTH_SCALE,
    KeypointGT,
    Look,
    Render,
    SceneObject,
    d405_intrinsics,
    keypoint_truth,
    look_at,
    orbit_camera,
    render,
)

__all__ = [
    "AXIS_NAMES",
    "CLASSES",
    "DEPTH_SCALE",
    "KEYPOINT_NAMES",
    "REFERENCE_KEYPOINTS",
    "TOOL_CLASSES",
    "KeypointGT",
    "Look",
    "Render",
    "SceneObject",
    "SynthError",
    "SynthObject",
    "axes_from_keypoints",
    "d405_intrinsics",
    "generate_dataset",
    "internet_look",
    "keypoint_truth",
    "look_at",
    "make_frame",
    "make_object",
    "orbit_camera",
    "parse_classes",
    "place_object",
    "render",
    "target_look",
    "variant_seed",
]
