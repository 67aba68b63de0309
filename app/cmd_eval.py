"""`gta eval`: not implemented yet."""

from __future__ import annotations

import argparse

from gta_core.errors import GTAError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("rest", nargs=argparse.REMAINDER)


def run(args: argparse.Namespace) -> int:
    raise GTAError("gta eval: not yet implemented")
