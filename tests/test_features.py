"""Neural feature backbones (dinov2, sd, sd-dino) on tiny random models of the real architectures.

The tiny models are saved with ``save_pretrained`` in the layout users have (``<dir>/dinov2-base``,
``<dir>/stable-diffusion-v1-5/{unet,vae,text_encoder,tokenizer,scheduler}``) and loaded back through
the same code users run (``GTA_WEIGHTS_DIR`` / ``weights_dir``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")
pytest.importorskip("diffusers")

from gta_core.errors import BackboneError, WeightsNotFoundError  # noqa: E402
from gta_core.features import get_backbone  # noqa: E402
from gta_core.features.base import BaseBackbone, FeatureMap  # noqa: E402
from gta_core.features.dinov2 import PATCH, DINOv2Backbone, fit_size  # noqa: E402
from gta_core.features.fusion import co_pca, fit_pca  # noqa: E402
from gta_core.features.sd import SDBackbone, decoder_layers  # noqa: E402
from gta_core.features.sd_dino import SDDINOBackbone  # noqa: E402
from gta_core.scene import Camera, Frame  # noqa: E402

TINY_HIDDEN = 32
UNET_CH = (8, 16, 32, 32)


def make_frame(w: int = 100, h: int = 75, seed: int = 0, name: str = "f") -> Frame:
    rng = np.random.default_rng(seed)
    color = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    K = np.array([[80.0, 0, w / 2], [0, 80.0, h / 2], [0, 0, 1]])
    depth = np.full((h, w), 0.4, np.float32)
    return Frame(color, Camera(w, h, K, 0.001, np.eye(4)), depth, name=name)


def save_tiny_dinov2(path: Path) -> None:
    from transformers import Dinov2Config, Dinov2Model

    torch.manual_seed(0)
    cfg = Dinov2Config(
        hidden_size=TINY_HIDDEN,
        num_hidden_layers=2,
        num_attention_heads=2,
        intermediate_size=64,
        patch_size=PATCH,
        image_size=56,
    )
    Dinov2Model(cfg).save_pretrained(path)


def save_tiny_sd(path: Path) -> None:
    from diffusers import AutoencoderKL, PNDMScheduler, UNet2DConditionModel
    from transformers import CLIPTextConfig, CLIPTextModel

    torch.manual_seed(0)
    UNet2DConditionModel(
        sample_size=8,
        in_channels=4,
        out_channels=4,
        block_out_channels=UNET_CH,
        layers_per_block=2,
        down_block_types=("CrossAttnDownBlock2D",) * 3 + ("DownBlock2D",),
        up_block_types=("UpBlock2D",) + ("CrossAttnUpBlock2D",) * 3,
        cross_attention_dim=32,
        attention_head_dim=2,
        norm_num_groups=4,
    ).save_pretrained(path / "unet")
    AutoencoderKL(
        in_channels=3,
        out_channels=3,
        down_block_types=("DownEncoderBlock2D",) * 4,
        up_block_types=("UpDecoderBlock2D",) * 4,
        block_out_channels=(4, 8, 8, 8),
        layers_per_block=1,
        latent_channels=4,
        norm_num_groups=2,
        sample_size=32,
    ).save_pretrained(path / "vae")
    vocab = {"<|startoftext|>": 0, "<|endoftext|>": 1}
    for c in "abcdefghijklmnopqrstuvwxyz":
        vocab[c] = len(vocab)
        vocab[c + "</w>"] = len(vocab)
    # the tokenizer in the files the v1-5 repo ships (vocab.json + merges.txt), not a tokenizer.json
    tok = path / "tokenizer"
    tok.mkdir(parents=True)
    (tok / "vocab.json").write_text(json.dumps(vocab))
    (tok / "merges.txt").write_text("#version: 0.2\n")
    special = {"bos_token": "<|startoftext|>", "eos_token": "<|endoftext|>", "pad_token": "<|endoftext|>"}
    (tok / "special_tokens_map.json").write_text(json.dumps({**special, "unk_token": "<|endoftext|>"}))
    (tok / "tokenizer_config.json").write_text(json.dumps({"model_max_length": 77, "tokenizer_class": "CLIPTokenizer"}))
    CLIPTextModel(
        CLIPTextConfig(
            vocab_size=len(vocab),
            hidden_size=32,
            intermediate_size=37,
            num_attention_heads=4,
            num_hidden_layers=2,
            max_position_embeddings=77,
            bos_token_id=0,
            eos_token_id=1,
            pad_token_id=1,
        )
    ).save_pretrained(path / "text_encoder")
    # The v1-5 repo ships a PNDM scheduler config; so does this one.
    PNDMScheduler(
        num_train_timesteps=1000, beta_schedule="scaled_linear", beta_start=0.00085, beta_end=0.012
    ).save_pretrained(path / "scheduler")


@pytest.fixture(scope="module", autouse=True)
def _one_thread():  # noqa: ANN202
    """Tiny models gain nothing from threads, and on a shared CI machine threads oversubscribe the cores."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def weights_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("weights")
    save_tiny_dinov2(d / "dinov2-base")
    save_tiny_sd(d / "stable-diffusion-v1-5")
    return d


