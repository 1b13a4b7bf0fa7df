"""Shared plumbing of ``glados bench``: timing, machine description, the results file.

The results file (docs/benchmarks.md) holds one current section per benchmark; ``record_benchmark``
rewrites one of them and keeps the others as they are. Earlier results live in git.
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import re
import resource
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from ..io.atomic import atomic_write_text

__all__ = ["Table", "time_call", "machine_description", "git_commit", "record_benchmark", "bench_section",
           "split_sections", "peak_rss_mb", "stop_process", "free_port", "wait_for_page", "BENCHMARKS_INTRO"]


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


BENCHMARKS_INTRO = """# GLADOS benchmarks

One current table per benchmark of `glados bench`, each with the machine, the commit, the date and
the command that measured it. `glados bench WHAT` prints its table and writes nothing;
`glados bench WHAT --record` rewrites WHAT's section here and leaves the other benchmarks' sections as
they are. Earlier results are in this file's git history (`git log -p docs/benchmarks.md`).
"""

_HEADING = re.compile(r"^## (\S+)")


def _section_key(heading: str) -> str:
    """The benchmark a ``## `` heading is of: its first word, lower case, without a colon
    (``## render``, and the older ``## render: CPU rasteriser ... — date``, are both render's)."""
    m = _HEADING.match(heading)
    return m.group(1).rstrip(":").lower() if m else ""


def split_sections(text: str) -> tuple[str, list[tuple[str, str]]]:
    """The text before the first ``## `` heading, and each section as (benchmark, its text)."""
    preamble, sections = [], []
    for line in text.splitlines():
        if _HEADING.match(line):
            sections.append((_section_key(line), [line]))
        elif sections:
            sections[-1][1].append(line)
        else:
            preamble.append(line)
    return "\n".join(preamble).strip("\n"), [(k, "\n".join(lines).strip("\n")) for k, lines in sections]


def bench_section(what: str, table: Table, command: str, machine: str | None = None, commit: str | None = None,
                  date: str | None = None) -> str:
    """The markdown of benchmark ``what``'s section: what it measures (the table's title), the
    command, machine, commit and date, the table and its notes."""
    title = table.title[len(what) + 2:] if table.title.lower().startswith(f"{what.lower()}: ") else table.title
    title = title[:1].upper() + title[1:]
    lines = [
        f"## {what}",
        "",
        title,
        "",
        f"- command: `{command}`",
        f"- machine: {machine if machine is not None else machine_description()}",
        f"- commit: {commit if commit is not None else git_commit()}",
        f"- date: {date if date is not None else _dt.datetime.now().strftime('%Y-%m-%d %H:%M')}",
        "",
        table.markdown(),
    ]
    if table.notes:
        lines += [""] + list(table.notes)
    return "\n".join(lines)


def record_benchmark(path: Path, what: str, table: Table, command: str, **stamp: str) -> None:
    """Rewrite benchmark ``what``'s section of ``path`` (created if missing) with ``table``:
    in place when it has one (any further sections of the same benchmark, from the days the file
    was appended to, go), at the end otherwise. The other sections are kept as they are."""
    path = Path(path)
    new = bench_section(what, table, command, **stamp)
    preamble, sections = split_sections(path.read_text()) if path.exists() else (BENCHMARKS_INTRO.strip(), [])
    out, placed = [], False
    for key, text in sections:
        if key != what.lower():
            out.append(text)
        elif not placed:
            out.append(new)
            placed = True
    if not placed:
        out.append(new)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, "\n\n".join([preamble or BENCHMARKS_INTRO.strip(), *out]) + "\n")
