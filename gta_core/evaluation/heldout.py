"""The held-out protocol: choose settings on the development seed, report the seeds nothing was tuned on.

Seed 0 is the development set: every setting (axis recipes, thresholds, the geometry backbone's parameters)
is chosen on it (and on further development seeds from 3 up, generated apart, since seed 0 was developed on
long enough to no longer show the held-out seeds' failures). Seeds 1 and 2 are held out: they are generated and
scored only to report. :func:`run_protocol`
generates each seed's dataset with the paper's defaults (``gta synth --seed S``: 3 variants x 3 configurations
x 6 references per class), scores it (:func:`gta_core.evaluation.run_eval`, failures counted, reference clicks
perturbed as a person's), and writes into ``out``:

- ``eval.json``: the figures per seed and class (median and quartiles with a failed grounding as an infinite
  error, success rate, goal), the cross-object experiment, every failed row with its reason, and the times;
- ``eval_summary.md``: the held-out tables with the development seed beside them, and the failures;
- ``eval_seed<S>.md``: each seed's full report (per controller, depth vs RGB-only, the axis-recipe floor);
- ``eval.png``: the error distributions per class, one box per seed.

:func:`readme_markdown` renders the README's results section from ``eval.json`` alone, so the README's
numbers are the published ones (``gta eval --publish``; ``tests/test_results_readme.py`` checks them).
"""

from __future__ import annotations

import math
import os
import shutil
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from gta_core.errors import GTAError
from gta_core.evaluation.protocol import CROSS_OBJECT, EvalConfig
from gta_core.evaluation.report import write_plot
from gta_core.evaluation.scoring import (
    GOAL_POSITION_CM,
    GOAL_ROTATION_DEG,
    SUCCESS_POSITION_CM,
    SUCCESS_ROTATION_DEG,
    Stat,
    _classes,
    _sel,
    class_goals,
    stat,
    success_rate,
)
from gta_core.io import atomic_write_text, read_json, write_json

#: The development seed (settings are chosen on it) and the held-out seeds (reported, never tuned on).
DEV_SEED = 0
HELDOUT_SEEDS = (1, 2)
#: Version of ``eval.json``.
DOC_VERSION = 1


# --------------------------------------------------------------------------- figures from rows


def _stat_json(s: Stat) -> dict[str, Any]:
    def num(x: float | None) -> float | str | None:
        return None if x is None else ("inf" if math.isinf(x) else round(x, 4))

    return {"median": num(s.median), "q25": num(s.q25), "q75": num(s.q75), "scored": s.n, "failed": s.failed}


