"""One look in both antialiasing conventions: a last fit of the photos' views in each.

Our scenes are about one splat per photo pixel, many smaller than a pixel. A viewer in the
"antialiased" convention (Spark's default, Mip-Splatting, gsplat's antialiased mode) dims
such a splat by sqrt(det(cov2d) / det(cov2d + 0.3 I)), about 0.45 for the cpu preset's
half-pixel photo splats, so the same file looks darker and softer there (16.8 and 16.4 dB
against the classic render at views A and B of the bundled pair, 512 px). Fitting every
splat the photos see against the photos in both conventions at once makes the two renders
agree: the fit grows the splats whose dimming matters until both conventions draw them
alike. The other convention is drawn as Spark draws it (sorted by distance from the camera,
our "spark" mode), since that is the antialiased viewer our exports meet. The splats must
grow by about e^1.2 (to ~3 px² from 0.25), so the rates of shape and opacity are bold and
constant (a decay to a tenth lost 4-7 dB): 20 steps took the bundled pair's 512-px scene
from 16.8 and 16.4 dB between the conventions to 37.9 and 36.5 (gsplat's antialiased mode,
sorted by z: 39.1 and 38.3), the classic render to 39.3 and 38.8 dB against the photos
(from 36.7 and 40.0), in 49 s. A floor on each splat's
footprint does the same bluntly (it blurs what is sharp), and a format flag reaches only the
viewers that read it (Spark reads none), which is why this fit is the remedy chosen.

Each step draws, per photo, only the splats that reach it, and both conventions from one
projection (:func:`glados.render.render_modes`): the refine stage of the bundled pair at the
cpu preset went from 73.4 to 48.0 s (peak RSS 2.27 -> 1.14 GB) on the Intel Xeon 2.0 GHz VM,
with the same 20 steps and the same PSNRs to the hundredth of a dB.

A tour's photos overlap, and one splat then draws a pixel of two photos that disagree (in
their depths and colours). For them the fit gives every splat a colour per direction
(degree-1 harmonics), weighs squared errors as well as absolute ones, fits the classic
convention alone for its first steps (CLASSIC_FIRST) and runs the photo guard as it goes
(disjoint photos keep one colour, the absolute errors and both conventions): on tnt_family's
three-photo tour at the cpu preset (the refine stage re-run on one session) the photos went
from 31.0 / 30.1 / 31.6 dB (50 steps of the fit before) to 37.8 / 36.4 / 39.2 in 70 steps.
Only the photos' own splats are fitted.
"""

from __future__ import annotations

import math
from typing import Callable

import torch

from ..fitting.adam import Adam
from ..render.sh import keep_colours_in_range
from ..camera import Camera
from ..fitting.fit import Frame
from ..render import default_backend, render_modes, visible
from ..splats import Gaussians, Provenance
from .photo_colours import colours_from_photos

__all__ = ["fit_both_conventions", "other_convention", "LEARNING_RATES"]

# per parameter: positions barely move (the photos placed them), shape and opacity do the work.
# Measured on the bundled pair at 512 px, 20 steps, fitting against the antialiased mode
# (classic vs antialiased at A / B): these 39.7 / 39.0 dB; log-scales 0.05, opacity 0.2,
# colour 0.01: 38.3 / 37.5; the earlier rates (log-scales 5e-3): 18.3 / 18.0 after 10 steps
LEARNING_RATES = {"means": 1e-4, "log_scales": 8e-2, "quats": 1e-3, "opacity_logits": 0.3, "sh": 1.5e-2,
                  "sh_rest": 5e-2}
