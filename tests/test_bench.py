"""`gta bench --quick`: the smoke run (schema and exactness), not a timed test."""

from __future__ import annotations

import json
import math

import numpy as np

from gta_core import bench


def test_bench_quick_schema_and_exactness(tmp_path, capsys):
    from app.cli import main

    out = tmp_path / "bench.json"
    md = tmp_path / "bench.md"
    rc = main(["bench", "--quick", "--only", "heatmap,keypoints,qp", "--out", str(out), "--markdown", str(md)])
    assert rc == 0
    figs = json.loads(out.read_text())
    assert isinstance(figs, list) and figs
    for f in figs:
        assert set(f) == {"name", "value", "unit", "baseline", "notes"}
        assert isinstance(f["name"], str) and isinstance(f["unit"], str) and isinstance(f["notes"], str)
        assert f["value"] is None or isinstance(f["value"], (int, float))
    by = {f["name"]: f for f in figs}
    for name in (
        "heatmap_speedup",
        "heatmap_memory_ratio",
        "heatmap_max_abs_diff",
        "heatmap_batch8_speedup",
        "qp_strict_step_ms",
        "qp_weighted_step_ms",
        "qp_strict_step_ms_loaded",
    ):
        assert name in by, name
        assert by[name]["value"] is not None and math.isfinite(by[name]["value"]) and by[name]["value"] > 0
    assert by["heatmap_max_abs_diff"]["value"] < 1e-5
    assert "| `heatmap_speedup` |" in capsys.readouterr().out
    assert "machine" in md.read_text() or "Measured" in md.read_text()


def test_naive_heatmap_matches_torch_interpolate():
    fm = bench.random_feature_map(5, (3, 4), (12, 16))
    desc = np.random.default_rng(0).standard_normal((2, 5)).astype(np.float32)
    a = bench.naive_heatmap(fm, desc)
    b = bench.torch_naive_heatmap(fm, desc)
    assert a.shape == (2, 12, 16)
    assert np.abs(a - b).max() < 1e-5


def test_bench_rejects_unknown_section(capsys):
    from app.cli import main

    assert main(["bench", "--only", "nope"]) == 2
    assert "unknown section" in capsys.readouterr().err
