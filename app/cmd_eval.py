"""`gta eval`: rerun the paper's evaluation protocol on a synthetic dataset, or score annotated real pairs.

Example::

    gta eval --publish      # the held-out protocol: seeds 0 (development), 1, 2 -> docs/results and the README
    gta synth --out /tmp/gta-eval --seed 1
    gta eval --data /tmp/gta-eval --backbones geometry --out /tmp/gta-eval-out
    gta eval --data /tmp/gta-eval --click-noise 0 --out /tmp/exact-clicks   # the exact annotated pixels
    gta eval --data /tmp/gta-eval --backbone-option n_frequencies=64 --out /tmp/gta-eval-64   # an ablation
    gta eval --pairs docs/realdata/dev_pairs.json --backbone geometry --out /tmp/gta-realpairs
    gta eval --pairs docs/realdata/dev_pairs.json --backbone geometry --photo-references --out /tmp/gta-photos
    gta eval --pairs docs/realdata/dev_pairs.json --also-pointed --out /tmp/gta-pointed   # plus one click per target
    gta eval --readme       # re-render the README's results sections from docs/results

Failures count: a pair that cannot be grounded is an infinite error in every median and percentile and a failed
pair in the success rate (every position error <= 2 cm and rotation error <= 10 deg). Reference clicks carry a
seeded 2 px Gaussian, as a person's do (``--click-noise``).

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
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gta_core.errors import GTAError

if TYPE_CHECKING:
    from gta_core.evaluation import EvalConfig


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", default=None, help="dataset folder written by `gta synth` (index.json at its root)")
    p.add_argument(
        "--pairs", default=None, help="annotated real pairs file (the format of docs/realdata/dev_pairs.json)"
    )
    p.add_argument("--frames", default=None, help="with --pairs: the frames folder (default: the file's frames_root)")
    p.add_argument("--backbone", default="auto", help="with --pairs: the backbone to score (default auto)")
    p.add_argument(
        "--photo-references",
        action="store_true",
        help="with --pairs: also score each reference as a photo (cropped, scaled, JPEG; no depth, no camera)",
    )
    p.add_argument(
        "--point-targets",
        action="store_true",
        help="with --pairs: point at each target object (its first annotated pixel, as one click would) "
        "instead of letting the transfer choose it",
    )
    p.add_argument(
        "--also-pointed",
        action="store_true",
        help="with --pairs: also score each pair with its target object pointed at (one click, as in the app), "
        "beside the automatic choice",
    )
    p.add_argument(
        "--backbones",
        default="geometry",
        help="comma-separated backbones: geometry, dinov2, sd, sd-dino (missing weights: skipped with a note)",
    )
    p.add_argument(
        "--backbone-option",
        action="append",
        default=None,
        metavar="KEY=VALUE",
        help="a backbone setting for this run (repeatable; the value reads as JSON, else as text), e.g. "
        "stride=4 or w_appearance=0.5; an unknown key lists the valid ones. Not with --publish",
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
    p.add_argument(
        "--objects",
        action="store_true",
        help="with --data: score through gta ground's object step (scene parsing; the reference focused on the "
        "object under its clicks, the target on the object chosen to match it). Not with --publish",
    )
    p.add_argument("--out", default=None, help="output folder (with --publish: default docs/results)")
    p.add_argument(
        "--publish",
        action="store_true",
        help="the held-out protocol: generate and score seeds 0 (development), 1 and 2 (held out) with the paper's "
        "defaults, write docs/results (eval.json, eval_summary.md, eval_seed<S>.md, eval.png) and the README's "
        "results sections; with --pairs: write docs/results/realpairs and its README section",
    )
    p.add_argument(
        "--readme", action="store_true", help="only re-render the README's results sections from docs/results"
    )
    p.add_argument("--seeds", default="0,1,2", help="with --publish: the seeds (default 0,1,2)")
    p.add_argument("--dev-seed", type=int, default=0, help="with --publish: the development seed (default 0)")
    p.add_argument(
        "--data-root",
        default="/tmp/gta-protocol",
        help="with --publish: where the seeds' datasets and full results go (default /tmp/gta-protocol)",
    )
    p.add_argument("--reuse-data", action="store_true", help="with --publish: keep datasets already generated")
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


README = Path("README.md")
RESULTS = Path("docs/results")


def _check_common(args: argparse.Namespace) -> None:
    if args.workers < 1:
        raise GTAError(f"--workers must be at least 1, got {args.workers}")
    if not (args.temperature > 0):
        raise GTAError(f"--temperature must be positive, got {args.temperature}")
    if not (args.click_noise >= 0):
        raise GTAError(f"--click-noise must be 0 or more pixels, got {args.click_noise}")


def _readme() -> Path:
    if not README.is_file():
        raise GTAError(f"{README.resolve()}: missing; run the publishing commands from the repository root")
    return README


def update_readme_sections() -> None:
    """Re-render the README's results sections (and docs/results/eval_summary.md) from docs/results."""
    from app.publish import render_summary, update_readme

    render_summary(RESULTS)
    changed = update_readme(_readme(), RESULTS)
    print(f"README.md: {'updated ' + ', '.join(changed) if changed else 'results sections already up to date'}")


