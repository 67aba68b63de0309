"""Where model weights are found, how they are loaded (safely), and how they are fetched.

Two models are known:

- ``dinov2-base``: the Hugging Face repo ``facebook/dinov2-base`` (transformers ``Dinov2Model``);
- ``stable-diffusion-v1-5``: ``stable-diffusion-v1-5/stable-diffusion-v1-5`` (or the older
  ``runwayml/stable-diffusion-v1-5``), of which only ``unet``, ``vae``, ``text_encoder``,
  ``tokenizer`` and ``scheduler`` are used.

Look-up order (the first that holds every required file wins):

1. the weights directory: the ``weights_dir`` option, else the ``GTA_WEIGHTS_DIR`` environment variable.
   Inside it a model may sit at ``<dir>/<name>`` (``<dir>/dinov2-base``,
   ``<dir>/stable-diffusion-v1-5`` with the ``unet/ vae/ text_encoder/ tokenizer/ scheduler/`` subfolders),
   at ``<dir>/<repo id>`` (``<dir>/facebook/dinov2-base``) or at ``<dir>/<repo name>``;
2. the Hugging Face hub cache: ``HF_HUB_CACHE``, else ``$HF_HOME/hub``, else ``~/.cache/huggingface/hub``
   (the ``models--org--name/snapshots/<revision>`` layout; ``refs/main`` is preferred).

Nothing is ever downloaded implicitly: models load with ``local_files_only=True`` and
``use_safetensors=True`` (no pickle). :func:`download` is the only function that touches the
network, and it fails fast, with a clear message, where the hub cannot be reached.
"""

from __future__ import annotations

import os
import urllib.error
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gta_core.errors import BackboneError, WeightsNotFoundError

ENV_WEIGHTS_DIR = "GTA_WEIGHTS_DIR"
DEFAULT_ENDPOINT = "https://huggingface.co"

FIX = (
    "run `gta weights download` where a network is reachable, or put the weights in a folder "
    f"and point {ENV_WEIGHTS_DIR} (or --weights-dir) at it"
)


@dataclass(frozen=True)
class ModelSpec:
    """A model the backbones need.

    Attributes:
        name: short name, also the folder name inside a weights directory.
        repo_ids: Hugging Face repo ids, preferred first.
        required: files that must exist; each entry is a tuple of alternatives (relative paths).
        allow_patterns: what :func:`download` fetches (never the multi-GB full checkpoints).
        backbones: the backbones that need this model.
    """

    name: str
    repo_ids: tuple[str, ...]
    required: tuple[tuple[str, ...], ...]
    allow_patterns: tuple[str, ...]
    backbones: tuple[str, ...]


MODELS: dict[str, ModelSpec] = {
    "dinov2-base": ModelSpec(
        name="dinov2-base",
        repo_ids=("facebook/dinov2-base",),
        required=(("config.json",), ("model.safetensors",)),
        allow_patterns=("config.json", "model.safetensors", "preprocessor_config.json"),
        backbones=("dinov2", "sd-dino"),
    ),
    "stable-diffusion-v1-5": ModelSpec(
        name="stable-diffusion-v1-5",
        repo_ids=("stable-diffusion-v1-5/stable-diffusion-v1-5", "runwayml/stable-diffusion-v1-5"),
        required=(
            ("unet/config.json",),
            ("unet/diffusion_pytorch_model.safetensors",),
            ("vae/config.json",),
            ("vae/diffusion_pytorch_model.safetensors",),
            ("text_encoder/config.json",),
            ("text_encoder/model.safetensors",),
            ("tokenizer/tokenizer.json", "tokenizer/vocab.json"),
            ("scheduler/scheduler_config.json",),
        ),
        allow_patterns=(
            "model_index.json",
            "scheduler/scheduler_config.json",
            "tokenizer/*",
            "text_encoder/config.json",
            "text_encoder/model.safetensors",
            "unet/config.json",
            "unet/diffusion_pytorch_model.safetensors",
            "vae/config.json",
            "vae/diffusion_pytorch_model.safetensors",
        ),
        backbones=("sd", "sd-dino"),
    ),
}

DINOV2 = "dinov2-base"
SD15 = "stable-diffusion-v1-5"


@dataclass
class WeightsStatus:
    """What :func:`status` found for one model.

    Attributes:
        model: the model's short name.
        found: whether every required file is present somewhere.
        path: the folder that will be loaded, if found.
        source: ``"weights dir"``, ``"hf cache"`` or ``"path"``, if found.
        looked_in: every folder searched, in order.
        missing: for the best candidate, the required files that are missing.
    """

    model: str
    found: bool
    path: Path | None = None
    source: str | None = None
    looked_in: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)


