"""Worker settings and the embedded worker (the default: this process)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Protocol

from ..events import EventSink

__all__ = ["WorkerSpec", "Workers", "EmbeddedWorkers", "parse_workers", "WorkersError"]


class WorkersError(RuntimeError):
    """A worker setting that cannot be used (bad text, Ray missing or unreachable)."""


@dataclass(frozen=True)
class WorkerSpec:
    kind: str                  # "embedded" or "ray"
    address: str | None = None  # ray: None = RAY_ADDRESS or a cluster `ray start` left here, else a new one

    def describe(self) -> str:
        if self.kind == "embedded":
            return "embedded (this process)"
        return f"ray ({self.address or 'local'})"


def parse_workers(text: str | None) -> WorkerSpec:
    """``embedded`` (or nothing), ``ray``, ``ray://HOST:PORT`` (Ray Client) or ``ray:HOST:PORT``
    (a cluster's GCS address, as ``ray start`` prints it)."""
    text = (text or "embedded").strip()
    if text == "embedded":
        return WorkerSpec("embedded")
    if text == "ray":
        return WorkerSpec("ray")
    if text.startswith("ray://"):
        if len(text) > len("ray://"):
            return WorkerSpec("ray", text)
    elif text.startswith("ray:") and len(text) > len("ray:"):
        return WorkerSpec("ray", text[len("ray:"):])
    raise WorkersError(f"--workers {text!r}: use embedded, ray, ray://HOST:PORT or ray:HOST:PORT")


class Workers(Protocol):
    """What the app and ``glados eval`` hand their work to."""

    concurrency: int  # builds that may run at once
    local: bool       # the builds run in this process (and take its CPU or GPU)

    def run_build(self, root: Path, session_id: str, on_event: EventSink | None = None,
                  priors: Any = None) -> list[str]:
        """Run every stage of the session that is not done; the stages run, in order."""
        ...

    def map(self, fn: Callable[..., Any], items: list[tuple]) -> list[Any]:
        """``[fn(*item) for item in items]``, spread over the workers, results in order."""
        ...

    def close(self) -> None:
        ...


class EmbeddedWorkers:
    """The one worker of this process: the stages run on the calling thread."""

    concurrency = 1
    local = True

    def run_build(self, root: Path, session_id: str, on_event: EventSink | None = None,
                  priors: Any = None) -> list[str]:
        from ..pipeline import Pipeline
        from ..sessions.store import SessionStore

        return Pipeline(SessionStore(root).open(session_id), priors=priors, on_event=on_event).run_all()

    def map(self, fn: Callable[..., Any], items: list[tuple]) -> list[Any]:
        return [fn(*item) for item in items]

    def close(self) -> None:
        pass
