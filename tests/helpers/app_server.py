"""Start the real app (``python -m app.main``) on free ports for a test, and stop it."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from glados.eval.bench import free_port, stop_process, wait_for_page

ROOT = Path(__file__).resolve().parents[2]
APP_ARGS = ["--preset", "test", "--set", "inputs.working_long_side=256", "--set", "inputs.scene_long_side=96",
            *["--set", "prior_settings.pointmap.affine_features=false"]]  # see PLAIN_SIFT_NOTE
# PLAIN_SIFT_NOTE: the tests' made-up photos and their anchors match well with plain SIFT, so the
# app under test skips the affine-simulated features (seconds a pair); a test on real photos
# passes AFFINE_FEATURES to have them, as users do.
AFFINE_FEATURES = ["--set", "prior_settings.pointmap.affine_features=true"]


def free_range(n: int = 8) -> tuple[int, int]:
    for _ in range(50):
        start = free_port()
        if start + n < 65000 and all(_free(p) for p in range(start, start + n)):
            return start, start + n - 1
    raise RuntimeError("no free port range")


def _free(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
            return True
        except OSError:
            return False


@contextmanager
def showing_log(app: dict) -> Iterator[dict]:
    """``app``, and on a failure inside, its own log printed (pytest shows a failing test's
    stdout: it says what the server saw). For tests that share one app from a fixture."""
    try:
        yield app
    except BaseException:
        app["log"].flush()
        print(f"--- app log (port {app['port']}) ---\n{app['log_path'].read_text()[-4000:]}")
        raise


@contextmanager
def running_app(sessions: Path, extra: list[str] | None = None, port: int | None = None,
                module: str = "app.main", env: dict[str, str] | None = None,
                host: str = "127.0.0.1") -> Iterator[dict]:
    port = port or free_port()
    lo, hi = free_range()
    path = os.pathsep.join([str(ROOT), str(ROOT / "tests")])  # tests/ for app variants in helpers
    env = dict(os.environ, GRADIO_ANALYTICS_ENABLED="False", PYTHONPATH=path, HF_HUB_OFFLINE="1", **(env or {}))
    cmd = [sys.executable, "-m", module, "--port", str(port), "--viser-ports", f"{lo}-{hi}",
           "--sessions", str(sessions), "--host", host, *APP_ARGS, *(extra or [])]
    log_path = sessions.parent / f"app-{port}.log"
    log = open(log_path, "w")
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://{host}:{port}/"
    try:
        wait_for_page(url, proc, 90, log_path.read_text, tail=2000)
        info = {"url": url, "proc": proc, "port": port, "startup_s": time.perf_counter() - t0,
                "sessions": sessions, "log": log, "log_path": log_path}
        with showing_log(info):
            yield info
    finally:
        stop_process(proc)
        log.close()
