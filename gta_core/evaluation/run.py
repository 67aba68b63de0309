"""Running the protocol: per-frame features cached on disk, a worker pool, resumable partial results.

:func:`run_eval` extracts each frame's features once, scores the pairs grouped by target (so a target is
loaded and prepared once), keeps finished pairs in ``OUT/.eval_state/partial.json`` so that an
interrupted run resumes, and writes the rows sorted (no randomness), the summary and the plot.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from gta_core.errors import BackboneError, GTAError, WeightsNotFoundError
from gta_core.evaluation.protocol import EvalConfig, Pair, load_index, load_protocol, make_pairs, skills_digest
from gta_core.evaluation.report import write_plot, write_summary
from gta_core.evaluation.scoring import (
    _gt,
    evaluate_pair,
    failed_rows,
    noisy_clicks,
    recipe_floor,
    reference_keypoints,
    truth_controllers,
)
from gta_core.features.base import Backbone, BaseBackbone, FeatureMap, extract_pair_with_keypoints
from gta_core.features.cache import backbone_key
from gta_core.io import write_json
from gta_core.scene import Frame, load_frame

#: The partial results' record of each backbone's settings (:func:`gta_core.features.cache.backbone_key`: its
#: name and full configuration, defaults included).
SETTINGS_KEY = "backbone_settings"
#: Version of the partial-results format; a different version starts afresh.
STATE_VERSION = 1


# --------------------------------------------------------------------------- features (cached per frame)


class FeatureStore:
    """Per-frame features through the disk cache (:class:`gta_core.features.cache.FeatureCache`).

    Each frame's features are extracted once per backbone configuration and kept on disk (keyed by
    the frame's content and the backbone's config, so a regenerated dataset never reuses stale
    features) and in memory for the run, keyed by the frame directory.
    """

    def __init__(self, backbone: Backbone, cache_dir: Path) -> None:
        from gta_core.features.cache import FeatureCache

        self.backbone = backbone
        self.cache = FeatureCache(Path(cache_dir), memory_items=0, progress=False)
        self._mem: dict[str, FeatureMap] = {}

    def get(self, frame_dir: Path, frame: Frame | None = None) -> FeatureMap:
        """The frame's features: from memory, from disk, or extracted (and saved)."""
        key = str(frame_dir)
        if key not in self._mem:
            self._mem[key] = self.cache.extract(self.backbone, frame if frame is not None else load_frame(frame_dir))
        return self._mem[key]

    def get_pair(
        self, reference: Frame, target: Frame, keypoints: dict[str, Any] | None = None
    ) -> tuple[FeatureMap, FeatureMap]:
        """Pair features for backbones that build a pair jointly (not cached on disk: one map per pair).

        The per-frame work inside such a backbone is memoised for the run where the backbone exposes it
        (see :func:`memoize_frame_work`), so each frame is still analysed once. A backbone that can use the
        reference's clicks (the geometry backbone segments a photo's object under them) gets ``keypoints``, as
        :func:`gta_core.correspondence.transfer` gives them.
        """
        return extract_pair_with_keypoints(self.backbone, reference, target, keypoints)

    def clear(self) -> None:
        """Forget the in-memory maps (and the backbone's per-frame cache, where it has one)."""
        self._mem.clear()
        forget = getattr(self.backbone, "forget_frames", None)
        if callable(forget):
            forget()


def memoize_frame_work(backbone: Backbone) -> bool:
    """Turn on a pair-building backbone's per-frame cache, where it offers one (``memoize_frames``).

    The ``geometry`` backbone builds pair features from per-frame steps (segmentation, canonical frame, the
    pair-independent descriptor); with its cache on, each frame is analysed once for the whole run and the
    pair's own work is all that repeats (:meth:`gta_core.features.geometry.GeometryBackbone.memoize_frames`).
    A backbone without the hook runs unchanged (slower, same rows).

    Returns:
        whether the backbone has the hook.
    """
    hook = getattr(backbone, "memoize_frames", None)
    if not callable(hook):
        return False
    hook()
    return True


def per_frame_features(backbone: Backbone) -> bool:
    """Whether the backbone's pair features are its per-frame features (so they can be cached per frame).

    Backbones that fit something jointly on the pair (SD-DINO's co-PCA) override ``extract_pair``;
    they are extracted per pair instead.
    """
    own = getattr(type(backbone), "extract_pair", None)
    return own is None or own is BaseBackbone.extract_pair or bool(getattr(backbone, "per_frame", False))


# --------------------------------------------------------------------------- the run


