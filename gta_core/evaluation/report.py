"""The evaluation's report: the Markdown summary and the Figure-B-like plot, from result rows."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from gta_core.evaluation.protocol import CROSS_OBJECT
from gta_core.evaluation.scoring import (
    GOAL_POSITION_CM,
    GOAL_ROTATION_DEG,
    SUCCESS_POSITION_CM,
    SUCCESS_ROTATION_DEG,
    _classes,
    _err,
    _sel,
    class_goals,
    stat,
    success_rate,
)
from gta_core.io import atomic_write_bytes, atomic_write_text


def summary_markdown(rows: Sequence[dict[str, Any]], meta: dict[str, Any] | None = None) -> str:
    """The Markdown summary: per class x controller type x backbone medians [IQR], overall, depth vs RGB-only
    references, per controller, and the cross-object table."""
    meta = meta or {}
    backbones = sorted(
        {r["backbone"] for r in rows},
        key=lambda b: list(meta.get("backbones", [])).index(b) if b in meta.get("backbones", []) else 99,
    )
    lines = ["# Grounded task axes: evaluation", ""]
    lines.append(
        "Errors of controllers grounded from reference keypoints against the same controllers grounded from "
        "the target's ground truth: position error in cm (PosAlign), angle error in degrees (AxisAlign). "
        "Cells are **median [25th, 75th percentile]** over all pairs of the class, a failed grounding counted as an "
        f"infinite error (`inf`). A pair succeeds when every position error is <= {SUCCESS_POSITION_CM:g} cm and every "
        f"rotation error <= {SUCCESS_ROTATION_DEG:g} deg."
    )
    lines.append("")
    if meta:
        lines.append(
            f"- data: `{meta.get('data')}`; estimator `{meta.get('estimator')}` (T = {meta.get('temperature')})"
        )
        if meta.get("skills"):
            lines.append(f"- skill definitions: `{meta['skills']}`")
        if "click_noise_px" in meta:
            sigma = float(meta["click_noise_px"])
            lines.append(
                f"- reference clicks: the annotated pixels plus a {sigma:g} px Gaussian (seed {meta.get('click_seed', 0)})"
                if sigma > 0
                else "- reference clicks: the exact annotated pixels (no click noise)"
            )
        if meta.get("objects"):
            lines.append(
                "- objects: scored through `gta ground`'s object step (scene parsing; each frame focused on its object)"
            )
        lines.append(f"- backbones run: {', '.join(backbones) or 'none'}")
        for n in meta.get("notes", []):
            lines.append(f"- {n}")
        secs = meta.get("seconds") or {}
        if secs:
            lines.append("- wall time this run: " + ", ".join(f"{b} {s:.0f} s" for b, s in secs.items()))
        if meta.get("resumed"):
            lines.append(f"- pairs taken from an earlier run's partial results: {meta['resumed']}")
    n_pairs = len({(r["backbone"], r["reference"], r["target"]) for r in _sel(rows, experiment="main")})
    lines.append(f"- main pairs scored: {n_pairs} (over all backbones)")
    lines.append("")
    for b in backbones:
        goals = class_goals(rows, b)
        met = sum(1 for _, _, ok in goals.values() if ok)
        lines += [f"## Backbone `{b}`", ""]
        lines.append(
            f"Goal (median position <= {GOAL_POSITION_CM:g} cm and rotation <= {GOAL_ROTATION_DEG:g} deg): "
            f"**met for {met} of {len(goals)} classes**."
        )
        lines += [
            "",
            "| class | pairs | position error (cm) | rotation error (deg) | success | goal |",
            "|---|---|---|---|---|---|",
        ]
        main = _sel(rows, experiment="main", backbone=b)
        for c, (sp, sr, ok) in goals.items():
            sub = _sel(main, **{"class": c})
            lines.append(
                f"| {c} | {success_rate(sub)[1]} | {sp.cell()} | {sr.cell()} | {_rate(sub)} | {'yes' if ok else 'no'} |"
            )
        for label, sub in (
            ("**all classes**", main),
            ("references with depth", _sel(main, reference_has_depth=True)),
            ("RGB-only references", _sel(main, reference_has_depth=False)),
        ):
            sp = stat(_sel(sub, controller_type="position"))
            sr = stat(_sel(sub, controller_type="rotation"))
            lines.append(f"| {label} | {success_rate(sub)[1]} | {sp.cell()} | {sr.cell()} | {_rate(sub)} | |")
        lines += [
            "",
            "Per controller:",
            "",
            "| class | controller | error | depth refs | RGB-only refs |",
            "|---|---|---|---|---|",
        ]
        for c in goals:
            sub = _sel(main, **{"class": c})
            for ctrl in dict.fromkeys(r["controller"] for r in sub):
                cs = _sel(sub, controller=ctrl)
                unit = "cm" if cs[0]["controller_type"] == "position" else "deg"
                lines.append(
                    f"| {c} | {ctrl} | {stat(cs).cell()} {unit} | {stat(_sel(cs, reference_has_depth=True)).cell()} | "
                    f"{stat(_sel(cs, reference_has_depth=False)).cell()} |"
                )
        cross = _sel(rows, experiment="cross", backbone=b)
        if cross:
            rc, tc = CROSS_OBJECT
            same = _sel(main, **{"class": tc})
            lines += [
                "",
                f"Cross-object: {tc} controllers grounded in {tc} targets from {rc} references vs {tc} references:",
                "",
                "| references | pairs | controller | error | success |",
                "|---|---|---|---|---|",
            ]
            for label, sub in ((f"{rc} (cross-object)", cross), (f"{tc} (same class)", same)):
                npairs = success_rate(sub)[1]
                for ctrl in dict.fromkeys(r["controller"] for r in sub):
                    cs = _sel(sub, controller=ctrl)
                    unit = "cm" if cs[0]["controller_type"] == "position" else "deg"
                    lines.append(f"| {label} | {npairs} | {ctrl} | {stat(cs).cell()} {unit} | {_rate(sub)} |")
        photo = _sel(rows, experiment="photo", backbone=b)
        if photo:
            lines += [
                "",
                "Pose-free photo references (each RGB-only reference as a cropped JPEG with no camera) against the same "
                "references with their pose:",
                "",
                "| class | photo: position (cm) | photo: rotation (deg) | photo: success | posed: position (cm) | "
                "posed: rotation (deg) | posed: success |",
                "|---|---|---|---|---|---|---|",
            ]
            posed_all = _sel(main, reference_has_depth=False)
            for c, sub_ph, sub_po in [
                *((c, _sel(photo, **{"class": c}), _sel(posed_all, **{"class": c})) for c in goals),
                ("**all classes**", photo, posed_all),
            ]:
                cells = []
                for sub in (sub_ph, sub_po):
                    sp = stat(_sel(sub, controller_type="position"))
                    sr = stat(_sel(sub, controller_type="rotation"))
                    cells += [sp.cell(), sr.cell(), _rate(sub)]
                lines.append(f"| {c} | {' | '.join(cells)} |")
        lines.append("")
    floor = meta.get("floor") or []
    if floor:
        lines += [
            "## Axis recipes on the targets' true keypoints",
            "",
            "Each rotational controller's recipe applied to the targets' ground-truth keypoints, against the true "
            "axes: the error left with a perfect keypoint transfer (the floor under the rotation errors above). "
            "Recipes from local geometry measure the target's depth, so their floor is the measurement's error.",
            "",
            "| class | controller | recipe | targets | error (deg) |",
            "|---|---|---|---|---|",
        ]
        for c in _classes(floor):
            sub = _sel(floor, **{"class": c})
            for ctrl in dict.fromkeys(r["controller"] for r in sub):
                cs = _sel(sub, controller=ctrl)
                lines.append(f"| {c} | {ctrl} | `{cs[0]['recipe']}` | {len(cs)} | {stat(cs).cell()} |")
        lines.append("")
    lines += failures_markdown(rows)
    return "\n".join(lines)


def _rate(rows: Sequence[dict[str, Any]]) -> str:
    ok, n = success_rate(rows)
    return f"{100.0 * ok / n:.1f}%" if n else "n/a"


def failures_markdown(rows: Sequence[dict[str, Any]]) -> list[str]:
    """The failed groundings, one table row each, with the reason (empty when none failed)."""
    failures = [r for r in rows if r.get("failure")]
    if not failures:
        return []
    lines = [
        "## Failed groundings",
        "",
        f"{len(failures)} rows could not be grounded; each counts as an infinite error above.",
        "",
        "| backbone | experiment | class | reference | target | controller | reason |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in failures:
        why = str(r["failure"]).replace("|", "/")
        lines.append(
            f"| {r['backbone']} | {r['experiment']} | {r['class']} | {r['reference']} | {r['target']} | "
            f"{r['controller']} | {why} |"
        )
    lines.append("")
    return lines


def write_summary(
    rows: Sequence[dict[str, Any]], path: str | os.PathLike[str], meta: dict[str, Any] | None = None
) -> Path:
    """Write :func:`summary_markdown` to ``path`` (atomically)."""
    return atomic_write_text(path, summary_markdown(rows, meta))


def write_plot(rows: Sequence[dict[str, Any]], path: str | os.PathLike[str], group: str = "backbone") -> Path:
    """Figure-B-like plot: per class, the distributions of position (cm) and rotation (deg) errors, a box per
    value of the rows' ``backbone`` field (legend: ``group``, e.g. a seed), on a scale linear up to the goal and
    logarithmic above it; the goals are dashed lines, and each class label carries its number of scored and
    failed rows (a failed row has no finite error to draw)."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FixedLocator, NullLocator

    main = _sel(rows, experiment="main")
    classes = _classes(main)
    backbones = list(dict.fromkeys(r["backbone"] for r in main))
    colors = ["#4C72B0", "#DD8452", "#55A868", "#C44E52"]
    fig, axes = plt.subplots(1, 2, figsize=(14, 5.6), dpi=100)
    panels = (
        (axes[0], "position", "position error (cm)", GOAL_POSITION_CM, "cm", (0, 0.5, 1, 2, 5, 10, 20, 50)),
        (axes[1], "rotation", "rotation error (degrees)", GOAL_ROTATION_DEG, "deg", (0, 1, 3, 10, 30, 90, 180)),
    )
    for ax, ctype, ylabel, goal, unit, ticks in panels:
        width = 0.8 / max(len(backbones), 1)
        top = goal * 2
        for bi, b in enumerate(backbones):
            data, pos = [], []
            for ci, c in enumerate(classes):
                vals = [
                    e
                    for r in _sel(main, backbone=b, controller_type=ctype, **{"class": c})
                    if (e := _err(r)) is not None
                ]
                if vals:
                    data.append(vals)
                    pos.append(ci + (bi - (len(backbones) - 1) / 2) * width)
                    top = max(top, max(vals))
            if not data:
                continue
            bp = ax.boxplot(
                data,
                positions=pos,
                widths=width * 0.9,
                patch_artist=True,
                showfliers=True,
                flierprops={"markersize": 2, "alpha": 0.4},
                medianprops={"color": "black"},
            )
            for patch in bp["boxes"]:
                patch.set_facecolor(colors[bi % len(colors)])
                patch.set_alpha(0.75)
            ax.plot([], [], "s", color=colors[bi % len(colors)], label=f"{group}: {b}" if group != "seed" else b)
        ax.axhline(goal, color="crimson", ls="--", lw=1.2, label=f"goal: median <= {goal:g} {unit}")
        labels = []
        for c in classes:
            sub = _sel(main, controller_type=ctype, **{"class": c})
            failed = sum(1 for r in sub if _err(r) is None)
            labels.append(f"{c}\nn={len(sub) - failed}" + (f"\n{failed} failed" if failed else ""))
        ax.set_xticks(range(len(classes)))
        ax.set_xticklabels(labels, fontsize=8)
        ax.set_xlim(-0.6, len(classes) - 0.4)
        ax.set_ylabel(ylabel, fontsize=10)
        ax.set_yscale("symlog", linthresh=goal, linscale=1.0)
        ax.set_ylim(0, top * 1.6)
        ax.yaxis.set_major_locator(FixedLocator([t for t in ticks if t <= top * 1.6]))
        ax.yaxis.set_minor_locator(NullLocator())
        ax.yaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}"))
        ax.grid(axis="y", alpha=0.3)
        ax.set_title(
            "position controllers (PosAlign): keypoint distance"
            if ctype == "position"
            else "rotation controllers (AxisAlign): angle between axes",
            fontsize=10,
        )
    handles, names = axes[0].get_legend_handles_labels()
    h2, n2 = axes[1].get_legend_handles_labels()
    fig.legend(
        handles + h2[-1:],
        names + n2[-1:],
        loc="upper center",
        ncol=len(names) + 1,
        fontsize=9,
        bbox_to_anchor=(0.5, 0.94),
        frameon=False,
    )
    n_pairs = len({(r["backbone"], r["reference"], r["target"]) for r in main})
    fig.suptitle(
        f"Grounded vs ground-truth controllers per class ({n_pairs} pairs; linear scale up to the goal, log above)",
        fontsize=11,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.91))
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())
