"""`gta synth`: generate synthetic RGB-D scenes with ground truth.

gta synth --out DIR [--classes a,b] [--variants N] [--configs N] [--references N] [--seed S]
          [--width W --height H] [--no-photos] [--quiet]
"""

from __future__ import annotations

import argparse
import sys
import time


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="output folder (index.json and <class>/<frame>/ folders)")
    p.add_argument("--classes", default=None, help="comma-separated classes (default: all eight)")
    p.add_argument("--variants", type=int, default=3, help="object instances per class for targets (default 3)")
    p.add_argument("--configs", type=int, default=3, help="poses per target instance (default 3)")
    p.add_argument(
        "--references", type=int, default=6, help="references per class; the first half have depth (default 6)"
    )
    p.add_argument("--seed", type=int, default=0, help="random seed; same seed, same bytes (default 0)")
    p.add_argument("--width", type=int, default=640, help="image width in pixels (default 640)")
    p.add_argument("--height", type=int, default=480, help="image height in pixels (default 480)")
    p.add_argument(
        "--no-photos",
        action="store_true",
        help="do not also write each RGB-only reference as a pose-free photo (<class>/photo_<k>: a cropped JPEG)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from gta_core.synth import generate_dataset

    t0 = time.perf_counter()
    index = generate_dataset(
        args.out,
        classes=args.classes,
        variants=args.variants,
        configs=args.configs,
        references=args.references,
        seed=args.seed,
        width=args.width,
        height=args.height,
        progress=not args.quiet,
        photos=not args.no_photos,
    )
    dt = time.perf_counter() - t0
    n = len(index["frames"])
    sys.stdout.write(f"wrote {n} frames of {len(index['classes'])} classes to {args.out} in {dt:.1f} s\n")
    return 0
