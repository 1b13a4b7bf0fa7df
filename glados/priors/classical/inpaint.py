"""Classical inpainting: PatchMatch for holes, ``cv2.inpaint`` for hairline seams.

``fill_holes`` is the shared routine of the classical anchor generator, inpainter and
grid inpainter. PatchMatch (pypatchmatch) is deterministic for a given input, so a
seed-dependent +-1 dither of the known pixels steers it to another fill; the dither
never reaches the output (only hole pixels are replaced).
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from ...io.pixels import to_uint8
from ..base import Inpainter

__all__ = ["fill_holes", "fill_holes_at", "ClassicalInpainter", "THIN_SEAM_PX"]

THIN_SEAM_PX = 2.0  # holes no thicker than this (distance to known pixels) are seams


def _patchmatch(img: np.ndarray, hole: np.ndarray, patch_size: int, global_mask: np.ndarray | None) -> np.ndarray:
    from patchmatch import patch_match

    kwargs = {"patch_size": patch_size}
    if global_mask is not None:
        kwargs["global_mask"] = global_mask.astype(np.uint8)
    return patch_match.inpaint(img, hole.astype(np.uint8), **kwargs)


def fill_holes(
    image: np.ndarray,
    hole: np.ndarray,
    *,
    patch_size: int = 3,
    seed: int = 0,
    source_exclude: np.ndarray | None = None,
) -> np.ndarray:
    """Fill ``hole`` (bool [H,W]) of a uint8 RGB ``image``; other pixels are returned unchanged.

    ``source_exclude``: pixels PatchMatch may not copy from (they are kept as they are).
    """
    hole = hole.astype(bool)
    out = image.copy()
    if not hole.any():
        return out
    known = ~hole if source_exclude is None else ~hole & ~source_exclude.astype(bool)
    if not known.any():
        out[hole] = 128
        return out
    # 1) hairline seams: thin hole pixels next to known ones
    dist = cv2.distanceTransform(hole.astype(np.uint8), cv2.DIST_L2, 3)
    n, labels = cv2.connectedComponents(hole.astype(np.uint8), connectivity=8)
    thickness = np.zeros(n, np.float32)
    np.maximum.at(thickness, labels[hole], dist[hole])
    thin = hole & (thickness[labels] <= THIN_SEAM_PX)
    if thin.any():
        seam_fill = cv2.inpaint(cv2.cvtColor(out, cv2.COLOR_RGB2BGR), thin.astype(np.uint8), 3, cv2.INPAINT_NS)
        out[thin] = cv2.cvtColor(seam_fill, cv2.COLOR_BGR2RGB)[thin]
    big = hole & ~thin
    if not big.any():
        return out
    # 2) real holes: PatchMatch, steered by a seeded dither of the known pixels
    rng = np.random.default_rng(seed)
    dithered = np.clip(out.astype(np.int16) + rng.integers(-1, 2, out.shape, dtype=np.int16), 0, 255).astype(np.uint8)
    if seed == 0:
        dithered = out
    filled = _patchmatch(dithered, big, patch_size, source_exclude)
    out[big] = filled[big]
    return out


def fill_holes_at(image: np.ndarray, hole: np.ndarray, long_side: int, **kwargs) -> np.ndarray:
    """``fill_holes`` computed at most ``long_side`` pixels on the long side and brought back
    up for the hole pixels only: the known pixels keep their full resolution. PatchMatch's
    time grows with the hole's area, and a fill is only ever shown at the scene's size."""
    h, w = hole.shape
    scale = long_side / max(h, w)
    if scale >= 1.0:
        return fill_holes(image, hole, **kwargs)
    size = (max(8, round(w * scale)), max(8, round(h * scale)))
    small = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    small_hole = cv2.resize(hole.astype(np.float32), size, interpolation=cv2.INTER_AREA) > 0
    up = cv2.resize(fill_holes(small, small_hole, **kwargs), (w, h), interpolation=cv2.INTER_LINEAR)
    out = image.copy()
    out[hole] = up[hole]
    return out


class ClassicalInpainter(Inpainter):
    """PatchMatch + cv2.inpaint; the prompt is ignored (no language model)."""

    def __init__(self, patch_size: int = 3):
        self.patch_size = patch_size

    def inpaint(self, image: torch.Tensor, mask: torch.Tensor, prompt: str = "", seed: int = 0) -> torch.Tensor:
        img = to_uint8(image)
        m = mask.detach().cpu().numpy().astype(bool) if isinstance(mask, torch.Tensor) else np.asarray(mask, bool)
        out = fill_holes(img, m, patch_size=self.patch_size, seed=seed)
        result = torch.from_numpy(out.astype(np.float32) / 255.0)
        # keep the untouched pixels bit-identical to the float input
        keep = torch.from_numpy(~m)
        return torch.where(keep[..., None], image.detach().cpu().float(), result)
