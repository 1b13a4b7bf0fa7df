"""How sharp a photo's own splats are in its own view, before any fit, and after fitting
only their colours (issue 14's tnt_family case: 512 x 288 photos at their native size).

Run from the repository root: ``python tests/tools/photo_splat_sharpness.py [scene] [steps]``
(needs ../shared/data/scenes; default tnt_family, 60 steps). Prints view A's PSNR against
the photo at the scene's size: the scaffold as built, A's splats alone, fresh per-pixel
splats from A's depth, and those after a colour-only (SH) Adam fit on the full frame.
"""

import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCENES_DIR = ROOT.parent / "shared" / "data" / "scenes"
sys.path[:0] = [str(ROOT)]

import numpy as np  # noqa: E402
import torch  # noqa: E402

from glados.settings.files import load_config  # noqa: E402
from glados.pipeline import Pipeline  # noqa: E402
from glados.render import render  # noqa: E402
from glados.sessions.store import InputSpec, SessionStore  # noqa: E402
from glados.splats import Gaussians, Provenance  # noqa: E402
from glados.stages.common import psnr, resize_image  # noqa: E402


def _psnr(g: Gaussians, cam, photo) -> float:
    with torch.no_grad():
        return round(float(psnr(render(g, cam).rgb, photo)), 2)


def main(scene: str = "tnt_family", steps: int = 60) -> None:
    folder = SCENES_DIR / scene
    views = json.loads((folder / "scene.json").read_text())["views"]
    cfg = load_config("cpu")
    cfg.coarse.fit_steps = 0  # the scaffold as built
    specs = [InputSpec(next(folder.glob(f"{k}.*")), np.array(views[k]["K"]) if "K" in views[k] else None)
             for k in ("view_a", "view_b")]
    session = SessionStore(Path(tempfile.mkdtemp()) / "s").create(list(specs), cfg, seed=0)
    pipe = Pipeline(session)
    pipe.run_stage("bridge")
    state = pipe.run_stage("coarse")
    cam = state.cameras["view_a"]
    photo = resize_image(state.view_a, (cam.width, cam.height))
    g = state.gaussians
    print(f"{scene} view A at {cam.width}x{cam.height}: scaffold {_psnr(g, cam, photo)} dB, "
          f"A's splats alone {_psnr(g.select(g.provenance == Provenance.observed(0)), cam, photo)} dB")
    fresh = Gaussians.from_pixels(photo, torch.from_numpy(state.depths["view_a"]), cam, Provenance.observed(0),
                                  size=cfg.coarse.photo_splat_size, opacity=cfg.coarse.photo_splat_opacity)
    print(f"fresh per-pixel splats: {_psnr(fresh, cam, photo)} dB")
    sh = fresh.sh.detach().clone().requires_grad_(True)
    opt = torch.optim.Adam([sh], lr=0.02)
    t0 = time.perf_counter()
    for step in range(1, steps + 1):
        fresh.sh = sh
        loss = ((render(fresh, cam).rgb - photo) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % 10 == 0 or step == steps:
            print(f"colours fitted, step {step}: {_psnr(fresh, cam, photo)} dB ({time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main(*(sys.argv[1:2] or ["tnt_family"]), *[int(a) for a in sys.argv[2:3]])
