"""The ``gta`` command line.

Each subcommand lives in its own module ``app/cmd_<name>.py`` exposing
``add_arguments(parser)`` and ``run(args) -> int``. Any :class:`GTAError` (or a
missing input file) becomes one ``error: ...`` line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from gta_core.errors import GTAError

COMMANDS: dict[str, str] = {
    "app": "Serve the web app (viser) on the bundled sample task.",
    "synth": "Generate synthetic RGB-D scenes with ground truth.",
    "ground": "Transfer reference keypoints to a target frame and ground them in 3D.",
    "preview": "Ground a task and roll it out on the GP4 arm.",
    "eval": "Rerun the paper's evaluation protocol on a synthetic dataset.",
    "bench": "Measure performance figures as ratios against the naive way.",
    "weights": "Show where model weights are looked for, or download them.",
    "import": "Turn one frame of a ROS 1 / ROS 2 bag or a RealSense recording into a frame directory.",
    "capture": "Capture one RGB-D frame from a connected RealSense camera.",
}


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors in the project's one-line form."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"error: {self.prog}: {message}\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="gta", description="GTA Studio: Grounded Task Axes, from RGB-D frames to robot skills.")
    from gta_core import __version__

    parser.add_argument("--version", action="version", version=f"gta {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, help_text in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        module = importlib.import_module(f"app.cmd_{name}")
        module.add_arguments(p)
        p.set_defaults(_module=module)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    try:
        return int(args._module.run(args) or 0)
    except GTAError as e:
        msg = " ".join(str(e).split("\n"))
        sys.stderr.write(f"error: {msg}\n")
        return 2
    except FileNotFoundError as e:
        sys.stderr.write(f"error: {e.filename}: file not found\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("error: interrupted\n")
        return 130


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
