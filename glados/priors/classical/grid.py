"""Classical joint inpainting of a 2x2 grid whose photo cells stay untouched.

The grid holds two rendered views with holes and the two ground-truth photos; one
PatchMatch fill over the whole grid draws its patches from every cell, the photos
included (NeRFiller's point: the real photos ground the fill). Only masked pixels of
the rendered cells change; the photo cells come back bit-identical.
"""

from __future__ import annotations

import numpy as np
import torch

from ...io.pixels import to_uint8
from ..base import GridInpainter
from .inpaint import fill_holes

__all__ = ["ClassicalGridInpainter", "assemble_grid", "split_grid"]


def assemble_grid(cells: list[np.ndarray]) -> np.ndarray:
    """Four equal-size cells -> [[c0, c1], [c2, c3]]."""
    if len(cells) != 4 or len({c.shape for c in cells}) != 1:
        raise ValueError("a grid needs four cells of one size")
    return np.concatenate([np.concatenate(cells[:2], 1), np.concatenate(cells[2:], 1)], 0)


def split_grid(grid: np.ndarray) -> list[np.ndarray]:
    h, w = grid.shape[0] // 2, grid.shape[1] // 2
    return [grid[:h, :w], grid[:h, w:], grid[h:, :w], grid[h:, w:]]


class ClassicalGridInpainter(GridInpainter):
    def __init__(self, patch_size: int = 3):
        self.patch_size = patch_size

    def inpaint_grid(self, cells, masks, prompt, strength, seed) -> list[torch.Tensor]:
        imgs = [to_uint8(c) for c in cells]
        holes = [m.detach().cpu().numpy().astype(bool) if isinstance(m, torch.Tensor) else np.asarray(m, bool)
                 for m in masks]
        grid = assemble_grid(imgs)
        hole = assemble_grid([h[..., None] for h in holes])[..., 0]
        filled = split_grid(fill_holes(grid, hole, patch_size=self.patch_size, seed=seed))
        out = []
        for cell, new, h in zip(cells, filled, holes):
            cell = cell.detach().cpu().float()
            if not h.any():
                out.append(cell)  # untouched cells (the photos) come back exactly
                continue
            painted = torch.from_numpy(new.astype(np.float32) / 255.0)
            out.append(torch.where(torch.from_numpy(h)[..., None], painted, cell))
        return out
