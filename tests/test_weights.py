"""Weights look-up (weights dir, env var, HF cache layout), auto choice, download failing fast, `gta weights`."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from app.cli import main
from gta_core.errors import BackboneError, WeightsNotFoundError
from gta_core.features import device, weights


def _fake_model(folder: Path, model: str) -> Path:
    """The required files of ``model`` as empty placeholders (enough for the look-up, not for loading)."""
    for alts in weights.MODELS[model].required:
        p = folder / alts[0]
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(b"{}")
    return folder


@pytest.fixture(autouse=True)
def _isolated(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hub"))
    monkeypatch.delenv("GTA_WEIGHTS_DIR", raising=False)
    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)


def test_nothing_found_anywhere(tmp_path: Path) -> None:
    rows = weights.status()
    assert [r.model for r in rows] == ["dinov2-base", "stable-diffusion-v1-5"]
    assert not any(r.found for r in rows)
    assert all(str(tmp_path / "hub") in r.looked_in[-1] for r in rows)
    with pytest.raises(WeightsNotFoundError, match="dinov2-base.*gta weights download"):
        weights.locate("dinov2-base")


def test_weights_dir_layouts_option_and_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    d = tmp_path / "w"
    _fake_model(d / "dinov2-base", "dinov2-base")
    _fake_model(d / "runwayml" / "stable-diffusion-v1-5", "stable-diffusion-v1-5")  # a repo-id layout
    assert weights.locate("dinov2-base", d) == d / "dinov2-base"
    assert weights.locate("stable-diffusion-v1-5", d) == d / "runwayml" / "stable-diffusion-v1-5"
    assert weights.resolve_auto(weights_dir=str(d))[0] == "sd-dino"
    monkeypatch.setenv("GTA_WEIGHTS_DIR", str(d))
    st = weights.find("facebook/dinov2-base")  # a repo id names the same model
    assert st.found and st.source == "weights dir" and st.path == d / "dinov2-base"
    assert weights.resolve_auto()[0] == "sd-dino"


def test_partial_model_is_not_found_and_names_the_missing_file(tmp_path: Path) -> None:
    d = tmp_path / "w"
    _fake_model(d / "stable-diffusion-v1-5", "stable-diffusion-v1-5")
    (d / "stable-diffusion-v1-5" / "unet" / "diffusion_pytorch_model.safetensors").unlink()
    st = weights.find("stable-diffusion-v1-5", d)
    assert not st.found and st.missing == ["unet/diffusion_pytorch_model.safetensors"]
    with pytest.raises(WeightsNotFoundError, match="unet/diffusion_pytorch_model.safetensors"):
        weights.locate("stable-diffusion-v1-5", d)


def test_hf_cache_layout_prefers_refs_main(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    hub = tmp_path / "hfhome" / "hub"
    monkeypatch.delenv("HF_HUB_CACHE")
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hfhome"))
    repo = hub / "models--facebook--dinov2-base"
    _fake_model(repo / "snapshots" / "aaa", "dinov2-base")
    _fake_model(repo / "snapshots" / "bbb", "dinov2-base")
    (repo / "refs").mkdir(parents=True)
    (repo / "refs" / "main").write_text("aaa")
    st = weights.find("dinov2-base")
    assert st.found and st.source == "hf cache" and st.path == repo / "snapshots" / "aaa"
    name, reason = weights.resolve_auto()
    assert name == "dinov2" and "stable-diffusion-v1-5 weights are missing" in reason


def test_auto_geometry_reason_says_what_is_missing() -> None:
    name, reason = weights.resolve_auto()
    assert name == "geometry-sift"
    assert "dinov2-base" in reason and "stable-diffusion-v1-5" in reason and "GTA_WEIGHTS_DIR" in reason


def test_download_fails_fast_without_network(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HF_ENDPOINT", "http://127.0.0.1:9")  # the discard port: nothing listens
    t = time.monotonic()
    with pytest.raises(BackboneError, match="not reachable"):
        weights.download(timeout=2.0)
    assert time.monotonic() - t < 5.0
    with pytest.raises(BackboneError, match="unknown model"):
        weights.download(["dinov2-huge"])
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    with pytest.raises(BackboneError, match="HF_HUB_OFFLINE"):
        weights.download()


def test_cli_status_table(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = tmp_path / "w"
    _fake_model(d / "dinov2-base", "dinov2-base")
    assert main(["weights", "status", "--weights-dir", str(d)]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    header = next(i for i, line in enumerate(lines) if line.startswith("model"))
    assert lines[header].split()[:3] == ["model", "found", "path"]
    assert lines[header + 1].split()[:3] == ["dinov2-base", "yes", str(d / "dinov2-base")]
    assert lines[header + 2].split()[:2] == ["stable-diffusion-v1-5", "no"]
    assert "auto: using dinov2" in out


def test_cli_download_error_line(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("HF_ENDPOINT", "http://127.0.0.1:9")
    assert main(["weights", "download", "--timeout", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: cannot download weights")


def test_device_choice_on_cpu() -> None:
    torch = pytest.importorskip("torch")
    if torch.cuda.is_available():
        assert device.choose()[0] == "cuda"
        assert device.choose()[1] in ("float16", "bfloat16")
    else:
        assert device.choose() == ("cpu", "float32")
        with pytest.raises(BackboneError, match="CUDA is not available"):
            device.choose("cuda")
    assert device.choose("cpu", "fp16") == ("cpu", "float16")
    with pytest.raises(BackboneError, match="unknown dtype"):
        device.choose("cpu", "int8")
    with pytest.raises(BackboneError, match="unknown device"):
        device.choose("tpu")
