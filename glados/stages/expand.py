"""Stage 3a — iterative context expansion (warp and inpaint), after VistaDream.

Render every pose of the path between the input cameras; holes are alpha below
``cover_alpha`` (0.7), cleaned (erode 5x5 once, dilate 5x5 three times). Take the pose
with the most holes, skipping poses that are mostly holes (> 60 %, nothing to anchor an
inpainting) and the neighbours of poses already taken; inpaint its holes with the
stage-1 prompt; estimate the depth of the result and align it to the rendered depth
(least-squares scale and shift on the known pixels, the residual propagated into the
hole); drop depth-edge pixels; lift one Gaussian per remaining hole pixel, move those that
would sit in front of a photo's surface back along their rays behind it (a hole is most often
a crack in a surface a photo sees) and drop any that still would; fit the new ones alone, in
the crops they fill, the scene frozen around them (a fill costs what it adds). Coverage is
1 - prod(1 - alpha) whatever the depth order, so the probes are coverage renders (no colour,
no sort: :func:`glados.render.coverage`) updated by drawing the new splats alone. Stop when
the worst pose has fewer holes than the threshold or the view budget is spent; then one fit
of every expansion splat over all the views.

The hole search draws the photos' splats ``photo_growth`` times their size (the cpu preset's
2): the refine stage's photo fit grows them, which closes the cracks a path pose sees between
them, so those are left to it and only what no photo shows is inpainted. The photo fit keeps
those cracks closed when the hole cycles' views ask it to (``refine.both_conventions_coverage``).
What this measured on the bundled tour is in docs/method.md ("Expansion").
"""

from __future__ import annotations

import dataclasses
import time

import cv2
import numpy as np
import torch

from ..camera import Camera
from ..settings.config import Config
from ..events import Emitter
from ..geometry.depth import aligned_depth, depth_edges
from ..io.pixels import to_uint8
from ..fitting.fit import Frame, fit, scene_extent
from ..render import coverage, render
from ..splats import Gaussians, Provenance
from ..state import SceneState
from .common import (behind_photos, made_by, state_path, photo_cameras, photo_depths, prune_visible_in,
                     supervision)
from .contract import StageSpec
from .local_fit import fit_in_crop

_K5 = np.ones((5, 5), np.uint8)
FILLED_ALPHA = 0.95  # a pixel at least this opaque is shown well: a fill leaves it alone


def clean_holes(alpha: np.ndarray, threshold: float, erode: bool = True, min_area: int = 4) -> np.ndarray:
    """alpha < threshold, cleaned, then dilated three times with a 5x5 square.

    Cleaning is VistaDream's one 5x5 erosion (``erode``), or removing only specks
    smaller than ``min_area`` pixels: at a 256-px scene the holes left at the borders of
    turning views are strips one or two pixels thick, which an erosion would hide."""
    hole = (alpha < threshold).astype(np.uint8)
    if erode:
        hole = cv2.erode(hole, _K5, iterations=1)
    elif min_area > 1 and hole.any():
        n, labels, stats, _ = cv2.connectedComponentsWithStats(hole, connectivity=8)
        small = np.flatnonzero(stats[:, cv2.CC_STAT_AREA] < min_area)
        hole[np.isin(labels, small[small > 0])] = 0
    return cv2.dilate(hole, _K5, iterations=3).astype(bool)


def probe_alphas(gaussians: Gaussians, cameras: list[Camera], backend=None) -> list[np.ndarray]:
    return [coverage(gaussians, c, backend=backend).numpy() for c in cameras]


def with_added(alphas: list[np.ndarray], added: Gaussians, cameras: list[Camera], backend=None) -> list[np.ndarray]:
    """The probes' alpha after adding splats: coverage is 1 - prod(1 - alpha_i) whatever
    the depth order, so rendering the added splats alone is enough."""
    if len(added) == 0:
        return alphas
    return [1.0 - (1.0 - a) * (1.0 - b) for a, b in zip(alphas, probe_alphas(added, cameras, backend))]


