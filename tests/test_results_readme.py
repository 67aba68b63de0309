"""The README's results sections are generated: they equal the rendering of docs/results, number for number."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest

from app import publish
from app.cli import main
from gta_core.errors import GTAError
from gta_core.evaluation.heldout import readme_markdown, seed_figures, summary_markdown
from tests.conftest import ROOT


def test_readme_results_sections_match_docs_results() -> None:
    drift = publish.readme_drift(ROOT / "README.md", ROOT / "docs" / "results")
    assert not drift, (
        f"README.md sections {drift} differ from docs/results: regenerate with `gta eval --readme` "
        "(or the section's publishing command)"
    )


def test_eval_summary_is_the_rendering_of_eval_json() -> None:
    from gta_core.evaluation.heldout import load_doc

    results = ROOT / "docs" / "results"
    assert (results / "eval_summary.md").read_text() == summary_markdown(load_doc(results))


def test_readme_eval_numbers_are_those_of_eval_json() -> None:
    """Every number of the README's evaluation section is a figure of docs/results/eval.json."""
    doc = json.loads((ROOT / "docs" / "results" / "eval.json").read_text())
    text = publish.section_text((ROOT / "README.md").read_text(), "eval")
    assert text is not None
    for s in doc["heldout_seeds"]:
        for c, g in doc["seeds"][str(s)]["classes"].items():
            row = next(ln for ln in text.splitlines() if ln.startswith(f"| {c} |"))
            med = g["position_cm"]["median"]
            assert (f"{med:.2f}" if med != "inf" else "inf") in row
    hs = doc["heldout_success"]
    assert f"{100.0 * hs['successful_pairs'] / hs['pairs']:.1f}%" in text


def _rows(cls: str, errors: list[tuple[float | None, float | None]], experiment: str = "main") -> list[dict]:
    rows = []
    for i, (p, r) in enumerate(errors):
        base = {
            "experiment": experiment,
            "class": cls,
            "reference": f"{'whisk' if experiment == 'cross' else cls}/reference_{i}",
            "reference_has_depth": True,
            "target": f"{cls}/target_v0_c0",
            "backbone": "geometry",
        }
        rows.append({**base, "controller": "PosAlign(tip)", "controller_type": "position", "position_error_cm": p})
        rows.append(
            {**base, "controller": "AxisAlign(tip_dir)", "controller_type": "rotation", "rotation_error_deg": r}
        )
        for row in rows[-2:]:
            if row.get("position_error_cm", 0) is None or row.get("rotation_error_deg", 0) is None:
                row["failure"] = "GroundingError: the tip is off the object"
    return rows


def _doc() -> dict:
    seeds = {}
    for s, shift in (("1", 0.0), ("2", 0.1), ("0", -0.05)):
        rows = _rows("spatula", [(0.2 + shift, 1.0), (0.4 + shift, 2.0), (3.0, 20.0), (None, None)])
        rows += _rows("spatula", [(0.9, 9.0)], "cross")
        seeds[s] = {**seed_figures(rows, "geometry"), "role": "x", "seconds": {"synth": 10.0, "eval": 20.0}}
    return {
        "version": 1,
        "backbone": "geometry",
        "dev_seed": 0,
        "heldout_seeds": [1, 2],
        "seeds_run": [0, 1, 2],
        "estimator": "soft-argmax",
        "temperature": 0.01,
        "click_noise_px": 2.0,
        "click_seed": 0,
        "goal": {"position_cm": 1.0, "rotation_deg": 3.0},
        "success": {"position_cm": 2.0, "rotation_deg": 10.0},
        "heldout_success": {"successful_pairs": 4, "pairs": 8},
        "seeds": seeds,
        "seconds_total": 90.0,
        "workers": 2,
        "load_average": {"before": [1.0, 1.0, 1.0], "after": [2.0, 2.0, 2.0]},
        "cpu_count": 2,
    }


