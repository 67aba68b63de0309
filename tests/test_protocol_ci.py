"""Accuracy guarded in CI: a reduced held-out protocol, with bounds just above its measured numbers.

Two classes (spatula and whisk, so the cross-object experiment runs too) on held-out seed 1, with the paper's
per-class sizes (9 targets x 6 references = 54 pairs per class, plus 54 cross-object pairs), failures counted as
infinite errors and 2 px click noise: the same rows as those classes in ``gta eval --publish`` (a class's frames
do not depend on the other classes generated with them). A change that makes any figure worse than its bound fails.

Bounds: the measured value (``MEASURED``, geometry backbone) plus a stated margin: +0.10 cm on a median position
error, +0.50 deg on a median rotation error, -4 percentage points on a success rate (two pairs of 54).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import pytest

from gta_core.evaluation.heldout import run_protocol

#: About 50 s on an idle 2-core machine (data and evaluation of 162 pairs), so it is marked slow; it still runs.
pytestmark = pytest.mark.slow

SEED = 1
CLASSES = ("spatula", "whisk")
MARGIN_CM, MARGIN_DEG, MARGIN_SUCCESS = 0.10, 0.50, 0.04

#: Measured with this test's protocol (2026-12-18, the published seed-1 rows of `gta eval --publish`): (median
#: position cm, median rotation deg, success rate). "cross": spatula controllers on the spatula targets from
#: whisk references. The whisk's 0.64 cm and the cross's 1.90 deg of 2026-12-15 moved with a fresh install of
#: the libraries: the whisk's code of that day gives 0.59 cm in this environment too.
MEASURED: dict[str, tuple[float, float, float]] = {
    "spatula": (0.33, 1.98, 54 / 54),
    "whisk": (0.59, 1.76, 54 / 54),
    "cross": (0.71, 1.92, 54 / 54),
}


@pytest.fixture(scope="module")
def reduced(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], float, Path]:
    root = tmp_path_factory.mktemp("protocol")
    t0 = time.perf_counter()
    doc = run_protocol(
        root / "results",
        root / "data",
        seeds=(SEED,),
        classes=CLASSES,
        workers=2,
        progress=False,
        log=lambda _s: None,
    )
    return doc, time.perf_counter() - t0, root / "results"


def _figures(g: dict[str, Any]) -> tuple[float, float, float]:
    def med(x: Any) -> float:
        return float("inf") if x == "inf" else float(x)

    return med(g["position_cm"]["median"]), med(g["rotation_deg"]["median"]), g["successful_pairs"] / g["pairs"]


@pytest.mark.parametrize("name", [*CLASSES, "cross"])
def test_reduced_protocol_stays_within_its_bounds(reduced: tuple[dict[str, Any], float, Path], name: str) -> None:
    doc, _, _ = reduced
    fig = doc["seeds"][str(SEED)]
    g = fig["cross_object"]["cross"] if name == "cross" else fig["classes"][name]
    assert g["pairs"] == 54
    pos, rot, success = _figures(g)
    m_pos, m_rot, m_success = MEASURED[name]
    assert pos <= m_pos + MARGIN_CM, f"{name}: median position {pos:.2f} cm (measured {m_pos:.2f})"
    assert rot <= m_rot + MARGIN_DEG, f"{name}: median rotation {rot:.2f} deg (measured {m_rot:.2f})"
    assert success >= m_success - MARGIN_SUCCESS, f"{name}: success {success:.1%} (measured {m_success:.1%})"


def test_reduced_protocol_writes_its_report(reduced: tuple[dict[str, Any], float, Path]) -> None:
    doc, seconds, out = reduced
    assert doc["heldout_seeds"] == [SEED] and doc["click_noise_px"] == 2.0
    assert doc["seeds"][str(SEED)]["role"] == "held-out"
    assert {"eval.json", "eval_summary.md", f"eval_seed{SEED}.md", "eval.png"} <= {p.name for p in out.iterdir()}
    summary = (out / "eval_summary.md").read_text()
    assert "| spatula |" in summary and "## Failed groundings" in summary
    assert seconds < 600  # about a minute on an idle 2-core machine; generous for a loaded one