def run(args: argparse.Namespace) -> int:
    if args.readme:
        update_readme_sections()
        return 0
    if args.pairs is not None:
        if args.objects:
            raise GTAError("--objects applies to --data: real pairs always go through the object step")
        return run_pairs(args)
    if args.photo_references or args.also_pointed:
        flag = "--photo-references" if args.photo_references else "--also-pointed"
        raise GTAError(f"{flag} applies to --pairs FILE (annotated real pairs)")
    _check_common(args)
    options = _options(args)
    if args.publish:
        if args.objects:
            raise GTAError("--publish runs the shipped protocol: drop --objects, or drop --publish and give --out DIR")
        return run_publish(args)
    if args.data is None:
        raise GTAError("give --data DIR (a synthetic dataset) or --pairs FILE (annotated real pairs)")
    if args.out is None:
        raise GTAError("give --out DIR (the output folder)")
    from gta_core.evaluation import class_goals, run_eval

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
        config=replace(_config(args), skills=skills, objects=bool(args.objects)),
        workers=args.workers,
        cache_dir=args.cache_dir,
        backbone_options=options,
        cross_object=not args.no_cross,
        fresh=args.fresh,
        progress=not args.no_progress,
    )
    if options:
        print("backbone options: " + ", ".join(f"{k}={v}" for k, v in options.items()))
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


def _options(args: argparse.Namespace) -> dict[str, Any]:
    """The ``--backbone-option`` settings; ``--publish`` runs the shipped defaults only."""
    from app.cli_args import parse_backbone_options

    options = parse_backbone_options(args.backbone_option)
    if options and args.publish:
        raise GTAError(
            "--publish runs the shipped backbone settings: drop --backbone-option, or drop --publish and give --out DIR"
        )
    return options


def _config(args: argparse.Namespace) -> EvalConfig:
    from gta_core.evaluation import EvalConfig

    return EvalConfig(
        estimator=args.estimator,
        temperature=args.temperature,
        click_noise_px=args.click_noise,
        click_seed=args.click_seed,
    )


def run_publish(args: argparse.Namespace) -> int:
    """``gta eval --publish``: the held-out protocol into docs/results, then the README's results sections."""
    from gta_core.evaluation.heldout import run_protocol

    if args.data is not None or args.skills is not None or args.classes is not None:
        raise GTAError("--publish runs the shipped protocol on every class: drop --data, --skills and --classes")
    try:
        seeds = [int(x) for x in (_csv(args.seeds) or [])]
    except ValueError:
        raise GTAError(f"--seeds: expected comma-separated integers, got '{args.seeds}'") from None
    backbones = _csv(args.backbones) or ["geometry"]
    if len(backbones) != 1:
        raise GTAError(f"--publish scores one backbone, got {', '.join(backbones)}")
    _readme()
    doc = run_protocol(
        Path(args.out) if args.out else RESULTS,
        args.data_root,
        seeds=seeds,
        dev_seed=args.dev_seed,
        backbone=backbones[0],
        config=_config(args),
        workers=args.workers,
        reuse_data=args.reuse_data,
        progress=not args.no_progress,
    )
    hs = doc["heldout_success"]
    for s in [str(x) for x in doc["seeds_run"]]:
        f = doc["seeds"][s]
        print(
            f"seed {s} ({f['role']}): goal met for {f['classes_meeting_goal']} of {len(f['classes'])} classes, "
            f"{f['all']['successful_pairs']} of {f['all']['pairs']} pairs successful, {len(f['failures'])} failed rows"
        )
    print(f"held-out success: {hs['successful_pairs']} of {hs['pairs']} pairs; {doc['seconds_total'] / 60:.1f} min")
    if args.out is None or Path(args.out).resolve() == RESULTS.resolve():
        update_readme_sections()
    return 0


def run_pairs(args: argparse.Namespace) -> int:
    """``gta eval --pairs FILE``: the transfer and the identity baseline on annotated real pairs."""
    from app.cli_args import warn_auto_fallback
    from gta_core.evaluation.real_pairs import evaluate_pairs, method_table

    if args.data is not None:
        raise GTAError("give either --data or --pairs, not both")
    if args.also_pointed and args.point_targets:
        raise GTAError(
            "--also-pointed adds a pointed run to the automatic choice; with --point-targets every run is pointed"
        )
    options = _options(args)
    out = args.out if args.out is not None else (RESULTS / "realpairs" if args.publish else None)
    if out is None:
        raise GTAError("give --out DIR (the output folder), or --publish to write docs/results/realpairs")
    if args.publish:
        _readme()
    res = evaluate_pairs(
        args.pairs,
        out,
        backbone=args.backbone,
        backbone_options=options,
        frames=args.frames,
        progress=not args.no_progress,
        photo_references=args.photo_references,
        point_targets=args.point_targets,
        also_pointed=args.also_pointed,
        estimator=args.estimator,
        temperature=args.temperature,
        images=not args.publish,  # the pair images show the real frames, which the repository must not hold
    )
    warn_auto_fallback(args.backbone, res.method, res.backbone_reason)
    print(method_table(res.summaries))
    for k, v in res.paths.items():
        print(f"wrote {k}: {v}")
    if args.publish:
        update_readme_sections()
    return 0