def ratios_of(alphas: list[np.ndarray], threshold: float, erode: bool) -> np.ndarray:
    return np.array([clean_holes(a, threshold, erode).mean() for a in alphas])


def hole_ratios(gaussians: Gaussians, cameras: list[Camera], threshold: float, erode: bool, backend=None) -> np.ndarray:
    return ratios_of(probe_alphas(gaussians, cameras, backend), threshold, erode)


def photo_splats_grown(g: Gaussians, factor: float) -> Gaussians:
    """``g`` with the photos' own splats ``factor`` times their size (the rest as they are)."""
    if factor == 1.0:
        return g
    grown = g.log_scales.detach().clone()
    grown[Provenance.is_observed(g.provenance)] += float(np.log(factor))
    return Gaussians(**{**g.detach().tensors(), "log_scales": grown})


def _tail(n_old: int, n_new: int) -> torch.Tensor:
    mask = torch.zeros(n_old + n_new, dtype=torch.bool)
    mask[n_old:] = True
    return mask


def pick_next_view(ratios: np.ndarray, chosen: list[int], skip_ratio: float, neighbour_skip: int) -> int | None:
    """The pose with most holes that is not mostly holes and not next to a chosen one."""
    best, best_ratio = None, -1.0
    for i, r in enumerate(ratios):
        if r > skip_ratio or any(abs(i - c) <= neighbour_skip for c in chosen):
            continue
        if r > best_ratio:
            best, best_ratio = i, float(r)
    return best


