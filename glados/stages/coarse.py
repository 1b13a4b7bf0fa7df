"""Stage 2 — robust coarse reconstruction.

Pairwise pointmaps on all six ordered pairs of {view A, anchor, view B}, global
alignment into one frame, then the coarse scaffold: one Gaussian per pixel of view A,
then of view B and of the anchor only where the scene does not yet cover them
(observed views first, so observed content is never represented by generated pixels),
fitted with the observed views always supervised. A view whose correspondences or
alignment residual are too poor is a registration failure, reported with its reason.
"""

from __future__ import annotations

import dataclasses
import itertools
import time

import numpy as np
import torch

from ..camera import Camera, rotation_angle_deg, trajectory
from ..config import Config
from ..events import Emitter
from ..geometry.alignment import AlignPair, AlignView, global_align
from ..geometry.depth import resize_depth
from ..geometry.panorama import default_K
from ..optim import fit
from .contract import StageSpec
from ..render import render
from ..splats import Gaussians, Provenance
from ..state import SceneState
from .common import drop_hiding_photos, resize_image, scene_size, supervision

VIEWS = ("view_a", "anchor", "view_b")


def _scale_K(K: np.ndarray, src: tuple[int, int], dst: tuple[int, int]) -> np.ndarray:
    return Camera(K, np.eye(4), *src).resized(*dst).K


