"""Stage 2 — robust coarse reconstruction.

Per link of the tour, pairwise pointmaps on all six ordered pairs of {photo l, anchor l,
photo l + 1}; global alignment of every photo and anchor into one frame (photo 0's);
then the coarse scaffold: one Gaussian per pixel of photo 0, then of each later photo and
of the anchors only where the scene does not yet cover them (observed views first, so
observed content is never represented by generated pixels), fitted with the photos always
supervised. A view whose correspondences or alignment residual are too poor is a
registration failure, reported with its reason, per view and per link. With two photos
this is the paper's stage: {view A, anchor, view B}.
"""

from __future__ import annotations

import dataclasses
import itertools
import time

import numpy as np
import torch

from ..camera import Camera, rotation_angle_deg
from ..settings.config import Config
from ..events import Emitter
from ..geometry.alignment import AlignPair, AlignView, global_align
from ..geometry.depth import resize_depth
from ..geometry.panorama import default_K
from ..fitting.fit import fit
from .contract import StageSpec
from .held_poses import HeldPoses, held_poses
from .keep_geometry import photo_bounds
from ..render import render
from ..splats import Gaussians, Provenance
from ..state import SceneState
from ..tour import (anchor_key, anchor_link, is_photo_key, link_views, photo_index, photo_key, photo_keys, tour_path,
                    view_order)
from .common import drop_hiding_photos, push_behind, resize_image, scene_size, supervision


def _scale_K(K: np.ndarray, src: tuple[int, int], dst: tuple[int, int]) -> np.ndarray:
    return Camera(K, np.eye(4), *src).resized(*dst).K