@dataclass
class EvalResult:
    """What :func:`run_eval` produced.

    Attributes:
        rows: every row, sorted by (backbone, experiment, class, target, reference, controller).
        backbones_run: backbones that produced rows.
        notes: human-readable notes (skipped backbones, resumed pairs, ...).
        seconds: wall time per backbone (this run only: resumed pairs cost nothing).
        pairs: number of pairs per backbone.
        paths: the files written.
        floor: :func:`recipe_floor` rows (each axis recipe on the targets' true keypoints).
    """

    rows: list[dict[str, Any]]
    backbones_run: list[str]
    notes: list[str] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)
    pairs: int = 0
    resumed: int = 0
    paths: dict[str, str] = field(default_factory=dict)
    floor: list[dict[str, Any]] = field(default_factory=list)


# Process-pool worker state (set by _init_worker).
_W: dict[str, Any] = {}


def _init_worker(
    root: str,
    backbone_name: str,
    cache_dir: str,
    config: dict[str, Any],
    options: dict[str, Any] | None = None,
    backbone: Backbone | None = None,
) -> None:
    from gta_core.features import get_backbone

    bb = backbone if backbone is not None else get_backbone(backbone_name, **(options or {}))
    if not per_frame_features(bb):
        memoize_frame_work(bb)
    _W.update(
        frames={},
        cls=None,
        root=Path(root),
        store=FeatureStore(bb, Path(cache_dir)),
        config=EvalConfig(**config),
        name=backbone_name,
    )


def _extract_one(rel: str) -> str:
    try:
        _W["store"].get(_W["root"] / rel)
    except WeightsNotFoundError:
        raise
    except GTAError:  # this frame's pairs fail again when scored, and are recorded as failed rows
        pass
    return rel


def _run_target(pairs: list[Pair]) -> list[tuple[str, list[dict[str, Any]]]]:
    """All pairs sharing one target (worker side): the target is loaded and prepared once."""
    root: Path = _W["root"]
    store: FeatureStore = _W["store"]
    config: EvalConfig = _W["config"]
    name: str = _W["name"]
    frames: dict[str, Frame] = _W["frames"]
    if _W["cls"] != pairs[0].cls:  # keep one class's frames (and memoised work) in memory at a time
        frames.clear()
        store.clear()
        _W["cls"] = pairs[0].cls

    def frame(rel: str) -> Frame:
        if rel not in frames:
            frames[rel] = load_frame(root / rel)
        return frames[rel]

    tgt_dir = root / pairs[0].target.path
    tgt_frame = frame(pairs[0].target.path)
    proto = load_protocol(pairs[0].cls, config.skills)
    specs = proto.controllers
    truth = truth_controllers(specs, _gt(tgt_dir), str(tgt_dir))
    per_frame = per_frame_features(store.backbone)
    out: list[tuple[str, list[dict[str, Any]]]] = []
    for p in pairs:
        ref_dir = root / p.reference.path
        try:
            clicks = noisy_clicks(
                reference_keypoints(ref_dir), p.reference.path, config.click_noise_px, config.click_seed
            )
            ref_frame, matched, snap = frame(p.reference.path), tgt_frame, None
            if config.objects:  # as gta ground: each frame focused on its object
                from gta_core.correspondence.keypoint_transfer import focus_objects

                fp = focus_objects([ref_frame], [clicks], tgt_frame)
                clicks = dict(fp.keypoints[0])
                # One focused frame object per reference and per target object, kept for the class: the
                # backbone's per-frame memo serves a frame object only while it lives, so keeping them is
                # what lets each be analysed once.
                ref_frame = frames.setdefault(f"{p.reference.path}#focus", fp.references[0])
                t_index = None if fp.target_object is None else fp.target_object.index
                matched = frames.setdefault(f"{p.target.path}#focus{t_index}", fp.target)
                snap = fp.snap_px
            if per_frame:
                ref_fm, t_fm = store.get(ref_dir), store.get(tgt_dir, tgt_frame)
            else:
                ref_fm, t_fm = store.get_pair(ref_frame, matched, clicks)
            rows = evaluate_pair(p, ref_fm, clicks, t_fm, matched, truth, name, config, proto, snap_px=snap)
        except WeightsNotFoundError:
            raise
        except GTAError as e:  # this pair failed (features or matching): every controller is a failed row
            rows = failed_rows(p, specs, name, config, f"{type(e).__name__}: {' '.join(str(e).split())}")
        out.append((p.key(name), rows))
    return out


