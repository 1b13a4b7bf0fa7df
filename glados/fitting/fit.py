"""Fitting Gaussians to frames: Adam with per-group learning rates, smooth-L1 + SSIM.

``fit(gaussians, frames, cfg)`` returns new Gaussians; the input is not modified. A
per-Gaussian ``trainable`` mask freezes content (observed Gaussians, when asked), and
gsplat's pure-torch ``DefaultStrategy`` densifies and prunes when enabled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np
import torch
import torch.nn.functional as F

from .adam import Adam
from ..settings.fit import FitConfig
from ..camera import Camera
from ..render import render, visible
from ..render.sh import keep_colours_in_range
from ..splats import Gaussians

__all__ = ["Frame", "FitConfig", "FitReport", "Bounds", "fit", "image_loss", "ssim"]


class Bounds(Protocol):
    """Where a fit may take the splats (e.g. ``stages.keep_geometry.SplatBounds``): ``apply_``
    moves rows ``rows`` of the fit's means and log-scales back within them, in place."""

    def apply_(self, means: torch.Tensor, log_scales: torch.Tensor, rows: torch.Tensor | None = None) -> None: ...


@dataclass
class Frame:
    """One supervising view: an image [H,W,3] in [0,1] seen by ``camera``.

    ``mask`` [H,W] (1 = supervise) restricts the loss; ``weight`` makes the frame
    appear proportionally more often in the step schedule."""

    image: torch.Tensor
    camera: Camera
    mask: torch.Tensor | None = None
    weight: float = 1.0
    name: str = ""

    def __post_init__(self) -> None:
        H, W = self.camera.height, self.camera.width
        if tuple(self.image.shape) != (H, W, 3):
            raise ValueError(f"frame {self.name!r}: image {tuple(self.image.shape)} does not match camera {H}x{W}")
        if self.mask is not None and tuple(self.mask.shape) != (H, W):
            raise ValueError(f"frame {self.name!r}: mask {tuple(self.mask.shape)} does not match camera {H}x{W}")
        if self.weight <= 0:
            raise ValueError("frame weight must be positive")


@dataclass
class FitReport:
    losses: list[float] = field(default_factory=list)
    steps: int = 0
    n_before: int = 0
    n_after: int = 0


def _gaussian_window(window: int, sigma: float = 1.5) -> torch.Tensor:
    x = torch.arange(window, dtype=torch.float32) - (window - 1) / 2
    w = torch.exp(-x * x / (2 * sigma * sigma))
    return w / w.sum()


def ssim_map(a: torch.Tensor, b: torch.Tensor, window: int = 11) -> torch.Tensor:
    """Per-pixel SSIM [H,W] of two [H,W,3] images in [0,1]: Gaussian window (sigma 1.5),
    reflected borders, the channels' mean (kornia's definition). The five local moments of
    the three channels are filtered together, one grouped convolution per axis."""
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    x, y = a.permute(2, 0, 1), b.permute(2, 0, 1)
    stack = torch.cat([x, y, x * x, y * y, x * y])[None]  # [1,15,H,W]
    k = _gaussian_window(window).to(a.dtype)
    pad = window // 2
    n = stack.shape[1]
    blurred = F.conv2d(F.pad(stack, (pad, pad, 0, 0), mode="reflect"), k.view(1, 1, 1, -1).expand(n, 1, 1, -1),
                       groups=n)
    blurred = F.conv2d(F.pad(blurred, (0, 0, pad, pad), mode="reflect"), k.view(1, 1, -1, 1).expand(n, 1, -1, 1),
                       groups=n)[0]
    mu_x, mu_y, xx, yy, xy = blurred.split(3)
    mu_xy, mu_xx, mu_yy = mu_x * mu_y, mu_x * mu_x, mu_y * mu_y
    num = (2 * mu_xy + c1) * (2 * (xy - mu_xy) + c2)
    den = (mu_xx + mu_yy + c1) * ((xx - mu_xx) + (yy - mu_yy) + c2)
    return (num / (den + 1e-12)).mean(0)


def ssim(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    m = ssim_map(a, b)
    if mask is None:
        return m.mean()
    w = mask.to(m.dtype)
    return (m * w).sum() / w.sum().clamp_min(1.0)


def image_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None, cfg: FitConfig) -> torch.Tensor:
    """smooth-L1 + ssim_weight * (1 - SSIM), over the masked pixels."""
    l1 = F.smooth_l1_loss(pred, target, reduction="none", beta=cfg.smooth_l1_beta).mean(-1)
    if mask is None:
        l1 = l1.mean()
    else:
        w = mask.to(l1.dtype)
        l1 = (l1 * w).sum() / w.sum().clamp_min(1.0)
    if cfg.ssim_weight == 0:
        return l1
    return l1 + cfg.ssim_weight * (1 - ssim(pred, target, mask))


