"""`gta weights {status,download}`: where model weights are looked for, and fetching them.

``status`` prints one row per model (found or not, and the folder that will be loaded), then
what ``--backbone auto`` would pick and why. ``download`` fetches the weights with
``huggingface_hub`` where the hub is reachable, into ``--weights-dir`` (or ``$GTA_WEIGHTS_DIR``,
else the Hugging Face cache), and fails within seconds, with one ``error:`` line, where it is not.
"""

from __future__ import annotations

import argparse
import sys

from gta_core.features import weights


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("action", choices=("status", "download"), help="show what is found, or fetch the weights")
    p.add_argument(
        "--weights-dir",
        default=None,
        help=f"local weights folder (default: ${weights.ENV_WEIGHTS_DIR}, then the Hugging Face cache)",
    )
    p.add_argument(
        "--model",
        action="append",
        choices=tuple(weights.MODELS),
        help="download only this model (repeatable; default: all)",
    )
    p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the hub before giving up")


def _status(args: argparse.Namespace) -> int:
    rows = weights.status(args.weights_dir)
    wdir = weights.weights_dir(args.weights_dir)
    print(f"weights dir: {wdir if wdir else f'(none; set ${weights.ENV_WEIGHTS_DIR} or --weights-dir)'}")
    print(f"hf cache:    {weights.hub_cache_dir()}")
    name_w = max(len("model"), *(len(r.model) for r in rows))
    print(f"{'model':<{name_w}}  found  path")
    for r in rows:
        where = f"{r.path} ({r.source})" if r.found else f"missing; looked in {', '.join(r.looked_in)}"
        print(f"{r.model:<{name_w}}  {'yes' if r.found else 'no':<5}  {where}")
    _name, reason = weights.resolve_auto(weights_dir=args.weights_dir)
    print(reason)
    return 0


def _download(args: argparse.Namespace) -> int:
    paths = weights.download(args.model, args.weights_dir, timeout=args.timeout)
    for p in paths:
        sys.stdout.write(f"downloaded {p}\n")
    return 0


def run(args: argparse.Namespace) -> int:
    return _status(args) if args.action == "status" else _download(args)