def _resize_map(arr: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    import cv2

    w, h = size
    if arr.shape[1] == w and arr.shape[0] == h:
        return arr
    return cv2.resize(arr, (w, h), interpolation=cv2.INTER_NEAREST)


def chosen_layout(state: SceneState) -> dict | None:
    """The layout of the picked anchor, as the bridge stage recorded it (None before layouts)."""
    if not state.layouts or state.anchor_index is None or state.anchor_index >= len(state.layouts):
        return None
    return state.layouts[state.anchor_index]


def _unmeasured_K(view: str, given: np.ndarray | None, layout: dict | None, size: tuple[int, int],
                  focal_guess: float) -> np.ndarray:
    """A photo's intrinsics when no pair measured them: given by the user > what the bridge's
    layout worked with > a guess."""
    if given is not None:
        return given
    if layout is not None and f"K_{view[-1]}" in layout:
        return np.array(layout[f"K_{view[-1]}"], float)
    return default_K(*size, focal_guess)


def _pointmaps(state: SceneState, priors, emit: Emitter, focal_guess: float, names=VIEWS):
    """The ordered pairs (six with the anchor) at the working resolution, and the intrinsics used."""
    imgs = {"view_a": state.view_a, "anchor": state.anchor, "view_b": state.view_b}
    imgs = {k: imgs[k] for k in names}
    pm = priors.pointmap
    ab = pm.pair(state.view_a, state.view_b, state.K_a, state.K_b)
    size = {k: (v.shape[1], v.shape[0]) for k, v in imgs.items()}
    layout = chosen_layout(state)
    K = {}
    for view, key, given in (("view_a", "K_i", state.K_a), ("view_b", "K_j", state.K_b)):
        # measured by the pair > given by the user > what the bridge's layout worked with > a guess
        # (a pair that could not measure one reports the guess: the layout's focal is better)
        if key in ab.info and ab.info.get("intrinsics") != "guess":
            K[view] = np.array(ab.info[key])
        else:
            K[view] = _unmeasured_K(view, given, layout, size[view], focal_guess)
    if "anchor" in names:  # the anchor's own camera where its layout says, else view A's (same size)
        K["anchor"] = np.array(layout["K_anchor"], float) if layout is not None and "K_anchor" in layout else \
            _scale_K(K["view_a"], size["view_a"], size["anchor"])
    out = {("view_a", "view_b"): ab}
    todo = [p for p in itertools.permutations(names, 2) if p != ("view_a", "view_b")]
    for n, (i, j) in enumerate(todo):
        emit.progress(n + 1, len(todo) + 1, f"pointmaps {i} / {j}")
        out[(i, j)] = pm.pair(imgs[i], imgs[j], K[i], K[j])
    return out, K, size


def _first_look(state: SceneState, priors, cfg: Config, emit: Emitter) -> None:
    """View A's pixels at the depth prior's depth, in A's frame (the world's: alignment keeps
    view A at the origin), before any pair is matched: from view A it looks as the scene will
    (only the depth's scale is the prior's), seconds after the build starts."""
    h0, w0 = state.view_a.shape[:2]
    w, h = scene_size((w0, h0), cfg.inputs.scene_long_side)
    K = _unmeasured_K("view_a", state.K_a, chosen_layout(state), (w0, h0), cfg.inputs.focal_guess)
    cam = Camera(_scale_K(K, (w0, h0), (w, h)), np.eye(4), w, h)
    image = resize_image(state.view_a, (w, h))
    depth = priors.depth.depth(image, cam.K).float().clamp_min(1e-6)
    g = Gaussians.from_pixels(image, depth, cam, Provenance.observed(0), size=cfg.coarse.photo_splat_size,
                              opacity=cfg.coarse.photo_splat_opacity)
    emit.preview_gaussians(g, f"first look: view A's {len(g):,} pixels at their depth", camera=cam)


def _support(pp) -> int:
    """Correspondences behind a pair: verified matches, or for dense models the pixels
    both of whose maps are confident."""
    if pp.info.get("model") == "none":
        return 0
    if "n_inliers" in pp.info or "verified" in pp.info:
        return int(pp.info.get("n_inliers", pp.info.get("verified", 0)))
    return int(min((pp.conf_i > 0.5).sum(), (pp.conf_j > 0.5).sum()))


def _registration(pairs, result, cfg: Config, names=VIEWS) -> dict:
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
        if not np.isfinite(residual) or residual > cfg.coarse.max_residual:
            reasons.append(f"aligned pointmaps disagree by {100 * residual:.1f}% of depth "
                           f"(limit {100 * cfg.coarse.max_residual:.0f}%)")
        report[v] = {"registered": not reasons, "reason": "; ".join(reasons) or None, "residual": round(residual, 5),
                     "residual_dense": round(result.residual_dense[v_idx], 5),
                     "best_matches": best, "pair_models": models}
    return report


COLOUR_TOL = 0.1  # mean absolute RGB difference above which covering splats do not explain a pixel


def _explained(scene: Gaussians, cam: Camera, image: torch.Tensor, cfg: Config) -> torch.Tensor:
    """Pixels of ``image`` the scene already shows correctly from ``cam``."""
    with torch.no_grad():
        out = render(scene, cam, backend=cfg.render_backend)
    covered = out.alpha >= cfg.cover_alpha
    colour = out.straight_rgb()
    return covered & ((colour - image).abs().mean(-1) < COLOUR_TOL)


def push_behind(g: Gaussians, origin: Camera, cam: Camera, depth: np.ndarray, image: torch.Tensor,
                margin: float = 0.05) -> tuple[Gaussians, int]:
    """Move splats seen from ``origin`` that hide ``cam``'s photo (in front of its surface,
    with other colours) back along their ``origin`` rays until they are behind it. From
    ``origin`` they cover the same pixels (the scale grows with the distance), so both
    photos stay explained: a remedy for depth that is wrong where the two views overlap."""
    means = g.means.detach().numpy().astype(np.float64)
    centre = origin.center
    img = image.numpy()
    rgb = g.rgb().detach().numpy()
    factor = np.ones(len(g))
    moved = np.zeros(len(g), bool)
    for _ in range(3):
        pts = centre + (means - centre) * factor[:, None]
        uv, z = cam.project(pts)
        u, v = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
        inside = (z > 0) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
        d = np.full(len(g), np.inf)
        d[inside] = depth[v[inside], u[inside]]
        wrong = np.zeros(len(g), bool)
        wrong[inside] = np.abs(rgb[inside] - img[v[inside], u[inside]]).mean(-1) > COLOUR_TOL
        hides = inside & wrong & (z < d * (1 - margin))
        if not hides.any():
            break
        factor[hides] *= np.clip(d[hides] * (1 + margin) / np.maximum(z[hides], 1e-9), 1.0, 10.0)
        moved |= hides
    if not moved.any():
        return g, 0
    out = g.clone()
    out.means = torch.from_numpy((centre + (means - centre) * factor[:, None]).astype(np.float32))
    out.log_scales = out.log_scales + torch.from_numpy(np.log(factor).astype(np.float32))[:, None]
    return out, int(moved.sum())


def _scaffold(images, cameras, depths, cfg: Config) -> tuple[Gaussians, dict]:
    """A's pixels, then B's and the anchor's where the scene does not show them yet."""
    parts: list[Gaussians] = []
    origins: list[str] = []
    order = [(n, p) for n, p in (("view_a", Provenance.observed(0)), ("view_b", Provenance.observed(1)),
                                 ("anchor", Provenance.anchor())) if n in images]
    observed_cams = [cameras["view_a"], cameras["view_b"]]
    observed_depths = [depths["view_a"], depths["view_b"]]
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
                parts[k], n_moved = push_behind(part, cameras[origin], cam, depths[name], rgb)
                stats[f"{origin}_pushed_behind_{name}"] = n_moved
                g, n_back = push_behind(g, cam, cameras[origin], depths[origin], images[origin])
                stats[f"{name}_pushed_behind_{origin}"] = n_back
        if not observed and len(g):
            g, stats["anchor_dropped_occluders"] = drop_hiding_photos(g, observed_cams, observed_depths)
        stats[f"{name}_added"] = len(g)
        parts.append(g)
        origins.append(name)
    return Gaussians.concat(parts), stats


def run(state: SceneState, priors, cfg: Config, emit: Emitter, use_anchor: bool = True) -> SceneState:
    """``use_anchor=False`` is the paper's "no anchor" ablation: views A and B alone."""
    if use_anchor and state.anchor is None:
        raise RuntimeError("the coarse stage needs an anchor: run the bridge stage first")
    names = VIEWS if use_anchor else ("view_a", "view_b")
    t0 = time.perf_counter()
    _first_look(state, priors, cfg, emit)
    pairs, K_work, size_work = _pointmaps(state, priors, emit, cfg.inputs.focal_guess, names)
    t_pairs = time.perf_counter() - t0

    # alignment at the scene resolution
    size = {k: scene_size(size_work[k], cfg.inputs.scene_long_side) for k in names}
    K = {k: _scale_K(K_work[k], size_work[k], size[k]) for k in names}
    index = {k: i for i, k in enumerate(names)}
    align_pairs = []
    for (i, j), pp in pairs.items():
        align_pairs.append(AlignPair(
            index[i], index[j],
            _resize_map(pp.pts_i, size[i]), _resize_map(pp.pts_j, size[j]),
            _resize_map(pp.conf_i, size[i]), _resize_map(pp.conf_j, size[j]),
        ))
    # focal lengths stay put when known or measured; dense models that imply one refine it
    free_focal = {"view_a": state.K_a is None, "view_b": state.K_b is None, "anchor": state.K_a is None}
    dense = any(pp.info.get("estimates_focal") for pp in pairs.values())
    views = [AlignView(k, *size[k], K[k], fix_focal=not (dense and free_focal[k])) for k in names]
    sub = emit.sub(6, 4, 10)
    t1 = time.perf_counter()
    result = global_align(views, align_pairs, iters=cfg.coarse.align_iters, lr=cfg.coarse.align_lr,
                          samples=cfg.coarse.align_samples, seed=state.seed,
                          progress=lambda i, n: sub.progress(i, n, "global alignment") if i % 25 == 0 else None)
    t_align = time.perf_counter() - t1
    cameras = {k: Camera(result.K[i], result.world_to_cam[i], *size[k]) for i, k in enumerate(names)}
    depths = {k: resize_depth(result.depth[i], size[k]) for i, k in enumerate(names)}
    registration = _registration(pairs, result, cfg, names)
    failed = [v for v, r in registration.items() if not r["registered"]]
    for v in failed:
        emit.message(f"registration failure: {v}: {registration[v]['reason']}")

    sources = {"view_a": state.view_a, "view_b": state.view_b, "anchor": state.anchor}
    images = {k: resize_image(sources[k], size[k]) for k in names}
    t2 = time.perf_counter()
    scaffold, scaffold_stats = _scaffold(images, cameras, depths, cfg)
    emit.preview_gaussians(scaffold, f"coarse scaffold: {len(scaffold):,} splats", camera=cameras["view_a"])
    # the photos always; the anchor (when used) only where it adds to them
    frames = supervision(dataclasses.replace(state, cameras=cameras, gaussians=scaffold), cfg)
    fit_emit = emit.sub(0, 10, 10)
    # the path between the views asks to stay covered: fitting only the photos thins and
    # fades splats until cracks open in every view between them
    path = trajectory(cameras["view_a"], cameras["view_b"], cfg.expand.n_poses)
    fitted, fit_report = fit(scaffold, frames, cfg.fit_config(cfg.coarse.fit_steps, seed=state.seed),
                             progress=lambda s, n, loss: fit_emit.progress(s, n, f"fit loss {loss:.4f}"), coverage=path)
    emit.preview_gaussians(fitted, f"coarse fit: {len(fitted):,} splats", camera=cameras["view_a"])
    t_fit = time.perf_counter() - t2

    ab_info = pairs[("view_a", "view_b")].info
    rel = cameras["view_b"].R @ cameras["view_a"].R.T
    report = {
        "registration": registration,
        "failed": bool(failed),
        "failures": {v: registration[v]["reason"] for v in failed},
        "direct_pair": {k: ab_info.get(k) for k in ("model", "verified", "inlier_ratio", "trusted", "reason",
                                                      "intrinsics", "parallax_deg") if k in ab_info},
        "rotation_a_b_deg": round(rotation_angle_deg(np.eye(3), rel), 3),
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
