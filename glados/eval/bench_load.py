"""``glados bench load``: many visitors at once against the real app, then a soak.

Load: ``visitors`` clients at once (gradio_client, the app's named endpoints, the test preset
on the bundled example) each start a session, generate its anchors and build its scene; each
either ends with its scene or is told the queue is full. Reported: the outcomes, whether every
session a visitor was given is on disk (and finished where the build was), the median and
worst wait in the build queue (from the build's request to its start, as the updates say),
and the app's resident memory. Soak: ``soak`` sessions one after the other, each then opened
in a browser tab that is closed again (where Chromium is installed), with the app's memory
and its open viewer servers after each.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from .bench import Table, free_port, stop_process, wait_for_page

__all__ = ["run_load", "Visit", "queue_wait"]

APP_SETTINGS = ["--preset", "test", "--set", "inputs.working_long_side=128", "--set", "inputs.scene_long_side=64",
                "--set", "prior_settings.pointmap.affine_features=false"]
CHROMIUM = "/usr/bin/chromium"


@dataclass
class Visit:
    session: str = ""
    outcome: str = ""          # "scene", "queue full" or the error
    queue_wait_s: float | None = None
    seconds: float = 0.0


def queue_wait(updates: list[tuple[float, str]]) -> float | None:
    """Seconds from the first update to the first that is past the queue ("waiting in the
    queue" / "n ahead" are the queue's own)."""
    if not updates:
        return None
    t0 = updates[0][0]
    for t, status in updates:
        if "waiting" not in status and "ahead" not in status:
            return t - t0
    return None


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _listening(ports: range) -> int:
    """How many of ``ports`` have a listening TCP socket on this machine (/proc/net/tcp*)."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            rows = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            parts = row.split()
            port = int(parts[1].rsplit(":", 1)[1], 16)
            if parts[3] == "0A" and port in ports:  # 0A: LISTEN
                found.add(port)
    return len(found)


def _visit(url: str, out: Visit, until: float) -> None:
    from gradio_client import Client

    t0 = time.perf_counter()
    step = "connect"
    try:
        c = Client(url, verbose=False)
        step = "use_example"
        out.session = c.predict([], api_name="/use_example")[0]
        step = "generate_anchors"
        c.predict(out.session, "", api_name="/generate_anchors")
        step = "build_scene"
        job = c.submit(out.session, api_name="/build_scene")
        updates: list[tuple[float, str]] = []
        while not job.done() and time.perf_counter() < until:
            outputs = job.outputs()
            while len(updates) < len(outputs):
                item = outputs[len(updates)]
                updates.append((time.perf_counter(), str(item[2]) if isinstance(item, (list, tuple)) and len(item) == 3 else ""))
            time.sleep(0.1)
        final = job.result(timeout=max(1.0, until - time.perf_counter()))
        out.queue_wait_s = queue_wait(updates)
        out.outcome = "scene" if "refine: done" in str(final[2]) else f"ended: {str(final[2])[:80]}"
    except Exception as exc:  # gradio_client raises its own error types
        out.outcome = "queue full" if "full" in str(exc).lower() else f"error in {step}: {str(exc)[:120]}"
    out.seconds = time.perf_counter() - t0


def _open_and_close_tab(browser, url: str) -> None:
    ctx = browser.new_context(viewport={"width": 1000, "height": 800})
    page = ctx.new_page()
    page.goto(url)
    page.wait_for_selector("#viser-frame", timeout=60_000)  # the page's viewer is up
    ctx.close()


def run_load(visitors: int = 12, soak: int = 40, queue_size: int = 8, page_sessions: int = 16,
             timeout_s: float = 1800) -> Table:
    root = Path(tempfile.mkdtemp(prefix="glados-load-"))
    port, lo = free_port(), free_port()
    viser = range(lo, lo + 16) if lo + 16 < 65000 else range(20000, 20016)
    cmd = [sys.executable, "-m", "app.main", "--port", str(port), "--viser-ports", f"{viser.start}-{viser.stop - 1}",
           "--sessions", str(root / "sessions"), "--queue-size", str(queue_size),
           "--max-page-sessions", str(page_sessions), *APP_SETTINGS]
    env = dict(os.environ, GRADIO_ANALYTICS_ENABLED="False", HF_HUB_OFFLINE="1")
    log = open(root / "app.log", "w")
    proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}/"
    rss: list[float] = []
    stop = threading.Event()
    try:
        wait_for_page(url, proc, 120, lambda: (root / "app.log").read_text())
        start_rss = _rss_mb(proc.pid)

        def sample() -> None:
            while not stop.is_set():
                rss.append(_rss_mb(proc.pid))
                stop.wait(0.5)

        threading.Thread(target=sample, daemon=True).start()
        # load: every visitor at once
        visits = [Visit() for _ in range(visitors)]
        until = time.perf_counter() + timeout_s
        t0 = time.perf_counter()
        threads = [threading.Thread(target=_visit, args=(url, v, until)) for v in visits]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        load_s = time.perf_counter() - t0
        load_peak = max(rss, default=start_rss)
        lost = [v.session for v in visits if v.session and not (root / "sessions" / v.session / "manifest.json").is_file()]
        unfinished = [v.session for v in visits if v.outcome == "scene" and any(
            st["status"] != "done" for st in json.loads((root / "sessions" / v.session / "manifest.json").read_text())["stages"].values())]
        waits = [v.queue_wait_s for v in visits if v.queue_wait_s is not None]
        # soak: one after the other, each opened in a tab that closes again
        browser, pw = None, None
        if Path(CHROMIUM).exists():
            from playwright.sync_api import sync_playwright

            pw = sync_playwright().start()
            browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True,
                                         args=["--headless", "--no-sandbox", "--disable-gpu"])
        soak_rss, soak_viewers, soak_outcomes = [], [], []
        for _ in range(soak):
            v = Visit()
            _visit(url, v, time.perf_counter() + 600)
            soak_outcomes.append(v.outcome)
            if browser is not None and v.session:
                _open_and_close_tab(browser, f"{url}?session={v.session}")
                time.sleep(2.0)  # the tab's unload releases its viewer
            soak_rss.append(_rss_mb(proc.pid))
            soak_viewers.append(_listening(viser))
        if browser is not None:
            browser.close()
            pw.stop()
    finally:
        stop.set()
        stop_process(proc)
        log.close()
    outcomes = {o: sum(v.outcome == o for v in visits) for o in sorted({v.outcome for v in visits})}
    rows = [[f"{visitors} at once", json.dumps(outcomes), str(len(lost) + len(unfinished)),
             f"{statistics.median(waits):.1f} / {max(waits):.1f}" if waits else "-",
             f"{start_rss:.0f} -> {load_peak:.0f}", f"{load_s:.0f}"],
            [f"{soak} in a row", json.dumps({o: soak_outcomes.count(o) for o in sorted(set(soak_outcomes))}), "-", "-",
             " .. ".join(f"{soak_rss[i]:.0f}" for i in sorted({0, *range(9, len(soak_rss), 10), len(soak_rss) - 1}))
             if soak_rss else "-",
             "-"]]
    half = soak_rss[len(soak_rss) // 2:]
    slope = (half[-1] - half[0]) / (len(half) - 1) if len(half) > 1 else float("nan")
    notes = [f"- the app: `glados-app {' '.join(APP_SETTINGS)} --queue-size {queue_size} --max-page-sessions "
             f"{page_sessions}`; visitors through gradio_client",
             "- verdict: " + ("every visitor ended with its scene or was told the queue is full, none lost"
                              if set(outcomes) <= {"scene", "queue full"} and not lost and not unfinished
                              else "NOT MET: a visitor ended otherwise, or a session was lost"),
             f"- soak RSS after the 1st, every 10th and the last session; over the second half {slope:+.2f} MB a session",
             "- lost: sessions a visitor was given that are not on disk, or not finished though its build said so",
             f"- open viewer servers after each soak session (tabs closed): first {soak_viewers[:1]}, "
             f"most {max(soak_viewers) if soak_viewers else '-'}, last {soak_viewers[-1:]}"
             + ("" if soak_viewers and Path(CHROMIUM).exists() else " (no Chromium: no tabs opened)")]
    return Table(title=f"load: {visitors} visitors at once, then {soak} sessions in a row (test preset)",
                 header=["phase", "outcomes", "lost", "queue wait median / worst (s)", "app RSS (MB)", "wall (s)"],
                 rows=rows, notes=notes)