# --------------------------------------------------------------------------- where


def weights_dir(option: str | os.PathLike[str] | None = None) -> Path | None:
    """The local weights directory: the option, else ``$GTA_WEIGHTS_DIR``, else None."""
    value = option if option not in (None, "") else os.environ.get(ENV_WEIGHTS_DIR) or None
    return Path(value).expanduser() if value else None


def hub_cache_dir() -> Path:
    """The Hugging Face hub cache: ``HF_HUB_CACHE``, else ``$HF_HOME/hub``, else ``~/.cache/huggingface/hub``."""
    if os.environ.get("HF_HUB_CACHE"):
        return Path(os.environ["HF_HUB_CACHE"]).expanduser()
    if os.environ.get("HF_HOME"):
        return Path(os.environ["HF_HOME"]).expanduser() / "hub"
    return Path("~/.cache/huggingface/hub").expanduser()


def _spec_for(model: str, kind: str | None = None) -> ModelSpec:
    """The spec of a known model (short name or repo id); another repo id borrows ``kind``'s required files."""
    if model in MODELS:
        return MODELS[model]
    for spec in MODELS.values():
        if model in spec.repo_ids:
            return spec
    name = model.rstrip("/").split("/")[-1]
    if kind is not None and kind in MODELS:
        base = MODELS[kind]
        return ModelSpec(name, (model,), base.required, base.allow_patterns, base.backbones)
    return ModelSpec(name, (model,), (("config.json",),), ("*.json", "*.safetensors", "*.txt"), ())


def _missing(folder: Path, spec: ModelSpec) -> list[str]:
    return [alts[0] for alts in spec.required if not any((folder / a).is_file() for a in alts)]


def _hub_snapshots(cache: Path, repo_id: str) -> list[Path]:
    """Snapshot folders of ``repo_id`` in a hub cache, ``refs/main`` first."""
    repo = cache / ("models--" + repo_id.replace("/", "--"))
    snaps = repo / "snapshots"
    if not snaps.is_dir():
        return []
    out: list[Path] = []
    ref = repo / "refs" / "main"
    if ref.is_file():
        main = snaps / ref.read_text().strip()
        if main.is_dir():
            out.append(main)
    out += sorted((p for p in snaps.iterdir() if p.is_dir() and p not in out), key=lambda p: -p.stat().st_mtime)
    return out


def _candidates(spec: ModelSpec, wdir: Path | None) -> list[tuple[Path, str]]:
    cands: list[tuple[Path, str]] = []
    if wdir is not None:
        names = [spec.name]
        for rid in spec.repo_ids:
            names += [rid, rid.split("/")[-1]]
        for n in dict.fromkeys(names):
            cands.append((wdir / n, "weights dir"))
    cache = hub_cache_dir()
    found_any = False
    for rid in spec.repo_ids:
        for snap in _hub_snapshots(cache, rid):
            cands.append((snap, "hf cache"))
            found_any = True
    if not found_any:
        cands.append((cache / ("models--" + spec.repo_ids[0].replace("/", "--")), "hf cache"))
    return cands


def find(
    model: str, weights_dir_option: str | os.PathLike[str] | None = None, kind: str | None = None
) -> WeightsStatus:
    """Look ``model`` up (a short name, a repo id, or a local folder) without raising.

    ``kind`` (a key of :data:`MODELS`) says which files an unknown repo id or folder must hold.
    """
    p = Path(model).expanduser()
    if p.is_dir():  # an explicit folder
        spec = _spec_for("local/" + p.name, kind or (p.name if p.name in MODELS else None))
        miss = _missing(p, spec)
        return WeightsStatus(p.name, not miss, None if miss else p, None if miss else "path", [str(p)], miss)
    spec = _spec_for(model, kind)
    st = WeightsStatus(spec.name, False)
    best: list[str] | None = None
    for folder, source in _candidates(spec, weights_dir(weights_dir_option)):
        st.looked_in.append(str(folder))
        if not folder.is_dir():
            continue
        miss = _missing(folder, spec)
        if not miss:
            st.found, st.path, st.source, st.missing = True, folder, source, []
            return st
        if best is None or len(miss) < len(best):
            best = miss
    st.missing = best if best is not None else [alts[0] for alts in spec.required]
    return st


