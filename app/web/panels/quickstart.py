"""The quick-start card: the four steps of a first session, and which one this tab is at.

It sits above the tabs on the first view, names the steps (keypoints on the reference, heatmap,
grounding, preview) and marks the current one; "Hide" dismisses it and the Help dialog brings it back.
The session tells it how far the tab got (:class:`Progress`) whenever something changed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import viser

STEPS = (
    (
        "Place keypoints on the reference",
        "Annotate tab: click the **blue-framed reference** cloud or its image; each click places the next "
        "keypoint the task names (drag a placed keypoint to move it).",
    ),
    (
        "Look at a keypoint's heatmap",
        "Heatmap tab: the **orange-framed target** lights up where the selected keypoint matches. "
        "In a cluttered target, click the object you mean first.",
    ),
    ("Ground the task", "Grounding tab: **Ground task on the targets** turns the keypoints into axes and controllers."),
    ("Preview the skill", "Preview tab: **Run rollout** plays it on the GP4 arm; hover a plot to scrub."),
)


@dataclass(frozen=True)
class Progress:
    """How far a tab got: keypoints placed, heatmaps drawn, grounded, rolled out."""

    keypoints: int = 0
    heatmaps: int = 0
    grounded: bool = False
    rolled_out: bool = False

    @property
    def step(self) -> int:
        """The current step, 0..3 (4 once everything was done)."""
        done = (self.keypoints > 0, self.heatmaps > 0, self.grounded, self.rolled_out)
        return next((i for i, d in enumerate(done) if not d), 4)


def card_markdown(progress: Progress) -> str:
    """The card's text for ``progress``: every step, the current one marked."""
    cur = progress.step
    lines = ["**Quick start**: teach a skill with a few keypoints on one reference picture."]
    for i, (title, how) in enumerate(STEPS):
        mark = "(done)" if i < cur else ("**→**" if i == cur else "&nbsp;&nbsp;&nbsp;")
        text = f"**{title}**" if i == cur else title
        lines.append(f"{mark} {i + 1}. {text}" + (f"  \n&nbsp;&nbsp;&nbsp;&nbsp;{how}" if i == cur else ""))
    if cur == 4:
        lines.append("All four steps done: try your own frames (Scenes tab: upload, or `gta app --reference DIR`).")
    return "\n\n".join(lines)


class QuickStart:
    """The card (markdown and a Hide button) in a folder; :meth:`refresh` re-marks the current step."""

    def __init__(self, gui: Any, progress: Callable[[], Progress]) -> None:
        self._progress = progress
        self.folder = gui.add_folder("Quick start", expand_by_default=True)
        with self.folder:
            self.md = gui.add_markdown(card_markdown(progress()))
            self.hide_btn = gui.add_button("Hide quick start", icon=viser.Icon.X, color="gray")
        self.hide_btn.on_click(lambda _e: self.show(False))
        self.last = -1

    def show(self, on: bool) -> None:
        self.folder.visible = on

    def refresh(self) -> None:
        p = self._progress()
        if p.step != self.last:
            self.last = p.step
            self.md.content = card_markdown(p)
