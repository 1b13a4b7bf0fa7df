"""``glados bench web``: the web formats' size and fidelity, and the scene in both
antialiasing conventions.

A pair is built at a preset and exported; each web format is written by splat-transform and
read back by it (its decoder, not our writer) into a .ply, which our renderer draws at view A
and B against the exported .ply's own render. Then the .ply in the two conventions viewers
use: classic against antialiased (gsplat's, sorted by z) and against Spark's default
(antialiased, sorted by distance), and each against the photos.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import torch

from ..settings.files import load_config
from ..export import export_scene
from ..io.ply import read_ply
from ..pipeline import Pipeline
from ..render import render
from ..sessions.store import SessionStore
from ..stages.common import psnr, resize_image
from ..web.formats import FORMATS, PINNED, convert, to_ply
from .bench import Table
from .bench_pipeline import default_pair

__all__ = ["run_web"]


def _rgb(g, cam, mode: str = "classic") -> torch.Tensor:
    with torch.no_grad():
        return render(g, cam, torch.zeros(3), mode=mode).rgb.clamp(0, 1)


def run_web(a: Path | None = None, b: Path | None = None, preset: str = "cpu") -> Table:
    a, b = (a, b) if a is not None else default_pair()
    cfg = load_config(preset)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        session = SessionStore(tmp / "sessions").create([a, b], cfg, seed=0)
        pipe = Pipeline(session)
        pipe.run_all()
        state = pipe.final_state()
        export_scene(session, tmp / "export")
        ply = tmp / "export" / "scene.ply"
        scene = read_ply(ply)
        cams = [state.cameras["view_0"], state.cameras["view_1"]]
        reference = [_rgb(scene, c) for c in cams]
        rows = [["ply (ours)", f"{ply.stat().st_size / 1e6:.2f}", "-", "-", "-"]]
        for fmt, ext in FORMATS.items():
            t = time.perf_counter()
            out = convert(ply, tmp / f"scene{ext}", fmt)
            seconds = time.perf_counter() - t
            back = read_ply(to_ply(out, tmp / f"back-{fmt}.ply"))
            scores = [psnr(_rgb(back, c), r) for c, r in zip(cams, reference)]
            rows.append([fmt, f"{out.stat().st_size / 1e6:.2f}", f"{scores[0]:.1f}", f"{scores[1]:.1f}", f"{seconds:.1f}"])
        photos = [resize_image(photo, (c.width, c.height)) for photo, c in zip(state.photos, cams)]
        modes = []
        for name, cam, photo, classic in zip(("A", "B"), cams, photos, reference):
            anti, spark = _rgb(scene, cam, "antialiased"), _rgb(scene, cam, "spark")
            modes.append(f"view {name}: classic vs antialiased {psnr(anti, classic):.1f} dB, vs Spark's default "
                         f"{psnr(spark, classic):.1f} dB; against the photo {psnr(classic, photo):.1f} dB classic, "
                         f"{psnr(anti, photo):.1f} dB antialiased, {psnr(spark, photo):.1f} dB Spark's default")
    notes = [f"- scene: {len(scene):,} splats at {cams[0].width} x {cams[0].height} ({preset} preset), "
             f"photos {a.name} / {b.name}",
             f"- PSNR: our renderer on the file as splat-transform {PINNED} decodes it, against the exported .ply's render",
             *[f"- {m}" for m in modes]]
    return Table(title=f"Web formats and antialiasing conventions ({preset} preset)",
                 header=["format", "size (MB)", "view A (dB)", "view B (dB)", "write (s)"], rows=rows, notes=notes)
