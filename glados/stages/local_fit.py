"""Fitting a few new splats where they are, not the whole scene.

A fill that adds a few hundred splats to a view changes nothing but the pixels they
cover. Fitting them over the whole scene at full size costs as much as fitting every
splat; here the new splats are fitted in the crop of the view they cover, against the
crop's target, with the scene's splats that reach into the crop frozen in front of or
behind them. The cost follows the size of the fill.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from ..camera import Camera
from ..fitting.fit import FitConfig, Frame, fit
from ..render.conventions import NEAR
from ..splats import Gaussians

__all__ = ["crop_box", "crop_boxes", "reaching_into", "fit_in_crop"]

SIGMAS = 3.0  # a splat's footprint on screen: this many standard deviations


def crop_box(mask: np.ndarray, pad: int = 8, min_size: int = 16) -> tuple[int, int, int, int] | None:
    """(x0, y0, width, height) of the mask's bounding box grown by ``pad`` and to at least
    ``min_size`` a side (SSIM's window needs room), inside the image; None for an empty mask."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return None
    H, W = mask.shape

    def span(lo: int, hi: int, size: int) -> tuple[int, int]:
        lo, hi = max(0, lo - pad), min(size, hi + 1 + pad)
        want = min(size, min_size)
        if hi - lo < want:
            lo = min(max(0, (lo + hi) // 2 - want // 2), size - want)
            hi = lo + want
        return lo, hi

    x0, x1 = span(int(xs.min()), int(xs.max()), W)
    y0, y1 = span(int(ys.min()), int(ys.max()), H)
    return x0, y0, x1 - x0, y1 - y0


def reaching_into(g: Gaussians, cam: Camera) -> torch.Tensor:
    """[N] bool: the splats in front of ``cam`` whose footprint can reach its image."""
    if len(g) == 0:
        return torch.zeros(0, dtype=torch.bool)
    means = g.means.detach().numpy().astype(np.float64)
    uv, z = cam.project(means)
    radius = SIGMAS * g.log_scales.detach().exp().amax(-1).numpy() * max(cam.fx, cam.fy) / np.maximum(z, 1e-9)
    # a comparison with NaN (a splat on the camera's plane) is false: such a splat is left out
    with np.errstate(invalid="ignore"):
        inside = ((z > NEAR) & (uv[:, 0] + radius >= 0) & (uv[:, 0] - radius <= cam.width)
                  & (uv[:, 1] + radius >= 0) & (uv[:, 1] - radius <= cam.height))
    return torch.from_numpy(inside)


def crop_boxes(mask: np.ndarray, pad: int = 8, min_size: int = 16, max_boxes: int = 4) -> list[tuple[int, int, int, int]]:
    """Boxes around the mask's pieces (pieces closer than ``pad`` share one): a fill along
    two edges of a view is two thin strips, not the whole view. The ``max_boxes`` largest
    pieces get their own box; the rest share one box around them."""
    import cv2

    if not mask.any():
        return []
    grown = cv2.dilate(mask.astype(np.uint8), np.ones((2 * pad + 1, 2 * pad + 1), np.uint8))
    n, labels = cv2.connectedComponents(grown, connectivity=8)
    pieces = [(labels == k) & mask for k in range(1, n)]
    pieces = sorted((p for p in pieces if p.any()), key=lambda p: -int(p.sum()))
    if len(pieces) > max_boxes:
        pieces = pieces[: max_boxes - 1] + [np.logical_or.reduce(pieces[max_boxes - 1:])]
    return [box for p in pieces if (box := crop_box(p, pad, min_size)) is not None]


def fit_in_crop(scene: Gaussians, new: Gaussians, camera: Camera, target: torch.Tensor, mask: np.ndarray,
                cfg: FitConfig, extent: float) -> Gaussians:
    """``new`` fitted to ``target`` [H,W,3] on ``mask`` [H,W] (``camera``'s pixels), in the
    crops the mask covers (up to four, ``cfg.steps`` steps among them), with the splats of
    ``scene`` that reach into them frozen."""
    boxes = crop_boxes(mask)
    if not boxes or len(new) == 0 or cfg.steps <= 0:
        return new.clone()
    frames, reach = [], torch.zeros(len(scene), dtype=torch.bool)
    for x0, y0, w, h in boxes:
        cam = camera.cropped(x0, y0, w, h)
        reach |= reaching_into(scene, cam)
        frames.append(Frame(target[y0:y0 + h, x0:x0 + w].contiguous(), cam,
                            mask=torch.from_numpy(np.ascontiguousarray(mask[y0:y0 + h, x0:x0 + w])),
                            name=f"crop {x0},{y0}"))
    context = scene.select(reach)
    both = Gaussians.concat([context, new])
    trainable = torch.zeros(len(both), dtype=torch.bool)
    trainable[len(context):] = True
    # densification would reorder the splats; a few hundred new ones do not need it. The crops
    # share the steps (in turn): a fill in four pieces costs what one in a piece does.
    local = dataclasses.replace(cfg, densify=False, steps=max(cfg.steps, 2 * len(frames)))
    fitted, _ = fit(both, frames, local, trainable=trainable, extent=extent)
    return fitted.select(torch.arange(len(context), len(both)))
