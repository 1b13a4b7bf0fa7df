"""``glados bench viewer``: scenes of N splats sent to a browser's viewer (the app's own
viewer in headless Chromium, software WebGL), measured by ``app.bench_viewer`` in a child
process (the library never imports the front end)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from .bench import Table

__all__ = ["run_viewer"]

ROOT = Path(__file__).resolve().parents[2]


def run_viewer(sizes: list[float], timeout_s: float = 1800) -> Table:
    out = subprocess.run([sys.executable, "-m", "app.bench_viewer", *[str(int(n)) for n in sizes]], cwd=ROOT,
                         capture_output=True, text=True, timeout=timeout_s)
    rows_in = [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]
    if out.returncode != 0 or len(rows_in) != len(sizes):
        raise RuntimeError(f"app.bench_viewer failed ({out.returncode}): {out.stderr[-2000:]}")
    rows = [[f"{r['splats']:,}", f"{r['sent']:,}", str(r["chunks"]), f"{r['server_send_s']:.1f}",
             f"{r['notice_s']:.1f}", f"{r['arrived_s']:.1f}",
             "no frame in 60 s" if r["drawn_s"] is None else f"{r['drawn_s']:.1f}", f"{r['fps']:.2f}",
             "-" if r["js_heap_mb"] is None else f"{r['js_heap_mb']:.0f}", r["notice"]] for r in rows_in]
    return Table(title="viewer: a scene of N splats into a browser (headless Chromium, software WebGL, 1280 x 800)",
                 header=["splats", "sent", "chunks", "server send (s)", "notice (s)", "all arrived (s)",
                         "drawn (s)", "frames / s after", "JS heap (MB)", "notice text"],
                 rows=rows,
                 notes=["- seconds from the scene handed to the viewer; 'all arrived': the loading notice, which "
                        "follows the last chunk on the same stream, is gone; 'drawn': the canvas differs from the "
                        "empty one over 1 % of its pixels"])
