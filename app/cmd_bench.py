"""`gta bench`: performance figures, each a ratio against the naive way measured in the same run.

Example::

    gta bench --publish          # docs/results/bench.json and bench.md, and the README's performance table
    gta bench --out docs/results/bench.json --markdown docs/results/bench.md
    gta bench --quick            # tiny sizes: the CI smoke run, not for the README

Writes a JSON list of ``{"name", "value", "unit", "baseline", "notes"}`` and prints a table.
See :mod:`gta_core.bench` for how each figure is measured.
"""

from __future__ import annotations

import argparse
import sys
import time

from gta_core.errors import GTAError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default=None, help="write the figures to this JSON file")
    p.add_argument("--markdown", default=None, help="also write a Markdown table (with the machine) to this file")
    p.add_argument(
        "--publish",
        action="store_true",
        help="write docs/results/bench.json and bench.md and re-render the README's results sections",
    )
    p.add_argument("--quick", action="store_true", help="tiny sizes and few repeats (smoke test)")
    p.add_argument("--only", default=None, help="comma-separated sections: heatmap, keypoints, qp, rollout, features")


def run(args: argparse.Namespace) -> int:
    from gta_core.bench import SECTIONS, format_table, machine, run_bench
    from gta_core.io import atomic_write_text, write_json

    if args.publish:
        from app.cmd_eval import RESULTS, _readme

        if args.quick or args.only or args.out or args.markdown:
            raise GTAError(
                "--publish runs the whole benchmark into docs/results: drop --quick, --only, --out, --markdown"
            )
        _readme()
        args.out, args.markdown = str(RESULTS / "bench.json"), str(RESULTS / "bench.md")
    sections = SECTIONS
    if args.only:
        sections = tuple(s.strip() for s in args.only.split(",") if s.strip())
        bad = [s for s in sections if s not in SECTIONS]
        if bad or not sections:
            raise GTAError(
                f"--only: unknown section(s) {', '.join(bad) or '(none)'}; choose from {', '.join(SECTIONS)}"
            )
    figs = run_bench(quick=args.quick, sections=sections, log=lambda s: sys.stderr.write(s + "\n"))
    table = format_table(figs)
    where = machine()
    print(f"machine: {where}{' (quick: tiny sizes)' if args.quick else ''}")
    print(table)
    if args.out:
        write_json(args.out, [f.to_json() for f in figs])
        print(f"wrote {args.out}")
    if args.markdown:
        when = time.strftime("%Y-%m-%d")
        head = (
            f"Measured with `gta bench` on {where}{' (quick: tiny sizes)' if args.quick else ''}, {when}. "
            "Ratios compare timings interleaved in one process (medians), so they hold on a loaded machine; "
            "absolute times depend on it.\n\n"
        )
        atomic_write_text(args.markdown, head + table + "\n")
        print(f"wrote {args.markdown}")
    if args.publish:
        from app.cmd_eval import update_readme_sections

        update_readme_sections()
    return 0
