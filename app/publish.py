"""The README's generated results sections: rendered from ``docs/results``, never typed in.

Each section lies between ``<!-- results:NAME -->`` and ``<!-- /results:NAME -->`` in ``README.md`` and is a pure
function of its source files in ``docs/results``:

=============  ==============================================  ================================================
section        source                                          written by
=============  ==============================================  ================================================
``eval``       ``eval.json``                                   ``gta eval --publish`` (data + evaluation, seeds 0-2)
``realpairs``  ``realpairs/results.json``                      ``gta eval --pairs docs/realdata/dev_pairs.json --publish``
                                                               ``--photo-references --also-pointed``
``bench``      ``bench.json`` (and the machine line of         ``gta bench --publish``
               ``bench.md``)
=============  ==============================================  ================================================

Each command writes its source files, then :func:`update_readme` re-renders every section from what is in
``docs/results``; ``gta eval --readme`` re-renders them (and ``eval_summary.md`` from ``eval.json``) without running
anything. ``tests/test_results_readme.py``
fails when the README's text differs from the rendering of ``docs/results``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from pathlib import Path

from gta_core.errors import GTAError
from gta_core.io import atomic_write_text, read_json

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
RESULTS = ROOT / "docs" / "results"

#: The figures of ``bench.json`` shown in the README, with their labels (the rest are in bench.md).
BENCH_FIGURES: tuple[tuple[str, str], ...] = (
    ("heatmap_speedup", "exact heatmap, 60x80 grid -> 640x480, 768 channels: speed-up"),
    ("heatmap_speedup_cold", "the same including the per-target preparation"),
    ("heatmap_memory_ratio", "peak memory ratio, per click"),
    ("heatmap_memory_ratio_cold", "peak memory ratio, including the preparation"),
    ("heatmap_max_abs_diff", "largest difference from the naive map"),
    ("heatmap_speedup_c1536", "speed-up at 1536 channels"),
    ("heatmap_memory_ratio_c1536", "peak memory ratio at 1536 channels"),
    ("heatmap_batch8_speedup", "8 keypoints in one call vs 8 calls"),
    ("qp_strict_step_ms", "one strict control step, 3-level cascade + posture, DAQP"),
    ("qp_weighted_step_ms", "the same step, weighted (pink-like) mode"),
    ("qp_strict_step_ms_proxqp", "the strict step with proxqp"),
    ("qp_strict_step_ms_quadprog", "the strict step with quadprog"),
    ("qp_strict_step_ms_osqp", "the strict step with osqp"),
    ("rollout_ms_scraping", "full rollout: scraping"),
    ("rollout_ms_pouring", "full rollout: pouring"),
    ("rollout_ms_screwing", "full rollout: screwing"),
    ("geometry_extract_ms", "`geometry` backbone, one 640x480 RGB-D frame"),
    ("dinov2_vitb_448_forward_ms", "DINOv2 ViT-B/14 forward, random weights, 448 px, CPU"),
    ("parse_features_ms", "scene parsing plus `geometry-sift` features, one real 640x480 frame (target 300 ms)"),
)


def _fmt(value: float, unit: str) -> str:
    if not math.isfinite(value):
        return "n/a"
    if unit == "abs":
        return f"{value:.1e}"
    if abs(value) >= 100:
        s = f"{value:.0f}"
    elif abs(value) >= 1:
        s = f"{value:.2f}" if unit == "x" and abs(value) < 10 else f"{value:.1f}"
    else:
        s = f"{value:.3f}"
    return f"{s}x" if unit == "x" else f"{s} {unit}"


def bench_section(results: Path) -> str | None:
    """The README's performance table from ``bench.json`` (None when it is not there)."""
    p = results / "bench.json"
    if not p.is_file():
        return None
    figs = {f["name"]: f for f in read_json(p)}
    md = results / "bench.md"
    machine = md.read_text(encoding="utf-8").split("\n", 1)[0].strip() if md.is_file() else ""
    lines = [machine, ""] if machine else []
    lines += ["| figure | value | against |", "|---|---|---|"]
    for name, label in BENCH_FIGURES:
        f = figs.get(name)
        if f is None:
            continue
        lines.append(f"| {label} (`{name}`) | {_fmt(float(f['value']), f['unit'])} | {f.get('baseline') or ''} |")
    return "\n".join(lines)


