"""The target object picked by click: a click ray on the target selects the object under it.

The picker owns ``/target/object`` (the selected object's outline), sets ``frames.tgt_object`` and
announces :class:`~app.web.panels.events.TargetObjectChanged`; the heatmap and grounding follow.
"""

from __future__ import annotations

import numpy as np

from app.web import target_object
from app.web.annotate import ray_hit
from app.web.panels.context import PanelContext
from app.web.panels.events import TargetObjectChanged
from app.web.panels.widgets import remove_node


class TargetPicker:
    """Selects the target object under a click ray and draws its outline."""

    def __init__(self, ctx: PanelContext) -> None:
        self.ctx = ctx

    def hit(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, float] | None:
        """(pixel (2,), distance along the ray) where a click ray meets the target image or cloud, or None."""
        tgt = self.ctx.frames.tgt
        if tgt is None or not tgt.frame.has_depth:
            return None
        cloud = tgt.cloud
        return ray_hit(
            o,
            d,
            self.ctx.frames.tgt_plane,
            None if cloud is None else cloud.points,
            None if cloud is None else cloud.pixels,
        )

    def pick(self, o: np.ndarray, d: np.ndarray) -> None:
        """A click ray (origin o, direction d (3,)) on the target: select the object under it, show its outline."""
        ctx = self.ctx
        tgt = ctx.frames.tgt
        found = self.hit(o, d)
        if tgt is None or found is None:
            return
        uv = found[0]
        obj = target_object.object_at(tgt.frame, uv)
        if obj is None:
            ctx.notify("Target object", "no object there: click on an object of the target", "yellow", 4)
            return
        with ctx.lock:
            ctx.frames.tgt_object = obj
            segs = target_object.outline_segments(tgt.frame, obj)
            sc = ctx.client.scene
            remove_node(sc, "/target/object")
            if len(segs):
                sc.add_line_segments("/target/object/outline", segs, (255, 235, 0), thickness=0.004)
            ctx.notify("Target object", f"object {obj.index + 1} of {obj.count} selected", "blue", 3)
            ctx.events.emit(TargetObjectChanged(obj.index))
            ctx.update_probe()
