"""Heatmap tab: where the selected reference keypoint matches on the target, and how sure the match is.

The map is the exact fast cosine map of :mod:`app.web.heatmap_view`; features are extracted once
per (backbone, reference, target) in the background and cached. The panel recolours the Scenes
panel's ``/target/cloud`` and ``/target/image`` with the map and owns ``/target/pred``, the match.
It recomputes on :class:`~app.web.panels.events.KeypointsChanged` (unless only names changed), on
:class:`~app.web.panels.events.TargetChanged` and :class:`~app.web.panels.events.TargetObjectChanged`
(a clicked target object limits the map to that object), and when its settings change.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from typing import Any

import numpy as np
import viser

from app.web.grounding_view import LOW_CONF_RGB
from app.web.heatmap_view import (
    HeatmapFrames,
    HeatmapResult,
    cached_heatmap_frames,
    colorize,
    compute_heatmap,
    heat_range,
    heatmap_frames,
    legend_html,
    warm_target,
)
from app.web.panels.context import Panel, PanelContext
from app.web.panels.events import KeypointsChanged, TargetChanged, TargetObjectChanged
from app.web.panels.widgets import draw_image, image_step
from app.web.state import BACKBONES, ESTIMATORS
from app.web.target_object import TargetObject, peak_pixel, restrict_heatmap
from gta_core.errors import GTAError

log = logging.getLogger("gta.app")


class HeatmapPanel(Panel):
    """Backbone, temperature and estimator; the similarity map of the selected keypoint on the target."""

    tab = ("Heatmap", viser.Icon.FLAME)

    def __init__(self, ctx: PanelContext) -> None:
        super().__init__(ctx)
        self.count = 0
        self.last_ms: float | None = None
        gui, hs = ctx.client.gui, ctx.state.heatmap
        self.bb_dd = gui.add_dropdown("Backbone", BACKBONES, initial_value=hs.backbone)
        self.temp_sl = gui.add_slider("Temperature", 0.001, 0.2, 0.001, hs.temperature)
        self.est_dd = gui.add_dropdown("Estimator", ESTIMATORS, initial_value=hs.estimator)
        self.bb_dd.on_update(self.on("Backbone", self._on_settings, True))
        self.temp_sl.on_update(self.on("Heatmap", self._on_settings, False))
        self.est_dd.on_update(self.on("Heatmap", self._on_settings, False))
        self.legend = gui.add_html(legend_html(-1, 1))
        self.heat_md = gui.add_markdown("_Select a keypoint (Annotate tab) to see its heatmap._")
        self.heat_img = gui.add_image(np.zeros((8, 8, 3), np.uint8), label="Target similarity")
        ctx.events.subscribe(KeypointsChanged, lambda e: self.refresh() if e.moved else None)
        ctx.events.subscribe(TargetChanged, lambda _e: self.refresh())
        ctx.events.subscribe(TargetObjectChanged, lambda _e: self.refresh())
        self.last_pixel: list[float] | None = None
        self.last_choice: tuple[str, str] | None = None

    def show_backbone(self) -> None:
        """Show the backbone the settings resolve to in the status line."""
        name, _why = self.ctx.app.backbone_status(self.ctx.state.heatmap.backbone)
        self.ctx.status.show_backbone(name)

    def _on_settings(self, backbone_changed: bool) -> None:
        hs = self.ctx.state.heatmap
        hs.backbone = str(self.bb_dd.value)
        hs.temperature = float(self.temp_sl.value)
        hs.estimator = str(self.est_dd.value)
        if backbone_changed:
            self.show_backbone()
        self.refresh()

    def refresh(self, extracted: Any = None, found: HeatmapFrames | None = None) -> None:
        """Recompute the selected keypoint's heatmap (the objects and the features as queued jobs if not known).

        ``extracted`` is the pair a job just extracted, used as it is while it still fits the frames on
        show: with a memory budget smaller than one pair it is never cached, and asking again would loop.
        ``found``: the frames a job just focused on their objects, for the keypoint and frames still on show.
        """
        ctx = self.ctx
        ref, tgt, state = ctx.frames.ref, ctx.frames.tgt, ctx.state
        sel = state.selected
        if ref is None or tgt is None or not sel or sel not in state.annotation.keypoints:
            return
        hs = state.heatmap
        obj = ctx.frames.tgt_object
        # As `gta ground`: the reference focused on the object under the keypoint, the target on the clicked
        # object or else on the best match (a weights-free backbone describes one object of a scene); the
        # features are cached under the objects' own keys.
        uv = np.asarray(state.annotation.keypoints[sel], dtype=np.float64)
        picked = None if obj is None else obj.pixel
        request = (id(ref.frame), sel, tuple(uv), id(tgt.frame), None if picked is None else tuple(picked))
        hf = cached_heatmap_frames(ref.frame, uv, tgt.frame, picked)
        if hf is None and found is not None and found.request == request:
            hf = found
        if hf is not None:
            rk, tk = state.reference + hf.ref_key, state.target + hf.tgt_key
            self._say_choice(hf, (rk, tk))
            pair = ctx.app.features.cached(hs.backbone, rk, tk)
            if pair is None and extracted is not None and extracted[0] == (hs.backbone, rk, tk):
                pair = extracted[1]
            if pair is not None:
                self._draw(pair, sel, hf.target, hf.keypoint)
                return
        known = hf

        def extract() -> None:
            # One queued job: find the objects (the first click on one parses the frames), then their features.
            t0 = time.perf_counter()
            f = known
            if f is None:
                f = dataclasses.replace(heatmap_frames(ref.frame, sel, uv, tgt.frame, picked), request=request)
            rk, tk = state.reference + f.ref_key, state.target + f.tgt_key
            note = ctx.client.add_notification(
                "Extracting features", f"{hs.backbone} on {ref.entry.label} and {tgt.entry.label}", loading=True
            )
            try:
                pair = ctx.app.features.get(hs.backbone, rk, f.reference, tk, f.target)
                warm_target(pair, f.target)  # per-target prep now, so the first click is fast too
            finally:
                note.remove()
            log.info("objects and features %s: %.2fs", hs.backbone, time.perf_counter() - t0)
            ctx.guarded("Heatmap", self.refresh, ((hs.backbone, rk, tk), pair), f)

        ctx.background("Extracting features", extract)

    def _say_choice(self, hf: HeatmapFrames, keys: tuple[str, str]) -> None:
        """Notify once per (reference object, target object) how the target object was found, and a close call."""
        c = hf.choice
        if c is None or c.how != "best match" or keys == self.last_choice:
            return
        self.last_choice = keys
        body = f"object #{c.index} of {c.n_objects}, the best match (score {c.score:.3f}"
        body += f"; runner-up #{c.runner_up[0]} at {c.runner_up[1]:.3f})" if c.runner_up else ")"
        self.ctx.notify("Target object", body + "; click another object on the target to use it", "blue", 6)
        for w in c.warnings:
            self.ctx.notify("Target object", w, "yellow", 10)

    def _draw(self, pair: Any, sel: str, tframe: Any, uv: np.ndarray) -> None:
        ctx = self.ctx
        ref, tgt, hs = ctx.frames.ref, ctx.frames.tgt, ctx.state.heatmap
        assert ref is not None and tgt is not None
        t0 = time.perf_counter()
        res = on_object(
            compute_heatmap(pair, sel, uv, tframe, hs.estimator, hs.temperature), tgt.frame, ctx.frames.tgt_object
        )
        valid = tgt.frame.valid if tgt.frame.has_depth else None
        lo, hi = heat_range(res.heatmap, valid)
        sc = ctx.client.scene
        if tgt.cloud is not None:
            px = tgt.cloud.pixels
            cols = colorize(res.heatmap[px[:, 1], px[:, 0]], lo, hi)
            sc.add_point_cloud("/target/cloud", tgt.cloud.points, cols, point_size=0.003, point_shape="rounded")
        # Blend at the resolution the browser gets (wide images are sent subsampled).
        step = image_step(tgt.frame.width)
        img = tgt.frame.color[::step, ::step].astype(np.float32)
        heat_rgb = colorize(res.heatmap[::step, ::step], lo, hi).astype(np.float32)
        blend = (0.35 * img + 0.65 * heat_rgb).astype(np.uint8)
        u, v = int(round(res.pixel[0] / step)), int(round(res.pixel[1] / step))
        blend[max(v - 2, 0) : v + 3, max(u - 2, 0) : u + 3] = (255, 255, 255)
        if ctx.frames.tgt_plane is not None:
            draw_image(sc, "/target/image", blend, ctx.frames.tgt_plane)
        self.heat_img.image = blend
        server_ms = (time.perf_counter() - t0) * 1000.0
        self.last_ms = res.ms
        self.last_pixel = [float(res.pixel[0]), float(res.pixel[1])]
        self.count += 1
        col = LOW_CONF_RGB if res.low_confidence else (255, 255, 255)
        if res.point is not None:
            sc.add_icosphere("/target/pred", 0.007, col, position=tuple(res.point))
            sc.add_label(
                "/target/pred_label",
                f"{sel}: {res.score:.2f}" + (" LOW" if res.low_confidence else ""),
                position=tuple(res.point + [0, 0, 0.015]),
            )
        self.legend.content = legend_html(lo, hi)
        conf = "**LOW CONFIDENCE**" if res.low_confidence else "ok"
        self.heat_md.content = (
            f"**{sel}** -> pixel [{res.pixel[0]:.0f}, {res.pixel[1]:.0f}]"
            + (f", point {np.round(res.point, 3).tolist()} m" if res.point is not None else "")
            + f"\n\nscore {res.score:.3f} (peak cosine), spread {res.spread * 100:.1f} cm: {conf}"
            + f"\n\nbackbone `{pair.backbone}`, {hs.estimator}, T={hs.temperature:g}; "
            + f"match {res.ms:.1f} ms, update {server_ms:.1f} ms (server)"
        )
        log.info("heatmap %s: match %.1f ms, update %.1f ms (server)", sel, res.ms, server_ms)
        ctx.update_probe()

    def probe(self) -> dict[str, Any]:
        return {"heatmaps": self.count, "heatmap_ms": self.last_ms, "heatmap_px": self.last_pixel}


def on_object(res: HeatmapResult, frame: Any, obj: TargetObject | None) -> HeatmapResult:
    """``res`` limited to the target object: the map outside it masked, the match at the peak inside it."""
    if obj is None:
        return res
    heat = restrict_heatmap(res.heatmap, obj)
    px = peak_pixel(heat)
    if np.hypot(*(px - res.pixel)) < 1.0 or obj.mask[int(round(res.pixel[1])), int(round(res.pixel[0]))]:
        return dataclasses.replace(res, heatmap=heat)
    try:
        point = frame.lift(px)[0]
    except GTAError:
        point = None
    score = float(heat[int(px[1]), int(px[0])])
    return dataclasses.replace(
        res,
        heatmap=heat,
        pixel=px,
        point=point,
        score=score,
        low_confidence=res.low_confidence or score < res.score - 0.2,
    )
