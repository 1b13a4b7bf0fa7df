"""Builds that outlive the page that started them, and pages that follow them.

A build runs in its own thread and writes what it has reached into its job: the stages'
fractions, the last message, the newest preview image and scene. Any number of pages
follow a job (the tab that pressed "Build scene", a reload, a second tab, the recent
sessions list): each gets every change as it happens, from where the job is now, so a
page that comes late starts at the current state instead of at zero.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator

import numpy as np

from glados.events import Event

__all__ = ["BuildProgress", "BuildJob", "JobRegistry"]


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


@dataclass
class BuildJob:
    session_id: str
    fractions: dict[str, float]
    message: str = "starting"
    preview: np.ndarray | None = None
    gaussians: Any = None
    home: Any = None
    finished: bool = False
    error: str | None = None
    version: int = 0           # every change
    preview_version: int = 0
    gaussians_version: int = 0
    _cond: threading.Condition = field(default_factory=threading.Condition)

    # --- written by the build's thread -----------------------------------------------------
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
            self.finished, self.error = True, error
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
                    home=self.home)
                seen_preview, seen_gaussians = self.preview_version, self.gaussians_version
                finished = self.finished
            yield p
            if finished:
                return


class JobRegistry:
    """The running build of each session (one at a time per session)."""

    def __init__(self) -> None:
        self._jobs: dict[str, BuildJob] = {}
        self._lock = threading.Lock()

    def running(self, session_id: str) -> BuildJob | None:
        with self._lock:
            job = self._jobs.get(session_id)
            return job if job is not None and not job.finished else None

    def start(self, session_id: str, fractions: dict[str, float],
              work: Callable[[Callable[[Event], None]], None]) -> BuildJob:
        """The session's running job, or a new one running ``work(on_event)`` in a thread."""
        with self._lock:
            job = self._jobs.get(session_id)
            if job is not None and not job.finished:
                return job
            job = BuildJob(session_id, dict(fractions))
            self._jobs[session_id] = job

        def run() -> None:
            error = None
            try:
                work(job.on_event)
            except Exception as exc:  # reported to the pages, and kept in the manifest
                error = str(exc) or type(exc).__name__
            finally:
                job.finish(error)

        threading.Thread(target=run, daemon=True, name=f"build-{session_id}").start()
        return job