# Where photos overlap (a tour's links measured by their matches), one splat draws a pixel of
# each, and the photos' depths and colours disagree there: a splat of one colour cannot be
# right in both. Degree-1 harmonics give it a colour per direction. Measured on tnt_family's
# three-photo tour (cpu preset, 20 steps on from 50 with the squared term), degree 0:
# 33.9 / 33.1 / 34.9 dB; degree 1, its coefficients at 5e-2: 35.2 / 34.1 / 36.2 (with the L1
# loss alone and the DC term's 1.5e-2, 0.7-1.1 dB over degree 0 in 40 steps; at 0.15: 33.7 / 32.8 / 34.1).
# opacity at most 0.995: the rasteriser clamps alpha at 0.99 anyway, and 8-bit formats round
# 0.998 and above to 255, which splat-transform's SPZ reader turns into an infinite logit
MAX_OPACITY_LOGIT = math.log(0.995 / 0.005)
# When to stop before ``steps``: checked every CHECK_EVERY steps, done once every photo's
# classic render is within AGREE_DB of the other convention's and at least KEEP_DB from the
# photo. (Not min(its start, KEEP_DB): a tour's overlapping photos come to this fit at
# 20-24 dB, each photo's splats pulled by the others' views, and strecha_fountain's
# three-photo tour stopped at step 40 with its last photo at 34.7 dB; ten steps more took it
# to 36.1.) The fit passes through a dip: the kitchen of the shared scenes (photo splats
# dimmed to 12.4 dB apart) had its classic render at 38.5 dB, 33.5 after 20 steps, 37.0
# after 40 and 38.2 after 50; the bundled pair was done after 20 (30 with the squared terms).
CHECK_EVERY = 10
# The loss is each convention's L1 from the photo, plus this weight times their L1 from each
# other (measured so before the squared terms, SQUARED_WEIGHT, joined both). Where the photo
# terms can be met (the cpu preset's 512-px scenes) they bring the two together by themselves,
# and a weight costs fidelity: on the bundled pair, 1.0 took the classic render from 39.21 /
# 38.85 dB to 37.69 / 37.42 against the photos at A / B for agreement 38.02 / 36.56 -> 39.79 /
# 38.30. Where they cannot (64-px scenes after 20 coarse steps, ~25 dB
# from the photos) only the weight does: 4.0 took the agreement from 30.2 / 28.6 to 39.8 / 37.5 dB
# in 20 steps (our renderer; in Chromium, Spark's default drew that export 38.7 / 36.6 dB from
# our classic render: tests/test_web_tour.py).
AGREEMENT_WEIGHT = 0.0
# PSNR counts squared errors, and where overlapping photos disagree (a tour's) a few pixels
# carry them: in tnt_family's three-photo tour after 50 steps, 5 % of each photo's pixels held
# 71-77 % of its squared error (far walls and trees, where the photos' depths disagree). An
# L1 loss pulls those pixels no harder than the rest; this weight times the squared error,
# added to it, does (0.1 of error weighs as much again; 0.01, a tenth more). Measured there,
# 20 steps on from those 50: L1 31.0 / 30.3 / 31.7 -> 32.2 / 31.5 / 33.5 dB, with this term
# -> 33.5 / 32.5 / 34.6 (squared error alone: 33.7 / 32.5 / 34.7, the conventions further apart).
# Only where the photos overlap: disjoint photos have no such pixels, and there the term slows
# the conventions' agreement (the bundled pair's fit took 30 steps with it, 20 without).
SQUARED_WEIGHT = 10.0
AGREE_DB = 36.0
KEEP_DB = 36.0
# As the photos' splats sharpen, generated ones behind them show through their cracks and
# the fit leans on them; the photo guard after the stage then removes them, and what the
# photos leaned on goes with them (tnt_family's tour: 842 removed, its photos 0.1-0.6 dB
# down). So the guard runs within the fit too, every this many steps, and the fit makes up for
# what it removed.
GUARD_EVERY = 20
# Overlapping photos come to this fit far from their classic renders (the bundled three-photo
# tour: 26.6 / 25.6 / 26.4 dB after the colour solve), and the other convention, dimmed, pulls
# the splats to grow before their colours and shapes are right. So where they overlap, the
# first steps fit the classic convention alone (half a step's cost). Measured there (refine's
# input, the scene of growth-2 expansion, 20 steps): both conventions throughout: 38.43 / 37.90
# / 36.84 dB; the first 5 classic: 38.49 / 38.32 / 37.06; the first 10: 37.40 / 37.83 / 36.61,
# its agreement lower. The first 5 take 3.3 s less.
CLASSIC_FIRST = 5


def other_convention(backend: str | None) -> str:
    """The antialiased convention as Spark draws it (sorted by distance from the camera), where
    the backend can; gsplat sorts by camera z, as gsplat's own antialiased mode does."""
    return "antialiased" if (backend or default_backend()) == "gsplat" else "spark"


