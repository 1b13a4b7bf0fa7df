"""``glados bench app``: seconds from starting ``glados-app`` to its first page."""

from __future__ import annotations

import importlib.util

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from .bench import Table, free_port, stop_process, wait_for_page

__all__ = ["run_app_startup", "time_to_first_page"]


def time_to_first_page(sessions: Path, timeout: float = 120.0) -> float:
    """Start the app as a user would (a fresh interpreter) and time it until / answers 200."""
    port, viser = free_port(), free_port()
    env = dict(os.environ, GRADIO_ANALYTICS_ENABLED="False", HF_HUB_OFFLINE="1")
    cmd = [sys.executable, "-m", "app.main", "--port", str(port), "--viser-ports", f"{viser}-{viser}",
           "--sessions", str(sessions)]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        wait_for_page(f"http://127.0.0.1:{port}/", proc, timeout, lambda: proc.stderr.read(), poll_s=0.05)
        return time.perf_counter() - t0
    finally:
        stop_process(proc)


def run_app_startup(reps: int = 3) -> Table:
    if importlib.util.find_spec("gradio") is None:  # the app runs in a child process: only check it is there
        raise RuntimeError("glados bench app needs the app extra: pip install -e '.[app]'")
    with tempfile.TemporaryDirectory() as tmp:
        times = [time_to_first_page(Path(tmp) / "sessions") for _ in range(reps)]
    return Table("app: seconds from `glados-app` to its first page",
                 ["first start s", "best s", "worst s"],
                 [[f"{times[0]:.1f}", f"{min(times):.1f}", f"{max(times):.1f}"]],
                 [f"{reps} starts in fresh interpreters (imports included), page fetched over HTTP. Target: ≤ 10 s."])
