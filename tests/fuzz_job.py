"""The long fuzz job: several thousand hypothesis cases per input surface.

    python tests/fuzz_job.py [--examples 5000] [--report fuzz-report.json]

Runs ``tests/test_fuzz*.py`` with ``GTA_FUZZ_EXAMPLES`` set, collects the outcome of every case
(``ok`` or the typed error it raised) into the report, prints a table, and exits with pytest's code:
any untyped exception fails the job and hypothesis prints the minimal failing input.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--examples", type=int, default=5000, help="hypothesis examples per fuzz test (default 5000)")
    ap.add_argument("--report", type=Path, default=ROOT / "test-artifacts" / "fuzz-report.json")
    args = ap.parse_args(argv)
    args.report.parent.mkdir(parents=True, exist_ok=True)
    args.report.unlink(missing_ok=True)
    env = dict(os.environ, GTA_FUZZ_EXAMPLES=str(args.examples), GTA_FUZZ_REPORT=str(args.report))
    t0 = time.perf_counter()
    files = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "tests").glob("test_fuzz*.py"))
    rc = subprocess.call(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-W", "ignore", *files], cwd=ROOT, env=env
    )
    wall = time.perf_counter() - t0
    counts = json.loads(args.report.read_text()) if args.report.is_file() else {}
    total = 0
    print(f"\nfuzz job: {args.examples} examples per test, {wall:.0f} s, pytest exit {rc}")
    print(f"{'target':<14} {'cases':>7}  outcomes")
    for target, outcomes in counts.items():
        n = sum(outcomes.values())
        total += n
        print(f"{target:<14} {n:>7}  " + ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items())))
    print(f"{'total':<14} {total:>7}  (untyped exceptions: {'none' if rc == 0 else 'see the failure above'})")
    doc = {"examples_per_test": args.examples, "wall_s": round(wall, 1), "pytest_exit": rc, "counts": counts}
    args.report.write_text(json.dumps(doc, indent=2) + "\n")
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
