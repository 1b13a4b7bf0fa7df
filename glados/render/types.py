"""Plain result types of the renderer."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch


@dataclass
class RasterResult:
    """What a backend returns: images for one camera plus what densification needs."""

    rgb: torch.Tensor        # [H,W,3], background composited
    alpha: torch.Tensor      # [H,W]
    depth_acc: torch.Tensor  # [H,W] sum of w_i z_i
    means2d: torch.Tensor    # [1,N,2] the screen positions the compositor consumed
    radii: torch.Tensor      # [1,N,2] int32


@dataclass
class RenderOutput:
    rgb: torch.Tensor    # [H,W,3]
    alpha: torch.Tensor  # [H,W]
    depth: torch.Tensor  # [H,W] expected z-depth (0 where nothing is seen)
    meta: dict = field(default_factory=dict)

    def straight_rgb(self) -> torch.Tensor:
        """The colour of what is seen, un-premultiplied by the alpha (on a black
        background ``rgb`` is colour x alpha), in [0, 1]: what a view looks like where the
        scene is thin, for filling or comparing it."""
        return (self.rgb / self.alpha.clamp_min(1e-6)[..., None]).clamp(0, 1)
