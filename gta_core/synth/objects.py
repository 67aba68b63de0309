"""Procedural objects for the eight classes, with keypoints and axes in the object frame.

``make_object(cls, variant_seed)`` builds one instance: a list of :class:`Part` s
(triangles plus material), named keypoints on the surface, and the ground-truth
axes. The object frame has z up and the object resting on the plane z = 0 (the
table), with the footprint centred on the origin. Sizes are metres and realistic:
a spatula is about 28 cm long, a mug about 9 cm tall.

Keypoints are defined by an anchor and a snapping rule, then snapped onto the mesh:

- ``down``: the first surface hit by a ray straight down through the anchor (top surfaces);
- ``closest``: the closest surface point to the anchor;
- ``closest:<part>``: the closest point of the named part (the mug's ``handle``: the closest point of the
  whole mesh to its anchor above the handle's upper bend was the body's rim on about half the mugs);
- ``air``: left where it is; for the two keypoints that are not on a surface by
  definition (the mug's ``center`` of the opening and the plate's ``hole`` centre).

The classes' names, axes and the :class:`SynthObject` live in :mod:`gta_core.synth.classes`; the
builders in :mod:`gta_core.synth.tools` (tool-like classes) and :mod:`gta_core.synth.receivers`
(receiving classes), over the shared pieces of :mod:`gta_core.synth.parts`.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable

import numpy as np

from gta_core.errors import SynthError
from gta_core.synth.classes import (
    AXIS_NAMES,
    CLASSES,
    KEYPOINT_NAMES,
    REFERENCE_KEYPOINTS,
    TOOL_CLASSES,
    SynthObject,
    axes_from_keypoints,
)
from gta_core.synth.receivers import bowl, pan, plate_hole
from gta_core.synth.tools import mug, screw, screwdriver, spatula, whisk

_BUILDERS: dict[str, Callable[[np.random.Generator, int], SynthObject]] = {
    "spatula": spatula,
    "pan": pan,
    "mug": mug,
    "bowl": bowl,
    "whisk": whisk,
    "screw": screw,
    "screwdriver": screwdriver,
    "plate_hole": plate_hole,
}


def check_class(cls: str) -> str:
    """Return ``cls`` if it is a known class, else raise :class:`SynthError` listing the classes."""
    if cls not in _BUILDERS:
        raise SynthError(f"unknown class '{cls}'; expected one of: {', '.join(CLASSES)}")
    return cls


def class_seed(cls: str) -> int:
    """A stable per-class integer (independent of which classes are generated together)."""
    return zlib.crc32(cls.encode("utf-8"))


def make_object(cls: str, variant_seed: int) -> SynthObject:
    """Build one instance of ``cls``; the same ``(cls, variant_seed)`` always gives the same object.

    Raises:
        SynthError: for an unknown class.
    """
    check_class(cls)
    rng = np.random.default_rng([class_seed(cls), int(variant_seed) & 0xFFFFFFFF])
    obj = _BUILDERS[cls](rng, int(variant_seed))
    obj.params = {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in obj.params.items()}
    return obj


__all__ = [
    "AXIS_NAMES",
    "CLASSES",
    "KEYPOINT_NAMES",
    "REFERENCE_KEYPOINTS",
    "TOOL_CLASSES",
    "SynthObject",
    "axes_from_keypoints",
    "check_class",
    "class_seed",
    "make_object",
]
