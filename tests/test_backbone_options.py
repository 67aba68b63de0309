"""``gta eval --backbone-option KEY=VALUE``: a backbone setting for one run, in every process, keyed in the resume
state, refused where it does not apply."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from app.cli import main
from app.cli_args import parse_backbone_options
from gta_core import evaluation as ev
from gta_core.errors import BackboneError, GTAError
from gta_core.features.base import FeatureMap
from gta_core.scene import Frame
from tests.test_eval import ColorBackbone, make_tiny_dataset
from tests.test_realpairs import _pairs_file, _spatula_pair


class ConstantBackbone(ColorBackbone):
    """The colour grid plus a constant channel whose value is the ``constant`` option (default 0.2); with a
    ``trace`` option, each extraction appends its process id and constant to that file."""

    name = "constant-test"

    def extract(self, frame: Frame) -> FeatureMap:
        fm = super().extract(frame)
        grid = fm.grid.copy()
        grid[-1] = float(self.config.get("constant", 0.2))
        if "trace" in self.config:
            with open(self.config["trace"], "a") as f:
                f.write(f"{os.getpid()} {grid[-1].flat[0]:g}\n")
        return FeatureMap.covering(grid, (frame.height, frame.width), self.name)


@pytest.fixture
def constant_backbone(monkeypatch):
    from gta_core.features import registry

    monkeypatch.setitem(registry.BACKBONES, "constant-test", f"{__name__}:ConstantBackbone")


def _trace(path) -> list[tuple[int, float]]:
    return [(int(a), float(b)) for a, b in (line.split() for line in path.read_text().splitlines())]


def test_values_read_as_json_else_text():
    assert parse_backbone_options(["stride=4", "w_appearance=0.5", "register=false", "plane=ransac"]) == {
        "stride": 4,
        "w_appearance": 0.5,
        "register": False,
        "plane": "ransac",
    }
    assert parse_backbone_options(None) == {}
    for bad in (["stride"], ["=4"], ["stride="], ["stride=4", "stride=5"]):
        with pytest.raises(GTAError, match="--backbone-option"):
            parse_backbone_options(bad)


def test_options_reach_the_backbone_in_every_worker_and_key_the_resume_state(tmp_path, constant_backbone):
    data = make_tiny_dataset(tmp_path / "data", classes=("bowl",))
    quiet = dict(progress=False, log=lambda s: None, backbones=["constant-test"])
    one, two = tmp_path / "one.txt", tmp_path / "two.txt"
    ev.run_eval(data, tmp_path / "b", backbone_options={"constant": 5.0, "trace": str(one)}, **quiet)
    seen = _trace(one)
    assert len(seen) == 4 and {c for _, c in seen} == {5.0} and {p for p, _ in seen} == {os.getpid()}
    # two worker processes build their backbones with the same options
    opts = {"constant": 5.0, "trace": str(two)}
    ev.run_eval(data, tmp_path / "c", backbone_options=opts, workers=2, cache_dir=tmp_path / "cache2", **quiet)
    seen = _trace(two)
    assert len(seen) == 4 and {c for _, c in seen} == {5.0} and os.getpid() not in {p for p, _ in seen}
    # the same options resume every finished pair; others (or none) reuse nothing
    again = ev.run_eval(data, tmp_path / "c", backbone_options=opts, workers=2, **quiet)
    assert again.resumed == again.pairs > 0
    assert ev.run_eval(data, tmp_path / "c", backbone_options={**opts, "constant": 1.0}, **quiet).resumed == 0
    assert ev.run_eval(data, tmp_path / "c", **quiet).resumed == 0


def test_gta_eval_backbone_option_end_to_end_and_its_errors(tmp_path, constant_backbone, capsys):
    data = make_tiny_dataset(tmp_path / "data", classes=("bowl",), n_targets=1, n_refs=2)
    out = tmp_path / "out"
    args = ["eval", "--data", str(data), "--backbones", "constant-test", "--out", str(out), "--no-progress"]
    assert main([*args, "--backbone-option", "constant=5"]) == 0
    assert "backbone options: constant=5" in capsys.readouterr().out
    rows = json.loads((out / "results.json").read_text())
    assert rows and all(r["backbone"] == "constant-test" for r in rows)
    capsys.readouterr()
    for extra, needle in (
        (["--backbone-option", "constant"], "expected KEY=VALUE"),
        (["--backbone-option", "constant=1", "--backbone-option", "constant=2"], "given twice"),
    ):
        assert main([*args, *extra]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ") and needle in err[0], err
    assert main(["eval", "--publish", "--backbone-option", "stride=4"]) == 2
    assert "drop --backbone-option" in capsys.readouterr().err
    # the geometry backbone checks its keys and names the valid ones
    geo = ["eval", "--data", str(data), "--backbones", "geometry", "--out", str(tmp_path / "g"), "--no-progress"]
    assert main([*geo, "--backbone-option", "strid=4"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("error: ") and "unknown option(s) strid" in err and "stride" in err


def test_real_pairs_take_options_by_name_and_say_so(tmp_path, capsys):
    from gta_core.evaluation import real_pairs as rp
    from gta_core.features import get_backbone

    pf = _pairs_file(tmp_path, [_spatula_pair()])
    res = rp.evaluate_pairs(
        pf, tmp_path / "o", backbone="geometry", backbone_options={"stride": 4}, progress=False, images=False
    )
    assert res.method == "geometry (stride=4)"
    data = json.loads((tmp_path / "o" / "results.json").read_text())
    assert {r["method"] for r in data["rows"]} == {"geometry (stride=4)", "identity"}
    errs = [r["error_cm"] for r in data["rows"] if r["method"] != "identity"]
    assert all(e is not None and np.isfinite(e) for e in errs)
    with pytest.raises(BackboneError, match="by name"):
        rp.evaluate_pairs(pf, tmp_path / "p", backbone=get_backbone("geometry"), backbone_options={"stride": 4})
    # geometry-sift names its fusion's keys too
    args = ["eval", "--pairs", str(pf), "--backbone", "geometry-sift", "--out", str(tmp_path / "q"), "--no-progress"]
    assert main([*args, "--backbone-option", "w_apperance=0.5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown option(s) w_apperance" in err[0] and "w_appearance" in err[0], err


def test_real_pairs_use_the_estimator_asked_for(tmp_path, capsys):
    """``--estimator`` and ``--temperature`` reach the real-pair transfer (they were the synthetic protocol's only)."""
    from gta_core.evaluation import real_pairs as rp

    pf = _pairs_file(tmp_path, [_spatula_pair()])

    def predicted(res):
        return [r.pixel for r in res.rows if r.method == res.method and r.pixel is not None]

    soft = rp.evaluate_pairs(pf, tmp_path / "s", backbone="geometry", progress=False, images=False)
    hard = rp.evaluate_pairs(pf, tmp_path / "h", backbone="geometry", estimator="argmax", progress=False, images=False)
    assert soft.method == "geometry" and hard.method == "geometry (argmax, T=0.01)"
    # argmax picks a pixel of the target; the paper's soft-argmax projects a weighted mean of 3-D points
    assert predicted(hard) and all(float(x).is_integer() for px in predicted(hard) for x in px)
    assert predicted(soft) and not all(float(x).is_integer() for px in predicted(soft) for x in px)
    warm = rp.evaluate_pairs(pf, tmp_path / "w", backbone="geometry", temperature=0.5, progress=False, images=False)
    assert warm.method == "geometry (soft-argmax, T=0.5)" and predicted(warm) != predicted(soft)
    args = ["eval", "--pairs", str(pf), "--backbone", "geometry", "--out", str(tmp_path / "q"), "--no-progress"]
    assert main([*args, "--estimator", "median"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "unknown estimator 'median'" in err[0], err