def _load_state(path: Path, config: dict[str, Any]) -> tuple[dict[str, list[dict[str, Any]]], list[str]]:
    """The finished pairs of an earlier run under the same configuration, and the backbones whose finished
    pairs were dropped because the backbone's own settings have changed since (:data:`SETTINGS_KEY`)."""
    if not path.is_file():
        return {}, []
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return {}, []
    if not isinstance(doc, dict) or doc.get("version") != STATE_VERSION or not isinstance(doc.get("config"), dict):
        return {}, []
    earlier = dict(doc["config"])
    settings = earlier.pop(SETTINGS_KEY, {})
    pairs = doc.get("pairs")
    if earlier != {k: v for k, v in config.items() if k != SETTINGS_KEY} or not isinstance(pairs, dict):
        return {}, []
    settings = settings if isinstance(settings, dict) else {}
    now = config.get(SETTINGS_KEY, {})

    def backbone(key: str) -> str:  # keys are experiment|backbone|reference|target
        parts = key.split("|")
        return parts[1] if len(parts) > 1 else ""

    kept = {k: v for k, v in pairs.items() if settings.get(backbone(k)) == now.get(backbone(k), "")}
    stale = sorted({backbone(k) for k in pairs if k not in kept} & set(now))
    return kept, stale


def _save_state(path: Path, config: dict[str, Any], done: dict[str, list[dict[str, Any]]]) -> None:
    write_json(path, {"version": STATE_VERSION, "config": config, "pairs": done})


def _row_sort_key(r: dict[str, Any]) -> tuple[Any, ...]:
    return (r["backbone"], r["experiment"], r["class"], r["target"], r["reference"], r["controller"])


def run_eval(
    data: str | os.PathLike[str],
    out: str | os.PathLike[str],
    backbones: Sequence[str] = ("geometry",),
    classes: Sequence[str] | None = None,
    config: EvalConfig | None = None,
    workers: int = 1,
    cache_dir: str | os.PathLike[str] | None = None,
    cross_object: bool = True,
    fresh: bool = False,
    progress: bool = True,
    log: Callable[[str], None] = print,
    backbone_options: Mapping[str, Any] | None = None,
) -> EvalResult:
    """Run the protocol and write ``results.json``, ``eval_summary.md`` and ``eval.png`` into ``out``.

    Args:
        data: a dataset written by ``gta synth`` (``index.json`` at its root).
        out: output folder. ``out/.eval_state/partial.json`` keeps finished pairs (resume state).
        backbones: registry names; those whose weights are missing are skipped with a note.
        classes: restrict to these classes (default: all in the index).
        config: estimator, temperature and the skill folder (``skills``: one ``<class>.yaml`` per class,
            default the shipped ``gta_core/protocol``).
        workers: processes for extraction and matching (1 = in this process).
        cache_dir: feature cache (default ``out/.eval_state/features``).
        cross_object: also run whisk references on spatula targets.
        fresh: ignore earlier partial results.
        progress: show tqdm progress bars.
        log: where notes are printed.
        backbone_options: settings given to every backbone (``get_backbone(name, **options)``); finished
            pairs resume only under the same settings, and the feature cache keys on them.

    Raises:
        GTAError: bad dataset or backbone names; nothing is skipped silently.
    """
    from gta_core.features import get_backbone
    from gta_core.features.registry import BACKBONES

    root, outdir = Path(data), Path(out)
    cfg = config or EvalConfig()
    state_dir = outdir / ".eval_state"
    cache = Path(cache_dir) if cache_dir is not None else state_dir / "features"
    state_path = state_dir / "partial.json"
    index = load_index(root)
    pairs = make_pairs(index, classes, cross_object)
    scored = sorted({p.cls for p in pairs})
    for c in scored:  # every class's skill file loads before any work starts
        load_protocol(c, cfg.skills)
    options = dict(backbone_options or {})
    cfg_json = {**asdict(cfg), "data": str(root.resolve()), "skills_digest": skills_digest(scored, cfg.skills)}
    if options:  # absent without options: earlier runs' state still resumes
        cfg_json["backbone_options"] = options
    for name in backbones:
        if name not in BACKBONES:
            raise BackboneError(f"unknown backbone '{name}': choose from {', '.join(BACKBONES)}")
    from gta_core.correspondence.estimators import check_estimator

    check_estimator(cfg.estimator)
    built: dict[str, Backbone | BackboneError] = {}
    for name in backbones:
        try:
            built[name] = get_backbone(name, **options)
        except BackboneError as e:  # reported below, in its turn
            built[name] = e
    cfg_json[SETTINGS_KEY] = {n: backbone_key(b) for n, b in built.items() if not isinstance(b, BackboneError)}
    done, stale = ({}, []) if fresh else _load_state(state_path, cfg_json)
    for name in stale:
        log(f"note: {name}: its settings are not those of the earlier run in {outdir}; its pairs are scored again")
    result = EvalResult([], [], pairs=len(pairs))
    tqdm = _tqdm(progress)

    for name in backbones:
        todo = [p for p in pairs if p.key(name) not in done]
        result.resumed += len(pairs) - len(todo)
        if len(todo) < len(pairs):
            log(f"note: {name}: {len(pairs) - len(todo)} of {len(pairs)} pairs already done; resuming")
        t0 = time.perf_counter()
        try:
            # not held past its turn (a neural backbone loads its model when first used); a name listed twice
            # is built again
            bb = built.pop(name, None) or get_backbone(name, **options)
            if isinstance(bb, BackboneError):
                raise bb
            _check_backbone(bb)
            if todo:
                _run_backbone(bb, name, todo, root, cache, cfg, cfg_json, state_path, done, workers, tqdm, options)
        except WeightsNotFoundError as e:
            note = f"skipped backbone '{name}': its weights are missing ({' '.join(str(e).split())})"
            log(f"note: {note}")
            result.notes.append(note)
            continue
        except BackboneError as e:
            note = f"skipped backbone '{name}': {' '.join(str(e).split())}"
            log(f"note: {note}")
            result.notes.append(note)
            continue
        result.seconds[name] = round(time.perf_counter() - t0, 2)
        result.backbones_run.append(name)
        result.rows.extend(r for p in pairs for r in done.get(p.key(name), []))

    result.rows.sort(key=_row_sort_key)
    result.floor = recipe_floor(root, index, scored, cfg.skills)
    outdir.mkdir(parents=True, exist_ok=True)
    result.paths["results"] = str(write_json(outdir / "results.json", result.rows))
    result.paths["floor"] = str(write_json(outdir / "recipe_floor.json", result.floor))
    result.paths["summary"] = str(write_summary(result.rows, outdir / "eval_summary.md", _meta(root, cfg, result)))
    if result.rows:
        result.paths["plot"] = str(write_plot(result.rows, outdir / "eval.png"))
    return result