def realpairs_section(results: Path) -> str | None:
    """The README's real-pair table from ``realpairs/results.json`` (None when it is not there)."""
    from gta_core.evaluation.real_pairs import MethodSummary, method_table

    p = results / "realpairs" / "results.json"
    if not p.is_file():
        return None
    doc = read_json(p)
    sums = []
    for s in doc["summary"]:
        within = {float(k[len("within_") : -2]): float(v) for k, v in s.items() if k.startswith("within_")}
        median = math.inf if s["median_cm"] is None else float(s["median_cm"])
        if s["n_keypoints"] == 0:
            median = math.nan
        held, pairs = s.get("target_holds_annotations"), int(s.get("pairs", 0))
        sums.append(
            MethodSummary(s["method"], s["n_keypoints"], median, within, s["misses"], s["refused_pairs"], held, pairs)
        )
    head = (
        f"Annotated real pairs (`{Path(doc['pairs_file']).name}`), backbone `{doc['backbone']}`: error of each "
        "transferred keypoint against the annotated target keypoint lifted through the target's depth, a miss "
        "counted as an infinite error; `identity` copies the reference pixel. *Target holds annotations*: the "
        "pairs whose target object, as searched (chosen by the transfer, with the parts its focus holds), holds "
        "every annotated target keypoint."
    )
    return head + "\n\n" + method_table(sums)


def eval_section(results: Path) -> str | None:
    """The README's evaluation section from ``eval.json`` (None when it is not there)."""
    from gta_core.evaluation.heldout import load_doc, readme_markdown

    if not (results / "eval.json").is_file():
        return None
    return readme_markdown(load_doc(results))


#: Section name -> (renderer, the command that writes its source).
SECTIONS: dict[str, tuple[Callable[[Path], str | None], str]] = {
    "eval": (eval_section, "gta eval --publish"),
    "realpairs": (
        realpairs_section,
        "gta eval --pairs docs/realdata/dev_pairs.json --publish --photo-references --also-pointed",
    ),
    "bench": (bench_section, "gta bench --publish"),
}


def render_summary(results: Path = RESULTS) -> bool:
    """Rewrite ``results/eval_summary.md`` from ``results/eval.json`` (False when there is no eval.json)."""
    from gta_core.evaluation.heldout import load_doc, summary_markdown

    if not (results / "eval.json").is_file():
        return False
    atomic_write_text(results / "eval_summary.md", summary_markdown(load_doc(results)))
    return True


def _pattern(name: str) -> re.Pattern[str]:
    return re.compile(rf"(<!-- results:{re.escape(name)} -->\n)(.*?)(<!-- /results:{re.escape(name)} -->)", re.S)


def render(name: str, results: Path = RESULTS) -> str:
    """A section's text, as it stands between its markers."""
    fn, command = SECTIONS[name]
    body = fn(results)
    if body is None:
        body = f"Not published yet: run `{command}`."
    return body.rstrip("\n") + "\n"


def section_text(readme_text: str, name: str) -> str | None:
    """The text between a section's markers in ``readme_text`` (None when the markers are missing)."""
    m = _pattern(name).search(readme_text)
    return None if m is None else m.group(2)


def update_readme(readme: Path = README, results: Path = RESULTS) -> list[str]:
    """Re-render every section of ``readme`` from ``results``; returns the sections that changed.

    Raises:
        GTAError: a section's markers are missing from the README.
    """
    text = readme.read_text(encoding="utf-8")
    changed = []
    for name in SECTIONS:
        if section_text(text, name) is None:
            raise GTAError(
                f"{readme}: no <!-- results:{name} --> ... <!-- /results:{name} --> markers; add them where the "
                "section belongs"
            )
        new = render(name, results)
        if section_text(text, name) != new:
            changed.append(name)
            text = _pattern(name).sub(lambda m, body=new: m.group(1) + body + m.group(3), text, count=1)
    if changed:
        atomic_write_text(readme, text)
    return changed


def readme_drift(readme: Path = README, results: Path = RESULTS) -> list[str]:
    """The sections whose README text differs from the rendering of ``results`` (missing markers included)."""
    text = readme.read_text(encoding="utf-8")
    return [n for n in SECTIONS if section_text(text, n) != render(n, results)]