def _resize_map(arr: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    import cv2

    w, h = size
    if arr.shape[1] == w and arr.shape[0] == h:
        return arr
    return cv2.resize(arr, (w, h), interpolation=cv2.INTER_NEAREST)


def _unmeasured_K(state: SceneState, photo: int, size: tuple[int, int], focal_guess: float) -> np.ndarray:
    """A photo's intrinsics when no pair measured them: given by the user > what a link's
    layout worked with (the link that starts at the photo, then the one that ends there) >
    a guess."""
    if state.Ks[photo] is not None:
        return state.Ks[photo]
    links = state.links or []
    for link, key in ((photo, "K_a"), (photo - 1, "K_b")):
        layout = links[link].layout if 0 <= link < len(links) else None
        if layout is not None and key in layout:
            return np.array(layout[key], float)
    return default_K(*size, focal_guess)


def _pointmaps(state: SceneState, priors, emit: Emitter, focal_guess: float, use_anchor: bool = True,
               anchored: list[bool] | None = None):
    """The ordered pairs at the working resolution (per link: the two photos first, then, with
    the anchor, the five other orders of the three; a link without one, the photos both ways
    round), and the intrinsics used. ``anchored`` (per link) overrides ``use_anchor``."""
    n = len(state.photos)
    imgs = dict(zip(photo_keys(n), state.photos))
    anchored = _anchored(state, use_anchor) if anchored is None else anchored
    imgs.update({anchor_key(l): a for l, a in enumerate(state.anchors()) if anchored[l]})
    pm = priors.pointmap
    direct = {}
    for l in range(n - 1):
        direct[l] = pm.pair(*state.link_photos(l), *state.link_Ks(l))
    size = {k: (v.shape[1], v.shape[0]) for k, v in imgs.items()}
    K = {}
    for i in range(n):
        # measured by a pair > given by the user > what a link's layout worked with > a guess
        # (a pair that could not measure one reports the guess: the layout's focal is better)
        measured = [(direct[l], key) for l, key in ((i, "K_i"), (i - 1, "K_j")) if l in direct]
        found = next((np.array(pp.info[key]) for pp, key in measured
                      if key in pp.info and pp.info.get("intrinsics") != "guess"), None)
        K[photo_key(i)] = found if found is not None else _unmeasured_K(state, i, size[photo_key(i)], focal_guess)
    out = {}
    for l in range(n - 1):
        out[(photo_key(l), photo_key(l + 1))] = direct[l]
    todo = []
    for l in range(n - 1):
        if not anchored[l]:  # the photos both ways round
            todo.append((photo_key(l + 1), photo_key(l)))
            continue
        a_key = anchor_key(l)
        layout = state.links[l].layout
        # the anchor's own camera where its layout says, else its first photo's (same size)
        K[a_key] = np.array(layout["K_anchor"], float) if layout is not None and "K_anchor" in layout else \
            _scale_K(K[photo_key(l)], size[photo_key(l)], size[a_key])
        todo += [p for p in itertools.permutations(link_views(l), 2) if p != (photo_key(l), photo_key(l + 1))]
    for k, (i, j) in enumerate(todo):
        emit.progress(k + 1, len(todo) + 1, f"pointmaps {i} / {j}")
        out[(i, j)] = pm.pair(imgs[i], imgs[j], K[i], K[j])
    return out, K, size


def _align(state: SceneState, pairs, K_work: dict, size_work: dict, anchored: list[bool], cfg: Config, emit: Emitter,
           pinned: dict[str, np.ndarray]):
    """Every view of the tour in photo 0's frame, at the scene resolution (the views in
    ``pinned`` held there): the names in order, their cameras and z-depths, and the
    alignment's result."""
    names = view_order(len(state.photos), with_anchors=anchored)
    size = {k: scene_size(size_work[k], cfg.inputs.scene_long_side) for k in names}
    K = {k: _scale_K(K_work[k], size_work[k], size[k]) for k in names}
    index = {k: i for i, k in enumerate(names)}
    align_pairs = [AlignPair(index[i], index[j], _resize_map(pp.pts_i, size[i]), _resize_map(pp.pts_j, size[j]),
                             _resize_map(pp.conf_i, size[i]), _resize_map(pp.conf_j, size[j]))
                   for (i, j), pp in pairs.items()]
    # focal lengths stay put when known or measured; dense models that imply one refine it
    # (an anchor's is free when its link's first photo's is)
    free_focal = {k: state.Ks[photo_index(k) if is_photo_key(k) else anchor_link(k)] is None for k in names}
    dense = any(pp.info.get("estimates_focal") for pp in pairs.values())
    views = [AlignView(k, *size[k], K[k], fix_focal=not (dense and free_focal[k]), world_to_cam=pinned.get(k))
             for k in names]
    sub = emit.sub(6, 4, 10)
    result = global_align(views, align_pairs, iters=cfg.coarse.align_iters, lr=cfg.coarse.align_lr,
                          samples=cfg.coarse.align_samples, seed=state.seed,
                          progress=lambda i, n: sub.progress(i, n, "global alignment") if i % 25 == 0 else None)
    # held positions count up to scale: the scene keeps photo 0's median depth at 1,
    # as an alignment of the pairs alone does
    unit = float(np.median(result.depth[0])) if pinned else 1.0
    cameras = {k: _rescaled(Camera(result.K[i], result.world_to_cam[i], *size[k]), unit) for i, k in enumerate(names)}
    depths = {k: resize_depth(result.depth[i], size[k]) / unit for i, k in enumerate(names)}
    return names, cameras, depths, result


def _held_report(held: HeldPoses) -> dict:
    """Which views' poses were held, and by whose word (the author's key kept as it was)."""
    return {"placed_by_author": sorted(held.poses) if held.by == "author" else [],
            **({"placed_by_layout": sorted(held.poses)} if held.by == "layout" else {})}


def _rescaled(cam: Camera, unit: float) -> Camera:
    """``cam`` in a world ``unit`` times smaller (about photo 0's centre, the origin)."""
    T = cam.world_to_cam.copy()
    T[:3, 3] /= unit
    return cam.with_pose(T)


def _anchors_to_leave_out(state: SceneState, pairs, registration: dict, anchored: list[bool]) -> dict[int, str]:
    """Links whose anchor failed to register while their photos register to each other through
    a trusted pair (the anchor only adds to what they show): link -> the anchor's reason."""
    out = {}
    for l in range(state.n_links):
        a, b, anchor = photo_key(l), photo_key(l + 1), anchor_key(l)
        if not anchored[l] or registration[anchor]["registered"]:
            continue
        direct = pairs[(a, b)].info
        photos_hold = registration[a]["registered"] and registration[b]["registered"]
        if photos_hold and direct.get("trusted") and direct.get("model") in ("essential", "rotation"):
            out[l] = registration[anchor]["reason"]
    return out


def _anchored(state: SceneState, use_anchor: bool) -> list[bool]:
    """Per link: whether its anchor takes part (a link whose photos overlap has none)."""
    return [use_anchor and a is not None for a in state.anchors()]


def _first_look(state: SceneState, priors, cfg: Config, emit: Emitter) -> None:
    """Photo 0's pixels at the depth prior's depth, in its frame (the world's: alignment keeps
    photo 0 at the origin), before any pair is matched: from there it looks as the scene will
    (only the depth's scale is the prior's), seconds after the build starts."""
    h0, w0 = state.photos[0].shape[:2]
    w, h = scene_size((w0, h0), cfg.inputs.scene_long_side)
    K = _unmeasured_K(state, 0, (w0, h0), cfg.inputs.focal_guess)
    cam = Camera(_scale_K(K, (w0, h0), (w, h)), np.eye(4), w, h)
    image = resize_image(state.photos[0], (w, h))
    depth = priors.depth.depth(image, cam.K).float().clamp_min(1e-6)
    g = Gaussians.from_pixels(image, depth, cam, Provenance.observed(0), size=cfg.coarse.photo_splat_size,
                              opacity=cfg.coarse.photo_splat_opacity)
    emit.preview_gaussians(g, f"first look: the first photo's {len(g):,} pixels at their depth", camera=cam)


def _support(pp) -> int:
    """Correspondences behind a pair: verified matches, or for dense models the pixels
    both of whose maps are confident."""
    if pp.info.get("model") == "none":
        return 0
    if "n_inliers" in pp.info or "verified" in pp.info:
        return int(pp.info.get("n_inliers", pp.info.get("verified", 0)))
    return int(min((pp.conf_i > 0.5).sum(), (pp.conf_j > 0.5).sum()))


def _registration(pairs, result, cfg: Config, names: list[str], held: set[str] = frozenset(),
                  held_by: str | None = None) -> dict:
    """Per view: registered or why not. A view ``held`` by the author's placement (or a picked
    layout's, ``held_poses``) is not failed for disagreeing with the pairs (that word stands;
    the report keeps the figure)."""
    report = {}
    for v_idx, v in enumerate(names):
        best = 0
        models = {}
        for (i, j), pp in pairs.items():
            if v in (i, j):
                best = max(best, _support(pp))
                other = j if v == i else i
                models[other] = pp.info.get("model", "dense")
        residual = result.residual[v_idx]
        reasons = []
        if best < cfg.coarse.min_matches:
            reasons.append(f"only {best} verified correspondences with the other views (need {cfg.coarse.min_matches})")
        if (not np.isfinite(residual) or residual > cfg.coarse.max_residual) and v not in held:
            reasons.append(f"aligned pointmaps disagree by {100 * residual:.1f}% of depth "
                           f"(limit {100 * cfg.coarse.max_residual:.0f}%)")
        report[v] = {"registered": not reasons, "reason": "; ".join(reasons) or None, "residual": round(residual, 5),
                     "residual_dense": round(result.residual_dense[v_idx], 5),
                     "best_matches": best, "pair_models": models, "held_by_author": v in held and held_by == "author",
                     **({"held_by_layout": v in held} if held_by == "layout" else {})}
    return report


COLOUR_TOL = 0.1  # mean absolute RGB difference above which covering splats do not explain a pixel


def _explained(scene: Gaussians, cam: Camera, image: torch.Tensor, cfg: Config) -> torch.Tensor:
    """Pixels of ``image`` the scene already shows correctly from ``cam``."""
    with torch.no_grad():
        out = render(scene, cam, backend=cfg.render_backend)
    covered = out.alpha >= cfg.cover_alpha
    colour = out.straight_rgb()
    return covered & ((colour - image).abs().mean(-1) < COLOUR_TOL)


def _scaffold(images, cameras, depths, cfg: Config) -> tuple[Gaussians, dict]:
    """The first photo's pixels, then each later photo's and each anchor's where the scene
    does not show them yet."""
    parts: list[Gaussians] = []
    origins: list[str] = []
    photos = sorted((k for k in images if is_photo_key(k)), key=photo_index)
    anchors = sorted((k for k in images if not is_photo_key(k)), key=anchor_link)
    order = [(k, Provenance.observed(photo_index(k))) for k in photos] + \
        [(k, Provenance.anchor()) for k in anchors]
    observed_cams = [cameras[k] for k in photos]
    observed_depths = [depths[k] for k in photos]
    stats = {}
    for name, prov in order:
        rgb, cam = images[name], cameras[name]
        mask = torch.ones(cam.height, cam.width, dtype=torch.bool)
        if parts:
            mask &= ~_explained(Gaussians.concat(parts), cam, rgb, cfg)
        observed = prov < Provenance.ANCHOR
        size, opacity = (cfg.coarse.photo_splat_size, cfg.coarse.photo_splat_opacity) if observed else (1.0, 0.8)
        g = Gaussians.from_pixels(rgb, torch.from_numpy(depths[name]), cam, prov, mask=mask, size=size,
                                  opacity=opacity)
        if observed and parts:  # observed splats that hide another observed photo go behind it
            for k, (part, origin) in enumerate(zip(parts, origins)):
                parts[k], n_moved = push_behind(part, cameras[origin], cam, depths[name], (rgb, COLOUR_TOL))
                stats[f"{origin}_pushed_behind_{name}"] = n_moved
                g, n_back = push_behind(g, cam, cameras[origin], depths[origin], (images[origin], COLOUR_TOL))
                stats[f"{name}_pushed_behind_{origin}"] = n_back
        if not observed and len(g):
            g, stats[f"{name}_dropped_occluders"] = drop_hiding_photos(g, observed_cams, observed_depths)
        stats[f"{name}_added"] = len(g)
        parts.append(g)
        origins.append(name)
    return Gaussians.concat(parts), stats


def _link_reports(state: SceneState, pairs, cameras, registration: dict, anchored: list[bool]) -> list[dict]:
    """Per link: whether its views registered, the direct pair's verdict and the rotation
    between its photos."""
    out = []
    for l in range(state.n_links):
        a, b = photo_key(l), photo_key(l + 1)
        views = list(link_views(l)) if anchored[l] else [a, b]
        info = pairs[(a, b)].info
        rel = cameras[b].R @ cameras[a].R.T
        failed = {v: registration[v]["reason"] for v in views if not registration[v]["registered"]}
        out.append({"link": l, "photos": [a, b], "anchor": anchored[l], "registered": not failed,
                    "failures": failed,
                    "direct_pair": {k: info.get(k) for k in ("model", "verified", "inlier_ratio", "trusted", "reason",
                                                             "intrinsics", "parallax_deg") if k in info},
                    "rotation_deg": round(rotation_angle_deg(np.eye(3), rel), 3)})
    return out


def run(state: SceneState, priors, cfg: Config, emit: Emitter, use_anchor: bool = True) -> SceneState:
    """``use_anchor=False`` is the paper's "no anchor" ablation: the photos alone."""
    if use_anchor and state.links is None:
        raise RuntimeError("the coarse stage needs the bridge stage's links: run the bridge stage first")
    missing = [l for l, (ln, a) in enumerate(zip(state.links or [], state.anchors()))
               if a is None and ln.overlap is None]
    if use_anchor and missing:
        raise RuntimeError(f"the coarse stage needs an anchor for link {missing[0]}: run the bridge stage first")
    n_photos = len(state.photos)
    anchored = _anchored(state, use_anchor)
    t0 = time.perf_counter()
    priors.pointmap.new_scene()  # this scene's pairs, not what a scene before left in the prior
    _first_look(state, priors, cfg, emit)
    pairs, K_work, size_work = _pointmaps(state, priors, emit, cfg.inputs.focal_guess, anchored=anchored)
    t_pairs = time.perf_counter() - t0
    t1 = time.perf_counter()
    holding = held_poses(state)
    names, cameras, depths, result = _align(state, pairs, K_work, size_work, anchored, cfg, emit, holding.poses)
    held = holding.views()
    registration = _registration(pairs, result, cfg, names, held, holding.by)
    left_out = _anchors_to_leave_out(state, pairs, registration, anchored)
    if left_out:
        # a generated view that disagrees with photos registered to each other only bends them:
        # the link goes on without it, aligned again from the photos' own pairs
        for l, reason in left_out.items():
            emit.message(f"anchor {l} left out: {reason}; its photos register to each other directly")
            anchored[l] = False
        pairs, K_work, size_work = _pointmaps(state, priors, emit, cfg.inputs.focal_guess, anchored=anchored)
        names, cameras, depths, result = _align(state, pairs, K_work, size_work, anchored, cfg, emit, holding.poses)
        registration = _registration(pairs, result, cfg, names, held, holding.by)
    t_align = time.perf_counter() - t1
    failed = [v for v, r in registration.items() if not r["registered"]]
    for v in failed:
        emit.message(f"registration failure: {v}: {registration[v]['reason']}")

    sources = state.view_images()
    images = {k: resize_image(sources[k], (cameras[k].width, cameras[k].height)) for k in names}
    t2 = time.perf_counter()
    scaffold, scaffold_stats = _scaffold(images, cameras, depths, cfg)
    first = cameras[photo_key(0)]
    emit.preview_gaussians(scaffold, f"coarse scaffold: {len(scaffold):,} splats", camera=first)
    # the photos always; the anchors (when used) only where they add to them
    frames = supervision(dataclasses.replace(state, cameras=cameras, gaussians=scaffold), cfg)
    fit_emit = emit.sub(0, 10, 10)
    # the path through the photos asks to stay covered: fitting only the photos thins and
    # fades splats until cracks open in every view between them
    path = tour_path([cameras[k] for k in photo_keys(n_photos)], cfg.expand.n_poses).cameras
    # the photos' splats stay on their rays: the fit may not tear the surface to please one photo
    bounds = photo_bounds(scaffold, [cameras[k] for k in photo_keys(n_photos)], cfg.coarse.keep_depth)
    fitted, fit_report = fit(scaffold, frames, cfg.fit_config(cfg.coarse.fit_steps, seed=state.seed),
                             progress=lambda s, n, loss: fit_emit.progress(s, n, f"fit loss {loss:.4f}"), coverage=path,
                             bounds=bounds)
    emit.preview_gaussians(fitted, f"coarse fit: {len(fitted):,} splats", camera=first)
    t_fit = time.perf_counter() - t2

    links = _link_reports(state, pairs, cameras, registration, anchored)
    report = {
        "registration": registration,
        "anchors_left_out": {anchor_key(l): reason for l, reason in left_out.items()},
        **_held_report(holding),
        "failed": bool(failed),
        "failures": {v: registration[v]["reason"] for v in failed},
        "links": links,
        # the first link's, as a pair's report has always had them
        "direct_pair": links[0]["direct_pair"],
        "rotation_a_b_deg": links[0]["rotation_deg"],
        "pairs": {f"{i}->{j}": {k: pp.info.get(k) for k in ("model", "n_inliers", "residual_px", "parallax_deg",
                                                             "verified", "trusted") if k in pp.info}
                  for (i, j), pp in pairs.items()},
        "alignment": {"tree": [[names[a], names[b]] for a, b in result.tree], "final_loss": result.losses[-1]
                      if result.losses else None, "iterations": len(result.losses)},
        "gaussians": {"scaffold": len(scaffold), "after_fit": len(fitted), **scaffold_stats,
                      "observed": int(Provenance.is_observed(fitted.provenance).sum())},
        "timings": {"pointmaps_s": round(t_pairs, 2), "alignment_s": round(t_align, 2), "scaffold_fit_s": round(t_fit, 2)},
        "fit_final_loss": fit_report.losses[-1] if fit_report.losses else None,
    }
    return dataclasses.replace(state, cameras=cameras, depths=depths, gaussians=fitted,
                               reports={**state.reports, "coarse": report})


SPEC = StageSpec(
    name="coarse",
    title="Robust coarse reconstruction",
    run=run,
    outputs=("cameras", "depths", "gaussians", "reports"),
)
