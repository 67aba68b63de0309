"""The eight synthetic object classes: names, keypoints, axes and the :class:`SynthObject` instance.

Keypoint names and axes per class (``KEYPOINT_NAMES``, ``AXIS_NAMES``):

- spatula, whisk: handle, neck, tip; tip_dir = unit(tip - neck), handle_dir = unit(neck - handle)
- pan: center, handle, rim; surface_normal (up), scrape_dir = unit(center - handle) in the bottom plane
- mug: handle, rim, center, bottom; up, pour_axis = unit(cross(up, rim - center))
- bowl: center, rim; up
- screw: head, tip; screw_axis = the shaft centreline's direction, head to tip
- screwdriver: handle, tip; shaft_dir = the centreline's direction, handle to tip
- plate_hole: hole, corner; hole_axis (up)

"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gta_core.errors import SynthError
from gta_core.synth.mesh import Part

CLASSES: tuple[str, ...] = ("spatula", "pan", "mug", "bowl", "whisk", "screw", "screwdriver", "plate_hole")

KEYPOINT_NAMES: dict[str, tuple[str, ...]] = {
    "spatula": ("handle", "neck", "tip"),
    "whisk": ("handle", "neck", "tip"),
    "pan": ("center", "handle", "rim"),
    "mug": ("handle", "rim", "center", "bottom"),
    "bowl": ("center", "rim"),
    "screw": ("head", "tip"),
    "screwdriver": ("handle", "tip"),
    "plate_hole": ("hole", "corner"),
}

AXIS_NAMES: dict[str, tuple[str, ...]] = {
    "spatula": ("tip_dir", "handle_dir"),
    "whisk": ("tip_dir", "handle_dir"),
    "pan": ("surface_normal", "scrape_dir"),
    "mug": ("up", "pour_axis"),
    "bowl": ("up",),
    "screw": ("screw_axis",),
    "screwdriver": ("shaft_dir",),
    "plate_hole": ("hole_axis",),
}

#: The keypoints a person annotates in a reference picture of the class: every keypoint, except the mug's
#: ``bottom`` (the inside of its base, hidden from most views and needed by no controller). The generator
#: redraws a reference's camera until all of them are visible (:func:`gta_core.synth.dataset.make_frame`).
REFERENCE_KEYPOINTS: dict[str, tuple[str, ...]] = {
    **KEYPOINT_NAMES,
    "mug": ("handle", "rim", "center"),
}

#: Tool-like classes lie at y in [+0.12, +0.25]; receiving classes at y in [-0.15, +0.02].
TOOL_CLASSES = frozenset({"spatula", "whisk", "mug", "screw", "screwdriver"})


@dataclass
class SynthObject:
    """One procedural object instance.

    Attributes:
        cls: the class name (one of ``CLASSES``).
        variant_seed: the seed that made it (same seed, same object).
        parts: the meshes with their materials, in the object frame (metres, z up, resting on z = 0).
        keypoints: name -> (3,) object-frame point in metres.
        on_surface: name -> whether the keypoint lies on the mesh surface (False only for
            the mug ``center`` and the plate ``hole``, which are centres of openings).
        params: the shape and colour parameters drawn for this instance (JSON-friendly).
        anchors: name -> (3,) object-frame anchor of each keypoint before it was snapped onto the
            surface. For the screw and the screwdriver these lie on the shaft's centreline, so the
            true shaft axes come from them (the snapped keypoints sit on the top surface, and a
            thick head or handle would tilt an axis through them by a few degrees).
    """

    cls: str
    variant_seed: int
    parts: list[Part]
    keypoints: dict[str, np.ndarray]
    on_surface: dict[str, bool]
    params: dict[str, Any] = field(default_factory=dict)
    anchors: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def vertices(self) -> np.ndarray:
        """(N, 3) all vertices, metres, object frame."""
        return np.concatenate([p.vertices for p in self.parts])

    def mesh(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All parts merged: vertices (N, 3), triangles (M, 3) int32, part index (M,) int32."""
        vs, fs, ids, off = [], [], [], 0
        for i, p in enumerate(self.parts):
            vs.append(p.vertices)
            fs.append(p.triangles + off)
            ids.append(np.full(len(p.triangles), i, dtype=np.int32))
            off += len(p.vertices)
        return np.concatenate(vs), np.concatenate(fs).astype(np.int32), np.concatenate(ids)

    def axes(self, T_world_object: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Ground-truth axes (unit (3,) vectors) from the keypoints, in the world frame of ``T_world_object``."""
        T = np.eye(4) if T_world_object is None else np.asarray(T_world_object, dtype=np.float64)
        kp = {n: T[:3, :3] @ p + T[:3, 3] for n, p in self.keypoints.items()}
        centre = {n: T[:3, :3] @ p + T[:3, 3] for n, p in self.anchors.items()} or None
        return axes_from_keypoints(self.cls, kp, up=T[:3, :3] @ np.array([0.0, 0.0, 1.0]), centreline=centre)

    def keypoints_world(self, T_world_object: np.ndarray) -> dict[str, np.ndarray]:
        T = np.asarray(T_world_object, dtype=np.float64)
        return {n: T[:3, :3] @ p + T[:3, 3] for n, p in self.keypoints.items()}

    def extent(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds (min (3,), max (3,)) in the object frame."""
        v = self.vertices
        return v.min(axis=0), v.max(axis=0)


def _unit(v: np.ndarray, what: str) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if not np.isfinite(n) or n < 1e-9:
        raise SynthError(f"synthetic ground truth: axis '{what}' is degenerate (zero length)")
    return v / n


def axes_from_keypoints(
    cls: str,
    kp: dict[str, np.ndarray],
    up: np.ndarray | None = None,
    centreline: dict[str, np.ndarray] | None = None,
) -> dict[str, np.ndarray]:
    """The class's ground-truth axes from its (world or object frame) keypoints; ``up`` is the object's up.

    ``centreline``: the keypoints' anchors on the shaft's centreline (:attr:`SynthObject.anchors`); when
    given, the screw's and the screwdriver's shaft axes are the centreline's direction (the physical
    axis), not the direction between the top-surface keypoints.
    """
    up = np.array([0.0, 0.0, 1.0]) if up is None else _unit(np.asarray(up, dtype=np.float64), "up")
    if centreline is not None and cls in ("screw", "screwdriver"):
        kp = {**kp, **centreline}
    if cls in ("spatula", "whisk"):
        return {
            "tip_dir": _unit(kp["tip"] - kp["neck"], "tip_dir"),
            "handle_dir": _unit(kp["neck"] - kp["handle"], "h"),
        }
    if cls == "pan":
        d = kp["center"] - kp["handle"]
        return {"surface_normal": up, "scrape_dir": _unit(d - np.dot(d, up) * up, "scrape_dir")}
    if cls == "mug":
        return {"up": up, "pour_axis": _unit(np.cross(up, kp["rim"] - kp["center"]), "pour_axis")}
    if cls == "bowl":
        return {"up": up}
    if cls == "screw":
        return {"screw_axis": _unit(kp["tip"] - kp["head"], "screw_axis")}
    if cls == "screwdriver":
        return {"shaft_dir": _unit(kp["tip"] - kp["handle"], "shaft_dir")}
    if cls == "plate_hole":
        return {"hole_axis": up}
    raise SynthError(f"unknown class '{cls}'; expected one of {', '.join(CLASSES)}")
