"""Events a running stage reports: progress, previews, messages, errors.

The UI and the CLI both consume them; a stage only ever sees an :class:`Emitter`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Literal

__all__ = ["Event", "Emitter", "EventSink"]

EventKind = Literal["stage_started", "progress", "preview", "message", "stage_done", "stage_failed"]


@dataclass
class Event:
    kind: EventKind
    stage: str
    step: int = 0
    total: int = 0
    message: str = ""
    image: Any = None       # numpy [H,W,3] uint8 preview
    gaussians: Any = None   # Gaussians to stream to a viewer
    camera: Any = None      # with gaussians: where the photos were taken (view A), for a viewer to start at
    seconds: float | None = None


EventSink = Callable[[Event], None]


class Emitter:
    """What a stage calls; bound to one stage name, forwarding to a sink."""

    def __init__(self, stage: str, sink: EventSink | None = None):
        self.stage = stage
        self._sink = sink

    def _send(self, event: Event) -> None:
        if self._sink is not None:
            self._sink(event)

    def progress(self, step: int, total: int, message: str = "") -> None:
        self._send(Event("progress", self.stage, step=step, total=total, message=message))

    def preview_image(self, image: Any, message: str = "") -> None:
        self._send(Event("preview", self.stage, image=image, message=message))

    def preview_gaussians(self, gaussians: Any, message: str = "", camera: Any = None) -> None:
        self._send(Event("preview", self.stage, gaussians=gaussians, message=message, camera=camera))

    def message(self, text: str) -> None:
        self._send(Event("message", self.stage, message=text))

    def sub(self, start: int, span: int, total: int) -> "Emitter":
        """An emitter whose progress(i, n) maps into [start, start+span] of ``total``."""
        parent = self

        class _Sub(Emitter):
            def progress(self, step: int, n: int, message: str = "") -> None:
                parent.progress(start + round(span * step / max(n, 1)), total, message)

        return _Sub(self.stage, self._sink)
