"""Shared plumbing of ``glados bench``: timing, machine description, the results file."""

from __future__ import annotations

import datetime as _dt
import os
import platform
import resource
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

__all__ = ["Table", "time_call", "machine_description", "git_commit", "append_to_benchmarks", "peak_rss_mb",
           "stop_process", "free_port", "wait_for_page"]


@dataclass
class Table:
    title: str
    header: list[str]
    rows: list[list[str]]
    notes: list[str]

    def markdown(self) -> str:
        lines = [f"| {' | '.join(self.header)} |", f"|{'|'.join('---' for _ in self.header)}|"]
        lines += [f"| {' | '.join(r)} |" for r in self.rows]
        return "\n".join(lines)


def time_call(fn: Callable[[], object], reps: int, warmup: int = 1) -> float:
    """Best wall time in seconds over ``reps`` calls after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    best = float("inf")
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_page(url: str, proc: subprocess.Popen, timeout_s: float, output: Callable[[], str],
                  poll_s: float = 0.25, tail: int = 800) -> None:
    """Until ``url`` answers 200; RuntimeError with the last ``tail`` characters of
    ``output()`` when ``proc`` exits first or ``timeout_s`` passes."""
    import urllib.request

    t0 = time.perf_counter()
    while time.perf_counter() - t0 < timeout_s:
        if proc.poll() is not None:
            raise RuntimeError(f"glados-app exited: {output()[-tail:]}")
        try:
            if urllib.request.urlopen(url, timeout=2).status == 200:
                return
        except OSError:
            time.sleep(poll_s)
    raise RuntimeError(f"glados-app did not answer in {timeout_s:.0f} s: {output()[-tail:]}")


def stop_process(proc: subprocess.Popen, grace_s: float = 10.0) -> None:
    """Ask a child process to stop (SIGTERM), and kill it if it has not within ``grace_s``."""
    if proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout=grace_s)
    except subprocess.TimeoutExpired:
        proc.kill()


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def machine_description() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import torch

    mem = ""
    try:
        kb = int(Path("/proc/meminfo").read_text().split()[1])
        mem = f", {kb / 1024 / 1024:.0f} GB RAM"
    except (OSError, ValueError, IndexError):
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (
        f"{cpu}, {os.cpu_count()} cores{mem}; Python {platform.python_version()}, torch {torch.__version__}, "
        f"{torch.get_num_threads()} torch threads; load average {load:.2f} at start"
    )


def git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=5)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                               text=True, timeout=5)
        if out.returncode == 0:
            return out.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.TimeoutExpired):
        pass
    return "unknown"


def append_to_benchmarks(path: Path, table: Table, command: str) -> None:
    """Append a dated section with the table to ``path`` (created if missing)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    stamp = _dt.datetime.now().strftime("%Y-%m-%d %H:%M")
    section = [
        f"## {table.title} — {stamp}",
        "",
        f"- command: `{command}`",
        f"- machine: {machine_description()}",
        f"- commit: {git_commit()}",
        "",
        table.markdown(),
        "",
    ]
    section += [f"{n}" for n in table.notes]
    text = path.read_text() if path.exists() else "# GLADOS benchmarks\n\nAppended by `glados bench`; newest last.\n\n"
    path.write_text(text.rstrip("\n") + "\n\n" + "\n".join(section).rstrip("\n") + "\n")
