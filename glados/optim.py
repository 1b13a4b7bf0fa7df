"""Fitting Gaussians to frames: Adam with per-group learning rates, smooth-L1 + SSIM.

``fit(gaussians, frames, cfg)`` returns new Gaussians; the input is not modified. A
per-Gaussian ``trainable`` mask freezes content (observed Gaussians, when asked), and
gsplat's pure-torch ``DefaultStrategy`` densifies and prunes when enabled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import torch
import torch.nn.functional as F

from .camera import Camera
from .render import render
from .setting import setting
from .splats import Gaussians

__all__ = ["Frame", "FitConfig", "FitReport", "fit", "image_loss", "ssim"]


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
class FitConfig:
    steps: int = setting(256, "steps (each stage sets its own)")
    lr_means: float = setting(1e-4, "learning rate of the means")
    lr_colour: float = setting(5e-4, "learning rate of the SH colours")
    lr_scales: float = setting(5e-3, "learning rate of the log-scales")
    lr_opacity: float = setting(5e-2, "learning rate of the opacity logits")
    lr_rotation: float = setting(1e-3, "learning rate of the quaternions")
    lr_means_relative: bool = setting(True, "multiply lr_means by the scene extent (INRIA's habit)")
    ssim_weight: float = setting(0.2, "weight of 1 - SSIM in the photometric loss")
    smooth_l1_beta: float = setting(0.01, "beta of the smooth L1 term")
    scale_reg: float = setting(1e-3, "weight of the mean largest scale / scene extent")
    background: tuple[float, float, float] = setting((0.0, 0.0, 0.0), "background when not random")
    # photos are opaque everywhere, and a fixed background lets the fit trade coverage
    # for brighter colours
    random_background: bool = setting(True, "a new random background each step")
    densify: bool = setting(False, "densify and prune with gsplat's default strategy")
    densify_start: int = setting(50, "first densification step")
    densify_every: int = setting(50, "densify every this many steps")
    densify_stop: int = setting(10_000, "last densification step")
    seed: int = setting(0, "seed of the fit's random backgrounds (each stage sets its own)")
    backend: str | None = setting(None, "render backend (set from render_backend)")
    scale_floor: float | None = setting(None, "no axis may shrink below this fraction of its size at the start")
    coverage_weight: float = setting(0.3, "weight of the coverage loss on the coverage cameras")
    coverage_every: int = setting(4, "a coverage render every this many steps")


@dataclass
class FitReport:
    losses: list[float] = field(default_factory=list)
    steps: int = 0
    n_before: int = 0
    n_after: int = 0


def ssim_map(a: torch.Tensor, b: torch.Tensor, window: int = 11) -> torch.Tensor:
    """Per-pixel SSIM [H,W] of two [H,W,3] images in [0,1] (kornia, Gaussian window)."""
    from kornia.metrics import ssim as kornia_ssim

    m = kornia_ssim(a.permute(2, 0, 1)[None], b.permute(2, 0, 1)[None], window, max_val=1.0)
    return m[0].mean(0)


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


def fit(
    gaussians: Gaussians,
    frames: list[Frame],
    cfg: FitConfig | None = None,
    *,
    trainable: torch.Tensor | None = None,
    progress: Callable[[int, int, float], None] | None = None,
    coverage: list[Camera] | None = None,
    extent: float | None = None,
) -> tuple[Gaussians, FitReport]:
    """Optimise ``gaussians`` so their renders match ``frames``.

    ``trainable`` [N] bool: Gaussians where it is false keep every parameter exactly.
    ``progress(step, total, loss)`` is called after every step.
    ``coverage``: cameras with no image, where the scene should be opaque; every few
    steps one of them adds ``coverage_weight * mean(1 - alpha)``, which closes the cracks
    between splats that no supervised view sees.
    ``extent``: the scene's length scale (learning rate of the means, scale penalty) when
    the frames alone do not show it (a fit of a few new splats in one crop).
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
    params = torch.nn.ParameterDict(
        {
            "means": torch.nn.Parameter(g0.means),
            "scales": torch.nn.Parameter(g0.log_scales),
            "quats": torch.nn.Parameter(g0.quats),
            "opacities": torch.nn.Parameter(g0.opacity_logits),
            "sh": torch.nn.Parameter(g0.sh),
            # carried along so densification keeps them in step; never optimised
            "provenance": torch.nn.Parameter(g0.provenance, requires_grad=False),
            "trainable": torch.nn.Parameter(mask, requires_grad=False),
            # a splat made for one pixel that thins out opens cracks in every other view
            "scale_floor": torch.nn.Parameter(
                g0.log_scales.min(-1).values + (np.log(cfg.scale_floor) if cfg.scale_floor else -1e9),
                requires_grad=False),
        }
    )
    lr_means = cfg.lr_means * (extent if cfg.lr_means_relative else 1.0)
    lrs = {
        "means": lr_means,
        "scales": cfg.lr_scales,
        "quats": cfg.lr_rotation,
        "opacities": cfg.lr_opacity,
        "sh": cfg.lr_colour,
    }
    optimizers = {k: torch.optim.Adam([params[k]], lr=lr, eps=1e-15) for k, lr in lrs.items()}

    strategy = state = None
    if cfg.densify:
        from gsplat.strategy import DefaultStrategy

        strategy = DefaultStrategy(
            refine_start_iter=cfg.densify_start,
            refine_stop_iter=cfg.densify_stop,
            refine_every=cfg.densify_every,
            reset_every=10**9,  # an opacity reset would also hit frozen content
            verbose=False,
        )
        strategy.check_sanity(params, optimizers)
        state = strategy.initialize_state(scene_scale=extent)

    bg = torch.tensor(cfg.background, dtype=torch.float32)
    gen = torch.Generator().manual_seed(cfg.seed)
    schedule = _schedule(frames, cfg.steps, rng)
    for step, fi in enumerate(schedule):
        frame = frames[fi]
        if cfg.random_background:
            bg = torch.rand(3, generator=gen)
        g = Gaussians(
            means=params["means"], log_scales=params["scales"], quats=params["quats"],
            opacity_logits=params["opacities"], sh=params["sh"], provenance=params["provenance"],
        )
        out = render(g, frame.camera, bg, backend=cfg.backend)
        loss = image_loss(out.rgb, frame.image, frame.mask, cfg)
        if coverage and cfg.coverage_weight > 0 and step % cfg.coverage_every == 0:
            cov_cam = coverage[int(rng.integers(len(coverage)))]
            loss = loss + cfg.coverage_weight * (1.0 - render(g, cov_cam, bg, backend=cfg.backend).alpha).mean()
        if cfg.scale_reg > 0:
            loss = loss + cfg.scale_reg * params["scales"].exp().amax(-1).mean() / extent
        if strategy is not None:
            strategy.step_pre_backward(params, optimizers, state, step, out.meta)
        for opt in optimizers.values():
            opt.zero_grad(set_to_none=True)
        loss.backward()
        frozen = ~params["trainable"].data
        if frozen.any():
            for k in lrs:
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
        if strategy is not None:
            strategy.step_post_backward(params, optimizers, state, step, out.meta, packed=False)
        report.losses.append(float(loss.detach()))
        if progress is not None:
            progress(step + 1, cfg.steps, report.losses[-1])

    report.steps = cfg.steps
    result = Gaussians(
        means=params["means"].detach().clone(),
        log_scales=params["scales"].detach().clone(),
        quats=params["quats"].detach().clone(),
        opacity_logits=params["opacities"].detach().clone(),
        sh=params["sh"].detach().clone(),
        provenance=params["provenance"].detach().clone(),
    )
    report.n_after = len(result)
    if math.isnan(report.losses[-1]):
        raise FloatingPointError("fitting diverged (loss is NaN); try lower learning rates")
    return result, report