@pytest.fixture()
def env_weights(weights_dir: Path, monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    monkeypatch.setenv("GTA_WEIGHTS_DIR", str(weights_dir))
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "empty-hub"))
    return weights_dir


@pytest.fixture(scope="module")
def dino(weights_dir: Path) -> DINOv2Backbone:
    return DINOv2Backbone(size=112, weights_dir=str(weights_dir))


@pytest.fixture(scope="module")
def sd(weights_dir: Path) -> SDBackbone:
    return SDBackbone(size=128, weights_dir=str(weights_dir))


# --------------------------------------------------------------------------- dinov2


def test_fit_size_multiples_and_aspect() -> None:
    for h, w, s in [(480, 640, 448), (75, 100, 112), (1000, 333, 840), (14, 14, 14)]:
        hr, wr = fit_size(h, w, s, 14)
        assert hr % 14 == 0 and wr % 14 == 0
        assert abs(max(hr, wr) - s) <= 7
        assert abs(hr / wr - h / w) < 14 / min(hr, wr) + 1e-9
    with pytest.raises(BackboneError):
        fit_size(10, 10, 5, 14)


def test_dinov2_loads_through_weights_env_and_shapes(env_weights: Path) -> None:
    bb = get_backbone("dinov2", size=112)
    assert isinstance(bb, DINOv2Backbone)
    fm = bb.extract(make_frame(100, 75))
    assert fm.backbone == "dinov2"
    assert fm.grid.shape == (TINY_HIDDEN, 6, 8) and fm.grid.dtype == np.float32
    assert fm.image_size == (75, 100)
    assert fm.scale == pytest.approx((100 / 8, 75 / 6))
    assert fm.config["size"] == 112 and fm.config["patch"] == 14 and fm.config["dtype"] == "float32"
    assert np.isfinite(fm.grid).all()


def test_dinov2_raw_block_output_differs_from_final_norm(dino: DINOv2Backbone, weights_dir: Path) -> None:
    raw = DINOv2Backbone(size=112, final_norm=False, weights_dir=str(weights_dir))
    f = make_frame()
    a, b = dino.extract(f).grid, raw.extract(f).grid
    assert a.shape == b.shape and not np.allclose(a, b)


class _PatchMean(torch.nn.Module):
    """A stand-in ViT whose patch token is the mean of the (normalised) pixels in its 14x14 patch."""

    def forward(self, pixel_values: torch.Tensor, output_hidden_states: bool = False):  # noqa: ANN201
        pooled = torch.nn.functional.avg_pool2d(pixel_values, PATCH)  # (1, 3, hg, wg)
        tokens = pooled.flatten(2).transpose(1, 2)
        tokens = torch.cat([torch.zeros_like(tokens[:, :1]), tokens], dim=1)  # CLS first

        class Out:
            last_hidden_state = tokens
            hidden_states = (tokens,)

        return Out()