def run(state: SceneState, priors, cfg: Config, emit: Emitter) -> SceneState:
    ec = cfg.expand
    path = state_path(state, ec.n_poses)
    poses = path.cameras
    probes = [c.scaled(ec.probe_scale) for c in poses]
    gt_frames = supervision(state, cfg)
    observed_cams = photo_cameras(state)
    observed_depths = photo_depths(state.gaussians, observed_cams, cfg.render_backend)
    g = state.gaussians
    chosen: list[int] = []
    generated: list[Frame] = []
    history = []
    alphas = before_alphas = probe_alphas(photo_splats_grown(g, ec.photo_growth), probes, cfg.render_backend)
    initial = ratios_of(alphas, cfg.cover_alpha, ec.erode)
    ratios = initial
    t0 = time.perf_counter()
    for step in range(ec.max_views):
        idx = pick_next_view(ratios, chosen, ec.skip_ratio, ec.neighbour_skip)
        if idx is None or ratios[idx] < ec.stop_ratio:
            break
        t_view, probe_before = time.perf_counter(), float(ratios[idx])
        cam = poses[idx]
        emit.progress(step, ec.max_views, f"view {idx} of the path: {100 * ratios[idx]:.1f}% holes")
        with torch.no_grad():
            out = render(photo_splats_grown(g, ec.photo_growth), cam, backend=cfg.render_backend)
        alpha = out.alpha.numpy()
        hole = clean_holes(alpha, cfg.cover_alpha, ec.erode)
        colour = out.straight_rgb()
        colour = torch.where(torch.from_numpy(hole)[..., None], torch.zeros_like(colour), colour)
        painted = priors.inpaint.inpaint(colour, torch.from_numpy(hole), state.prompt_of(path.links[idx]),
                                         seed=state.seed + idx)
        pred = priors.depth.depth(painted, cam.K).numpy()
        known = ~hole & (alpha >= cfg.cover_alpha)
        depth, align = aligned_depth(pred, out.depth.numpy(), known, ec.propagate_iters, behind=True)
        # the dilated mask reaches into content the scene already shows well: leave that alone
        open_ = hole & (alpha < FILLED_ALPHA)
        # depth edges are dropped (they would stretch splats across the jump), except on
        # the pixels that are truly empty, which would otherwise stay so
        add = open_ & (~depth_edges(depth, ec.depth_edge) | (alpha < cfg.cover_alpha))
        new = Gaussians.from_pixels(painted, torch.from_numpy(depth), cam, Provenance.generated("expand"),
                                    mask=torch.from_numpy(add))
        new, placed = behind_photos(new, cam, observed_cams, observed_depths)
        chosen.append(idx)
        # a generated view supervises only what it filled, never what the photos show
        generated.append(Frame(painted, cam, mask=torch.from_numpy(open_), weight=1.0, name=f"path{idx}"))
        sub = emit.sub(step, 1, ec.max_views)
        n_before = len(g)
        fit_cfg = cfg.fit_config(ec.fit_steps, seed=state.seed + step)
        if ec.local_fit:
            # only the new splats change, fitted in the crop they fill; so only they change the probes
            new = fit_in_crop(g, new, cam, painted, open_, fit_cfg, scene_extent(g, gt_frames + generated))
            g, n_pruned = prune_visible_in(Gaussians.concat([g, new]), observed_cams, _tail(len(g), len(new)),
                                           backend=cfg.render_backend)
            kept = g.select(torch.arange(len(g) - (len(new) - n_pruned), len(g)))
            alphas = with_added(alphas, kept, probes, cfg.render_backend)
            sub.progress(1, 1, f"fitted {len(kept)} new splats")
        else:
            g = Gaussians.concat([g, new])
            g, _ = fit(g, gt_frames + generated, fit_cfg,
                       progress=lambda s, n, loss: sub.progress(s, n, f"fit loss {loss:.4f}"),
                       trainable=made_by(g, "expand"))
            g, n_pruned = prune_visible_in(g, observed_cams, g.provenance == Provenance.generated("expand"),
                                           backend=cfg.render_backend)
            alphas = probe_alphas(g, probes, cfg.render_backend)
        emit.preview_gaussians(g, f"expansion view {step + 1} (at most {ec.max_views}): "
                                  f"+{len(g) - n_before:,} splats, {len(g):,} in all")
        emit.preview_image(to_uint8(painted), f"inpainted view {idx}")
        ratios = ratios_of(alphas, cfg.cover_alpha, ec.erode)
        history.append({"pose": idx, "hole_ratio_before": round(float(hole.mean()), 5),
                        "probe_hole_ratio": {"before": round(probe_before, 5), "after": round(float(ratios[idx]), 5)},
                        "added": len(new), **placed,
                        "pruned_over_photos": n_pruned, "depth_alignment": align,
                        "path_hole_ratio_after": round(float(ratios.mean()), 5),
                        "seconds": round(time.perf_counter() - t_view, 2)})
    # consolidate: one more fit in which every path pose asks to be covered, closing the
    # cracks between splats that turning views open (they are too thin to inpaint)
    sub = emit.sub(ec.max_views, 0, ec.max_views)
    g, _ = fit(g, gt_frames + generated, cfg.fit_config(ec.fit_steps, seed=state.seed + 997),
               progress=lambda s, n, loss: sub.progress(s, n, f"consolidating, loss {loss:.4f}"),
               trainable=made_by(g, "expand"))
    g, _ = prune_visible_in(g, observed_cams, g.provenance == Provenance.generated("expand"), backend=cfg.render_backend)
    # only expansion splats changed, and coverage is 1 - prod(1 - alpha) in any order
    ratios = ratios_of(with_added(before_alphas, g.select(made_by(g, "expand")), probes, cfg.render_backend),
                       cfg.cover_alpha, ec.erode)
    emit.preview_gaussians(g, "expansion consolidated")
    emit.progress(ec.max_views, ec.max_views, "expansion done")
    report = {
        "views": history,
        "photo_growth": ec.photo_growth,  # the hole search drew the photos' splats this many times their size
        "path_hole_ratio": {"before": round(float(initial.mean()), 5), "after": round(float(ratios.mean()), 5)},
        "worst_pose_hole_ratio": round(float(ratios.max()), 5),
        "gaussians": len(g),
        "seconds": round(time.perf_counter() - t0, 2),
        "generated_frames": [{"pose": i, "camera": poses[i].to_dict()} for i in chosen],
    }
    return dataclasses.replace(state, gaussians=g, reports={**state.reports, "expand": report})


SPEC = StageSpec(name="expand", title="Iterative context expansion", run=run, outputs=("gaussians", "reports"))
