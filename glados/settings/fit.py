"""The settings of a fit (``glados.fitting.fit.fit``), apart from the fit itself: the config, the CLI
and the session list read them without importing torch."""

from __future__ import annotations

from dataclasses import dataclass

from .fields import setting

__all__ = ["FitConfig"]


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
    # .splat, SPZ and Spark's packed splats hold a colour in 8 bits and clip it at 1
    colour_range: bool = setting(True, "keep every splat's base (DC) colour within [0, 1] after each "
                                       "step, so 8-bit web formats draw the scene as the .ply does")
    coverage_weight: float = setting(0.3, "weight of the coverage loss on the coverage cameras")
    coverage_every: int = setting(4, "a coverage render every this many steps")
    crop: int | None = setting(None, "each step fits a random crop of its frame with this long side "
                                     "(none: the whole frame); the cost of a step follows the crop")
