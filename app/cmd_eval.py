"""`gta eval`: rerun the paper's evaluation protocol on a synthetic dataset, or score annotated real pairs.

Example::

    gta synth --out /tmp/gta-eval --variants 3 --configs 3 --references 6 --seed 0
    gta eval --data /tmp/gta-eval --backbones geometry --out docs/results
    gta eval --pairs docs/realdata/dev_pairs.json --backbone geometry --out /tmp/gta-realpairs

Writes ``results.json`` (one row per pair and controller), ``eval_summary.md`` (median and IQR per
class x controller type x backbone, overall, depth vs RGB-only references, the cross-object table),
``eval.png`` (error distributions per class) and ``recipe_floor.json`` (each axis recipe applied to the
targets' true keypoints: the rotation error left with a perfect transfer). Finished pairs and per-frame
features are kept in ``OUT/.eval_state/``, so an interrupted run resumes where it stopped.

Each class's controllers are a lifted skill (``gta_core/protocol/<class>.yaml``); ``--skills DIR``
evaluates one's own definitions instead (``DIR/<class>.yaml`` for every class evaluated).
With ``--pairs`` it scores annotated real pairs instead (see :mod:`gta_core.evaluation.real_pairs`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from gta_core.errors import GTAError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", default=None, help="dataset folder written by `gta synth` (index.json at its root)")
    p.add_argument(
        "--pairs", default=None, help="annotated real pairs file (the format of docs/realdata/dev_pairs.json)"
    )
    p.add_argument("--frames", default=None, help="with --pairs: the frames folder (default: the file's frames_root)")
    p.add_argument("--backbone", default="auto", help="with --pairs: the backbone to score (default auto)")
    p.add_argument(
        "--backbones",
        default="geometry",
        help="comma-separated backbones: geometry, dinov2, sd, sd-dino (missing weights: skipped with a note)",
    )
    p.add_argument("--classes", default=None, help="comma-separated classes (default: every class in the index)")
    p.add_argument("--estimator", default="soft-argmax", help="match estimator (default: soft-argmax, the paper's)")
    p.add_argument("--temperature", type=float, default=0.01, help="soft-argmax temperature (default 0.01)")
    p.add_argument(
        "--skills",
        default=None,
        help="folder of skill definitions, one <class>.yaml per class (default: the shipped gta_core/protocol)",
    )
    p.add_argument(
        "--click-noise",
        type=float,
        default=2.0,
        help="std. dev. (px) of the seeded Gaussian added to each reference click, as a person clicks "
        "(default 2; 0: the exact annotated pixels)",
    )
    p.add_argument("--click-seed", type=int, default=0, help="seed of the click noise (default 0)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--cache-dir", default=None, help="feature cache folder (default OUT/.eval_state/features)")
    p.add_argument("--no-cross", action="store_true", help="skip the whisk->spatula cross-object experiment")
    p.add_argument("--fresh", action="store_true", help="ignore finished pairs from an earlier run")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _csv(s: str | None) -> list[str] | None:
    if s is None:
        return None
    items = [x.strip() for x in s.split(",") if x.strip()]
    return items or None


def run(args: argparse.Namespace) -> int:
    if args.pairs is not None:
        return run_pairs(args)
    if args.data is None:
        raise GTAError("give --data DIR (a synthetic dataset) or --pairs FILE (annotated real pairs)")
    from gta_core.evaluation import EvalConfig, class_goals, run_eval

    if args.workers < 1:
        raise GTAError(f"--workers must be at least 1, got {args.workers}")
    if not (args.temperature > 0):
        raise GTAError(f"--temperature must be positive, got {args.temperature}")
    if not (args.click_noise >= 0):
        raise GTAError(f"--click-noise must be 0 or more pixels, got {args.click_noise}")
    skills = None
    if args.skills is not None:
        if not Path(args.skills).is_dir():
            raise GTAError(f"--skills: {args.skills} is not a folder (one <class>.yaml per class)")
        skills = str(Path(args.skills).resolve())
    backbones = _csv(args.backbones)
    if not backbones:
        raise GTAError("--backbones: give at least one backbone name, e.g. geometry")
    res = run_eval(
        args.data,
        args.out,
        backbones=backbones,
        classes=_csv(args.classes),
        config=EvalConfig(
            estimator=args.estimator,
            temperature=args.temperature,
            skills=skills,
            click_noise_px=args.click_noise,
            click_seed=args.click_seed,
        ),
        workers=args.workers,
        cache_dir=args.cache_dir,
        cross_object=not args.no_cross,
        fresh=args.fresh,
        progress=not args.no_progress,
    )
    for b in res.backbones_run:
        goals = class_goals(res.rows, b)
        met = sum(1 for *_, ok in goals.values() if ok)
        print(f"{b}: goal met for {met} of {len(goals)} classes ({res.seconds.get(b, 0):.0f} s)")
        for c, (sp, sr, ok) in goals.items():
            print(f"  {c:12s} position {sp.cell()} cm   rotation {sr.cell()} deg   {'ok' if ok else 'MISSED'}")
    if not res.backbones_run:
        raise GTAError("no backbone could run: " + "; ".join(res.notes))
    for k, v in res.paths.items():
        print(f"wrote {k}: {v}")
    return 0


def run_pairs(args: argparse.Namespace) -> int:
    """``gta eval --pairs FILE``: the transfer and the identity baseline on annotated real pairs."""
    from app.cli_args import warn_auto_fallback
    from gta_core.evaluation.real_pairs import evaluate_pairs, method_table

    if args.data is not None:
        raise GTAError("give either --data or --pairs, not both")
    res = evaluate_pairs(
        args.pairs, args.out, backbone=args.backbone, frames=args.frames, progress=not args.no_progress
    )
    warn_auto_fallback(args.backbone, res.method, res.backbone_reason)
    print(method_table(res.summaries))
    for k, v in res.paths.items():
        print(f"wrote {k}: {v}")
    return 0