def scene_extent(gaussians: Gaussians, frames: list[Frame]) -> float:
    """A length scale of the scene: the radius of the camera centres, or of the
    Gaussians when there is one camera (INRIA uses 1.1 x the camera radius)."""
    centres = np.stack([f.camera.center for f in frames])
    radius = float(np.linalg.norm(centres - centres.mean(0), axis=1).max()) if len(frames) > 1 else 0.0
    if radius < 1e-6 and len(gaussians):
        m = gaussians.means.detach()
        radius = float((m - m.median(0).values).norm(dim=1).median())
    return max(radius * 1.1, 1e-3)


def _schedule(frames: list[Frame], steps: int, rng: np.random.Generator) -> list[int]:
    """Frame index per step: each frame appears in proportion to its weight, in
    shuffled rounds so every frame is seen regularly."""
    w = np.array([f.weight for f in frames], dtype=np.float64)
    per_round = np.maximum(1, np.round(w / w.min())).astype(int)
    round_ = np.repeat(np.arange(len(frames)), per_round)
    out: list[int] = []
    while len(out) < steps:
        out.extend(rng.permutation(round_).tolist())
    return out[:steps]


def crop_window(width: int, height: int, long_side: int | None, rng: np.random.Generator) -> tuple[int, int, int, int]:
    """(x0, y0, w, h): a random window of the image's aspect with ``long_side`` pixels on its
    long side (the whole image when it is no larger, or when ``long_side`` is None)."""
    if long_side is None or max(width, height) <= long_side:
        return 0, 0, width, height
    s = long_side / max(width, height)
    w, h = max(16, round(width * s)), max(16, round(height * s))
    return int(rng.integers(0, width - w + 1)), int(rng.integers(0, height - h + 1)), w, h


def random_crop(frame: Frame, long_side: int | None, rng: np.random.Generator, tries: int = 4):
    """(camera, image, mask) of a random crop of ``frame``; a masked frame's crop holds some of
    its mask (else, after a few tries, the whole frame)."""
    cam = frame.camera
    for _ in range(tries):
        x0, y0, w, h = crop_window(cam.width, cam.height, long_side, rng)
        if (w, h) == (cam.width, cam.height):
            return cam, frame.image, frame.mask
        mask = None if frame.mask is None else frame.mask[y0:y0 + h, x0:x0 + w]
        if mask is None or bool(mask.any()):
            return cam.cropped(x0, y0, w, h), frame.image[y0:y0 + h, x0:x0 + w], mask
    return cam, frame.image, frame.mask


def fit(
    gaussians: Gaussians,
    frames: list[Frame],
    cfg: FitConfig | None = None,
    *,
    trainable: torch.Tensor | None = None,
    progress: Callable[[int, int, float], None] | None = None,
    coverage: list[Camera] | None = None,
    extent: float | None = None,
    bounds: Bounds | None = None,
) -> tuple[Gaussians, FitReport]:
    """Optimise ``gaussians`` so their renders match ``frames``.

    ``trainable`` [N] bool: Gaussians where it is false keep every parameter exactly.
    ``progress(step, total, loss)`` is called after every step.
    ``coverage``: cameras with no image, where the scene should be opaque; every few
    steps one of them adds ``coverage_weight * mean(1 - alpha)``, which closes the cracks
    between splats that no supervised view sees.
    ``extent``: the scene's length scale (learning rate of the means, scale penalty) when
    the frames alone do not show it (a fit of a few new splats in one crop).
    ``bounds``: applied to the means and scales after every step (not with densification,
    which changes the splats it would hold).
    """
    cfg = cfg or FitConfig()
    if not frames:
        raise ValueError("fit needs at least one frame")
    report = FitReport(n_before=len(gaussians))
    if len(gaussians) == 0 or cfg.steps <= 0:
        report.n_after = len(gaussians)
        return gaussians.clone(), report

    rng = np.random.default_rng(cfg.seed)
    extent = scene_extent(gaussians, frames) if extent is None else extent
    g0 = gaussians.clone()
    mask = torch.ones(len(g0), dtype=torch.bool) if trainable is None else trainable.to(torch.bool).clone()
    lrs = {
        "means": cfg.lr_means * (extent if cfg.lr_means_relative else 1.0),
        "log_scales": cfg.lr_scales,
        "quats": cfg.lr_rotation,
        "opacity_logits": cfg.lr_opacity,
        "sh": cfg.lr_colour,
    }
    if cfg.densify:
        if bounds is not None:
            raise ValueError("bounds cannot hold a densifying fit: its splats change as it runs")
        result = _fit_densifying(g0, mask, frames, cfg, lrs, extent, coverage, rng, report, progress)
    else:
        result = _fit_selective(g0, mask, frames, cfg, lrs, extent, coverage, rng, report, progress, bounds)
    report.steps = cfg.steps
    report.n_after = len(result)
    if report.losses and math.isnan(report.losses[-1]):
        raise FloatingPointError("fitting diverged (loss is NaN); try lower learning rates")
    return result, report