def locate(model: str, weights_dir_option: str | os.PathLike[str] | None = None, kind: str | None = None) -> Path:
    """The folder holding ``model``; raises :class:`WeightsNotFoundError` naming where it looked and how to fix it."""
    st = find(model, weights_dir_option, kind)
    if st.found and st.path is not None:
        return st.path
    looked = "; ".join(st.looked_in) or "(nowhere)"
    miss = f" (missing {', '.join(st.missing[:3])}{'...' if len(st.missing) > 3 else ''})" if st.missing else ""
    raise WeightsNotFoundError(f"weights for '{model}' not found{miss}; looked in: {looked}. To fix: {FIX}")


def status(weights_dir_option: str | os.PathLike[str] | None = None) -> list[WeightsStatus]:
    """What is found where, for every known model."""
    return [find(name, weights_dir_option) for name in MODELS]


#: What ``auto`` uses without model weights: the best weights-free combination measured on the real development
#: pairs (README, "Real frames"): geometry + dense SIFT + colour + the registered-position block.
WEIGHTS_FREE = "geometry-sift"

#: The backbones that need no weights (their fallback is the loud one).
WEIGHTS_FREE_NAMES = ("geometry", "geometry-sift", "sift")


def resolve_auto(weights_dir: str | os.PathLike[str] | None = None, **_options: Any) -> tuple[str, str]:
    """Pick ``sd-dino`` if DINOv2 and SD v1-5 are both present, else ``dinov2``, else :data:`WEIGHTS_FREE`.

    Returns (name, reason); the reason says what was found and what was missing.
    """
    dino = find(DINOV2, weights_dir)
    sd = find(SD15, weights_dir)
    if dino.found and sd.found:
        return "sd-dino", f"auto: using sd-dino (dinov2-base at {dino.path}, stable-diffusion-v1-5 at {sd.path})"
    if dino.found:
        return "dinov2", (
            f"auto: using dinov2 (found at {dino.path}); stable-diffusion-v1-5 weights are missing, so not sd-dino"
        )
    return WEIGHTS_FREE, (
        "auto: no model weights found (dinov2-base and stable-diffusion-v1-5 are missing), using the weights-free "
        f"{WEIGHTS_FREE} backbone; to use sd-dino: {FIX}"
    )


def fingerprint(folder: Path) -> str:
    """``<folder>@<hash>``: identifies the weights in a folder by the sizes and times of its weight files.

    It goes into the backbones' config, so cached features never outlive the weights that made them.
    """
    import hashlib

    h = hashlib.sha256()
    for p in sorted(Path(folder).rglob("*")):
        if p.is_file() and p.suffix in (".safetensors", ".json"):
            st = p.stat()
            h.update(f"{p.relative_to(folder)}:{st.st_size}:{st.st_mtime_ns}".encode())
    return f"{folder}@{h.hexdigest()[:12]}"


# --------------------------------------------------------------------------- download


def _probe(endpoint: str, timeout: float) -> None:
    """Raise BackboneError unless ``endpoint`` answers an HTTP request within ``timeout`` seconds."""
    url = endpoint.rstrip("/") + "/api/models/facebook/dinov2-base"
    try:
        with urllib.request.urlopen(urllib.request.Request(url, method="HEAD"), timeout=timeout):
            pass
    except urllib.error.HTTPError:
        return  # the server answered: the network is there
    except (urllib.error.URLError, OSError, ValueError) as e:
        reason = getattr(e, "reason", e)
        raise BackboneError(
            f"cannot download weights: {endpoint} is not reachable ({reason}); download them on a machine with a "
            f"network (`gta weights download --weights-dir DIR`) and copy DIR here, then set {ENV_WEIGHTS_DIR}=DIR"
        ) from None


def download(
    models: list[str] | None = None,
    weights_dir_option: str | os.PathLike[str] | None = None,
    endpoint: str | None = None,
    timeout: float = 5.0,
) -> list[Path]:
    """Fetch ``models`` (default: all known) into the weights directory, or the HF cache if none is set.

    Raises :class:`BackboneError` within about ``timeout`` seconds when the hub is not reachable
    (``HF_HUB_OFFLINE=1`` fails at once). ``endpoint`` defaults to ``$HF_ENDPOINT`` or huggingface.co.
    """
    names = list(models or MODELS)
    for n in names:
        if n not in MODELS:
            raise BackboneError(f"unknown model '{n}': choose from {', '.join(MODELS)}")
    if os.environ.get("HF_HUB_OFFLINE", "").lower() in ("1", "true", "yes", "on"):
        raise BackboneError("cannot download weights: HF_HUB_OFFLINE is set; unset it on a machine with a network")
    endpoint = endpoint or os.environ.get("HF_ENDPOINT") or DEFAULT_ENDPOINT
    _probe(endpoint, timeout)
    try:
        from huggingface_hub import snapshot_download
    except ImportError as e:  # pragma: no cover - a declared dependency
        raise BackboneError(f"cannot download weights: huggingface_hub is not installed ({e})") from None
    wdir = weights_dir(weights_dir_option)
    out: list[Path] = []
    for n in names:
        spec = MODELS[n]
        kwargs: dict[str, Any] = {"allow_patterns": list(spec.allow_patterns), "endpoint": endpoint}
        if wdir is not None:
            kwargs["local_dir"] = str(wdir / spec.name)
        last: Exception | None = None
        for rid in spec.repo_ids:
            try:
                out.append(Path(snapshot_download(rid, **kwargs)))
                last = None
                break
            except Exception as e:  # noqa: BLE001 - any hub failure becomes one clear error
                last = e
        if last is not None:
            raise BackboneError(f"downloading '{n}' from {endpoint} failed: {type(last).__name__}: {last}") from None
    return out


