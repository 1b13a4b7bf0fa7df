"""Stage 3b — multi-view consistency sampling (MCS), after VistaDream.

Render N views along the path, encode them and noise them to step T of the schedule.
At each step the denoiser predicts the clean views; they are fused through 3D by
fitting the scene to all of them plus the ground-truth views (weighted x N); the
fused scene is rendered again, and its renders turned back into a corrected noise
``eps_rect = (x_t - sqrt(a_t) z_rect) / sqrt(1 - a_t)`` (rescaled to the spread of the
predicted noise) that is blended with the prediction, ``(1 - w) eps_pred + w eps_rect``,
before the scheduler steps. Every view then moves towards what one scene can show.

The fusion fits may not change what the photos show: after each fit, every Gaussian that
shows in a photo (before MCS or after the fit) gets its pre-MCS parameters back. So what
MCS can change is drawn by the other Gaussians alone; where they draw under
``mcs.min_free_share`` of its views' pixels (a tour whose photos overlap and cover its path,
no anchor), the stage skips and says so, as a full MCS there changes next to nothing (the
figures are in docs/method.md, "MCS").
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import torch

from ..camera import Camera
from ..settings.config import Config
from ..events import Emitter
from ..geometry.consistency import consistency_error
from ..io.pixels import to_uint8
from ..fitting.fit import Frame, fit
from ..render import blend_weights, render_many
from ..splats import Gaussians
from ..state import SceneState
from .common import not_observed, path_cameras, photo_cameras, scene_size, seen_by, supervision
from .contract import StageSpec
from .photo_guard import until_unseen

__all__ = ["run", "mcs_views", "free_share", "rectified_noise", "restore", "restore_unseen", "SPEC"]


def mcs_views(state: SceneState, n: int, long_side: int) -> list[Camera]:
    """N cameras per link evenly spread along the tour's path, strictly between its first
    and last photo."""
    path = path_cameras(state, n + 2)[1:-1]
    w, h = scene_size((path[0].width, path[0].height), long_side)
    return [c.resized(w, h) if (c.width, c.height) != (w, h) else c for c in path]


def mcs_prompt(state: SceneState) -> str:
    """The one prompt the denoiser sees for all views at once: the links' prompts, in order
    (those repeated once)."""
    prompts = [state.prompt_of(l) for l in range(state.n_links)]
    return "; ".join(dict.fromkeys(p for p in prompts if p))


def rectified_noise(noisy: torch.Tensor, z_rect: torch.Tensor, eps_pred: torch.Tensor, alpha_bar: float) -> torch.Tensor:
    """The noise that would turn the fused renders into the current noisy latents,
    rescaled to the standard deviation of the predicted noise."""
    eps = (noisy - np.sqrt(alpha_bar) * z_rect) / np.sqrt(1.0 - alpha_bar)
    return eps * (eps_pred.std() / eps.std().clamp_min(1e-8))


CHECK_POSES = 24  # path poses the stage's consistency error is measured on (its report's before / after)


def free_share(g: Gaussians, free: torch.Tensor, views: list[Camera], backend=None) -> float:
    """The share of the ``views``' pixels the ``free`` splats draw (their blending weights,
    the rest of the scene in front of them or not): all MCS can change of what they show."""
    if not bool(free.any()):
        return 0.0
    drawn = sum(float(blend_weights(g, v, backend=backend)[free].sum()) for v in views)
    return drawn / sum(v.width * v.height for v in views)


def restore(fitted: Gaussians, before: Gaussians, which: torch.Tensor) -> Gaussians:
    """``fitted`` with the Gaussians flagged in ``which`` set back to ``before`` (same N)."""
    return Gaussians(**{k: torch.where(which.view(-1, *([1] * (v.ndim - 1))), getattr(before, k), v)
                        for k, v in fitted.tensors().items()})


def restore_unseen(g: Gaussians, base: Gaussians, free: torch.Tensor, photos: list[Camera], guard: float,
                   backend=None) -> tuple[Gaussians, int]:
    """``g`` with every free Gaussian that shows in a photo (blending weights over ``guard``
    pixels) back at its ``base`` values; a restored one may uncover another behind it, so
    weigh again until none shows. Returns the scene and how many went back."""
    back = torch.zeros(len(g), dtype=torch.bool)

    def put_back(g: Gaussians, now: torch.Tensor) -> Gaussians:
        back.logical_or_(now)  # each goes back once
        return restore(g, base, now)

    return until_unseen(g, lambda _: free & ~back, photos, guard, put_back, backend)


def run(state: SceneState, priors, cfg: Config, emit: Emitter) -> SceneState:
    mc = cfg.mcs
    if not mc.enabled or mc.n_views < 1:
        return dataclasses.replace(state, reports={**state.reports, "mcs": {"skipped": True}})
    t0 = time.perf_counter()
    den = priors.denoiser
    views = mcs_views(state, mc.n_views, mc.resolution)
    base = state.gaussians
    photos = photo_cameras(state)
    guard = mc.photo_guard
    seen_before = seen_by(base, photos, guard, cfg.render_backend) if guard is not None else None
    free = not_observed(base) if seen_before is None else not_observed(base) & ~seen_before
    share = free_share(base, free, views, cfg.render_backend) if mc.min_free_share > 0 else 1.0
    if share < mc.min_free_share:
        return dataclasses.replace(state, reports={**state.reports, "mcs": {
            "skipped": True, "free_share": round(share, 5), "seconds": round(time.perf_counter() - t0, 2),
            "reason": f"the splats MCS may move draw {100 * share:.2f}% of its {len(views)} views' pixels "
                      f"(mcs.min_free_share {100 * mc.min_free_share:g}%): the photos show the rest"}})
    # measured at the size MCS denoises at (a 512-px scene's 24 renders would cost half the
    # stage), on 24 poses along the whole tour: per link, a tour's would cost as much again per link
    per_link = max(2, -(-CHECK_POSES // max(state.n_links, 1)))
    check = [c.resized(views[0].width, views[0].height) for c in path_cameras(state, per_link)]
    before = consistency_error(state.gaussians, check, cfg.render_backend)
    gt = supervision(state, cfg)
    gt_weight = float(mc.gt_weight if mc.gt_weight is not None else mc.n_views)
    gt = [dataclasses.replace(f, weight=f.weight * gt_weight) for f in gt]

    gen = torch.Generator().manual_seed(state.seed)
    with torch.no_grad():
        renders = torch.stack([o.rgb.clamp(0, 1) for o in render_many(state.gaussians, views, backend=cfg.render_backend)])
    z = den.encode(renders)
    steps = den.timesteps(mc.schedule_steps, mc.start_step)
    ab0 = den.alpha_bar(steps[0])
    latents = np.sqrt(ab0) * z + np.sqrt(1 - ab0) * torch.randn(z.shape, generator=gen)
    g = base
    history = []
    prompt = mcs_prompt(state)
    for k, t in enumerate(steps):
        emit.progress(k, len(steps), f"MCS step {k + 1}/{len(steps)} (t={t})")
        x0, eps_pred = den.predict(latents, t, prompt)
        clean = den.decode(x0)
        frames = gt + [Frame(clean[i].float().contiguous(), cam, weight=1.0, name=f"mcs{i}") for i, cam in enumerate(views)]
        start = base if mc.restart else g
        fit_cfg = cfg.fit_config(mc.fit_steps, seed=state.seed + k, densify=False)  # one-to-one, for the guard
        g, rep = fit(start, frames, fit_cfg, trainable=free)
        restored = 0
        if seen_before is not None:  # what moved into a photo's view goes back to where it was
            g, restored = restore_unseen(g, base, free, photos, guard, cfg.render_backend)
        with torch.no_grad():
            fused = torch.stack([o.rgb.clamp(0, 1) for o in render_many(g, views, backend=cfg.render_backend)])
        ab = den.alpha_bar(t)
        eps_rect = rectified_noise(latents, den.encode(fused), eps_pred, ab)
        eps = (1 - mc.blend) * eps_pred + mc.blend * eps_rect
        latents = den.step(eps, t, latents, k, gen)
        emit.preview_gaussians(g, f"MCS step {k + 1}")
        emit.preview_image(to_uint8(fused[0]), f"MCS view 0 after step {k + 1}")
        history.append({"t": int(t), "fit_loss": rep.losses[-1] if rep.losses else None, "restored": restored})
    after = consistency_error(g, check, cfg.render_backend)
    emit.progress(len(steps), len(steps), f"consistency error {before:.4f} -> {after:.4f}")
    report = {
        "views": len(views), "timesteps": [int(t) for t in steps], "blend": mc.blend, "restart": mc.restart,
        "fit_steps_per_step": mc.fit_steps, "gt_weight": gt_weight, "photo_guard": guard, "steps": history,
        "free_share": round(share, 5),
        "consistency_error": {"before": round(before, 5), "after": round(after, 5)},
        "seconds": round(time.perf_counter() - t0, 2),
    }
    return dataclasses.replace(state, gaussians=g, reports={**state.reports, "mcs": report})


SPEC = StageSpec(name="mcs", title="Multi-view consistency sampling", run=run, outputs=("gaussians", "reports"))