@pytest.mark.parametrize("w,h,size", [(150, 100, 168), (97, 61, 140), (200, 150, 98)])
def test_dinov2_grid_to_pixel_mapping_is_exact(w: int, h: int, size: int) -> None:
    # colour encodes position: R = u, G = v (both < 256), so a cell's feature is the pixel it is centred on
    v, u = np.mgrid[0:h, 0:w]
    color = np.stack([u, v, np.zeros_like(u)], axis=-1).astype(np.uint8)
    frame = Frame(color, Camera(w, h, np.array([[50.0, 0, w / 2], [0, 50, h / 2], [0, 0, 1]]), 0.001, np.eye(4)))
    bb = DINOv2Backbone(size=size, module=_PatchMean(), device="cpu")
    fm = bb.extract(frame)
    mean = np.array([0.485, 0.456, 0.406])
    std = np.array([0.229, 0.224, 0.225])
    pix = (fm.grid.transpose(1, 2, 0) * std + mean) * 255.0  # (hg, wg, 3): mean colour = mean position
    hg, wg = fm.grid_size
    gy, gx = np.mgrid[0:hg, 0:wg]
    uv = fm.grid_to_pixel(np.stack([gx.ravel(), gy.ravel()], 1)).reshape(hg, wg, 2)
    inner = (slice(1, -1), slice(1, -1))  # border cells see the image edge's clamping in the resize
    assert np.abs(pix[..., 0][inner] - uv[..., 0][inner]).max() < 0.02
    assert np.abs(pix[..., 1][inner] - uv[..., 1][inner]).max() < 0.02
    assert np.abs(pix[..., :2] - uv).max() < 1.0
    # and back: pixel_to_grid inverts grid_to_pixel
    assert np.allclose(fm.pixel_to_grid(uv.reshape(-1, 2)), np.stack([gx.ravel(), gy.ravel()], 1))


# --------------------------------------------------------------------------- sd