def _step_targets(frames: list[Frame], cfg: FitConfig, coverage: list[Camera] | None, rng: np.random.Generator):
    """Per step: (step, frame, its camera or crop, image, mask, coverage camera or None, the
    coverage pose at full size)."""
    for step, fi in enumerate(_schedule(frames, cfg.steps, rng)):
        frame = frames[fi]
        cam, image, mask = random_crop(frame, cfg.crop, rng)
        cov = cov_whole = None
        if coverage and cfg.coverage_weight > 0 and step % cfg.coverage_every == 0:
            cov_whole = coverage[int(rng.integers(len(coverage)))]
            cov = cov_whole.cropped(*crop_window(cov_whole.width, cov_whole.height, cfg.crop, rng))
        yield step, frame, cam, image, mask, cov, cov_whole


def _coast(optimizers: list[Adam]) -> None:
    """A step without gradient: Adam's momentum still moves the splats, as in a dense fit."""
    for opt in optimizers:
        opt.step(torch.zeros_like(opt.value))


def _fit_selective(g0: Gaussians, mask: torch.Tensor, frames: list[Frame], cfg: FitConfig, lrs: dict[str, float],
                   extent: float, coverage, rng, report: FitReport, progress,
                   bounds: Bounds | None = None) -> Gaussians:
    """The fit without densification: the frozen splats leave the optimiser and are drawn as
    fixed splats (no autograd); each step differentiates only the trainable splats that
    reach its frame (or crop). A step's render costs what it draws; Adam steps every
    trainable splat (momentum carries the ones a crop left out, as in a whole-frame fit)."""
    train_idx = torch.nonzero(mask).squeeze(1)
    frozen, live = g0.select(~mask), g0.select(train_idx)
    if len(live) == 0:
        return g0
    values = {k: getattr(live, k).detach().clone() for k in lrs}  # Adam updates these in place
    optimizers = {k: Adam(values[k], lr, eps=1e-15) for k, lr in lrs.items()}  # INRIA's epsilon
    floor = live.log_scales.min(-1).values + (np.log(cfg.scale_floor) if cfg.scale_floor else -1e9)
    frozen_seen: dict[int, Gaussians] = {}  # camera -> the frozen splats it sees (they never move)

    def fixed_for(whole: Camera) -> Gaussians:
        if id(whole) not in frozen_seen:
            frozen_seen[id(whole)] = frozen.select(visible(frozen, whole))
        return frozen_seen[id(whole)]

    gen = torch.Generator().manual_seed(cfg.seed)
    bg = torch.tensor(cfg.background, dtype=torch.float32)
    for step, frame, cam, image, frame_mask, cov, cov_whole in _step_targets(frames, cfg, coverage, rng):
        if cfg.random_background:
            bg = torch.rand(3, generator=gen)
        current = Gaussians(provenance=live.provenance, **values)
        rows = visible(current, cam)
        cov_rows = visible(current, cov) if cov is not None else None
        if cov_rows is not None:
            rows = torch.unique(torch.cat([rows, cov_rows]))
        if len(rows) == 0:  # no trainable splat reaches this frame: its render teaches nothing
            _coast(list(optimizers.values()))
            if progress is not None:
                progress(step + 1, cfg.steps, report.losses[-1] if report.losses else 0.0)
            continue
        leaves = {k: v[rows].clone().requires_grad_(True) for k, v in values.items()}
        part = Gaussians(provenance=live.provenance[rows], **leaves)
        out = render(part, cam, bg, backend=cfg.backend, fixed=fixed_for(frame.camera))
        loss = image_loss(out.rgb, image, frame_mask, cfg)
        if cov is not None:
            in_cov = torch.searchsorted(rows, cov_rows)
            alpha = render(part.select(in_cov), cov, bg, backend=cfg.backend, fixed=fixed_for(cov_whole)).alpha
            loss = loss + cfg.coverage_weight * (1.0 - alpha).mean()
        if cfg.scale_reg > 0:  # a mean over every splat (the others are constants here)
            loss = loss + cfg.scale_reg * leaves["log_scales"].exp().amax(-1).sum() / len(g0) / extent
        report.losses.append(float(loss.detach()))
        if progress is not None:
            progress(step + 1, cfg.steps, report.losses[-1])
        if not loss.requires_grad:
            _coast(list(optimizers.values()))
            continue
        loss.backward()
        for k, leaf in leaves.items():
            grad = torch.zeros_like(values[k])
            if leaf.grad is not None:
                grad[rows] = leaf.grad
            optimizers[k].step(grad)
        if cfg.scale_floor:
            with torch.no_grad():
                values["log_scales"].copy_(torch.maximum(values["log_scales"], floor[:, None]))
        if bounds is not None:
            bounds.apply_(values["means"], values["log_scales"], train_idx)
        if cfg.colour_range:
            keep_colours_in_range(values["sh"])
    tensors = g0.tensors()  # the trainable splats go back to their places among the frozen ones
    for k, v in values.items():
        tensors[k][train_idx] = v
    return Gaussians(**tensors)


