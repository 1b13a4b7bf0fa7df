"""Photo fits that keep the geometry: each photo's splats stay on the ray they were made on.

A photo fit is free to buy PSNR at the photos by moving splats anywhere that looks right from
one camera: off the surface along the ray (invisible from the photo, a tear from anywhere else),
across it (a smear), or by growing them. Seen from its own photo a splat needs none of that, so
``SplatBounds`` holds each of the photos' splats near the ray from its photo's centre through where
it started: depth within a relative ``along`` of its start, at most ``across`` (an angle, about a
pixel of its photo) off that ray, and no axis more than ``grow`` times its largest at the start.
The other splats (anchors', generated ones) stay free. Fits apply the bounds after every step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ..camera import Camera
from ..splats import Gaussians, Provenance

__all__ = ["SplatBounds", "photo_bounds"]


@dataclass
class SplatBounds:
    start: torch.Tensor          # [N,3] means at the start of the fit
    centre: torch.Tensor         # [N,3] centre of the camera each is held to (its photo's)
    along: torch.Tensor          # [N] how far its depth may move, relative to it (inf: free)
    across: torch.Tensor         # [N] how far off its ray, relative to its depth (inf: free)
    max_log_scale: torch.Tensor  # [N] no log-scale above this (inf: free)

    def __len__(self) -> int:
        return len(self.start)

    def select(self, keep: torch.Tensor) -> "SplatBounds":
        return SplatBounds(self.start[keep], self.centre[keep], self.along[keep], self.across[keep],
                           self.max_log_scale[keep])

    @torch.no_grad()
    def apply_(self, means: torch.Tensor, log_scales: torch.Tensor, rows: torch.Tensor | None = None) -> None:
        """Move ``means`` and ``log_scales`` (rows ``rows`` of these bounds; all: None) back within
        the bounds, in place."""
        b = self if rows is None else self.select(rows)
        bounded = torch.isfinite(b.along)
        if not bool(bounded.any()):
            return
        idx = torch.nonzero(bounded).squeeze(1)
        c, s = b.centre[idx], b.start[idx]
        ray = s - c
        d0 = ray.norm(dim=-1).clamp_min(1e-12)
        u = ray / d0[:, None]
        v = means[idx] - c
        depth = (v * u).sum(-1)
        depth = torch.minimum(torch.maximum(depth, d0 * (1 - b.along[idx])), d0 * (1 + b.along[idx]))
        off = v - (v * u).sum(-1, keepdim=True) * u
        limit = b.across[idx] * depth
        shrink = torch.clamp(limit / off.norm(dim=-1).clamp_min(1e-12), max=1.0)
        means[idx] = c + depth[:, None] * u + off * shrink[:, None]
        log_scales[idx] = torch.minimum(log_scales[idx], b.max_log_scale[idx][:, None])


def photo_bounds(g: Gaussians, photo_cameras: list[Camera], along: float, across_px: float = 1.0,
                 grow: float = 2.0) -> SplatBounds | None:
    """Bounds for ``g``'s photo splats (provenance ``observed(i)``: photo i's camera); None when
    ``along`` is 0 (the fits are free)."""
    if along <= 0:
        return None
    n = len(g)
    inf = torch.full((n,), math.inf)
    centre = torch.zeros(n, 3)
    along_t, across_t = inf.clone(), inf.clone()
    own = Provenance.is_observed(g.provenance)
    for i, cam in enumerate(photo_cameras):
        mine = own & (g.provenance == Provenance.observed(i))
        centre[mine] = torch.tensor(cam.center, dtype=torch.float32)
        along_t[mine] = along
        across_t[mine] = across_px / float(min(cam.K[0, 0], cam.K[1, 1]))  # a pixel's angle
    start_scale = g.log_scales.detach().amax(-1)
    max_log = torch.where(torch.isfinite(along_t), start_scale + math.log(grow), inf)
    return SplatBounds(g.means.detach().clone(), centre, along_t, across_t, max_log)
