"""End to end: keypoint transfer between synthetic instances of one class, with the geometry backbone.

The test grounds one small pair per class; the per-class 3D error measurement behind the issue's goal
(median <= 1 cm) runs as a script:

    python tests/test_correspondence_e2e.py --classes spatula,pan,mug,bowl --variants 3 --configs 2 --references 2
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _geometry_available() -> bool:
    try:
        import gta_core.features.geometry  # noqa: F401
        import gta_core.synth  # noqa: F401
    except ImportError:
        return False
    return True


def pair_errors(data: Path, cls: str, estimator: str = "soft-argmax") -> list[dict]:
    """3D errors (metres) of every visible keypoint of every reference-target pair of ``cls``."""
    from gta_core.correspondence import transfer
    from gta_core.errors import GTAError
    from gta_core.features import get_backbone
    from gta_core.scene import load_frame, load_keypoints

    index = json.loads((data / "index.json").read_text())
    frames = [f for f in index["frames"] if f["class"] == cls]
    refs = [f for f in frames if f["role"] == "reference"]
    tgts = [f for f in frames if f["role"] == "target"]
    bb = get_backbone("geometry")
    rows = []
    for r in refs:
        ref = load_frame(data / r["path"])
        kps = load_keypoints(data / r["path"] / "keypoints.json", ref.camera)
        for t in tgts:
            tgt = load_frame(data / t["path"])
            gt = json.loads((data / t["path"] / "gt.json").read_text())["keypoints"]
            try:
                res = transfer(ref, kps, tgt, backbone=bb, estimator=estimator)
            except GTAError as e:
                rows.append(
                    {
                        "class": cls,
                        "reference": r["path"],
                        "reference_depth": r["has_depth"],
                        "target": t["path"],
                        "keypoint": None,
                        "error_m": None,
                        "failed": str(e),
                    }
                )
                continue
            for name, k in res.keypoints.items():
                if name not in gt or not gt[name].get("visible", True):
                    continue
                err = float(np.linalg.norm(k.point - np.asarray(gt[name]["point"])))
                rows.append(
                    {
                        "class": cls,
                        "reference": r["path"],
                        "reference_depth": r["has_depth"],
                        "target": t["path"],
                        "keypoint": name,
                        "error_m": err,
                        "score": k.score,
                        "low_confidence": k.low_confidence,
                    }
                )
    return rows


@pytest.mark.skipif(not _geometry_available(), reason="geometry backbone or synth not present")
def test_transfer_between_two_synthetic_instances(tmp_path):
    from gta_core.synth import generate_dataset

    generate_dataset(tmp_path, classes="spatula", variants=1, configs=1, references=1, seed=3, progress=False)
    rows = pair_errors(tmp_path, "spatula")
    assert not [r for r in rows if r["error_m"] is None], rows
    assert {r["keypoint"] for r in rows} >= {"handle", "tip"}
    errs = np.array([r["error_m"] for r in rows])
    assert np.isfinite(errs).all()
    # Measured 0.14 cm (geometry backbone, this pair); the bound is that plus a 0.35 cm margin. The per-class
    # accuracy is guarded by tests/test_protocol_ci.py and measured in full by `gta eval --publish`.
    assert np.median(errs) < 0.0050, rows


@pytest.mark.skipif(not _geometry_available(), reason="geometry backbone or synth not present")
def test_gta_ground_on_a_synthetic_pair(tmp_path, capsys):
    from app.cli import main
    from gta_core.synth import generate_dataset

    generate_dataset(tmp_path, classes="pan", variants=1, configs=1, references=1, seed=5, progress=False)
    out = tmp_path / "g.json"
    ref = tmp_path / "pan" / "reference_0"
    tgt = tmp_path / "pan" / "target_v0_c0"
    argv = ["ground", "--reference", str(ref), "--keypoints", str(ref / "keypoints.json"), "--target", str(tgt)]
    assert main([*argv, "--backbone", "geometry", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    gt = json.loads((tgt / "gt.json").read_text())["keypoints"]
    assert doc["backbone"] == "geometry"
    errs = [np.linalg.norm(np.array(doc["keypoints"][n]["point"]) - gt[n]["point"]) for n in gt if gt[n]["visible"]]
    # Measured 2.03 cm (geometry backbone, this pair: center and rim 2.0 cm, handle 3.9 cm); bound = that + 0.45 cm.
    assert np.median(errs) < 0.0248
    assert "center" in capsys.readouterr().out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="median 3D keypoint error per class, geometry backbone")
    p.add_argument("--classes", default="spatula,pan,mug,bowl,whisk,screw,screwdriver,plate_hole")
    p.add_argument("--variants", type=int, default=3)
    p.add_argument("--configs", type=int, default=2)
    p.add_argument("--references", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--estimator", default="soft-argmax")
    p.add_argument("--data", default=None, help="reuse a dataset folder (generated there if missing)")
    p.add_argument("--out", default=None, help="write the per-keypoint rows as JSON")
    a = p.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    import tempfile

    from gta_core.synth import generate_dataset

    data = Path(a.data or tempfile.mkdtemp(prefix="gta_e2e_"))
    if not (data / "index.json").is_file():
        generate_dataset(data, a.classes, a.variants, a.configs, a.references, a.seed, progress=True)
    all_rows = []
    head = (
        f"{'class':<12} {'refs':<6} {'pairs':>5} {'failed':>6} {'kps':>4} {'median cm':>9} {'mean cm':>8} {'p90 cm':>7}"
    )
    print(head + "  per keypoint (median cm)")
    for cls in a.classes.split(","):
        rows_all = pair_errors(data, cls, a.estimator)
        all_rows += rows_all
        for label, want in (("all", None), ("rgbd", True), ("rgb", False)):
            _report(cls, label, [r for r in rows_all if want is None or r["reference_depth"] == want])
    if a.out:
        Path(a.out).write_text(json.dumps(all_rows, indent=1))
    return 0


def _report(cls: str, label: str, rows_all: list[dict]) -> None:
    failed = len({(r["reference"], r["target"]) for r in rows_all if r["error_m"] is None})
    rows = [r for r in rows_all if r["error_m"] is not None]
    if not rows:
        print(f"{cls:<12} {label:<6} {0:>5} {failed:>6}")
        return
    e = np.array([r["error_m"] for r in rows]) * 100
    per: dict[str, list[float]] = {}
    for r in rows:
        per.setdefault(r["keypoint"], []).append(r["error_m"] * 100)
    per_s = ", ".join(f"{k} {np.median(v):.2f}" for k, v in per.items())
    pairs = len({(r["reference"], r["target"]) for r in rows})
    print(
        f"{cls:<12} {label:<6} {pairs:>5} {failed:>6} {len(e):>4} {np.median(e):>9.2f} {e.mean():>8.2f} "
        f"{np.percentile(e, 90):>7.2f}  {per_s}"
    )


if __name__ == "__main__":
    raise SystemExit(main())
