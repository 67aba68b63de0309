"""`gta app`: serve the web app (viser) on the bundled sample task.

With no arguments it opens sample_data/tasks/scraping.yaml: the spatula reference
(sample_data/spatula/reference_0), the task's spatula target, and the pan beside it.

Binds to loopback (127.0.0.1) unless ``--host`` asks for another address. Beyond loopback it
requires an access token (``--token T``, else ``GTA_APP_TOKEN``, else a random one printed in the
serving line; ``--no-token`` opts out, loudly): see :mod:`app.web.access`. The SSH tunnel
(``ssh -L 8080:localhost:8080 robot-pc``, the app on loopback) is the recommended way in.
Heavy jobs run ``--workers`` at a time (one server-wide queue, :mod:`app.web.jobs`); the
feature, cloud and robot caches share ``--cache-mb`` MiB (:mod:`app.web.memory`). Uploads,
autosaves and saved keypoints live in the workspace folder (``--workspace``).
Environment: ``GTA_APP_MAX_POINTS`` caps the points per cloud (default 30000, at most
100000); ``GTA_APP_TEST_HOOKS=1`` publishes screen probes for the browser tests.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from app.cli_args import warn_auto_fallback
from app.robot_args import add_robot_arguments, load_task_robot
from app.web.access import choose_token, warn_no_token
from app.web.memory import DEFAULT_CACHE_MB
from gta_core.errors import GTAError

BACKBONES = ("auto", "geometry", "geometry-sift", "sift", "dinov2", "sd", "sd-dino")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default: loopback only)")
    p.add_argument("--port", type=int, default=8080, help="port (default 8080)")
    p.add_argument("--backbone", default="auto", choices=BACKBONES, help="feature backbone (default auto)")
    p.add_argument("--reference", type=Path, help="a reference frame directory to open")
    p.add_argument("--target", type=Path, help="a target frame directory to open")
    p.add_argument("--task", type=Path, help="a task YAML (default: sample_data/tasks/scraping.yaml)")
    p.add_argument("--workspace", type=Path, default=Path(".gta_cache/app"), help="where uploads and saves go")
    p.add_argument("--max-points", type=int, default=None, help="points per cloud sent to the browser (<= 100000)")
    g = p.add_argument_group("serving beyond this machine")
    g.add_argument("--token", default=None, help="the access token (default: $GTA_APP_TOKEN, else a random one)")
    g.add_argument("--no-token", action="store_true", help="no access token even beyond loopback (warns loudly)")
    g.add_argument("--workers", type=int, default=None, help="heavy jobs at once (default: 1 on CPU, 2 on a GPU)")
    g.add_argument(
        "--cache-mb",
        type=float,
        default=DEFAULT_CACHE_MB,
        help=f"memory for the caches, MiB (default {DEFAULT_CACHE_MB})",
    )
    add_robot_arguments(p)


def _check_dir(path: Path | None, what: str) -> None:
    from gta_core.photos import PHOTO_SUFFIXES

    if what == "--reference" and path is not None and path.is_file() and path.suffix.lower() in PHOTO_SUFFIXES:
        return  # a photo reference
    if path is not None and not (path / "color.png").is_file():
        raise GTAError(f"{path}: not a frame directory ({what} needs color.png and camera.json inside)")


def _load_robot(args: argparse.Namespace) -> None:
    """Load the robot description once for the server (``--urdf`` or the task's ``robot:`` entry).

    A bad description exits 2 before the server starts. The loaded model becomes the process's default
    (``gta_core.robot.model.set_default_robot``), so the app's rollouts run on it.
    """
    from gta_core.robot.model import set_default_robot
    from gta_core.skills.tasks import load_task

    try:
        lifted = load_task(args.task) if args.task is not None else None
    except GTAError:
        lifted = None  # the app reports a bad task itself, as a notification
    set_default_robot(load_task_robot(args, args.task, lifted))


def run(args: argparse.Namespace) -> int:
    from app.web.server import AppConfig, run_app

    _check_dir(args.reference, "--reference")
    _check_dir(args.target, "--target")
    if args.task is not None and not args.task.is_file():
        raise GTAError(f"{args.task}: task file not found")
    if not (0 < args.port < 65536):
        raise GTAError(f"--port {args.port}: must be between 1 and 65535")
    env_points = os.environ.get("GTA_APP_MAX_POINTS")
    max_points = args.max_points or (int(env_points) if env_points and env_points.isdigit() else 30_000)
    if not (100 <= max_points <= 100_000):
        raise GTAError(f"--max-points {max_points}: must be between 100 and 100000")
    if args.workers is not None and not (1 <= args.workers <= 64):
        raise GTAError(f"--workers {args.workers}: must be between 1 and 64")
    if not (16 <= args.cache_mb <= 1_048_576):
        raise GTAError(f"--cache-mb {args.cache_mb:g}: must be between 16 and 1048576 MiB")
    choice = choose_token(args.host, args.token, args.no_token, os.environ)
    if args.no_token:
        warn_no_token(args.host)
    _load_robot(args)
    if args.backbone == "auto":
        from gta_core.features.registry import resolve_auto

        name, reason = resolve_auto()
        warn_auto_fallback("auto", name, reason)
        if name != "geometry":
            sys.stderr.write(f"backbone: {name} ({reason})\n")
    cfg = AppConfig(
        host=args.host,
        port=args.port,
        backbone=args.backbone,
        reference=args.reference,
        target=args.target,
        task=args.task,
        workspace=args.workspace,
        max_points=max_points,
        test_hooks=os.environ.get("GTA_APP_TEST_HOOKS") == "1",
        token=choice.token,
        token_source=choice.source,
        workers=args.workers,
        cache_mb=args.cache_mb,
    )
    run_app(cfg)
    return 0
