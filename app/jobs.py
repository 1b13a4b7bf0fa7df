"""Builds that outlive the page that started them, and pages that follow them.

Builds wait in one queue and run one at a time on the registry's worker thread (the
machine has one worker: the CPU, or one GPU). A job writes what it has reached: its place
in the queue, the stages' fractions, the last message, the newest preview image and scene.
Any number of pages follow a job (the tab that pressed "Build scene", a reload, a second
tab, the recent sessions list): each gets every change as it happens, from where the job
is now, so a page that comes late starts at the current state instead of at zero.
"""

from __future__ import annotations

import contextlib
import threading
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator

import numpy as np

from glados.events import Event

__all__ = ["BuildProgress", "BuildJob", "JobRegistry", "QueueFull"]


class QueueFull(RuntimeError):
    """More builds wait than the queue takes."""


@dataclass
class BuildProgress:
    """What a page shows while the scene is built. ``preview`` and ``gaussians`` are set
    only when they changed since the follower's last update."""

    fractions: dict[str, float]
    message: str
    preview: np.ndarray | None = None
    gaussians: Any = None
    done: bool = False
    error: str | None = None
    home: Any = None   # view A's camera, once the scene has one
    ahead: int | None = None  # builds before this one in the queue; None once it runs


@dataclass
class BuildJob:
    session_id: str
    fractions: dict[str, float]
    message: str = "waiting in the queue"
    ahead: int | None = 0
    preview: np.ndarray | None = None
    gaussians: Any = None
    home: Any = None
    finished: bool = False
    error: str | None = None
    version: int = 0           # every change
    preview_version: int = 0
    gaussians_version: int = 0
    _cond: threading.Condition = field(default_factory=threading.Condition)

    # --- written by the registry and the build's thread --------------------------------------
    def wait_behind(self, ahead: int) -> None:
        with self._cond:
            if self.ahead != ahead:
                self.ahead = ahead
                self.message = (f"waiting in the queue: {ahead} build{'s' if ahead != 1 else ''} ahead" if ahead
                                else "next in the queue")
                self.version += 1
                self._cond.notify_all()

    def begin(self) -> None:
        with self._cond:
            self.ahead, self.message = None, "starting"
            self.version += 1
            self._cond.notify_all()

    def on_event(self, ev: Event) -> None:
        with self._cond:
            if ev.stage in self.fractions:
                if ev.kind == "progress" and ev.total:
                    self.fractions[ev.stage] = min(1.0, ev.step / ev.total)
                elif ev.kind == "stage_done":
                    self.fractions[ev.stage] = 1.0
            if ev.message:
                self.message = f"{ev.stage}: {ev.message}"
            if ev.kind == "preview" and ev.image is not None:
                self.preview, self.preview_version = ev.image, self.version + 1
            if ev.kind == "preview" and ev.gaussians is not None:
                self.gaussians, self.gaussians_version = ev.gaussians, self.version + 1
                self.home = ev.camera if ev.camera is not None else self.home
            self.version += 1
            self._cond.notify_all()

    def finish(self, error: str | None) -> None:
        with self._cond:
            self.finished, self.error, self.ahead = True, error, None
            self.message = error or "the scene is built"
            # the finished scene is in the session; a job kept for late pages holds no splats
            self.gaussians = self.preview = None
            self.version += 1
            self._cond.notify_all()

    # --- read by the pages ----------------------------------------------------------------------
    def follow(self, poll_s: float = 30.0) -> Iterator[BuildProgress]:
        """Every change from now until the job ends (the current state first)."""
        seen, seen_preview, seen_gaussians = -1, 0, 0
        while True:
            with self._cond:
                while self.version == seen:
                    self._cond.wait(poll_s)
                seen = self.version
                p = BuildProgress(
                    dict(self.fractions), self.message,
                    preview=self.preview if self.preview_version > seen_preview else None,
                    gaussians=self.gaussians if self.gaussians_version > seen_gaussians else None,
                    done=self.finished and self.error is None, error=self.error if self.finished else None,
                    home=self.home, ahead=self.ahead)
                seen_preview, seen_gaussians = self.preview_version, self.gaussians_version
                finished = self.finished
            yield p
            if finished:
                return


class JobRegistry:
    """Each session's build (one at a time per session), waiting in one queue for the
    workers: one here (the CPU, or one GPU), or ``concurrency`` remote ones (Ray). While a
    build runs here, ``worker_lock`` is held: other heavy work of the process (the bridge,
    a fill, a video) takes it too, so it never runs beside a build. Remote builds
    (``local=False``) leave this machine free and do not take it."""

    def __init__(self, max_waiting: int | None = None, concurrency: int = 1, local: bool = True) -> None:
        self.max_waiting = max_waiting
        self.concurrency = max(1, int(concurrency))
        self.local = local
        self.worker_lock = threading.Lock()
        self._jobs: dict[str, BuildJob] = {}
        self._waiting: deque[tuple[BuildJob, Callable]] = deque()
        self._busy = 0  # builds running
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._workers: list[threading.Thread] = []

    def running(self, session_id: str) -> BuildJob | None:
        """The session's job while it waits or runs."""
        with self._lock:
            job = self._jobs.get(session_id)
            return job if job is not None and not job.finished else None

    def start(self, session_id: str, fractions: dict[str, float],
              work: Callable[[Callable[[Event], None]], None]) -> BuildJob:
        """The session's job if it waits or runs; else a new one, queued to run
        ``work(on_event)`` (raises QueueFull when ``max_waiting`` builds already wait)."""
        with self._lock:
            job = self._jobs.get(session_id)
            if job is not None and not job.finished:
                return job
            if self.max_waiting is not None and len(self._waiting) >= self.max_waiting:
                raise QueueFull(f"the queue is full: {len(self._waiting)} builds are waiting; "
                                "try again in a few minutes")
            job = BuildJob(session_id, dict(fractions))
            self._jobs[session_id] = job
            self._waiting.append((job, work))
            self._tell_places()
            while len(self._workers) < self.concurrency:
                worker = threading.Thread(target=self._work_forever, daemon=True,
                                          name=f"build-worker-{len(self._workers)}")
                self._workers.append(worker)
                worker.start()
            self._wake.notify()
        return job

    def _tell_places(self) -> None:  # (holds self._lock)
        full = int(self._busy >= self.concurrency)  # every worker busy: one of them is ahead too
        for k, (job, _) in enumerate(self._waiting):
            job.wait_behind(k + full)

    def _work_forever(self) -> None:
        while True:
            with self._lock:
                while not self._waiting:
                    self._wake.wait()
                job, work = self._waiting.popleft()
                self._busy += 1
                self._tell_places()
            error = None
            try:
                with self.worker_lock if self.local else contextlib.nullcontext():
                    job.begin()
                    work(job.on_event)
            except Exception as exc:  # reported to the pages, and kept in the manifest
                error = str(exc) or type(exc).__name__
            finally:
                job.finish(error)
                with self._lock:
                    self._busy -= 1
                    self._tell_places()
