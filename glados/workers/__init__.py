"""Where the heavy work runs: in this process (the default) or on a Ray cluster.

A *build* runs every unfinished stage of a session; an *eval* runs the benchmark protocol
on scene folders. Both only read and write session folders, which already hold the whole
state, so a worker anywhere that sees the same folder can take a stage on: the default
:class:`EmbeddedWorkers` runs them here, :class:`glados.workers.ray_pool.RayWorkers` (the
optional ``ray`` extra) on Ray actors, one per CPU or GPU of the cluster, each holding its
loaded models.
"""

from __future__ import annotations

from typing import Any

from .base import EmbeddedWorkers, Workers, WorkersError, WorkerSpec, parse_workers

__all__ = ["WorkerSpec", "Workers", "EmbeddedWorkers", "parse_workers", "make_workers", "WorkersError"]


def make_workers(spec: WorkerSpec | str | None, **ray_options: Any) -> Workers:
    spec = parse_workers(spec) if not isinstance(spec, WorkerSpec) else spec
    if spec.kind == "embedded":
        return EmbeddedWorkers()
    from .ray_pool import RayWorkers

    return RayWorkers(spec.address, **ray_options)
