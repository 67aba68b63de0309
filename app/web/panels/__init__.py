"""The app's tabs, one module each, and what they share.

Each panel builds its GUI inside its tab, and keeps its handles, its handlers and its scene nodes:

- :mod:`~app.web.panels.scenes`: reference and target choice, uploads, the scene layout;
- :mod:`~app.web.panels.annotate`: reference keypoints (clicks, edits, files, markers);
- :mod:`~app.web.panels.heatmap`: the selected keypoint's similarity map on the target;
- :mod:`~app.web.panels.grounding`: the task grounded on the target, keypoints and axes;
- :mod:`~app.web.panels.preview`: the rollout on the robot, its playback and plot.

Panels talk through the session state (:mod:`app.web.state`) and the events of
:mod:`~app.web.panels.events`; :mod:`~app.web.panels.context` holds what they share and
:mod:`~app.web.panels.widgets` the viser wrappers they use. The session
(:class:`app.web.server.ClientSession`) builds them and wires them together.
"""

from app.web.panels.annotate import AnnotatePanel
from app.web.panels.context import FrameView, Panel, PanelContext, SceneGroups
from app.web.panels.events import EventBus, GroundingDone, KeypointsChanged, ReferenceChanged, TargetChanged
from app.web.panels.grounding import GroundingPanel
from app.web.panels.heatmap import HeatmapPanel
from app.web.panels.preview import PreviewPanel
from app.web.panels.scenes import ScenesPanel
from app.web.panels.widgets import StatusBar

__all__ = [
    "AnnotatePanel",
    "EventBus",
    "FrameView",
    "GroundingDone",
    "GroundingPanel",
    "HeatmapPanel",
    "KeypointsChanged",
    "Panel",
    "PanelContext",
    "PreviewPanel",
    "ReferenceChanged",
    "SceneGroups",
    "ScenesPanel",
    "StatusBar",
    "TargetChanged",
]