def _group(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    ok, n = success_rate(rows)
    return {
        "pairs": n,
        "position_cm": _stat_json(stat(_sel(rows, controller_type="position"))),
        "rotation_deg": _stat_json(stat(_sel(rows, controller_type="rotation"))),
        "successful_pairs": ok,
    }


def seed_figures(rows: Sequence[dict[str, Any]], backbone: str) -> dict[str, Any]:
    """The figures of one seed's rows for one backbone (the ``seeds.<S>`` entry of ``eval.json``)."""
    main = _sel(rows, experiment="main", backbone=backbone)
    goals = class_goals(rows, backbone)
    classes = {c: {**_group(_sel(main, **{"class": c})), "goal": ok} for c, (_, _, ok) in goals.items()}
    rc, tc = CROSS_OBJECT
    cross = _sel(rows, experiment="cross", backbone=backbone)
    failures = [
        {k: r[k] for k in ("experiment", "class", "reference", "target", "controller", "failure")}
        for r in rows
        if r.get("failure") and r["backbone"] == backbone
    ]
    return {
        "classes": classes,
        "all": _group(main),
        "classes_meeting_goal": sum(1 for _, _, ok in goals.values() if ok),
        "cross_object": (
            {"references": rc, "targets": tc, "cross": _group(cross), "same": _group(_sel(main, **{"class": tc}))}
            if cross
            else None
        ),
        "failures": failures,
        "photo_references": photo_figures(rows, backbone),
    }


def photo_figures(rows: Sequence[dict[str, Any]], backbone: str) -> dict[str, Any] | None:
    """Pose-free photo references against the same references with their pose (the posed RGB-only rows), or None."""
    photo = _sel(rows, experiment="photo", backbone=backbone)
    if not photo:
        return None
    posed = _sel(_sel(rows, experiment="main", backbone=backbone), reference_has_depth=False)
    return {"photo": _group(photo), "posed": _group(posed)}


# --------------------------------------------------------------------------- the run


def run_protocol(
    out: str | os.PathLike[str],
    data_root: str | os.PathLike[str],
    seeds: Sequence[int] = (DEV_SEED, *HELDOUT_SEEDS),
    dev_seed: int = DEV_SEED,
    backbone: str = "geometry",
    config: EvalConfig | None = None,
    workers: int = 2,
    reuse_data: bool = False,
    classes: Sequence[str] | None = None,
    synth: dict[str, int] | None = None,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Generate and score every seed with the paper's defaults; write ``eval.json``, the Markdown and the plot.

    Args:
        out: where the published files go (``docs/results``).
        data_root: where each seed's dataset (``seed<S>/``) and full results (``seed<S>-eval/``) go.
        seeds: the seeds to run; ``dev_seed`` among them is reported as the development set, the others as
            held out.
        backbone: the backbone scored.
        config: the evaluation settings (default: soft-argmax, 2 px click noise).
        workers: processes for the evaluation.
        reuse_data: keep a seed's dataset when ``data_root/seed<S>/index.json`` exists (its time is then not
            the generator's).
        classes: generate and score these classes only (default all eight: the published protocol).
        synth: ``variants``, ``configs``, ``references`` of the generator (default 3, 3, 6: the paper's);
            a smaller protocol (the test suite's) sets fewer.
        progress, log: progress bars and notes.

    Returns:
        the ``eval.json`` document.

    Raises:
        GTAError: no held-out seed, or the backbone could not run.
    """
    from gta_core.evaluation.run import run_eval
    from gta_core.synth import generate_dataset

    cfg = config or EvalConfig()
    sizes = {"variants": 3, "configs": 3, "references": 6, **(synth or {})}
    held = [s for s in seeds if s != dev_seed]
    if not held:
        raise GTAError(f"the seeds {list(seeds)} hold no held-out seed besides the development seed {dev_seed}")
    out_dir, root = Path(out), Path(data_root)
    out_dir.mkdir(parents=True, exist_ok=True)
    load_before = _load()
    t_all, c_all = time.perf_counter(), _cpu()
    per_seed: dict[str, Any] = {}
    all_rows: list[dict[str, Any]] = []
    for s in seeds:
        data = root / f"seed{s}"
        t0, c0 = time.perf_counter(), _cpu()
        reused = reuse_data and (data / "index.json").is_file()
        if not reused:
            if data.exists():
                shutil.rmtree(data)
            log(f"seed {s}: gta synth --out {data} --seed {s}")
            generate_dataset(data, classes=classes, seed=s, progress=progress, **sizes)
        t_synth, c_synth = time.perf_counter() - t0, _cpu() - c0
        log(f"seed {s}: gta eval --data {data}")
        t1, c1 = time.perf_counter(), _cpu()
        res = run_eval(
            data,
            root / f"seed{s}-eval",
            [backbone],
            classes=classes,
            config=cfg,
            workers=workers,
            fresh=True,
            progress=progress,
            log=log,
        )
        t_eval, c_eval = time.perf_counter() - t1, _cpu() - c1
        if backbone not in res.backbones_run:
            raise GTAError(f"backbone '{backbone}' could not run: " + "; ".join(res.notes))
        shutil.copyfile(res.paths["summary"], out_dir / f"eval_seed{s}.md")
        fig = seed_figures(res.rows, backbone)
        fig.update(
            role="development" if s == dev_seed else "held-out",
            seconds={"synth": None if reused else round(t_synth, 1), "eval": round(t_eval, 1)},
            cpu_seconds={"synth": None if reused else round(c_synth, 1), "eval": round(c_eval, 1)},
        )
        per_seed[str(s)] = fig
        all_rows += [{**r, "backbone": f"seed {s}" + (" (dev)" if s == dev_seed else "")} for r in res.rows]
    held_rows = [r for r in all_rows if not r["backbone"].endswith("(dev)")]
    ok, n = success_rate(_sel(held_rows, experiment="main"))
    doc = {
        "version": DOC_VERSION,
        "backbone": backbone,
        "dev_seed": dev_seed,
        "heldout_seeds": held,
        "seeds_run": [int(s) for s in seeds],
        "synth": sizes,
        "estimator": cfg.estimator,
        "temperature": cfg.temperature,
        "click_noise_px": cfg.click_noise_px,
        "click_seed": cfg.click_seed,
        "goal": {"position_cm": GOAL_POSITION_CM, "rotation_deg": GOAL_ROTATION_DEG},
        "success": {"position_cm": SUCCESS_POSITION_CM, "rotation_deg": SUCCESS_ROTATION_DEG},
        "heldout_success": {"successful_pairs": ok, "pairs": n},
        "seeds": per_seed,
        "seconds_total": round(time.perf_counter() - t_all, 1),
        "cpu_seconds_total": round(_cpu() - c_all, 1),
        "workers": workers,
        "load_average": {"before": load_before, "after": _load()},
        "cpu_count": os.cpu_count(),
    }
    write_json(out_dir / "eval.json", doc)
    atomic_write_text(out_dir / "eval_summary.md", summary_markdown(doc))
    write_plot(all_rows, out_dir / "eval.png", group="seed")
    return doc


def _cpu() -> float:
    """CPU seconds (user + system) of this process and its finished children (the evaluation's workers)."""
    import resource

    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime


def _load() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def load_doc(results: str | os.PathLike[str]) -> dict[str, Any]:
    """Read ``results/eval.json``.

    Raises:
        GTAError: missing or of another version.
    """
    p = Path(results) / "eval.json"
    if not p.is_file():
        raise GTAError(f"{p}: missing; write it with `gta eval --publish`")
    doc = read_json(p)
    if not isinstance(doc, dict) or doc.get("version") != DOC_VERSION:
        raise GTAError(f"{p}: not an eval.json of version {DOC_VERSION}; rewrite it with `gta eval --publish`")
    return doc


# --------------------------------------------------------------------------- Markdown from eval.json


def _v(x: float | str | None, digits: int = 2) -> str:
    return "n/a" if x is None else ("inf" if x == "inf" else f"{float(x):.{digits}f}")


def _cell(g: dict[str, Any]) -> str:
    """``cm / deg / success%`` of a group."""
    p, r = g["position_cm"], g["rotation_deg"]
    rate = 100.0 * g["successful_pairs"] / g["pairs"] if g["pairs"] else math.nan
    return f"{_v(p['median'])} / {_v(r['median'])} / {rate:.0f}%"


def _failed(g: dict[str, Any]) -> int:
    return int(g["position_cm"]["failed"]) + int(g["rotation_deg"]["failed"])


def _order(doc: dict[str, Any]) -> list[str]:
    """The seeds run: the held-out ones, then the development seed (when it was run)."""
    run = {str(s) for s in doc["seeds"]}
    return [s for s in [str(x) for x in doc["heldout_seeds"]] + [str(doc["dev_seed"])] if s in run]


def comparison_table(doc: dict[str, Any]) -> list[str]:
    """Per class: each held-out seed, then the development seed: median cm / median deg / success rate."""
    seeds = _order(doc)
    dev = str(doc["dev_seed"])
    head = " | ".join(f"seed {s}{' (development)' if s == dev else ''}" for s in seeds)
    lines = [
        f"| class | {head} | goal on the held-out seeds |",
        "|---|" + "---|" * len(seeds) + "---|",
    ]
    classes = _classes([{"class": c} for c in doc["seeds"][seeds[0]]["classes"]])
    held = [s for s in seeds if s != dev]
    for c in classes:
        cells = []
        for s in seeds:
            g = doc["seeds"][s]["classes"].get(c)
            n = 0 if g is None else _failed(g)
            cells.append("-" if g is None else _cell(g) + (f" ({n} failed row{'s' if n > 1 else ''})" if n else ""))
        met = [doc["seeds"][s]["classes"].get(c, {}).get("goal", False) for s in held]
        lines.append(f"| {c} | {' | '.join(cells)} | {'yes' if all(met) else 'no'} ({sum(met)} of {len(held)}) |")
    alls = []
    for s in seeds:
        g = doc["seeds"][s]["all"]
        alls.append(f"{_cell(g)}, goal {doc['seeds'][s]['classes_meeting_goal']} of {len(classes)}")
    lines.append(f"| **all** | {' | '.join(alls)} | |")
    return lines


def cross_table(doc: dict[str, Any]) -> list[str]:
    """The cross-object experiment per seed: whisk references vs spatula references on spatula targets."""
    seeds = [s for s in _order(doc) if doc["seeds"][s].get("cross_object")]
    if not seeds:
        return []
    co = doc["seeds"][seeds[0]]["cross_object"]
    rc, tc = co["references"], co["targets"]
    lines = [
        f"| seed | {rc} -> {tc} (cross-object) | {tc} -> {tc} | difference (cm / deg) |",
        "|---|---|---|---|",
    ]
    for s in seeds:
        co = doc["seeds"][s]["cross_object"]
        a, b = co["cross"], co["same"]
        diffs = []
        for k in ("position_cm", "rotation_deg"):
            x, y = a[k]["median"], b[k]["median"]
            diffs.append("n/a" if "inf" in (x, y) or None in (x, y) else f"{float(x) - float(y):+.2f}")
        role = " (development)" if s == str(doc["dev_seed"]) else ""
        lines.append(f"| {s}{role} | {_cell(a)} | {_cell(b)} | {' / '.join(diffs)} |")
    return lines


_EXPERIMENT_LABEL = {"cross": "cross-object", "photo": "photo reference"}


def photo_table(doc: dict[str, Any]) -> list[str]:
    """Per seed: pose-free photo references (cropped JPEGs, no camera) against the same references with their pose."""
    seeds = [s for s in _order(doc) if doc["seeds"][s].get("photo_references")]
    if not seeds:
        return []
    lines = [
        "| seed | photo references (no camera) | the same references, posed (RGB-only rows) |",
        "|---|---|---|",
    ]
    for s in seeds:
        ph = doc["seeds"][s]["photo_references"]
        role = " (development)" if s == str(doc["dev_seed"]) else ""
        lines.append(f"| {s}{role} | {_cell(ph['photo'])} | {_cell(ph['posed'])} |")
    return lines


def failures_table(doc: dict[str, Any], seeds: Sequence[str] | None = None) -> list[str]:
    """Every failed row of the seeds (default: all), with its reason."""
    seeds = list(seeds) if seeds is not None else _order(doc)
    rows = [(s, f) for s in seeds for f in doc["seeds"][s]["failures"]]
    if not rows:
        return ["No grounding failed."]
    lines = ["| seed | class | reference | target | controller | reason |", "|---|---|---|---|---|---|"]
    for s, f in rows:
        cls = f["class"] if f["experiment"] == "main" else f"{f['class']} ({_EXPERIMENT_LABEL[f['experiment']]})"
        why = str(f["failure"]).replace("|", "/")
        lines.append(f"| {s} | {cls} | {f['reference']} | {f['target']} | {f['controller']} | {why} |")
    return lines


def _times(doc: dict[str, Any]) -> str:
    parts = []
    for s in [str(x) for x in doc["seeds_run"]]:
        t = doc["seeds"][s]["seconds"]
        synth = "reused" if t["synth"] is None else f"{t['synth']:.0f} s"
        parts.append(f"seed {s}: data {synth} + evaluation {t['eval']:.0f} s")
    la = doc.get("load_average") or {}
    load = ""
    if la.get("before") is not None:
        load = f" (load average {la['before'][0]:.1f} at the start, {la['after'][0]:.1f} at the end)"
    cpu = ""
    if doc.get("cpu_seconds_total") is not None:
        cpu = (
            f"; {doc['cpu_seconds_total'] / 60:.1f} CPU-minutes (no less than "
            f"{doc['cpu_seconds_total'] / 60 / max(doc['cpu_count'] or 1, 1):.1f} min on {doc['cpu_count']} idle cores)"
        )
    return (
        f"{'; '.join(parts)}; {doc['seconds_total'] / 60:.1f} min in all with `--workers {doc['workers']}` on "
        f"{doc['cpu_count']} shared cores{load}{cpu}"
    )


PHOTO_NOTE = (
    "Pose-free photo references, as the paper's internet images: each RGB-only reference also written as a photo "
    "(`photo_<k>`: cropped around its keypoints, scaled to 512 px, JPEG; no camera, no depth), scored on the same "
    "targets. Cells as above; the goal for photo references is median <= 1.5 cm and <= 5 deg."
)


def summary_markdown(doc: dict[str, Any]) -> str:
    """``eval_summary.md``: the held-out tables with the development seed beside them, and every failure."""
    held = ", ".join(str(s) for s in doc["heldout_seeds"])
    hs = doc["heldout_success"]
    lines = [
        "# Grounded task axes: held-out evaluation",
        "",
        f"Backbone `{doc['backbone']}`. Settings are chosen on the development seed ({doc['dev_seed']}); the "
        f"held-out seeds ({held}) are generated and scored only to report. Each seed is `gta synth --seed S` with "
        "the paper's defaults (8 classes x 9 targets x 6 references = 432 pairs, plus 54 cross-object pairs).",
        "",
        f"- cells: median position error (cm) / median rotation error (deg) / success rate; a failed grounding "
        f"counts as an infinite error; a pair succeeds when every position error is <= "
        f"{doc['success']['position_cm']:g} cm and every rotation error <= {doc['success']['rotation_deg']:g} deg;",
        f"- goal: median <= {doc['goal']['position_cm']:g} cm and <= {doc['goal']['rotation_deg']:g} deg;",
        f"- reference clicks: the annotated pixels plus a {doc['click_noise_px']:g} px Gaussian "
        f"(seed {doc['click_seed']}); estimator `{doc['estimator']}` (T = {doc['temperature']});",
        f"- success over the held-out pairs: **{hs['successful_pairs']} of {hs['pairs']}** "
        f"({100.0 * hs['successful_pairs'] / max(hs['pairs'], 1):.1f}%);",
        f"- time: {_times(doc)}.",
        "",
        *comparison_table(doc),
        "",
        "## Cross-object",
        "",
        *cross_table(doc),
        "",
        *(["## Photo references", "", PHOTO_NOTE, "", *photo_table(doc), ""] if photo_table(doc) else []),
        "## Failed groundings",
        "",
        *failures_table(doc),
        "",
        "Each seed's full report (per controller, depth vs RGB-only references, the axis recipes' floor): "
        + ", ".join(f"[seed {s}](eval_seed{s}.md)" for s in doc["seeds_run"])
        + ".",
        "",
    ]
    return "\n".join(lines)


def readme_markdown(doc: dict[str, Any]) -> str:
    """The README's results section, from ``eval.json`` alone."""
    held = " and ".join(str(s) for s in doc["heldout_seeds"])
    hs = doc["heldout_success"]
    n_fail = {s: len(doc["seeds"][s]["failures"]) for s in _order(doc)}
    first = doc["seeds"][_order(doc)[0]]["classes"]
    per_class = sorted({g["pairs"] for g in first.values()})
    pc = "/".join(str(n) for n in per_class)
    lines = [
        f"Backbone `{doc['backbone']}`, held-out seeds {held}, development seed {doc['dev_seed']} beside them. "
        f"Cells: median position error (cm) / median rotation error (deg) / success rate (every position error <= "
        f"{doc['success']['position_cm']:g} cm and rotation error <= {doc['success']['rotation_deg']:g} deg), "
        f"{pc} pairs per class and seed, a failed grounding counted as an infinite error, reference clicks perturbed "
        f"by a {doc['click_noise_px']:g} px Gaussian. Goal: median <= {doc['goal']['position_cm']:g} cm and "
        f"<= {doc['goal']['rotation_deg']:g} deg.",
        "",
        *comparison_table(doc),
        "",
        f"- Success over the {hs['pairs']} held-out pairs: **{100.0 * hs['successful_pairs'] / max(hs['pairs'], 1):.1f}%**"
        f" ({hs['successful_pairs']} of {hs['pairs']}).",
        "- Failed rows per seed: " + ", ".join(f"seed {s}: {n}" for s, n in n_fail.items()) + " (every one, with "
        "its reason, in [docs/results/eval_summary.md](docs/results/eval_summary.md)).",
        "",
        "Cross-object (the paper's whisk -> spatula transfer: spatula controllers on spatula targets from whisk "
        "references, against spatula references):",
        "",
        *cross_table(doc),
        "",
        *([PHOTO_NOTE, "", *photo_table(doc), ""] if photo_table(doc) else []),
        f"Time (data + evaluation): {_times(doc)}.",
        "",
        "![Evaluation: error distributions per class and seed](docs/results/eval.png)",
    ]
    return "\n".join(lines)


__all__ = [
    "DEV_SEED",
    "HELDOUT_SEEDS",
    "comparison_table",
    "cross_table",
    "failures_table",
    "load_doc",
    "photo_figures",
    "photo_table",
    "readme_markdown",
    "run_protocol",
    "seed_figures",
    "summary_markdown",
]
