"""Synthetic datasets: placement, cameras, looks, and the frame-directory writer.

Layout written by :func:`generate_dataset` (and ``gta synth --out DIR``)::

    DIR/index.json
    DIR/<class>/target_v<i>_c<j>/   color.png depth.png camera.json gt.json mask.png
    DIR/<class>/reference_<k>/      color.png [depth.png] camera.json gt.json keypoints.json mask.png
    DIR/<class>/photo_<k>/          color.jpg keypoints.json     (each RGB-only reference as a photo)

Targets: ``variants`` instances x ``configs`` poses each, seen by a wrist-like camera
0.35-0.55 m away at 30-70 degrees elevation. References: ``references`` further
instances (never one of the targets'); the first ``ceil(references / 2)`` are RGB-D
in the target look, the rest are RGB-only "internet-style" pictures (studio backdrop,
other light, other distance, angle and focal length, no depth file). Each RGB-only reference is
also written as an internet *photo*, ``photo_<k>``: its picture cropped around its keypoints, scaled and
JPEG-encoded (:func:`gta_core.photos.photo_crop`), with no camera, no depth and no ground truth beside its
keypoints, as a reference found on the web comes (``photos=False`` leaves them out).

Everything is a pure function of ``seed``, the class name and the frame's indices,
so a class's frames do not depend on which other classes are generated with it, and
two runs write identical bytes.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from gta_core.errors import SynthError
from gta_core.io import atomic_write_bytes, write_json
from gta_core.scene import Camera, save_frame
from gta_core.synth.mesh import rigid, rot_z
from gta_core.synth.objects import (
    AXIS_NAMES,
    CLASSES,
    REFERENCE_KEYPOINTS,
    TOOL_CLASSES,
    SynthObject,
    check_class,
    make_object,
)
from gta_core.synth.render import Look, Render, SceneObject, keypoint_truth, orbit_camera, render

#: x range of object centres in front of the robot (m).
X_RANGE = (0.30, 0.50)
#: y band of object centres: tools on the left (+y), receivers on the right (-y).
TOOL_Y = (0.12, 0.25)
TARGET_Y = (-0.15, 0.02)
#: footprints stay on their side of this line, so a tool scene and a receiver scene compose without overlap.
SPLIT_Y = 0.07
#: GP4 shoulder (joint 2) position and the reach every keypoint must respect (m).
SHOULDER = np.array([0.0, 0.0, 0.33])
REACH = 0.55
#: Camera draws per frame (a reference keeps the one showing most keypoints), and the most draws a
#: reference may take to show every keypoint of :data:`REFERENCE_KEYPOINTS`.
REFERENCE_VIEWS = 30
REFERENCE_VIEW_TRIES = 400


def _rng(seed: int, *keys: Any) -> np.random.Generator:
    ent = [int(seed) & 0xFFFFFFFF] + [zlib.crc32(str(k).encode()) for k in keys]
    return np.random.default_rng(ent)


def variant_seed(seed: int, cls: str, role: str, index: int) -> int:
    """The object seed of target variant ``index`` or reference ``index`` (distinct instances)."""
    return int(_rng(seed, cls, role, index, "variant").integers(0, 2**31 - 1))


def place_object(obj: SynthObject, rng: np.random.Generator, tries: int = 400) -> np.ndarray:
    """A random resting pose (4, 4) T_world_object on the table for ``obj``.

    The centre is at x in :data:`X_RANGE` and y in the class's band, with a random yaw;
    the footprint stays on the class's side of :data:`SPLIT_Y` and every keypoint
    within :data:`REACH` of the GP4 shoulder.

    Raises:
        SynthError: if no pose satisfies the constraints (an object too large).
    """
    tool = obj.cls in TOOL_CLASSES
    band = TOOL_Y if tool else TARGET_Y
    v = obj.vertices
    hull = v[np.unique(np.round(v[:, :2], 3), axis=0, return_index=True)[1]][:, :2]
    kp = np.stack(list(obj.keypoints.values()))
    for _ in range(tries):
        yaw = rng.uniform(-np.pi, np.pi)
        x = rng.uniform(*X_RANGE)
        y = rng.uniform(*band)
        R = rot_z(yaw)
        fy = hull @ R[1, :2] + y
        if tool and fy.min() < SPLIT_Y + 0.005:
            continue
        if not tool and fy.max() > SPLIT_Y - 0.005:
            continue
        T = rigid(R, (x, y, 0.0))
        kw = kp @ R.T + T[:3, 3]
        if np.linalg.norm(kw - SHOULDER, axis=1).max() > REACH:
            continue
        return T
    raise SynthError(f"{obj.cls}: found no table pose within reach after {tries} tries")


def target_look(rng: np.random.Generator) -> Look:
    """The workbench look of targets and RGB-D references: a textured table, one lamp, shadows."""
    table = ["wood", "wood", "tiles", "cloth"][int(rng.integers(4))]
    h = rng.uniform(0.05, 0.11)
    import colorsys

    if table == "wood":
        c1 = colorsys.hsv_to_rgb(h, rng.uniform(0.35, 0.6), rng.uniform(0.45, 0.75))
        c2 = tuple(x * 0.7 for x in c1)
    elif table == "tiles":
        c1 = colorsys.hsv_to_rgb(rng.uniform(0, 1), rng.uniform(0.0, 0.25), rng.uniform(0.6, 0.85))
        c2 = tuple(x * rng.uniform(0.7, 0.9) for x in c1)
    else:
        c1 = colorsys.hsv_to_rgb(rng.uniform(0, 1), rng.uniform(0.2, 0.5), rng.uniform(0.35, 0.7))
        c2 = c1
    el, az = rng.uniform(np.radians(45), np.radians(80)), rng.uniform(-np.pi, np.pi)
    L = (np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el))
    return Look(
        light_dir=tuple(float(x) for x in L),
        light=float(rng.uniform(0.65, 0.9)),
        ambient=float(rng.uniform(0.25, 0.4)),
        table=table,
        table_color=tuple(float(x) for x in c1),
        table_color2=tuple(float(x) for x in c2),
        exposure=float(rng.uniform(0.9, 1.1)),
        extra={"style": "workbench"},
    )


def internet_look(rng: np.random.Generator) -> Look:
    """An "internet picture" look: a plain studio backdrop, bright soft light, weak shadows."""
    import colorsys

    c = colorsys.hsv_to_rgb(rng.uniform(0, 1), rng.uniform(0.0, 0.3), rng.uniform(0.75, 0.97))
    el, az = rng.uniform(np.radians(60), np.radians(88)), rng.uniform(-np.pi, np.pi)
    L = (np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el))
    return Look(
        light_dir=tuple(float(x) for x in L),
        light=float(rng.uniform(0.45, 0.6)),
        ambient=float(rng.uniform(0.5, 0.65)),
        shadows=bool(rng.random() < 0.5),
        table="plain",
        table_color=tuple(float(x) for x in c),
        table_color2=tuple(float(x) for x in c),
        background=tuple(float(x) for x in c),
        exposure=float(rng.uniform(1.0, 1.15)),
        color_noise=0.4,
        extra={"style": "internet"},
    )


@dataclass
class ViewParams:
    """How a camera was placed: metres and radians (azimuth 0 = from the robot's side)."""

    distance: float
    elevation: float
    azimuth: float
    roll: float
    fx_scale: float


def sample_view(rng: np.random.Generator, style: str, cls: str = "") -> ViewParams:
    """Camera placement for a ``style`` of "target", "reference" (RGB-D) or "internet".

    Wrist views are 0.35-0.55 m away at 30-70 degrees elevation (screws, 6-8 cm long,
    are looked at from 0.28-0.42 m, as a robot would do); internet pictures from
    0.45-0.7 m (0.3-0.45 m for screws) at 40-80 degrees with a longer focal length.
    """
    near = cls == "screw"
    if style == "internet":
        return ViewParams(
            float(rng.uniform(0.3, 0.45) if near else rng.uniform(0.45, 0.7)),
            float(rng.uniform(np.radians(40), np.radians(80))),
            float(rng.uniform(-np.pi, np.pi)),
            float(rng.uniform(-0.25, 0.25)),
            float(rng.uniform(1.0, 1.35)),
        )
    az = np.radians(50 if style == "target" else 70)
    return ViewParams(
        float(rng.uniform(0.28, 0.42) if near else rng.uniform(0.35, 0.55)),
        float(rng.uniform(np.radians(30), np.radians(70))),
        float(rng.uniform(-az, az)),
        float(rng.uniform(-0.15, 0.15)),
        1.0,
    )


def _view_target(obj: SynthObject, pose: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    lo, hi = obj.extent()
    c = (lo + hi) / 2
    c[2] = min(c[2], 0.04)
    return pose[:3, :3] @ c + pose[:3, 3] + rng.normal(0, 0.01, 3) * [1, 1, 0.3]


@dataclass
class SynthFrame:
    """One generated frame: the rendering, its scene and what was written."""

    render: Render
    scene: SceneObject
    gt: dict[str, Any]


def make_frame(
    cls: str,
    role: str,
    variant: int,
    config: int,
    obj_seed: int,
    rng: np.random.Generator,
    with_depth: bool,
    style: str,
    width: int = 640,
    height: int = 480,
) -> SynthFrame:
    """Place, light and render one frame of one object; returns the render and its gt.json dict."""
    obj = make_object(cls, obj_seed)
    pose = place_object(obj, rng)
    look = internet_look(rng) if style == "internet" else target_look(rng)
    so = SceneObject(obj, pose)
    # Targets take the first view that frames the object. References are annotated by a person, who picks a
    # view that shows the parts: the one of the first REFERENCE_VIEWS draws that shows most keypoints, and
    # when that one still hides a keypoint the class's references need (REFERENCE_KEYPOINTS), further draws
    # until one shows them all.
    need = REFERENCE_KEYPOINTS[cls] if role == "reference" else ()
    best: tuple[tuple[bool, int], Camera, ViewParams] | None = None
    for i in range(REFERENCE_VIEW_TRIES if need else REFERENCE_VIEWS):
        if i >= REFERENCE_VIEWS and best is not None and best[0][0]:
            break
        view = sample_view(rng, style, cls)
        target = _view_target(obj, pose, rng)
        cam = orbit_camera(target, view.distance, view.elevation, view.azimuth, view.roll, width, height, view.fx_scale)
        if not _object_in_view(obj, pose, cam):
            continue
        vis = {n for n, g in keypoint_truth(so, cam).items() if g.visible} if need else set()
        score = (all(n in vis for n in need), len(vis))
        if best is None or score > best[0]:
            best = (score, cam, view)
        if not need or len(vis) == len(obj.keypoints):
            break
    if best is None:
        raise SynthError(f"{cls}: found no camera that frames the object (image {width}x{height} too small?)")
    if need and not best[0][0]:
        raise SynthError(
            f"{cls}: no reference view in {REFERENCE_VIEW_TRIES} draws shows every keypoint ({', '.join(need)})"
        )
    _, cam, view = best
    r = render([so], cam, look, with_depth=with_depth, seed=int(rng.integers(0, 2**31 - 1)), name=f"{cls}")
    gt = ground_truth(so, r, **{"class": cls, "role": role, "variant": variant, "config": config})
    gt["view"] = {
        "distance": view.distance,
        "elevation_deg": float(np.degrees(view.elevation)),
        "azimuth_deg": float(np.degrees(view.azimuth)),
        "style": style,
    }
    return SynthFrame(r, so, gt)


def _object_in_view(obj: SynthObject, pose: np.ndarray, cam: Camera) -> bool:
    v = obj.vertices[:: max(1, len(obj.vertices) // 400)]
    uv, z = cam.project(v @ pose[:3, :3].T + pose[:3, 3])
    margin = 8
    inside = (
        (uv[:, 0] > margin) & (uv[:, 0] < cam.width - margin) & (uv[:, 1] > margin) & (uv[:, 1] < cam.height - margin)
    )
    return bool((z > 0).all() and inside.mean() > 0.97)


def ground_truth(so: SceneObject, r: Render, **meta: Any) -> dict[str, Any]:
    """The gt.json dict of a one-object render (a superset of the keypoints-file contract)."""
    kps = {
        n: {
            "pixel": [float(g.pixel[0]), float(g.pixel[1])],
            "point": g.point.tolist(),
            "visible": g.visible,
            "on_surface": g.on_surface,
            "depth": g.z,
        }
        for n, g in r.keypoints[0].items()
    }
    axes = so.obj.axes(so.pose)
    return {
        "keypoints": kps,
        **meta,
        "axes": {n: axes[n].tolist() for n in AXIS_NAMES[so.obj.cls]},
        "object_pose": np.asarray(so.pose).tolist(),
        "object_seed": so.obj.variant_seed,
        "object_params": so.obj.params,
        "has_depth": r.frame.depth is not None,
        "mask": "mask.png",
        "keypoints_object": {n: p.tolist() for n, p in so.obj.keypoints.items()},
    }


def write_frame(sf: SynthFrame, path: Path, reference: bool) -> None:
    """Write a frame directory: colour, depth (if any), camera.json, gt.json, mask.png (+ keypoints.json)."""
    save_frame(sf.render.frame, path)
    mask = (sf.render.instance > 0).astype(np.uint8) * 255
    ok, png = cv2.imencode(".png", mask)
    atomic_write_bytes(path / "mask.png", png.tobytes())
    write_json(path / "gt.json", sf.gt)
    if reference:
        vis = {n: {"pixel": k["pixel"]} for n, k in sf.gt["keypoints"].items() if k["visible"]}
        write_json(path / "keypoints.json", {"keypoints": vis, "class": sf.gt["class"]})


def write_photo(sf: SynthFrame, path: Path) -> None:
    """Write a reference as a photo directory: ``color.jpg`` (cropped around its keypoints, scaled) and keypoints."""
    from gta_core.photos import photo_crop

    vis = {n: tuple(k["pixel"]) for n, k in sf.gt["keypoints"].items() if k["visible"]}
    jpg, kps = photo_crop(sf.render.frame.color, vis)
    path.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path / "color.jpg", jpg)
    write_json(
        path / "keypoints.json",
        {"keypoints": {n: {"pixel": [float(u), float(v)]} for n, (u, v) in kps.items()}, "class": sf.gt["class"]},
    )


def _positive(name: str, n: int, lo: int = 1) -> int:
    if not isinstance(n, (int, np.integer)) or n < lo or n > 1000:
        raise SynthError(f"--{name} must be an integer from {lo} to 1000, got {n!r}")
    return int(n)


def parse_classes(spec: str | Sequence[str] | None) -> list[str]:
    """'a,b' or a list -> validated class names in the given order (None: all classes)."""
    if spec is None:
        return list(CLASSES)
    names = [s.strip() for s in spec.split(",")] if isinstance(spec, str) else [str(s).strip() for s in spec]
    names = [n for n in names if n]
    if not names:
        raise SynthError(f"--classes is empty; give a comma-separated list from: {', '.join(CLASSES)}")
    for n in names:
        check_class(n)
    return list(dict.fromkeys(names))


def generate_dataset(
    out: str | Path,
    classes: str | Sequence[str] | None = None,
    variants: int = 3,
    configs: int = 3,
    references: int = 6,
    seed: int = 0,
    width: int = 640,
    height: int = 480,
    progress: bool = True,
    photos: bool = True,
) -> dict[str, Any]:
    """Generate a dataset under ``out`` and return the index.json dict.

    Args:
        out: output folder (created; existing frames with the same names are overwritten).
        classes: class names ("mug,spatula" or a list); None for all eight.
        variants, configs: targets per class = variants x configs.
        references: references per class; the first ceil(n / 2) have depth.
        seed: everything is a pure function of it.
        width, height: image size (the default 640x480 is the D405-like wrist camera).
        progress: show a tqdm bar on stderr.
        photos: also write each RGB-only reference as a pose-free photo (``<class>/photo_<k>``).

    Raises:
        SynthError: on an unknown class, a bad count or an image size out of range.
    """
    names = parse_classes(classes)
    variants = _positive("variants", variants)
    configs = _positive("configs", configs)
    references = _positive("references", references, lo=0)
    if not (64 <= int(width) <= 4096 and 48 <= int(height) <= 4096):
        raise SynthError(f"--width/--height must be within 64..4096 x 48..4096, got {width}x{height}")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise SynthError(f"{out}: exists and is not a folder")
    jobs = []
    for cls in names:
        for v in range(variants):
            for c in range(configs):
                jobs.append((cls, "target", v, c, None))
        for k in range(references):
            jobs.append((cls, "reference", variants + k, 0, k))
    from tqdm import tqdm

    frames = []
    n_depth_refs = (references + 1) // 2
    for cls, role, v, c, k in tqdm(jobs, desc="gta synth", unit="frame", disable=not progress):
        if role == "target":
            rel = f"{cls}/target_v{v}_c{c}"
            obj_seed = variant_seed(seed, cls, "target", v)
            rng = _rng(seed, cls, "target", v, c)
            has_depth, style = True, "target"
        else:
            rel = f"{cls}/reference_{k}"
            obj_seed = variant_seed(seed, cls, "reference", k)
            rng = _rng(seed, cls, "reference", k)
            has_depth = k < n_depth_refs
            style = "reference" if has_depth else "internet"
        sf = make_frame(cls, role, v, c, obj_seed, rng, has_depth, style, width, height)
        sf.gt["seed"] = int(seed)
        write_frame(sf, out / rel, reference=role == "reference")
        frames.append(
            {"path": rel, "class": cls, "role": role, "has_depth": has_depth, "variant": v, "config": c, "style": style}
        )
        if photos and role == "reference" and not has_depth:
            photo_rel = f"{cls}/photo_{k}"
            write_photo(sf, out / photo_rel)
            frames.append(
                {"path": photo_rel, "class": cls, "role": "reference", "has_depth": False, "photo": True}
                | {"variant": v, "config": c, "style": "photo"}
            )
    index = {
        "version": 1,
        "seed": int(seed),
        "classes": names,
        "variants": variants,
        "configs": configs,
        "references": references,
        "width": int(width),
        "height": int(height),
        "frames": frames,
    }
    write_json(out / "index.json", index)
    return index
