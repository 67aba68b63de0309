"""Grounding tab: the loaded task grounded on the target, drawn as keypoints and axes.

With a task chosen (Scenes tab), this tab's frames take part: its target stands in for the task object of that
class, and its annotation becomes that object's reference once every required keypoint is placed.
Without a task (or without task grounding) the tab shows the plain keypoint transfer instead. The
panel owns ``/grounding`` and emits :class:`~app.web.panels.events.GroundingDone`. A target object chosen by a
click limits grounding to that object; choosing another one grounds again when the tab had grounded.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from typing import Any

import numpy as np
import viser

from app.web.catalog import LoadedFrame
from app.web.grounding_view import (
    KEYPOINT_RGB,
    LOW_CONF_RGB,
    OTHER_RGB,
    ROTATIONAL_RGB,
    TRANSLATIONAL_RGB,
    GroundingViewData,
    from_grounded_task,
    from_transfer,
)
from app.web.panels.context import Panel, PanelContext
from app.web.panels.events import GroundingDone, TargetObjectChanged, TaskChanged
from app.web.panels.widgets import remove_node, safe_name
from app.web.target_object import object_frame
from gta_core.errors import GTAError
from gta_core.io import write_json

log = logging.getLogger("gta.app")

LEGEND = (
    "<span style='color:rgb(245,130,32)'>■ translational</span> "
    "<span style='color:rgb(140,80,220)'>■ rotational</span> "
    "<span style='color:rgb(120,120,120)'>■ other axis</span>"
)


def _cls_of(lf: LoadedFrame | None) -> str:
    return lf.entry.cls if lf is not None else ""


class GroundingPanel(Panel):
    """One button that grounds the task (in the background), and the grounded keypoints and axes."""

    tab = ("Grounding", viser.Icon.VECTOR)

    def __init__(self, ctx: PanelContext) -> None:
        super().__init__(ctx)
        self.data: GroundingViewData | None = None
        gui = ctx.client.gui
        b_ground = gui.add_button("Ground task on the targets", icon=viser.Icon.PLAYER_PLAY)
        b_ground.on_click(lambda _: ctx.background("Grounding", self.ground))
        self.ground_md = gui.add_markdown("_Not grounded yet._")
        ctx.events.subscribe(TargetObjectChanged, self._on_target_object)
        ctx.events.subscribe(TaskChanged, lambda _e: self._forget())

    def _forget(self) -> None:
        self.data = None
        remove_node(self.ctx.client.scene, "/grounding")
        self.ground_md.content = "_Not grounded yet._"

    def _on_target_object(self, _event: TargetObjectChanged) -> None:
        if self.data is not None:  # grounding follows the chosen object
            self.ctx.background("Grounding", self.ground)

    def ground(self) -> GroundingViewData:
        """Ground the task (else transfer the keypoints) on the target, draw it and announce it."""
        ctx = self.ctx
        ctx.groups.set_visible(True)
        ctx.groups.show("/reference", False)  # the robot cell's view: the target and the task objects
        hs = ctx.state.heatmap
        data: GroundingViewData | None = None
        if ctx.frames.task is not None:
            try:
                from gta_core.skills.tasks import ground_task

                task, targets, notes = self._task_for_grounding()
                for n in notes:
                    ctx.notify("Grounding", n, "blue", 8)
                t0 = time.perf_counter()
                gt = ground_task(
                    task, targets, hs.backbone, progress=False, estimator=hs.estimator, temperature=hs.temperature
                )
                log.info("ground_task %s: %.2fs", task.name, time.perf_counter() - t0)
                data = from_grounded_task(gt)
                for w in getattr(gt, "warnings", []) or []:
                    ctx.notify("Grounding warning", str(w), "yellow", 10)
            except ImportError:
                data = None
        if data is None:
            data = self._transfer()
            why = "no task chosen for these frames (Scenes tab: Task)"
            ctx.notify("Grounding", f"Task grounding unavailable ({why}); showing keypoint transfer.", "yellow", 6)
        self.data = data
        self._draw(data)
        ctx.events.emit(GroundingDone(data))
        return data

    def _transfer(self) -> GroundingViewData:
        """The annotated keypoints matched on the target (no task)."""
        ctx = self.ctx
        ref, tgt, hs = ctx.frames.ref, ctx.frames.tgt, ctx.state.heatmap
        if ref is None or tgt is None:
            raise GTAError("load a reference and a target first")
        kps = ctx.state.annotation.keypoints
        if not kps:
            raise GTAError("annotate at least one reference keypoint (or load the reference's keypoints) first")
        pair = ctx.app.features.get(hs.backbone, ctx.state.reference, ref.frame, ctx.state.target, tgt.frame)
        from gta_core.correspondence import match

        matches = match(pair.ref, dict(kps), pair.tgt, tgt.frame, estimator=hs.estimator, temperature=hs.temperature)
        obj = ctx.frames.tgt_object
        if obj is not None:  # the match on the chosen object: the same heatmaps, limited to it
            from app.web.heatmap_view import compute_heatmap
            from app.web.panels.heatmap import on_object

            for name, m in list(matches.items()):
                res = on_object(
                    compute_heatmap(pair, name, kps[name], tgt.frame, hs.estimator, hs.temperature), tgt.frame, obj
                )
                matches[name] = dataclasses.replace(
                    m, pixel=res.pixel, point=res.point, score=res.score, low_confidence=res.low_confidence
                )
        return from_transfer(matches)

    def _task_for_grounding(self) -> tuple[Any, dict[str, Any], list[str]]:
        """The loaded task with this tab's frames: its target for the object of that class, and its
        annotation as that object's reference when every required keypoint is placed."""
        ctx = self.ctx
        ref, tgt = ctx.frames.ref, ctx.frames.tgt
        task = ctx.frames.task
        targets: dict[str, Any] = {}
        notes: list[str] = []
        objs = dict(task.objects)
        for name, spec in task.objects.items():
            if tgt is not None and tgt.frame.has_depth and _cls_of(tgt) == spec.cls:
                targets[name] = object_frame(tgt.frame, ctx.frames.tgt_object)
            if ref is not None and _cls_of(ref) == spec.cls:
                kps = ctx.state.annotation.keypoints
                missing = [k for k in spec.keypoint_names if k not in kps]
                if missing:
                    notes.append(
                        f"{name}: using the task's reference keypoints (annotate {', '.join(missing)} to use yours)"
                    )
                    continue
                path = ctx.app.workspace / "keypoints" / f"task_{safe_name(name)}.json"
                write_json(path, {"keypoints": {k: {"pixel": [float(x) for x in kps[k]]} for k in spec.keypoint_names}})
                objs[name] = dataclasses.replace(spec, reference_frame=ref.entry.path, reference_keypoints=path)
                notes.append(f"{name}: grounding your annotation of {ref.entry.label}")
        if tgt is not None and not targets:
            notes.append(
                f"target {tgt.entry.label} is not of a class in task '{task.name}' "
                f"({', '.join(sorted({o.cls for o in task.objects.values()}))}): grounding on the task's own targets"
            )
        return dataclasses.replace(task, objects=objs), targets, notes

    def _draw(self, data: GroundingViewData) -> None:
        ctx = self.ctx
        sc = ctx.client.scene
        remove_node(sc, "/grounding")
        ctx.groups.add("/grounding")
        for i, kp in enumerate(data.keypoints):
            col = LOW_CONF_RGB if kp.low_confidence else KEYPOINT_RGB
            sc.add_icosphere(f"/grounding/kp{i}", 0.008, col, position=tuple(kp.point))
            text = f"{kp.name} ({kp.score:.2f})" + (" LOW CONFIDENCE" if kp.low_confidence else "")
            sc.add_label(f"/grounding/kp{i}_label", text, position=tuple(kp.point + [0, 0, 0.02]))
        if data.axes:
            segs = np.stack([np.stack([a.origin, a.origin + 0.08 * a.vector]) for a in data.axes]).astype(np.float32)
            kind_rgb = {"translational": TRANSLATIONAL_RGB, "rotational": ROTATIONAL_RGB}
            cols = np.array([kind_rgb.get(a.kind, OTHER_RGB) for a in data.axes], dtype=np.uint8)
            sc.add_arrows("/grounding/axes", segs, cols, shaft_radius=0.002, head_radius=0.005, head_length=0.012)
            for i, a in enumerate(data.axes):
                sc.add_label(f"/grounding/ax{i}_label", a.name, position=tuple(a.origin + 0.085 * a.vector))
        low = [k.name for k in data.keypoints if k.low_confidence]
        self.ground_md.content = (
            f"**Source:** {data.source}\n\n{LEGEND}\n\n"
            + (f"**Low confidence:** {', '.join(low)}\n\n" if low else "")
            + data.table_markdown()
        )
        ctx.update_probe()

    def probe(self) -> dict[str, Any]:
        return {"axes": len(self.data.axes) if self.data else 0}