def _run_backbone(
    bb: Backbone,
    name: str,
    todo: list[Pair],
    root: Path,
    cache: Path,
    cfg: EvalConfig,
    cfg_json: dict[str, Any],
    state_path: Path,
    done: dict[str, list[dict[str, Any]]],
    workers: int,
    tqdm: Callable[..., Any],
    options: dict[str, Any] | None = None,
) -> None:
    """Extract every frame's features once, then score the pairs grouped by target; save progress per target."""
    groups: dict[str, list[Pair]] = {}
    for p in todo:
        groups.setdefault(f"{p.experiment}|{p.target.path}", []).append(p)
    init_args = (str(root), name, str(cache), asdict(cfg), options)
    frames = sorted({p.reference.path for p in todo} | {p.target.path for p in todo}) if per_frame_features(bb) else []
    bar = tqdm(total=len(todo), desc=f"eval {name}", unit="pair")
    try:
        if workers <= 1:
            _init_worker(*init_args, backbone=bb)
            for rel in tqdm(frames, desc=f"features {name}", unit="frame", leave=False):
                _extract_one(rel)
            for g in groups.values():
                for key, rows in _run_target(g):
                    done[key] = rows
                    bar.update(1)
                _save_state(state_path, cfg_json, done)
            return
        with ProcessPoolExecutor(workers, initializer=_init_worker, initargs=init_args) as ex:
            for _ in tqdm(ex.map(_extract_one, frames), total=len(frames), desc=f"features {name}", leave=False):
                pass
            for res in ex.map(_run_target, list(groups.values())):
                for key, rows in res:
                    done[key] = rows
                    bar.update(1)
                _save_state(state_path, cfg_json, done)
    finally:
        bar.close()


def _check_backbone(bb: Backbone) -> None:
    """Fail early (WeightsNotFoundError) for a backbone that cannot load: ask for its weights if it says how."""
    for attr in ("check_weights", "load", "ensure_loaded"):
        fn = getattr(bb, attr, None)
        if callable(fn):
            fn()
            return


def _tqdm(enabled: bool) -> Callable[..., Any]:
    from tqdm.auto import tqdm

    def make(it: Any = None, **kw: Any) -> Any:
        return tqdm(it, disable=not enabled, dynamic_ncols=True, **kw)

    return make


def _meta(root: Path, cfg: EvalConfig, result: EvalResult) -> dict[str, Any]:
    return {
        "data": str(root),
        "estimator": cfg.estimator,
        "temperature": cfg.temperature,
        "click_noise_px": cfg.click_noise_px,
        "click_seed": cfg.click_seed,
        **({"objects": True} if cfg.objects else {}),
        **({"skills": cfg.skills} if cfg.skills is not None else {}),
        "backbones": result.backbones_run,
        "notes": result.notes,
        "seconds": result.seconds,
        "pairs": result.pairs,
        "resumed": result.resumed,
        "floor": result.floor,
    }
