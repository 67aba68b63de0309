"""One server-wide queue for the app's heavy jobs: feature extraction, grounding, rollouts.

Every heavy job of every tab goes through one :class:`JobQueue` with a fixed number of workers
(``gta app --workers``; default 1 on CPU, 2 with a CUDA GPU). Its rules:

- jobs start in the order they were asked for, except that a client has at most one job running:
  its next job waits until the running one ends, and other clients' jobs go first meanwhile;
- each waiting job knows its place in the queue (1 = first in line); the queue reports every change
  of state or place to the job's ``on_change`` callback, which the tab turns into its progress bar;
- a client that disconnects cancels its waiting jobs (:meth:`JobQueue.cancel_owner`); its running
  job is told to stop (:attr:`Job.cancelled`) and its result goes nowhere.

Light work (a heatmap click on features already extracted) does not go through the queue, so it
stays fast while another client's extraction runs.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Hashable
from dataclasses import dataclass, field
from typing import Any

log = logging.getLogger("gta.app")

#: Job states, in order.
QUEUED, RUNNING, DONE, CANCELLED = "queued", "running", "done", "cancelled"


def default_workers() -> int:
    """Workers when ``--workers`` is not given: 1 on CPU, 2 when a CUDA GPU is visible."""
    try:
        import torch

        return 2 if torch.cuda.is_available() else 1
    except Exception:  # noqa: BLE001 - no torch or a broken driver: CPU
        return 1


@dataclass(eq=False)
class Job:
    """One heavy job.

    Attributes:
        owner: the client that asked for it (a viser client id).
        what: what the job does, for people ("Extracting features").
        state: ``queued``, ``running``, ``done`` or ``cancelled``.
        position: place in the queue while queued (1 = first in line), else 0.
        error: the exception the job raised, if any (the caller's function should handle its own).
    """

    owner: Hashable
    what: str
    fn: Callable[[], Any]
    on_change: Callable[[Job], None] | None = None
    state: str = QUEUED
    position: int = 0
    error: BaseException | None = None
    stop_requested: bool = False
    queued_at: float = field(default_factory=time.monotonic)
    started_at: float | None = None
    _done: threading.Event = field(default_factory=threading.Event, repr=False)

    @property
    def cancelled(self) -> bool:
        """True once the job was cancelled (a long job may check it and stop early)."""
        return self.state == CANCELLED or self.stop_requested

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the job ended (done or cancelled); False on timeout."""
        return self._done.wait(timeout)


class JobQueue:
    """The server-wide queue (see the module docstring).

    Args:
        workers: jobs that may run at once, server-wide (>= 1).
    """

    def __init__(self, workers: int = 1) -> None:
        if workers < 1:
            raise ValueError(f"--workers must be at least 1, got {workers}")
        self.workers = int(workers)
        self._queue: list[Job] = []
        self._running: dict[Hashable, Job] = {}
        self._cond = threading.Condition()
        self._closed = False
        self._threads = [
            threading.Thread(target=self._work, name=f"gta-job-{i}", daemon=True) for i in range(self.workers)
        ]
        for t in self._threads:
            t.start()

    # ------------------------------------------------------------------ asking

    def submit(
        self, owner: Hashable, what: str, fn: Callable[[], Any], on_change: Callable[[Job], None] | None = None
    ) -> Job:
        """Queue ``fn`` for ``owner``; returns its :class:`Job` (``on_change`` hears of every change)."""
        job = Job(owner, what, fn, on_change)
        with self._cond:
            if self._closed:
                raise RuntimeError("the job queue is shut down")
            self._queue.append(job)
            changed = self._renumber()
            self._cond.notify_all()
        self._tell(changed)
        log.info("job queued: %s for client %s (place %d)", what, owner, job.position)
        return job

    def cancel_owner(self, owner: Hashable) -> int:
        """Cancel ``owner``'s waiting jobs and flag its running one; returns how many waiting jobs were dropped."""
        with self._cond:
            mine = [j for j in self._queue if j.owner == owner]
            self._queue = [j for j in self._queue if j.owner != owner]
            for j in mine:
                j.state, j.position = CANCELLED, 0
                j._done.set()
            run = self._running.get(owner)
            if run is not None:
                run.stop_requested = True
            changed = mine + self._renumber()
        self._tell(changed)
        if mine or run is not None:
            log.info("client %s left: %d queued job(s) cancelled%s", owner, len(mine), ", one running" if run else "")
        return len(mine)

    # ------------------------------------------------------------------ looking

    def position(self, job: Job) -> int:
        with self._cond:
            return job.position

    def snapshot(self) -> dict[str, Any]:
        """``{"workers", "running": [[owner, what]], "queued": [[owner, what, place]]}``."""
        with self._cond:
            return {
                "workers": self.workers,
                "running": [[o, j.what] for o, j in self._running.items()],
                "queued": [[j.owner, j.what, j.position] for j in self._queue],
            }

    def shutdown(self, wait: bool = True, timeout: float = 600.0) -> None:
        """Stop taking jobs; with ``wait``, let every queued and running job finish first."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        if wait:
            for t in self._threads:
                t.join(timeout)

    def idle(self, timeout: float = 600.0) -> bool:
        """Block until no job is queued or running; False on timeout."""
        with self._cond:
            return self._cond.wait_for(lambda: not self._queue and not self._running, timeout)

    # ------------------------------------------------------------------ inside

    def _renumber(self) -> list[Job]:
        """Give the waiting jobs their places (1 = first in line); return those whose place changed. Lock held."""
        changed = []
        for i, j in enumerate(self._queue, start=1):
            if j.position != i:
                j.position = i
                changed.append(j)
        return changed

    def _next(self) -> Job | None:
        """The first waiting job whose owner runs nothing. Lock held."""
        for j in self._queue:
            if j.owner not in self._running:
                return j
        return None

    def _tell(self, jobs: list[Job]) -> None:
        for j in jobs:
            if j.on_change is not None:
                try:
                    j.on_change(j)
                except Exception:  # noqa: BLE001 - a gone client must not stop the queue
                    log.debug("job %s: on_change failed", j.what, exc_info=True)

    def _work(self) -> None:
        while True:
            with self._cond:
                job = self._next()
                while job is None:
                    if self._closed and not self._queue:
                        return
                    self._cond.wait(0.5)
                    job = self._next()
                self._queue.remove(job)
                job.state, job.position = RUNNING, 0
                job.started_at = time.monotonic()
                self._running[job.owner] = job
                changed = [job, *self._renumber()]
            self._tell(changed)
            try:
                job.fn()
            except BaseException as e:  # noqa: BLE001 - the job's own errors are the caller's; keep the worker
                job.error = e
                log.error("job %s for client %s raised %s: %s", job.what, job.owner, type(e).__name__, e)
            with self._cond:
                self._running.pop(job.owner, None)
                job.state = CANCELLED if job.cancelled else DONE
                changed = [job, *self._renumber()]
                self._cond.notify_all()
            job._done.set()
            t1 = time.monotonic()
            waited, ran = job.started_at - job.queued_at, t1 - job.started_at
            log.info("job done: %s for client %s, waited %.2f s, ran %.2f s", job.what, job.owner, waited, ran)
            self._tell(changed)