def _fit_densifying(g0: Gaussians, mask: torch.Tensor, frames: list[Frame], cfg: FitConfig, lrs: dict[str, float],
                    extent: float, coverage, rng, report: FitReport, progress) -> Gaussians:
    """The fit with gsplat's DefaultStrategy: every splat is a parameter (densification
    needs every screen gradient, in its own order), frozen ones get zero gradients."""
    from gsplat.strategy import DefaultStrategy

    names = {"means": "means", "log_scales": "scales", "quats": "quats", "opacity_logits": "opacities", "sh": "sh"}
    params = torch.nn.ParameterDict({names[k]: torch.nn.Parameter(getattr(g0, k)) for k in lrs})
    # carried along so densification keeps them in step; never optimised
    params["provenance"] = torch.nn.Parameter(g0.provenance, requires_grad=False)
    params["trainable"] = torch.nn.Parameter(mask, requires_grad=False)
    # a splat made for one pixel that thins out opens cracks in every other view
    params["scale_floor"] = torch.nn.Parameter(
        g0.log_scales.min(-1).values + (np.log(cfg.scale_floor) if cfg.scale_floor else -1e9), requires_grad=False)
    optimizers = {names[k]: torch.optim.Adam([params[names[k]]], lr=lr, eps=1e-15) for k, lr in lrs.items()}
    strategy = DefaultStrategy(
        refine_start_iter=cfg.densify_start,
        refine_stop_iter=cfg.densify_stop,
        refine_every=cfg.densify_every,
        reset_every=10**9,  # an opacity reset would also hit frozen content
        verbose=False,
    )
    strategy.check_sanity(params, optimizers)
    state = strategy.initialize_state(scene_scale=extent)

    gen = torch.Generator().manual_seed(cfg.seed)
    bg = torch.tensor(cfg.background, dtype=torch.float32)
    for step, frame, cam, image, frame_mask, cov, _ in _step_targets(frames, cfg, coverage, rng):
        if cfg.random_background:
            bg = torch.rand(3, generator=gen)
        g = Gaussians(means=params["means"], log_scales=params["scales"], quats=params["quats"],
                      opacity_logits=params["opacities"], sh=params["sh"], provenance=params["provenance"])
        out = render(g, cam, bg, backend=cfg.backend)
        loss = image_loss(out.rgb, image, frame_mask, cfg)
        if cov is not None:
            loss = loss + cfg.coverage_weight * (1.0 - render(g, cov, bg, backend=cfg.backend).alpha).mean()
        if cfg.scale_reg > 0:
            loss = loss + cfg.scale_reg * params["scales"].exp().amax(-1).mean() / extent
        strategy.step_pre_backward(params, optimizers, state, step, out.meta)
        for opt in optimizers.values():
            opt.zero_grad(set_to_none=True)
        loss.backward()
        frozen = ~params["trainable"].data
        if frozen.any():
            for k in names.values():
                if params[k].grad is not None:
                    params[k].grad[frozen] = 0.0
            m2d = out.meta.get("means2d")
            if m2d is not None and m2d.grad is not None:
                m2d.grad[:, frozen] = 0.0  # frozen content is never densified
        for opt in optimizers.values():
            opt.step()
        if cfg.scale_floor:
            with torch.no_grad():
                params["scales"].data = torch.maximum(params["scales"].data, params["scale_floor"].data[:, None])
        if cfg.colour_range:  # the trainable splats' only: frozen content stays exactly as it was
            live = params["trainable"].data
            params["sh"].data[live] = keep_colours_in_range(params["sh"].data[live])
        strategy.step_post_backward(params, optimizers, state, step, out.meta, packed=False)
        report.losses.append(float(loss.detach()))
        if progress is not None:
            progress(step + 1, cfg.steps, report.losses[-1])
    return Gaussians(means=params["means"].detach().clone(), log_scales=params["scales"].detach().clone(),
                     quats=params["quats"].detach().clone(), opacity_logits=params["opacities"].detach().clone(),
                     sh=params["sh"].detach().clone(), provenance=params["provenance"].detach().clone())
