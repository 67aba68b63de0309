"""`gta ground`: transfer reference keypoints to a target frame and ground them in 3D.

    gta ground --reference DIR --keypoints FILE --target DIR [--backbone NAME] [--estimator NAME] [--out FILE]
    gta ground --task FILE [--target DIR ...] [--backbone NAME] [--out FILE]

Writes (``--out``, else stdout only prints the table)::

    {"keypoints": {name: {"pixel": [u, v], "point": [x, y, z], "score": s, "low_confidence": b, ...}},
     "backbone": NAME, "backbone_reason": why, "estimator": ..., "reference": DIR, "target": DIR}

Points are world metres. With ``--task``, the task's references are grounded on the targets and the
grounded axes and controllers are written too. ``--reference`` and ``--keypoints`` may be repeated (in
pairs) to match with several references.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from app.cli_args import parse_pixel, parse_target_objects, parse_targets, warn_auto_fallback
from gta_core.correspondence import ESTIMATORS
from gta_core.errors import GTAError
from gta_core.features.registry import NAMES


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--reference", action="append", metavar="DIR", help="reference frame directory (repeatable)")
    p.add_argument(
        "--keypoints", action="append", metavar="FILE", help="keypoints file for the reference (one per --reference)"
    )
    p.add_argument("--target", action="append", metavar="DIR", help="target RGB-D frame directory")
    p.add_argument("--backbone", default="auto", choices=NAMES, help="feature backbone (default: auto)")
    p.add_argument("--estimator", default="soft-argmax", choices=ESTIMATORS, help="match estimator")
    p.add_argument("--temperature", type=float, default=0.01, help="soft-argmax temperature (default 0.01)")
    p.add_argument("--window", type=int, default=5, help="windowed estimators: +- grid cells (default 5)")
    p.add_argument("--combine", default="mean", choices=("mean", "max"), help="several references: how to combine")
    p.add_argument("--out", metavar="FILE", help="write the grounding JSON here")
    p.add_argument("--task", metavar="FILE", help="ground a whole task (YAML): axes and controllers too")
    p.add_argument(
        "--target-object",
        action="append",
        metavar="U,V",
        help="a pixel on the target object in a scene of several (default: the best match to the reference "
        "object); with --task, OBJECT=U,V (repeatable)",
    )
    p.add_argument("--strict", action="store_true", help="exit 2 when any keypoint does not ground")


def _fail(msg: str) -> GTAError:
    return GTAError(f"gta ground: {msg}")


def run(args: argparse.Namespace) -> int:
    if args.task:
        return _run_task(args)
    refs, kps_files, targets = args.reference or [], args.keypoints or [], args.target or []
    if not refs:
        raise _fail("--reference DIR is required (or --task FILE)")
    if not kps_files:
        raise _fail("--keypoints FILE is required (the reference's keypoints)")
    if len(refs) != len(kps_files):
        raise _fail(f"give one --keypoints per --reference: got {len(refs)} references and {len(kps_files)} files")
    if len(targets) != 1:
        raise _fail(f"give exactly one --target DIR (got {len(targets)})")
    if args.window < 0:
        raise _fail(f"--window must be >= 0 grid cells, got {args.window}")
    if not args.temperature > 0:
        raise _fail(f"--temperature must be positive, got {args.temperature}")

    from gta_core.correspondence import transfer
    from gta_core.scene import load_frame, load_keypoints

    if len(args.target_object or []) > 1:
        raise _fail("give one --target-object U,V (a pixel on the target object)")
    pick = parse_pixel(args.target_object[0]) if args.target_object else None
    ref_frames = [load_frame(r) for r in refs]
    kps = [load_keypoints(f, camera=fr.camera) for f, fr in zip(kps_files, ref_frames, strict=True)]
    target = load_frame(targets[0])
    if target.depth is None:
        raise _fail(f"{targets[0]}: the target has no depth.png/depth.npy; grounding in 3D needs an RGB-D target")
    result = transfer(
        ref_frames,
        kps,
        target,
        backbone=args.backbone,
        estimator=args.estimator,
        temperature=args.temperature,
        window=args.window,
        combine=args.combine,
        target_object=pick,
    )
    warn_auto_fallback(args.backbone, result.backbone, result.backbone_reason)
    if result.failures and args.strict:
        name, why = next(iter(result.failures.items()))
        more = f" (and {len(result.failures) - 1} more)" if len(result.failures) > 1 else ""
        raise _fail(f"--strict: keypoint '{name}' did not ground{more}: {why}")
    doc: dict[str, Any] = {
        "keypoints": {n: _kp_json(result.matches[n]) for n in result.keypoints},
        "failed": dict(result.failures),
        "objects": result.objects_json(),
        "backbone": result.backbone,
        "backbone_reason": result.backbone_reason,
        "estimator": args.estimator,
        "temperature": args.temperature,
        "reference": refs[0] if len(refs) == 1 else refs,
        "keypoints_file": kps_files[0] if len(kps_files) == 1 else kps_files,
        "target": targets[0],
    }
    _print_table(doc["keypoints"], result.backbone, args.estimator)
    _print_objects(result)
    t = result.target_object
    for w in [] if t is None else t.warnings:
        sys.stderr.write(f"warning: {w}\n")
    for name, why in result.failures.items():
        sys.stderr.write(f"warning: keypoint '{name}' did not ground: {why}\n")
    if args.out:
        from gta_core.io import write_json

        write_json(Path(args.out), doc)
        print(f"wrote {args.out}")
    return 0


def _print_objects(result: Any) -> None:
    t = result.target_object
    if t is None or t.index is None:
        return
    line = f"target object: #{t.index} of {t.n_objects} ({t.how}"
    if t.score is not None:
        line += f", score {t.score:.3f}"
    if t.runner_up is not None:
        line += f"; runner-up #{t.runner_up[0]} at {t.runner_up[1]:.3f}"
    print(line + f"), centre [{t.center_px[0]:.0f}, {t.center_px[1]:.0f}]")


def _kp_json(m: Any) -> dict[str, Any]:
    return {
        "pixel": [round(float(x), 3) for x in m.pixel],
        "point": [round(float(x), 6) for x in m.point],
        "score": round(float(m.score), 6),
        "low_confidence": bool(m.low_confidence),
        "spread": round(float(m.spread), 6),
        "estimated": m.lift == "estimated",
    }


def _print_table(kps: dict[str, dict[str, Any]], backbone: str, estimator: str) -> None:
    print(f"backbone: {backbone}   estimator: {estimator}")
    print(f"{'keypoint':<20} {'pixel [u, v]':>16} {'point [x, y, z] (m)':>28} {'score':>7}  flag")
    for name, k in kps.items():
        u, v = k["pixel"]
        x, y, z = k["point"]
        flag = "LOW" if k["low_confidence"] else ""
        print(f"{name:<20} {u:>7.1f} {v:>7.1f}  {x:>8.4f} {y:>8.4f} {z:>8.4f}  {k['score']:>7.3f}  {flag}")


def _run_task(args: argparse.Namespace) -> int:
    from gta_core.skills.tasks import ground_task, load_task

    if args.reference or args.keypoints:
        raise _fail("--task brings its own references; drop --reference/--keypoints")
    task = load_task(Path(args.task))
    targets = parse_targets(list(args.target or []), list(task.objects), str(args.task))
    picks = parse_target_objects(list(args.target_object or []), list(task.objects), str(args.task))
    grounded = ground_task(
        task,
        targets=targets or None,
        backbone=args.backbone,
        progress=False,
        target_objects=picks or None,
        estimator=args.estimator,
        temperature=args.temperature,
        window=args.window,
    )
    warn_auto_fallback(args.backbone, grounded.backbone, grounded.backbone_reason)
    full = grounded.to_json()
    keypoints: dict[str, Any] = {}
    axes: dict[str, Any] = {}
    frames: dict[str, Any] = {}
    for oname, obj in full["objects"].items():
        frames[oname] = obj.get("frame_path") or obj.get("frame")
        for kn, kp in obj["keypoints"].items():
            keypoints[f"{oname}.{kn}"] = {k: v for k, v in kp.items() if k != "name"}
        for an, ax in obj["axes"].items():
            axes[an if "." in an else f"{oname}.{an}"] = ax
    for an, ax in full.get("world_axes", {}).items():
        axes.setdefault(an, ax)
    doc: dict[str, Any] = {
        "keypoints": keypoints,
        "axes": axes,
        "steps": full["steps"],
        "warnings": full.get("warnings", []),
        "backbone": grounded.backbone,
        "backbone_reason": grounded.backbone_reason,
        "estimator": args.estimator,
        "temperature": args.temperature,
        "task": args.task,
        "targets": frames,
    }
    _print_table(keypoints, grounded.backbone, args.estimator)
    for name, ax in axes.items():
        vec = ", ".join(f"{x:+.3f}" for x in ax["vector"])
        print(f"axis {name:<28} [{vec}]  {ax.get('provenance', '')}")
    print(grounded.summary_text())
    for w in doc["warnings"]:
        sys.stderr.write(f"warning: {w}\n")
    if args.out:
        from gta_core.io import write_json

        write_json(Path(args.out), doc)
        print(f"wrote {args.out}")
    return 0
