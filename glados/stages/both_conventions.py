"""One look in both antialiasing conventions: a last fit of the photos' views in each.

Our scenes are about one splat per photo pixel, many smaller than a pixel. A viewer in the
"antialiased" convention (Spark's default, Mip-Splatting, gsplat's antialiased mode) dims
such a splat by sqrt(det(cov2d) / det(cov2d + 0.3 I)), about 0.6 for the median splat of a
256-px scene, so the same file looks darker and softer there (27.8 and 28.1 dB against the
classic render at views A and B of the bundled pair, fast preset). Fitting every splat the photos see against the photos in both
conventions at once makes the two renders agree (37.6 and 37.4 dB after 100 steps, and the
classic render a little closer to the photos too: 40.9 and 41.3 dB, from 39.4 and 40.3): the fit grows the
splats whose dimming matters until both conventions draw them alike. A floor on each splat's
footprint does the same bluntly (it blurs what is sharp), and a format flag reaches only the
viewers that read it (Spark reads none), which is why this fit is the remedy chosen.
"""

from __future__ import annotations

import torch

from ..optim import Frame
from ..render import render
from ..splats import Gaussians

__all__ = ["fit_both_conventions", "LEARNING_RATES"]

# per parameter: positions barely move (the photos placed them), shape and opacity do the work
LEARNING_RATES = {"means": 1e-4, "log_scales": 5e-3, "quats": 1e-3, "opacity_logits": 2e-2, "sh": 5e-3}


def fit_both_conventions(g: Gaussians, frames: list[Frame], steps: int, *, backend: str | None = None,
                         progress=None) -> tuple[Gaussians, dict]:
    """``steps`` Adam steps on every splat (those no frame sees get no gradient) against
    ``frames`` (the photos) rendered in the classic and the antialiased convention, the L1
    losses summed; returns the scene and what each frame's two renders scored before and after."""
    if steps <= 0 or not frames or len(g) == 0:
        return g, {"steps": 0}
    before = _agreement(g, frames, backend)
    params = {k: v.detach().clone().requires_grad_(True) for k, v in g.tensors().items() if k != "provenance"}
    opt = torch.optim.Adam([{"params": [p], "lr": LEARNING_RATES.get(k, 1e-3)} for k, p in params.items()])
    loss_value = 0.0
    for step in range(steps):
        current = Gaussians(**params, provenance=g.provenance)
        loss = 0.0
        for f in frames:
            weight = f.mask[..., None].float() if f.mask is not None else 1.0
            for mode in ("classic", "antialiased"):
                rgb = render(current, f.camera, backend=backend, mode=mode).rgb
                loss = loss + f.weight * ((rgb - f.image).abs() * weight).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        loss_value = float(loss.detach())
        if progress is not None:
            progress(step + 1, steps, loss_value)
    out = Gaussians(**{k: v.detach() for k, v in params.items()}, provenance=g.provenance)
    return out, {"steps": steps, "before": before, "after": _agreement(out, frames, backend),
                 "loss": round(loss_value, 6)}


def _agreement(g: Gaussians, frames: list[Frame], backend: str | None) -> dict[str, dict[str, float]]:
    """Per frame: classic against antialiased, and each against the frame's image (dB)."""
    from .common import psnr

    out = {}
    with torch.no_grad():
        for f in frames:
            classic = render(g, f.camera, backend=backend).rgb
            anti = render(g, f.camera, backend=backend, mode="antialiased").rgb
            out[f.name or str(len(out))] = {"classic_vs_antialiased": round(psnr(anti, classic), 2),
                                            "classic": round(psnr(classic, f.image), 2),
                                            "antialiased": round(psnr(anti, f.image), 2)}
    return out
