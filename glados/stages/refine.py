"""Stage 4 — refinement by anchored grid inpainting, super-resolution and user masks.

First the photos' own splats are fitted in both antialiasing conventions
(:mod:`.both_conventions`): that grows them until both draw them alike, which closes most
cracks between them along the path (the bundled three-photo tour, MCS run: 0.47 % of the
path's pixels before, 0.046 % after; the fills that ran before it filled cracks it closes
anyway, which is why expansion now leaves them to it). The cycles' views ask to stay covered
in that fit (``both_conventions_coverage``), so it closes the cracks its sharpening would
open: after that expansion, 0.119 % without, 0.041 % with (under ``stop_ratio``: no cycle ran).
Nothing after it changes the photos' splats.

Then per cycle: render views along the path (RGB, alpha, depth); holes are alpha below a
threshold; pair the views into 2x2 grids beside the two untouched photos and inpaint
each grid jointly, starting from the cycle's noise level (annealed linearly from
``noise_start`` to ``noise_end``); super-resolve the filled views; estimate their depth
and align it to the rendered depth; add Gaussians only inside the holes; fit only what
is not observed. Stop early when no holes remain. A user mask painted on any view runs
one such cycle for that view alone; masks are session inputs, replayed in order when
the stage runs again.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import torch

from ..camera import Camera
from ..settings.config import Config
from ..events import Emitter
from ..fitting.fit import Frame, fit
from ..geometry.depth import aligned_depth
from ..render import coverage, render
from ..splats import Gaussians, Provenance
from ..state import SceneState, UserMask
from ..tour import is_photo_key
from .common import (behind_photos, made_by, nearest_link, state_path, photo_cameras, photo_depths, prune_visible_in,
                     resize_image, seen_by, supervision)
from .both_conventions import fit_both_conventions
from .keep_geometry import photo_bounds
from .photo_guard import photo_intrusions
from .contract import StageSpec

__all__ = ["run", "noise_schedule", "grid_pairs", "fill_two_views", "apply_user_mask", "user_mask_seed", "SPEC"]


def noise_schedule(cycles: int, start: float, end: float) -> list[float]:
    """Start noise per cycle, linear from ``start`` (first cycle) to ``end`` (last)."""
    if cycles <= 1:
        return [start][:cycles]
    return [float(start + (end - start) * k / (cycles - 1)) for k in range(cycles)]


def grid_pairs(indices: list[int]) -> list[tuple[int, int]]:
    """Views two by two (the last one with itself when the count is odd)."""
    out = [(indices[i], indices[i + 1]) for i in range(0, len(indices) - 1, 2)]
    if len(indices) % 2:
        out.append((indices[-1], indices[-1]))
    return out


@dataclasses.dataclass
class Filled:
    camera: Camera
    image: torch.Tensor   # the filled view at the scene size
    hole: np.ndarray      # where it was filled
    gaussians: Gaussians  # the new Gaussians for it


def _photo_cells(state: SceneState, size: tuple[int, int], link: int) -> list[torch.Tensor]:
    return [resize_image(photo, size) for photo in state.link_photos(link)]


def fill_two_views(state: SceneState, priors, cfg: Config, g: Gaussians, cams: list[Camera], holes: list[np.ndarray],
              strength: float, seed: int, provenance: int, link: int = 0,
              observed_depths: list[np.ndarray] | None = None) -> list[Filled]:
    """Grid-inpaint the holes of two views beside the photos of their link, upscale, lift to 3D.
    ``observed_depths``: the photos' depths in ``g`` when the caller has them (a cycle fills
    all its views from one scene)."""
    rc = cfg.refine
    outs = []
    with torch.no_grad():
        renders = [render(g, c, backend=cfg.render_backend) for c in cams]
    size = (cams[0].width, cams[0].height)
    cells, masks = [], []
    for out, hole in zip(renders, holes):
        colour = out.straight_rgb()
        cells.append(torch.where(torch.from_numpy(hole)[..., None], torch.full_like(colour, 0.5), colour))
        masks.append(torch.from_numpy(hole))
    photos = _photo_cells(state, size, link)
    cells += photos
    masks += [torch.zeros(size[1], size[0], dtype=torch.bool)] * 2
    filled = priors.grid_inpaint.inpaint_grid(cells, masks, state.prompt_of(link), strength, seed)
    observed_cams = photo_cameras(state)
    if observed_depths is None:
        observed_depths = photo_depths(g, observed_cams, cfg.render_backend)
    for k, (cam, out, hole) in enumerate(zip(cams, renders, holes)):
        if not hole.any() or (k == 1 and cams[1] is cams[0]):
            continue
        image = filled[k]
        factor = max(1, int(rc.upscale))
        big = priors.upscale.upscale(image, factor)
        big_cam = cam.resized(cam.width * factor, cam.height * factor) if factor > 1 else cam
        if factor > 1:
            with torch.no_grad():
                big_render = render(g, big_cam, backend=cfg.render_backend)
        else:  # the view's own render (the cpu preset's)
            big_render = out
        big_hole = np.kron(hole, np.ones((factor, factor), bool)) if factor > 1 else hole
        pred = priors.depth.depth(big, big_cam.K).numpy()
        known = ~big_hole & (big_render.alpha.numpy() >= cfg.cover_alpha)
        depth, _ = aligned_depth(pred, big_render.depth.numpy(), known, cfg.expand.propagate_iters)
        new = Gaussians.from_pixels(big, torch.from_numpy(depth), big_cam, provenance, mask=torch.from_numpy(big_hole))
        new, _ = behind_photos(new, big_cam, observed_cams, observed_depths)
        outs.append(Filled(cam, image, hole, new))
    return outs


def _holes(g: Gaussians, cams: list[Camera], threshold: float, backend) -> list[np.ndarray]:
    return [(coverage(g, c, backend=backend) < threshold).numpy() for c in cams]


def apply_user_mask(state: SceneState, priors, cfg: Config, g: Gaussians, mask: UserMask, seed: int,
                    replace_observed: bool = False) -> tuple[Gaussians, dict]:
    """One refinement cycle for the view the user painted on: what the mask covers is
    removed (generated content; observed too if asked) and filled anew; only the new
    Gaussians are fitted, so the rest of the scene stays exactly as it was."""
    m = np.asarray(mask.mask, bool)
    if m.shape != (mask.camera.height, mask.camera.width):
        raise ValueError(f"the mask is {m.shape[1]}x{m.shape[0]}, the view {mask.camera.width}x{mask.camera.height}")
    if not m.any():
        return g, {"mask": mask.id, "removed": 0, "added": 0}
    cam, m = at_scene_size(mask.camera, m, cfg.inputs.scene_long_side)
    # what shows inside the mask goes
    uv, z = cam.project(g.means.detach().numpy().astype(np.float64))
    u, v = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
    inside = (z > 0) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
    in_mask = np.zeros(len(g), bool)
    in_mask[inside] = m[v[inside], u[inside]]
    shows = seen_by(g, [cam], 0.05, cfg.render_backend).numpy()
    removable = torch.ones(len(g), dtype=torch.bool) if replace_observed else ~Provenance.is_observed(g.provenance)
    drop = torch.from_numpy(in_mask & shows) & removable
    g = g.select(~drop)
    filled = fill_two_views(state, priors, cfg, g, [cam, cam], [m, m], cfg.refine.noise_end, seed,
                            Provenance.generated("user"), link=nearest_link(photo_cameras(state), cam))
    if not filled:
        return g, {"mask": mask.id, "removed": int(drop.sum()), "added": 0}
    new = filled[0].gaussians
    merged = Gaussians.concat([g, new])
    trainable = torch.zeros(len(merged), dtype=torch.bool)
    trainable[len(g):] = True
    frame = Frame(filled[0].image, cam, mask=torch.from_numpy(m), name=f"user:{mask.id}")
    merged, _ = fit(merged, [frame], cfg.fit_config(cfg.refine.fit_steps, seed=seed), trainable=trainable)
    return merged, {"mask": mask.id, "removed": int(drop.sum()), "added": len(new), "size": [cam.width, cam.height]}


def at_scene_size(cam: Camera, mask: np.ndarray, long_side: int) -> tuple[Camera, np.ndarray]:
    """The painted view brought down to the scene's size (never up): a fill made at the
    size it was painted would add splats denser than the scene's and cost as much more.
    A scene pixel is filled when any painted pixel falls in it, so no paint is lost."""
    scale = long_side / max(cam.width, cam.height)
    if scale >= 1:
        return cam, mask
    w, h = max(1, round(cam.width * scale)), max(1, round(cam.height * scale))
    import cv2

    covered = cv2.resize(mask.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA) > 0
    return cam.resized(w, h), covered


def user_mask_seed(refine_seed: int, index: int) -> int:
    """The seed of the user's ``index``-th mask: the same whether it is filled the moment
    it is painted or replayed when the stage runs again."""
    return refine_seed + 7000 + index


def run(state: SceneState, priors, cfg: Config, emit: Emitter) -> SceneState:
    rc = cfg.refine
    t0 = time.perf_counter()
    tour = state_path(state, max(rc.n_views, 2) + 2).interior()
    path = tour.cameras
    gt = supervision(state, cfg)
    observed_cams = photo_cameras(state)
    g = state.gaussians
    schedule = noise_schedule(rc.cycles, rc.noise_start, rc.noise_end)
    cycles = []
    # the photos' last fit first: it grows their splats until both conventions draw them alike,
    # which closes most cracks between them along the path; the cycles fill what it leaves
    g, both = _photo_fit(state, cfg, emit, g, gt, observed_cams, path)
    settled = None  # the path's holes when a cycle found nothing to do (the scene as it stays)
    for c, strength in enumerate(schedule):
        holes = _holes(g, path, rc.hole_alpha, cfg.render_backend)
        ratio = float(np.mean([h.mean() for h in holes]))
        emit.progress(c, len(schedule) + len(state.user_masks), f"cycle {c + 1}: {100 * ratio:.3f}% holes")
        if ratio <= rc.stop_ratio:  # nothing left that a viewer would show
            cycles.append({"cycle": c + 1, "strength": strength, "holes_before": round(ratio, 6), "added": 0,
                           "stopped": True})
            settled = ratio
            break
        if rc.min_gain > 0 and cycles and ratio > (1.0 - rc.min_gain) * cycles[-1]["holes_before"]:
            # the last cycle's fills were pruned over the photos or fell where the holes were not:
            # another at a lower strength does the same
            cycles.append({"cycle": c + 1, "strength": strength, "holes_before": round(ratio, 6), "added": 0,
                           "stopped": True, "reason": f"the last cycle took less than {rc.min_gain:.0%} of the holes"})
            settled = ratio
            break
        with_holes = [i for i, h in enumerate(holes) if h.any()]
        filled: list[Filled] = []
        depths = photo_depths(g, observed_cams, cfg.render_backend)  # the scene changes only after the fills
        for k, (i, j) in enumerate(grid_pairs(with_holes)):
            filled += fill_two_views(state, priors, cfg, g, [path[i], path[j]], [holes[i], holes[j]], strength,
                                     state.seed + 101 * c + k, Provenance.generated("refine"), link=tour.links[i],
                                     observed_depths=depths)
        new = [f.gaussians for f in filled if len(f.gaussians)]
        if new:
            g = Gaussians.concat([g] + new)
        frames = gt + [Frame(f.image, f.camera, mask=torch.from_numpy(f.hole), name="refined") for f in filled]
        sub = emit.sub(c, 1, len(schedule) + len(state.user_masks))
        g, _ = fit(g, frames, cfg.fit_config(rc.fit_steps, seed=state.seed + c), trainable=made_by(g, "refine"),
                   progress=lambda s, n, loss: sub.progress(s, n, f"fit loss {loss:.4f}"))
        g, pruned = prune_visible_in(g, observed_cams, g.provenance == Provenance.generated("refine"),
                                     backend=cfg.render_backend)
        emit.preview_gaussians(g, f"refinement cycle {c + 1}")
        cycles.append({"cycle": c + 1, "strength": round(strength, 6), "holes_before": round(ratio, 6),
                       "views_filled": len(filled), "added": int(sum(len(x) for x in new)), "pruned": pruned})
    user = []
    for k, mask in enumerate(state.user_masks):
        emit.progress(len(schedule) + k, len(schedule) + len(state.user_masks), f"user mask {mask.id}")
        g, info = apply_user_mask(state, priors, cfg, g, mask, user_mask_seed(state.seed, k))
        user.append(info)
        emit.preview_gaussians(g, f"user mask {mask.id}")
    final_holes = settled if settled is not None and not state.user_masks else \
        float(np.mean([h.mean() for h in _holes(g, path, rc.hole_alpha, cfg.render_backend)]))
    report = {"cycles": cycles, "schedule": schedule, "user_masks": user, "final_hole_ratio": round(final_holes, 6),
              "both_conventions": both, "gaussians": len(g), "seconds": round(time.perf_counter() - t0, 2)}
    return dataclasses.replace(state, gaussians=g, reports={**state.reports, "refine": report})


def _photo_fit(state: SceneState, cfg: Config, emit: Emitter, g: Gaussians, gt: list[Frame],
               observed_cams: list[Camera], path: list[Camera]) -> tuple[Gaussians, dict]:
    """The photos' own splats fitted in both antialiasing conventions (the fills and masks
    after it fit only what they add, and what shows in a photo goes); ``path``: the views the
    hole cycles look at, which ask to stay covered."""
    rc = cfg.refine
    both = {"steps": 0}
    if rc.both_conventions_steps > 0:
        emit.message(f"fitting the photos in both antialiasing conventions ({rc.both_conventions_steps} steps)")
        photos = [f for f in gt if is_photo_key(f.name)]
        g, both = fit_both_conventions(g, photos, rc.both_conventions_steps, backend=cfg.render_backend,
                                      agreement_weight=rc.both_conventions_agreement,
                                      view_dependent=photos_overlap(state), guard=_photo_guard(cfg, observed_cams),
                                      # at half size: thin cracks stay a pixel wide
                                      coverage=[c.scaled(0.5) for c in path],
                                      coverage_weight=rc.both_conventions_coverage,
                                      # (this fit grows the splats on purpose: room for that)
                                      bounds=photo_bounds(g, observed_cams, rc.keep_depth, grow=4.0),
                                      colour_range=cfg.fit.colour_range)
        emit.preview_gaussians(g, "both conventions")
    return g, both


def _photo_guard(cfg: Config, cameras: list[Camera]):
    """What the photo guard after the stage would remove from a scene (one look), or None when it is off."""
    if cfg.photo_guard is None:
        return None
    return lambda g: photo_intrusions(g, cameras, cfg.photo_guard, cfg.render_backend)


def photos_overlap(state: SceneState) -> bool:
    """Whether two of the photos show the same content: a link measured by its matches."""
    return any(link.overlap is not None for link in state.links or [])


def fill_painted_mask(state: SceneState, priors, cfg: Config, emit: Emitter, mask: UserMask, index: int) -> SceneState:
    """The stage's edit entry: fill the user's ``index``-th painted mask on the refined
    scene now, with the seed its replay by a re-run of the stage will use."""
    g, info = apply_user_mask(state, priors, cfg, state.gaussians, mask, user_mask_seed(state.seed, index))
    report = dict(state.reports.get("refine") or {})
    report["user_masks"] = list(report.get("user_masks", [])) + [info]
    emit.preview_gaussians(g, f"mask {mask.id} filled")
    return dataclasses.replace(state, gaussians=g, reports={**state.reports, "refine": report})


SPEC = StageSpec(name="refine", title="Refinement by anchored grid inpainting", run=run,
                 outputs=("gaussians", "reports"), edit=fill_painted_mask)