def test_sections_render_failures_as_infinite_and_list_them() -> None:
    doc = _doc()
    md = readme_markdown(doc)
    # Four pairs: 0.2, 0.4, 3.0 and a failure (inf): median (0.4 + 3.0) / 2 = 1.70 cm; 2 of 4 pairs succeed.
    row = next(ln for ln in md.splitlines() if ln.startswith("| spatula |"))
    assert "1.70 / 11.00 / 50% (2 failed rows)" in row and row.endswith("| no (0 of 2) |")
    assert "| seed 1 | seed 2 | seed 0 (development) |" in md
    assert "**50.0%** (4 of 8)" in md
    assert "| 1 | 0.90 / 9.00 / 100% | 1.70 / 11.00 / 50% | -0.80 / -2.00 |" in md
    summary = summary_markdown(doc)
    assert summary.count("the tip is off the object") == 6  # 2 failed rows x 3 seeds, each with its reason


def test_update_readme_rewrites_only_between_markers(tmp_path: Path) -> None:
    results = tmp_path / "results"
    results.mkdir()
    shutil.copy(ROOT / "docs" / "results" / "bench.json", results / "bench.json")
    (results / "eval.json").write_text(json.dumps(_doc()))
    readme = tmp_path / "README.md"
    body = "".join(
        f"## {n}\n<!-- results:{n} -->\nold {n}\n<!-- /results:{n} -->\nkept {n}\n" for n in publish.SECTIONS
    )
    readme.write_text("# title\n" + body)
    assert set(publish.readme_drift(readme, results)) == set(publish.SECTIONS)
    assert set(publish.update_readme(readme, results)) == set(publish.SECTIONS)
    text = readme.read_text()
    assert not publish.readme_drift(readme, results) and publish.update_readme(readme, results) == []
    assert all(f"kept {n}" in text and f"old {n}" not in text for n in publish.SECTIONS)
    # No real-pair results yet: the section says which command fills it.
    assert (
        "Not published yet: run `gta eval --pairs docs/realdata/dev_pairs.json --publish --photo-references --also-pointed`"
        in text
    )
    assert "| one strict control step, 3-level cascade + posture, DAQP (`qp_strict_step_ms`) |" in text
    # A number edited by hand is drift.
    readme.write_text(re.sub(r"1\.70 / 11\.00", "0.70 / 1.00", text, count=1))
    assert publish.readme_drift(readme, results) == ["eval"]


def test_realpairs_section_renders_from_its_results(tmp_path: Path) -> None:
    results = tmp_path / "results"
    (results / "realpairs").mkdir(parents=True)
    summary = [
        {"method": "geometry", "n_keypoints": 10, "median_cm": 2.5, "within_2cm": 0.4, "within_3cm": 0.6,
         "misses": 2, "refused_pairs": 1, "target_holds_annotations": 3, "pairs": 4},
        {"method": "identity", "n_keypoints": 10, "median_cm": None, "within_2cm": 0.1, "within_3cm": 0.2,
         "misses": 6, "refused_pairs": 0},
    ]  # fmt: skip
    (results / "realpairs" / "results.json").write_text(
        json.dumps({"pairs_file": "docs/realdata/dev_pairs.json", "backbone": "geometry", "summary": summary})
    )
    text = publish.render("realpairs", results)
    assert "| geometry | 10 | 2.5 | 60% | 40% | 2 | 1 | 3 of 4 | inf |" in text
    assert "| identity | 10 | miss | 20% | 10% | 6 | 0 | - |" in text  # no target object, and results without one


def test_missing_markers_are_a_clear_error(tmp_path: Path) -> None:
    readme = tmp_path / "README.md"
    readme.write_text("# no markers\n")
    with pytest.raises(GTAError, match=r"no <!-- results:eval --> \.\.\. <!-- /results:eval --> markers"):
        publish.update_readme(readme, tmp_path)


def test_publish_refuses_a_narrowed_protocol(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["eval", "--publish", "--classes", "mug"]) == 2
    assert "--publish runs the shipped protocol on every class" in capsys.readouterr().err