# --------------------------------------------------------------------------- load


def _load_error(what: str, path: Path, e: Exception) -> WeightsNotFoundError:
    return WeightsNotFoundError(
        f"could not load {what} from {path}: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}; "
        f"safetensors weights are required (no pickle). To fix: {FIX}"
    )


#: loaded models, so that building a backbone twice (the app switching back and forth) loads once
_LOADED: dict[tuple[str, str, str, str], Any] = {}
MAX_LOADED = 4


def _memo(kind: str, path: Path, device: str, dtype: Any, load: Any) -> Any:
    key = (kind, str(Path(path).resolve()), str(device), str(dtype))
    if key not in _LOADED:
        while len(_LOADED) >= MAX_LOADED:
            _LOADED.pop(next(iter(_LOADED)))
        _LOADED[key] = load()
    return _LOADED[key]


def clear_loaded() -> None:
    """Forget every loaded model (frees their memory once no backbone holds them)."""
    _LOADED.clear()


def load_dinov2(path: Path, device: str = "cpu", dtype: Any = None) -> Any:
    """A DINOv2 model (transformers ``AutoModel``: ``Dinov2Model`` or ``Dinov2WithRegistersModel``), in eval mode.

    Loaded once per (folder, device, dtype) in this process.
    """
    return _memo("dinov2", path, device, dtype, lambda: _load_dinov2(path, device, dtype))


def _load_dinov2(path: Path, device: str, dtype: Any) -> Any:
    from transformers import AutoModel

    try:
        model = AutoModel.from_pretrained(str(path), local_files_only=True, use_safetensors=True, dtype=dtype)
    except Exception as e:  # noqa: BLE001
        raise _load_error("DINOv2", path, e) from None
    return model.to(device=device).eval()


@dataclass
class SDComponents:
    """The Stable Diffusion parts the ``sd`` backbone runs (all in eval mode)."""

    unet: Any
    vae: Any
    text_encoder: Any
    tokenizer: Any
    scheduler: Any
    path: Path


def load_sd(path: Path, device: str = "cpu", dtype: Any = None) -> SDComponents:
    """UNet, VAE, CLIP text encoder, tokenizer and a DDPM scheduler from a diffusers folder layout.

    Loaded once per (folder, device, dtype) in this process.
    """
    return _memo("sd", path, device, dtype, lambda: _load_sd(path, device, dtype))


def _load_sd(path: Path, device: str, dtype: Any) -> SDComponents:
    from diffusers import AutoencoderKL, DDPMScheduler, UNet2DConditionModel
    from transformers import CLIPTextModel, CLIPTokenizer

    common = {"local_files_only": True, "use_safetensors": True}
    diff = {**common, "torch_dtype": dtype, "low_cpu_mem_usage": False}
    try:
        unet = UNet2DConditionModel.from_pretrained(str(path), subfolder="unet", **diff)
        vae = AutoencoderKL.from_pretrained(str(path), subfolder="vae", **diff)
        text_encoder = CLIPTextModel.from_pretrained(str(path), subfolder="text_encoder", dtype=dtype, **common)
        tokenizer = CLIPTokenizer.from_pretrained(str(path), subfolder="tokenizer", local_files_only=True)
        # The v1-5 repo ships a PNDM config; add_noise is the same DDPM forward process for both.
        scheduler = DDPMScheduler.from_pretrained(str(path), subfolder="scheduler", local_files_only=True)
    except Exception as e:  # noqa: BLE001
        raise _load_error("Stable Diffusion", path, e) from None
    parts = [m.to(device=device).eval() for m in (unet, vae, text_encoder)]
    return SDComponents(parts[0], parts[1], parts[2], tokenizer, scheduler, path)
