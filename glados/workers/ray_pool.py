"""Stage jobs on a Ray cluster (``pip install 'glados[ray]'``).

One actor per worker slot (a GPU each where the cluster has GPUs, else ``cpus_per_worker``
CPUs) keeps its models loaded between jobs. A build goes to a free actor one stage at a
time: the actor opens the session from the folder every node reads, runs the stage and
commits it there, exactly as the embedded worker does, and puts the stage's events on
its own queue, which the caller drains into its sink (the page's progress and viewer).
An actor whose process dies is restarted and its stage retried by Ray; the session holds
everything the finished stages made, so the retry starts where the dead one did.
"""

from __future__ import annotations

import os
import queue
from pathlib import Path
from typing import Any, Callable

from ..events import Event, EventSink
from .base import WorkersError

__all__ = ["RayWorkers", "StageWorker"]

POLL_S = 0.1          # how often a caller drains its actor's events while a stage runs
STAGE_RETRIES = 3     # a stage is retried this often when its actor's process dies


class StageWorker:
    """The body of each Ray actor: models loaded once per config, stages run on request."""

    def __init__(self, threads: int = 1) -> None:
        # as many threads as the actor has CPUs, for torch and for the rasteriser's numba
        # kernels alike (Ray sets only OpenMP's; numba's default, every core of the machine,
        # oversubscribed it and made two actors slower than one process)
        import numba
        import torch

        torch.set_num_threads(max(1, threads))
        numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))
        self._priors: dict[str, Any] = {}

    def pid(self) -> int:
        return os.getpid()

    def _priors_for(self, cfg) -> Any:
        import json

        key = json.dumps({"priors": cfg.priors, "settings": cfg.to_dict().get("prior_settings")}, sort_keys=True,
                         default=str)
        if key not in self._priors:
            from ..priors import build_priors

            self._priors[key] = build_priors(cfg)
        return self._priors[key]

    def run_stage(self, root: str, session_id: str, stage: str, events) -> str:
        from ..pipeline import Pipeline
        from ..sessions.store import SessionStore

        session = SessionStore(root).open(session_id)
        sink = (lambda ev: events.put(_portable(ev))) if events is not None else None
        Pipeline(session, priors=self._priors_for(session.config), on_event=sink).run_stage(stage)
        return stage

    def call(self, fn: Callable[..., Any], args: tuple) -> Any:
        return fn(*args)


def _portable(ev: Event) -> Event:
    """The event as it can travel: previewed splats without their autograd graph."""
    if ev.gaussians is not None and hasattr(ev.gaussians, "detach"):
        import dataclasses

        return dataclasses.replace(ev, gaussians=ev.gaussians.detach())
    return ev


def _import_ray():
    try:
        import ray
    except ImportError as exc:  # the optional extra
        raise WorkersError("--workers ray needs Ray: pip install 'glados[ray]'") from exc
    return ray


class RayWorkers:
    local = False

    def __init__(self, address: str | None = None, *, workers: int | None = None, cpus_per_worker: float = 1,
                 gpus_per_worker: float | None = None, init_options: dict | None = None) -> None:
        ray = self._ray = _import_ray()
        if not ray.is_initialized():
            try:
                ray.init(address=address, ignore_reinit_error=True, log_to_driver=True, **(init_options or {}))
            except Exception as exc:  # unreachable address, no cluster, ...
                raise WorkersError(f"cannot reach the Ray cluster at {address or 'local'}: {exc}") from exc
        resources = ray.cluster_resources()
        if gpus_per_worker is None:
            gpus_per_worker = 1 if resources.get("GPU", 0) >= 1 else 0
        if workers is None:
            workers = int(resources.get("GPU", 0) // gpus_per_worker) if gpus_per_worker else \
                int(resources.get("CPU", 1) // cpus_per_worker)
        if workers < 1:
            raise WorkersError(f"the Ray cluster has no room for a worker ({resources})")
        from ray.util.queue import Queue

        actor_class = ray.remote(StageWorker).options(
            num_cpus=cpus_per_worker, num_gpus=gpus_per_worker, max_restarts=-1, max_task_retries=STAGE_RETRIES)
        self.actors = [actor_class.remote(max(1, int(cpus_per_worker))) for _ in range(workers)]
        # one event queue per actor: an actor runs one job at a time, so its queue is that job's
        self._queues = [Queue(actor_options={"num_cpus": 0}) for _ in self.actors]
        self._free: queue.Queue[int] = queue.Queue()
        for i in range(workers):
            self._free.put(i)
        self.concurrency = workers
        self.running: dict[str, int] = {}  # session id -> the actor slot building it

    def pids(self) -> list[int]:
        """The actors' current processes (a restarted actor has a new one)."""
        return self._ray.get([a.pid.remote() for a in self.actors])

    def _drain(self, events, on_event: EventSink | None) -> None:
        while True:
            try:
                items = events.get_nowait_batch(events.qsize())
            except Exception:  # empty (qsize changed under us) or the queue is gone
                return
            if not items:
                return
            for ev in items:
                if on_event is not None and isinstance(ev, Event):
                    on_event(ev)

    def _result(self, ref, events, on_event: EventSink | None) -> Any:
        ray = self._ray
        while not ray.wait([ref], timeout=POLL_S)[0]:
            self._drain(events, on_event)
        self._drain(events, on_event)
        try:
            return ray.get(ref)
        except ray.exceptions.RayTaskError as exc:  # the stage's own error, as the embedded worker raises it
            raise exc.as_instanceof_cause() from None

    def run_build(self, root: Path, session_id: str, on_event: EventSink | None = None,
                  priors: Any = None) -> list[str]:
        """Every unfinished stage of the session, each on the same free actor (``priors``
        are the caller's and stay here: the actor has its own)."""
        from ..pipeline import Pipeline
        from ..sessions.store import SessionStore

        root = Path(root).resolve()
        slot = self._free.get()
        actor, events = self.actors[slot], self._queues[slot]
        ran: list[str] = []
        self.running[session_id] = slot
        try:
            self._drain(events, None)  # nothing left from an earlier job
            while (name := Pipeline(SessionStore(root).open(session_id)).next_stage()) is not None:
                self._result(actor.run_stage.remote(str(root), session_id, name, events), events, on_event)
                ran.append(name)
        finally:
            self.running.pop(session_id, None)
            self._free.put(slot)
        return ran

    def map(self, fn: Callable[..., Any], items: list[tuple]) -> list[Any]:
        """One item per free actor at a time, results in the order of ``items``."""
        from ray.util import ActorPool

        return list(ActorPool(self.actors).map(lambda actor, item: actor.call.remote(fn, item), items))

    def close(self) -> None:
        ray = self._ray
        for a in [*self.actors, *(q.actor for q in self._queues)]:
            try:
                ray.kill(a)
            except Exception:
                pass
        self.actors, self._queues = [], []