def test_sd_hooks_capture_configured_layers_shapes(env_weights: Path) -> None:
    bb = get_backbone("sd", size=128)
    f = make_frame(100, 75)
    maps = bb.extract_layers(f)
    hr, wr = bb.input_size(75, 100)
    assert (hr, wr) == (128, 64 * round(100 / 75 * 128 / 64)) or (hr % 64 == 0 and wr % 64 == 0)
    # up_blocks.0/1/2: channels (32, 32, 16) at 1/32, 1/16, 1/8 of the input
    assert [m.grid.shape[0] for m in maps] == [UNET_CH[3], UNET_CH[2], UNET_CH[1]]
    for m, stride in zip(maps, (32, 16, 8), strict=True):
        assert m.grid_size == (hr // stride, wr // stride)
        assert m.scale == pytest.approx((100 / (wr // stride), 75 / (hr // stride)))
        assert m.image_size == (75, 100)
    assert [m.config["layer"] for m in maps] == ["up_blocks.0", "up_blocks.1", "up_blocks.2"]


def test_sd_output_blocks_indexing_matches_up_blocks(sd: SDBackbone, weights_dir: Path) -> None:
    names = [n for n, _ in decoder_layers(sd.parts.unet)]
    assert names == [f"output_blocks.{k}" for k in range(12)]
    f = make_frame()
    alt = SDBackbone(
        size=128, weights_dir=str(weights_dir), layers=("output_blocks.2", "output_blocks.5", "output_blocks.8")
    )
    for a, b in zip(sd.extract_layers(f), alt.extract_layers(f), strict=True):
        np.testing.assert_allclose(a.grid, b.grid, rtol=1e-5, atol=1e-6)
    paper = SDBackbone(size=128, weights_dir=str(weights_dir), layers="paper")
    pm = paper.extract_layers(f)
    assert [m.grid.shape[0] for m in pm] == [UNET_CH[3], UNET_CH[2], UNET_CH[0]]
    assert pm[1].grid_size == pm[0].grid_size  # output_blocks.4 is before up_blocks[1]'s upsampler
    with pytest.raises(BackboneError):
        SDBackbone(size=128, weights_dir=str(weights_dir), layers=("output_blocks.12",)).extract_layers(f)
    with pytest.raises(BackboneError):
        SDBackbone(size=128, weights_dir=str(weights_dir), layers=("decoder.3",))


def test_sd_seeded_determinism_and_ensemble(weights_dir: Path) -> None:
    f = make_frame()
    sd = SDBackbone(size=64, weights_dir=str(weights_dir))
    a = sd.extract_layers(f)
    b = sd.extract_layers(f)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.grid, y.grid)
    other = SDBackbone(size=64, weights_dir=str(weights_dir), seed=1).extract_layers(f)
    assert not np.allclose(a[2].grid, other[2].grid)
    ens = SDBackbone(size=64, weights_dir=str(weights_dir), ensemble_size=2).extract_layers(f)
    # the ensemble of seeds 0 and 1 is the mean of the two single-seed runs (each batch item runs on its own)
    for e_, x, y in zip(ens, a, other, strict=True):
        np.testing.assert_allclose(e_.grid, (x.grid + y.grid) / 2, rtol=1e-4, atol=1e-5)


def test_sd_only_features_are_unit_norm(sd: SDBackbone) -> None:
    fa, fb = sd.extract_pair(make_frame(seed=0), make_frame(seed=1))
    n = np.linalg.norm(fa.grid, axis=0)
    np.testing.assert_allclose(n, 1.0, atol=1e-5)
    assert fa.grid.shape[0] == UNET_CH[3] + UNET_CH[2] + UNET_CH[1]  # tiny layers have < 256 channels
    assert fa.backbone == "sd" and fa.grid_size == sd.extract_layers(make_frame())[2].grid_size


# --------------------------------------------------------------------------- co-PCA and fusion


def test_fit_pca_orthonormal_sorted_and_capped() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(500, 40)) * np.linspace(5, 0.1, 40)
    p = fit_pca(x, 256)
    assert p.components.shape == (40, 40)  # capped at the channel count
    np.testing.assert_allclose(p.components.T @ p.components, np.eye(40), atol=1e-10)
    assert np.all(np.diff(p.explained) <= 1e-9)
    p8 = fit_pca(x, 8)
    assert p8.components.shape == (40, 8)
    # the top component is the best rank-1 direction: the highest-variance axis
    assert np.argmax(np.abs(p8.components[:, 0])) == 0


def test_co_pca_is_fitted_jointly() -> None:
    rng = np.random.default_rng(1)
    a = rng.normal(size=(20, 6, 5)).astype(np.float32)
    b = (rng.normal(size=(20, 4, 7)) + 3.0).astype(np.float32)
    (pa, pb), pca = co_pca([a, b], 256)
    assert pa.shape == (20, 6, 5) and pb.shape == (20, 4, 7)
    both = np.concatenate([a.reshape(20, -1).T, b.reshape(20, -1).T])
    np.testing.assert_allclose(pca.mean, both.mean(0), atol=1e-5)
    # joint projections are centred together, not each on its own
    allp = np.concatenate([pa.reshape(20, -1), pb.reshape(20, -1)], axis=1)
    np.testing.assert_allclose(allp.mean(axis=1), 0, atol=1e-4)
    assert abs(pa.reshape(20, -1).mean(axis=1)).max() > 0.1
    # a lossless rank: the projection preserves pairwise distances
    d0 = np.linalg.norm(both[0] - both[40])
    d1 = np.linalg.norm(allp[:, 0] - allp[:, 40])
    assert d1 == pytest.approx(d0, rel=1e-4)
    (qa, _), _ = co_pca([a, b], 3)
    assert qa.shape[0] == 3


def test_sd_dino_co_pca_fusion_norms_and_grid(env_weights: Path) -> None:
    bb = get_backbone("sd-dino", dino_size=112, sd_size=128, pca_dims=8)
    assert isinstance(bb, SDDINOBackbone)
    ra, tb = bb.extract_pair(make_frame(100, 75, 0), make_frame(120, 90, 1))
    n_sd = 8 * 3  # each tiny layer PCA'd to 8 dims
    for fm in (ra, tb):
        assert fm.backbone == "sd-dino" and fm.grid.shape[0] == n_sd + TINY_HIDDEN
        np.testing.assert_allclose(np.linalg.norm(fm.grid[:n_sd], axis=0), 1, atol=1e-5)
        np.testing.assert_allclose(np.linalg.norm(fm.grid[n_sd:], axis=0), 1, atol=1e-5)
        np.testing.assert_allclose(np.linalg.norm(fm.grid, axis=0), np.sqrt(2), atol=1e-5)
        assert fm.config["pca_fit"] == "joint" and fm.config["sd"]["layers"] == [
            "up_blocks.0",
            "up_blocks.1",
            "up_blocks.2",
        ]
    assert ra.grid_size == (6, 8) and tb.grid_size == bb.dino.extract(make_frame(120, 90, 1)).grid_size
    single = bb.extract(make_frame(100, 75, 0))
    assert single.config["pca_fit"] == "single" and single.grid.shape == ra.grid.shape
    assert not np.allclose(single.grid[:n_sd], ra.grid[:n_sd])  # a different (single-frame) basis


def test_sd_dino_raw_fusion_is_renormalised(weights_dir: Path) -> None:
    bb = SDDINOBackbone(fusion="raw", dino_size=112, sd_size=128, weights_dir=str(weights_dir), dino_weight=2.0)
    fa, _ = bb.extract_pair(make_frame(seed=0), make_frame(seed=1))
    raw_sd = UNET_CH[3] + UNET_CH[2] + UNET_CH[1]
    assert fa.grid.shape[0] == raw_sd + TINY_HIDDEN
    np.testing.assert_allclose(np.linalg.norm(fa.grid, axis=0), 1, atol=1e-5)
    # the DINO branch carries weight 2 against the SD branch's 1
    r = np.linalg.norm(fa.grid[raw_sd:], axis=0) / np.linalg.norm(fa.grid[:raw_sd], axis=0)
    np.testing.assert_allclose(r, 2.0, rtol=1e-4)
    with pytest.raises(BackboneError):
        SDDINOBackbone(fusion="mean", weights_dir=str(weights_dir))


# --------------------------------------------------------------------------- weights errors and auto


def test_missing_weights_raise_clear_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hub"))
    monkeypatch.delenv("GTA_WEIGHTS_DIR", raising=False)
    for name in ("dinov2", "sd", "sd-dino"):
        with pytest.raises(WeightsNotFoundError) as e:
            get_backbone(name, weights_dir=str(tmp_path / "nothing"))
        msg = str(e.value)
        assert "not found" in msg and str(tmp_path / "nothing") in msg and "gta weights download" in msg
        assert "GTA_WEIGHTS_DIR" in msg


def test_unsafe_pickle_only_weights_are_refused(tmp_path: Path, weights_dir: Path) -> None:
    import shutil

    d = tmp_path / "dinov2-base"
    shutil.copytree(weights_dir / "dinov2-base", d)
    (d / "model.safetensors").rename(d / "pytorch_model.bin")
    with pytest.raises(WeightsNotFoundError, match="model.safetensors"):
        DINOv2Backbone(model=str(d))


def test_auto_picks_sd_dino_with_all_weights(env_weights: Path) -> None:
    from gta_core.features import get_backbone_with_reason

    bb, reason = get_backbone_with_reason("auto", dino_size=112, sd_size=128)
    assert bb.name == "sd-dino" and "sd-dino" in reason


def test_auto_falls_back_to_dinov2_then_geometry(
    tmp_path: Path, weights_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import shutil

    from gta_core.features import resolve_auto

    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hub"))
    monkeypatch.delenv("GTA_WEIGHTS_DIR", raising=False)
    only_dino = tmp_path / "w"
    shutil.copytree(weights_dir / "dinov2-base", only_dino / "dinov2-base")
    name, reason = resolve_auto(weights_dir=str(only_dino))
    assert name == "dinov2" and "stable-diffusion-v1-5" in reason and "missing" in reason
    name, reason = resolve_auto(weights_dir=str(tmp_path / "empty"))
    assert name == "geometry-sift" and "no model weights" in reason and "GTA_WEIGHTS_DIR" in reason


# --------------------------------------------------------------------------- cache


class _Counting(DINOv2Backbone):
    calls = 0

    def extract(self, frame: Frame) -> FeatureMap:
        type(self).calls += 1
        return super().extract(frame)


def test_cache_hit_skips_the_model(tmp_path: Path, weights_dir: Path) -> None:
    from gta_core.features.cache import FeatureCache, cached

    bb = _Counting(size=112, weights_dir=str(weights_dir))
    cache = FeatureCache(tmp_path / "cache", memory_items=4)
    f = make_frame()
    a = cache.extract(bb, f)
    b = cache.extract(bb, f)
    assert _Counting.calls == 1 and cache.hits == 1 and cache.misses == 1
    np.testing.assert_array_equal(a.grid, b.grid)
    # a fresh cache on the same folder hits the disk
    disk = FeatureCache(tmp_path / "cache", memory_items=4)
    c = disk.extract(bb, f)
    assert _Counting.calls == 1 and disk.hits == 1
    assert c.config == a.config and c.scale == a.scale and c.offset == a.offset and c.image_size == a.image_size
    np.testing.assert_array_equal(c.grid, a.grid)
    # the key changes with the image content and the config
    g = make_frame(seed=5)
    disk.extract(bb, g)
    assert _Counting.calls == 2
    bb2 = _Counting(size=140, weights_dir=str(weights_dir))
    disk.extract(bb2, f)
    assert _Counting.calls == 3
    # the wrapper keeps the protocol
    w = cached(bb, disk)
    assert w.name == "dinov2" and w.config == bb.config
    w.extract(f)
    assert _Counting.calls == 3
    files = list((tmp_path / "cache").glob("*.npz"))
    assert len(files) == 3
    with np.load(files[0], allow_pickle=False) as z:  # no pickled objects inside
        assert set(z.files) <= {"grid", "meta", "valid"}


class _PairFuser(BaseBackbone):
    """A stand-in pair-fusing backbone (its features depend on both frames), counting its calls."""

    name = "pair-stub"
    calls = 0

    def extract(self, frame: Frame) -> FeatureMap:
        return self.extract_pair(frame, frame)[0]

    def extract_pair(self, reference: Frame, target: Frame) -> tuple[FeatureMap, FeatureMap]:
        type(self).calls += 1
        both = float(reference.color.mean() + 2 * target.color.mean())
        g = np.full((2, 3, 4), both, np.float32)
        return FeatureMap.covering(g, reference.color.shape[:2], self.name), FeatureMap.covering(
            g, target.color.shape[:2], self.name
        )


def test_cache_pair_key_and_lru(tmp_path: Path) -> None:
    from gta_core.features.cache import FeatureCache

    bb = _PairFuser(k=1)
    cache = FeatureCache(tmp_path / "c", memory_items=1, disk=False)
    f0, f1 = make_frame(seed=0), make_frame(seed=1)
    a, b = cache.extract_pair(bb, f0, f1)
    a2, _ = cache.extract_pair(bb, f0, f1)
    assert _PairFuser.calls == 2 and cache.hits == 0  # an LRU of 1 map cannot hold a pair (2 maps)
    big = FeatureCache(tmp_path / "c", memory_items=8)
    big.extract_pair(bb, f0, f1)
    big.extract_pair(bb, f0, f1)
    assert _PairFuser.calls == 3 and big.hits == 1
    np.testing.assert_array_equal(a.grid, a2.grid)
    c, _ = big.extract_pair(bb, f1, f0)  # order matters: reference first
    assert _PairFuser.calls == 4 and not np.allclose(c.grid, a.grid)
    disk = FeatureCache(tmp_path / "c", memory_items=8)  # a new process: hits on disk
    d, _ = disk.extract_pair(bb, f0, f1)
    assert _PairFuser.calls == 4 and disk.hits == 1
    np.testing.assert_array_equal(d.grid, a.grid)


def test_non_fusing_backbones_are_cached_per_frame(tmp_path: Path, dino: DINOv2Backbone) -> None:
    from gta_core.features.cache import FeatureCache

    cache = FeatureCache(tmp_path, disk=False)
    f0, f1 = make_frame(seed=0), make_frame(seed=1)
    cache.extract_pair(dino, f0, f1)
    cache.extract(dino, f1)
    cache.extract_pair(dino, f1, f0)
    assert cache.misses == 2 and cache.hits == 3


def test_progress_bar_shown_for_neural_backbones(
    tmp_path: Path, dino: DINOv2Backbone, capsys: pytest.CaptureFixture[str]
) -> None:
    from gta_core.features.cache import FeatureCache

    FeatureCache(tmp_path, disk=False, progress=True).extract_many(dino, [make_frame(seed=0), make_frame(seed=1)])
    assert "dinov2 features" in capsys.readouterr().err
    FeatureCache(tmp_path, disk=False, progress=False).extract(dino, make_frame(seed=2))
    assert "dinov2 features" not in capsys.readouterr().err


@settings(max_examples=25, deadline=None)
@given(
    n=st.integers(2, 40),
    c=st.integers(1, 12),
    dims=st.integers(1, 300),
    seed=st.integers(0, 2**16),
)
def test_pca_properties(n: int, c: int, dims: int, seed: int) -> None:
    x = np.random.default_rng(seed).normal(size=(n, c)) * 3 + 1
    p = fit_pca(x, dims)
    k = min(dims, c)
    assert p.components.shape == (c, k)
    np.testing.assert_allclose(p.components.T @ p.components, np.eye(k), atol=1e-8)
    y = p.transform(x)
    np.testing.assert_allclose(y.mean(axis=0), 0, atol=1e-4)
    # the variance along each component is what it claims, in decreasing order
    np.testing.assert_allclose(y.var(axis=0, ddof=1), p.explained, rtol=1e-3, atol=1e-4)
    assert np.all(np.diff(p.explained) <= 1e-6 * max(1.0, p.explained[0]))
