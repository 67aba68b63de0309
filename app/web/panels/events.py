"""The events panels send one another, and the bus that carries them.

A panel never calls another panel. When it changes something others show, it updates the
session state (:class:`~app.web.state.ClientState`) and emits one of the events below;
the panels that care subscribe to it. Handlers run synchronously, in the order they subscribed,
on the thread that emitted (viser runs callbacks on its thread pool), so an emit inside the
session lock keeps the lock for the whole reaction.

Key concepts:

- :class:`ReferenceChanged`: a new reference frame is loaded and laid out, its keypoints restored;
- :class:`TargetChanged`: a new target frame is loaded and laid out;
- :class:`KeypointsChanged`: the annotation or the selected keypoint changed;
- :class:`GroundingDone`: the task (or the keypoint transfer) was grounded on the target;
- :class:`TargetObjectChanged`: a click chose (or cleared) the target object;
- :class:`TaskChanged`: the task chosen for the frames changed.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

from app.web.grounding_view import GroundingViewData


@dataclass(frozen=True)
class ReferenceChanged:
    """The reference is now catalog key ``key``; ``state.annotation`` holds its restored keypoints."""

    key: str


@dataclass(frozen=True)
class TargetChanged:
    """The target is now catalog key ``key``."""

    key: str


@dataclass(frozen=True)
class KeypointsChanged:
    """The keypoints or the selection changed.

    Attributes:
        moved: False when only names changed (a rename): the selected keypoint's match is the same.
    """

    moved: bool = True


@dataclass(frozen=True)
class GroundingDone:
    """Grounding finished; ``data`` is what the Grounding tab shows."""

    data: GroundingViewData


@dataclass(frozen=True)
class TargetObjectChanged:
    """``frames.tgt_object`` changed: the object of the target frame the task means (None: the whole frame)."""

    index: int | None


@dataclass(frozen=True)
class TaskChanged:
    """``frames.task`` changed; ``label`` is the task menu's entry (``(none)`` for no task)."""

    label: str


Event = ReferenceChanged | TargetChanged | KeypointsChanged | GroundingDone | TargetObjectChanged | TaskChanged
E = TypeVar("E", ReferenceChanged, TargetChanged, KeypointsChanged, GroundingDone, TargetObjectChanged, TaskChanged)


class EventBus:
    """Subscribers per event type; :meth:`emit` calls them in subscription order."""

    def __init__(self) -> None:
        self._subscribers: dict[type, list[Callable[[Event], None]]] = {}
        self._lock = threading.Lock()

    def subscribe(self, kind: type[E], handler: Callable[[E], None]) -> None:
        """Call ``handler(event)`` for every event of type ``kind``."""
        with self._lock:
            self._subscribers.setdefault(kind, []).append(handler)  # type: ignore[arg-type]

    def emit(self, event: Event) -> None:
        """Deliver ``event`` to its subscribers; an exception stops the delivery and reaches the emitter."""
        with self._lock:
            handlers = list(self._subscribers.get(type(event), ()))
        for handler in handlers:
            handler(event)