def fit_both_conventions(g: Gaussians, frames: list[Frame], steps: int, *, backend: str | None = None,
                         agreement_weight: float = AGREEMENT_WEIGHT, view_dependent: bool = False,
                         guard: Callable[[Gaussians], torch.Tensor] | None = None,
                         progress=None, coverage: list[Camera] | None = None,
                         coverage_weight: float = 0.0, bounds=None, colour_range: bool = True) -> tuple[Gaussians, dict]:
    """At most ``steps`` Adam steps on the photos' own splats (those no frame sees get no
    gradient; the rest of the scene is drawn as it is) against ``frames`` (the photos)
    rendered in the classic convention and in Spark's default (see :func:`other_convention`),
    the losses of :func:`_penalty` summed with ``agreement_weight`` times the same of the
    two renders' difference (see AGREEMENT_WEIGHT), stopped early once both agree (see
    CHECK_EVERY); returns the scene and what each frame's renders scored before and after.
    ``view_dependent``: the photos overlap, so the scene gets degree-1 spherical harmonics if
    it has none (see LEARNING_RATES), and its first CLASSIC_FIRST steps fit the classic
    convention alone. ``guard``: which splats of a scene the photo guard
    removes ([N] bool), every GUARD_EVERY steps (see there). ``coverage``: cameras with no
    image where the scene should stay opaque (the path's); each step the next adds
    ``coverage_weight`` times the mean of 1 - alpha of its classic render, so the photos'
    splats close the cracks a path view sees between them instead of opening them as they
    sharpen. ``bounds`` (``keep_geometry.SplatBounds`` of ``g``): where the splats may go, applied
    after every step. ``colour_range``: every splat's base (DC) colour kept within [0, 1] after every step
    (see :func:`glados.render.sh.keep_colours_in_range`)."""
    if steps <= 0 or not frames or len(g) == 0:
        return g, {"steps": 0}
    before = _rounded(_agreement(g, frames, backend))
    colours = None
    if view_dependent:
        if g.sh_degree < 1:
            g = g.with_sh_degree(1)
        # the colours alone are linear: solved first, the steps then move the shapes (see photo_colours)
        g, colours = colours_from_photos(g, frames, Provenance.is_observed(g.provenance), backend=backend)
    modes = ("classic", other_convention(backend))
    params = _parameters(g)
    own = Provenance.is_observed(g.provenance)
    opt = {k: Adam(p, LEARNING_RATES.get(k, 1e-3)) for k, p in params.items()}
    squared = SQUARED_WEIGHT if view_dependent else 0.0
    classic_first = CLASSIC_FIRST if view_dependent else 0
    loss_value, done, guarded, after = 0.0, 0, 0, None
    seen = _seen_by_each(g, frames)
    for step in range(steps):
        if step and step % CHECK_EVERY == 0:
            now = _detached(params, g)
            scores = _agreement(now, frames, backend)
            if _agreed(scores, modes[1]):
                after = scores  # the scene returned
                break  # (what the guard would remove now, the stage's guard does)
            if guard is not None and step % GUARD_EVERY == 0:
                keep = ~guard(now)
                if not bool(keep.all()):
                    params, g, now = _without(params, opt, keep), g.select(keep), now.select(keep)
                    bounds = bounds.select(keep) if bounds is not None else None
                    own = Provenance.is_observed(g.provenance)
                    guarded += int((~keep).sum())
            seen = _seen_by_each(now, frames)
        done = step + 1
        current = _scene(params, g)
        loss = 0.0
        for f, idx in zip(frames, seen):
            weight = f.mask[..., None].float() if f.mask is not None else 1.0
            outs = render_modes(current.select(idx), f.camera, modes[:1] if step < classic_first else modes,
                                backend=backend)
            error = sum(_penalty(out.rgb - f.image, squared) for out in outs.values())
            if agreement_weight and len(outs) > 1:  # (the cpu preset's 0 costs nothing on this hot loop)
                error = error + agreement_weight * _penalty(outs[modes[0]].rgb - outs[modes[1]].rgb, squared)
            loss = loss + f.weight * (error * weight).mean()
        if coverage and coverage_weight:  # one path view a step asks to stay opaque
            view = coverage[step % len(coverage)]
            drawn = render_modes(current.select(visible(current, view)), view, modes[:1], backend=backend)
            loss = loss + coverage_weight * (1.0 - drawn[modes[0]].alpha).mean()
        grads = torch.autograd.grad(loss, list(params.values()), allow_unused=True)
        with torch.no_grad():
            for (k, p), grad in zip(params.items(), grads):
                if grad is not None:  # the photos' own splats only (from a zero gradient at the
                    grad[~own] = 0.0  # start, Adam leaves the rest as they are)
                    opt[k].step(grad)
            # the bold opacity rate would push some to 1.0 (see MAX_OPACITY_LOGIT)
            logits = params["opacity_logits"]
            logits[own] = logits[own].clamp(max=MAX_OPACITY_LOGIT)
            if bounds is not None:
                bounds.apply_(params["means"], params["log_scales"])
            if colour_range:  # (the photos' own splats: the rest stay exactly as they were)
                params["sh"][own] = keep_colours_in_range(params["sh"][own])
        loss_value = float(loss.detach())
        if progress is not None:
            progress(step + 1, steps, loss_value)
    out = _detached(params, g)
    if after is None:
        after = _agreement(out, frames, backend)
    return out, {"steps": done, "most_steps": steps, "agreement_weight": agreement_weight,
                 "sh_degree": out.sh_degree, "classic_first": classic_first, "guarded": guarded, "before": before,
                 "colours_solved": colours, "coverage": {"views": len(coverage or []), "weight": coverage_weight},
                 "after": _rounded(after), "loss": round(loss_value, 6)}


