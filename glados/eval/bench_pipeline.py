"""``glados bench fit | stages | e2e``: fitting speed, per-stage time and memory, the whole run."""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import torch

from ..camera import look_at
from ..settings.files import load_config
from ..fitting.fit import FitConfig, Frame, fit
from ..pipeline import Pipeline
from ..render import render
from ..sessions.store import SessionStore
from ..stages import STAGES
from .bench import Table
from .bench_render import benchmark_scene

__all__ = ["run_fit", "run_stages", "run_e2e", "RssSampler", "default_pair", "default_tour"]


def default_pair() -> tuple[Path, Path]:
    """The bundled CC BY example: a 512-px pair."""
    root = Path(__file__).resolve().parents[2] / "static" / "examples" / "tum_office_desk"
    return root / "view_a.jpg", root / "view_b.jpg"


class RssSampler:
    """Peak resident memory of this process while a block runs (sampled every 20 ms)."""

    def __init__(self, period: float = 0.02):
        self.period = period
        self.peak = 0
        self._stop = threading.Event()

    @staticmethod
    def current() -> int:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")

    def _loop(self):
        while not self._stop.is_set():
            self.peak = max(self.peak, self.current())
            time.sleep(self.period)

    def __enter__(self):
        self.peak = self.current()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, self.current())


def run_fit(sizes=(50_000, 200_000), resolutions=(256, 384), steps: int = 20) -> Table:
    rows = []
    for n in sizes:
        g = benchmark_scene(n, seed=1)
        for res in resolutions:
            cam = look_at((0, 0, 0), (0, 0, 1), width=res, height=res, fov_y_deg=60)
            with torch.no_grad():
                target = render(benchmark_scene(n, seed=2), cam).rgb
            frames = [Frame(target, cam)]
            fit(g, frames, FitConfig(steps=2))  # warm-up (kernels, allocator)
            t = time.perf_counter()
            fit(g, frames, FitConfig(steps=steps))
            dt = time.perf_counter() - t
            rows.append([f"{n // 1000}k", f"{res}²", f"{steps / dt:.2f}", f"{1000 * dt / steps:.0f}"])
    return Table("fit: Adam steps per second (smooth-L1 + SSIM, one frame per step, random background)",
                 ["N", "res", "steps/s", "ms/step"], rows,
                 [f"Best of one run of {steps} steps after a 2-step warm-up; the scene of `bench render`."])


def run_stages(view_a: Path | None = None, view_b: Path | None = None, preset: str = "cpu") -> Table:
    a, b = (view_a, view_b) if view_a else default_pair()
    cfg = load_config(preset)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        session = SessionStore(tmp).create([a, b], cfg, seed=0)
        pipe = Pipeline(session)
        total = 0.0
        for name in STAGES:
            with RssSampler() as rss:
                t = time.perf_counter()
                state = pipe.run_stage(name)
                dt = time.perf_counter() - t
            total += dt
            n = len(state.gaussians) if state.gaussians is not None else 0
            rows.append([name, f"{dt:.1f}", f"{rss.peak / 2**30:.2f}", f"{n:,}" if n else "—"])
        rows.append(["all", f"{total:.1f}", "", ""])
    return Table(f"stages: time and peak RSS per stage ({preset} preset, {a.parent.name}, 512-px pair)",
                 ["stage", "seconds", "peak RSS GiB", "Gaussians"], rows,
                 ["Targets: bridge ≤ 15 s, coarse ≤ 40 s, expand + mcs ≤ 120 s (≤ 4 GB), refine ≤ 60 s.",
                  "Peak RSS is of the whole process (sampled every 20 ms), so it includes what earlier stages left."])


def default_tour(n: int) -> list[Path]:
    """The bundled example as a tour of ``n`` photos: view_a, (mid_2,) view_b."""
    a, b = default_pair()
    if n == 2:
        return [a, b]
    if n == 3:
        return [a, a.with_name("mid_2.jpg"), b]
    raise ValueError("the bundled example makes tours of 2 or 3 photos; give --pair for others")


def _timed_run(photos: list[Path], preset: str) -> tuple[float, int, int]:
    """``glados run`` on ``photos`` in a child process: wall seconds, its peak RSS, scene.ply bytes."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "glados.cli", "--sessions", str(Path(tmp) / "s"), "run", *map(str, photos),
               "-o", str(Path(tmp) / "out"), "--preset", preset, "-q"]
        t = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        dt = time.perf_counter() - t
        if proc.returncode != 0:
            raise RuntimeError(f"glados run failed: {proc.stderr.strip()[-500:]}")
        # the largest child so far: each run is larger than the one before it or reported with it
        peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024
        size = (Path(tmp) / "out" / "scene.ply").stat().st_size
    return dt, peak, size


def run_e2e(view_a: Path | None = None, view_b: Path | None = None, preset: str = "cpu", views: int = 2) -> Table:
    """``glados run`` in a child process: wall time and the child's peak RSS; with ``views``
    > 2, the bundled example's pair and then its tour of that many photos, and their ratio."""
    pair = [view_a, view_b] if view_a else default_tour(2)
    runs = [("pair", pair)] + ([(f"{views}-photo tour", default_tour(views))] if views > 2 else [])
    rows, walls = [], []
    for label, photos in runs:
        dt, peak, size = _timed_run(photos, preset)
        walls.append(dt)
        rows.append([label, " · ".join(p.name for p in photos), f"{dt:.1f}", f"{peak / 2**30:.2f}", f"{size / 1e6:.1f}"])
    notes = ["`glados run` as a child process, including interpreter start and imports.",
             "Targets: ≤ 4 min and ≤ 4 GB peak RSS on this machine."]
    if len(walls) > 1:
        notes.append(f"The tour took {walls[1] / walls[0]:.2f}× the pair's time (target: at most 2×). Peak RSS is "
                     "the largest child's so far.")
    return Table(f"e2e: photos to scene.ply ({preset} preset, {pair[0].parent.name}, 512-px photos)",
                 ["run", "photos", "wall s", "peak RSS GiB", "scene.ply MB"], rows, notes)