def _penalty(difference: torch.Tensor, squared: float) -> torch.Tensor:
    """Per pixel: the absolute difference and ``squared`` times its square."""
    if not squared:
        return difference.abs()
    return difference.abs() + squared * difference.square()


def _parameters(g: Gaussians) -> dict[str, torch.Tensor]:
    """The fit's tensors: the scene's, with the colour's higher-order coefficients apart from
    its DC term (they take their own rate, see LEARNING_RATES)."""
    params = {k: v.detach().clone() for k, v in g.tensors().items() if k not in ("provenance", "sh")}
    params["sh"] = g.sh[:, :1].detach().clone()
    if g.sh.shape[1] > 1:
        params["sh_rest"] = g.sh[:, 1:].detach().clone()
    return {k: v.requires_grad_(True) for k, v in params.items()}


def _scene(params: dict[str, torch.Tensor], g: Gaussians) -> Gaussians:
    tensors = {k: v for k, v in params.items() if k != "sh_rest"}
    if "sh_rest" in params:
        tensors["sh"] = torch.cat([params["sh"], params["sh_rest"]], dim=1)
    return Gaussians(**tensors, provenance=g.provenance)


def _seen_by_each(g: Gaussians, frames: list[Frame]) -> list[torch.Tensor]:
    """Per frame, the splats whose footprint reaches its image, with room to grow: a render of
    those alone is the render of all (the fit's renders skip the rest of the scene, 60 % of the
    bundled pair's), and the footprints are taken at twice each splat's size, as the fit grows
    them (about e^1.2 in all) between two looks."""
    grown = Gaussians(**{**g.detach().tensors(), "log_scales": g.log_scales.detach() + math.log(2.0)})
    return [visible(grown, f.camera) for f in frames]


def _without(params: dict[str, torch.Tensor], opt: dict[str, Adam], keep: torch.Tensor) -> dict[str, torch.Tensor]:
    """The fit's tensors with only the ``keep`` rows, their Adam moments with them (``opt``
    is updated to step the new tensors)."""
    out = {}
    for k, p in params.items():
        q = p.detach()[keep].clone().requires_grad_(True)
        adam = opt[k]
        adam.value, adam.m, adam.v = q, adam.m[keep].clone(), adam.v[keep].clone()
        out[k] = q
    return out


def _detached(params: dict[str, torch.Tensor], g: Gaussians) -> Gaussians:
    return _scene({k: v.detach() for k, v in params.items()}, g)


def _agreed(scores: dict[str, dict[str, float]], other: str) -> bool:
    """Every frame's classic render within AGREE_DB of the ``other`` convention's and at least
    KEEP_DB from the frame's image (``scores``: :func:`_agreement`'s)."""
    return all(row[f"classic_vs_{other}"] >= AGREE_DB and row["classic"] >= KEEP_DB for row in scores.values())


def _agreement(g: Gaussians, frames: list[Frame], backend: str | None) -> dict[str, dict[str, float]]:
    """Per frame: the classic render against the other conventions', and each against the
    frame's image (dB)."""
    from .common import psnr

    out = {}
    modes = ("antialiased",) + (("spark",) if other_convention(backend) == "spark" else ())
    with torch.no_grad():
        for f in frames:
            outs = render_modes(g, f.camera, ("classic",) + modes, backend=backend)
            classic = outs["classic"].rgb
            row = {"classic": psnr(classic, f.image)}
            for mode in modes:
                other = outs[mode].rgb
                row[f"classic_vs_{mode}"] = psnr(other, classic)
                row[mode] = psnr(other, f.image)
            out[f.name or str(len(out))] = row
    return out


def _rounded(scores: dict[str, dict[str, float]]) -> dict[str, dict[str, float]]:
    return {name: {k: round(v, 2) for k, v in row.items()} for name, row in scores.items()}
