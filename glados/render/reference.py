"""Pure-PyTorch reference compositor (tests and benchmarks only).

Same conventions as the CPU kernels, written the obvious way with autograd: bin by
tile with one sort, then for each tile evaluate every pixel against every Gaussian
of its list. Slow and memory-hungry by design of autograd, which is why it is not a
backend the app uses.
"""

from __future__ import annotations

import torch

from . import conventions as cv
from .projection import distances_from_camera, project
from .types import RasterResult


def _bin(means2d: torch.Tensor, radii: torch.Tensor, depths: torch.Tensor, tiles_x: int, tiles_y: int):
    """Gaussian ids of each tile, front to back: (tile_ids_sorted, gauss_ids_sorted)."""
    with torch.no_grad():
        vis = (radii[:, 0] > 0) & (radii[:, 1] > 0)
        ids = torch.nonzero(vis).squeeze(1)
        m = means2d[ids].detach()
        r = radii[ids].to(m.dtype)
        x0 = torch.floor((m[:, 0] - r[:, 0]) / cv.TILE).clamp(0, tiles_x).long()
        x1 = torch.ceil((m[:, 0] + r[:, 0]) / cv.TILE).clamp(0, tiles_x).long()
        y0 = torch.floor((m[:, 1] - r[:, 1]) / cv.TILE).clamp(0, tiles_y).long()
        y1 = torch.ceil((m[:, 1] + r[:, 1]) / cv.TILE).clamp(0, tiles_y).long()
        w = (x1 - x0).clamp_min(0)
        n_per = w * (y1 - y0).clamp_min(0)
        gauss_t = torch.repeat_interleave(ids, n_per)
        first = torch.repeat_interleave(torch.cumsum(n_per, 0) - n_per, n_per)
        local = torch.arange(gauss_t.numel()) - first
        wr = torch.repeat_interleave(w, n_per).clamp_min(1)
        tiles_t = (torch.repeat_interleave(y0, n_per) + local // wr) * tiles_x + torch.repeat_interleave(x0, n_per) + local % wr
        order = torch.argsort(depths.detach()[gauss_t], stable=True)
        tiles_t, gauss_t = tiles_t[order], gauss_t[order]
        order = torch.argsort(tiles_t, stable=True)
        return tiles_t[order], gauss_t[order]


def composite(means2d, conics, opacities, colors, depths, radii, width, height, background, order_keys=None):
    tiles_x = (width + cv.TILE - 1) // cv.TILE
    tiles_y = (height + cv.TILE - 1) // cv.TILE
    tile_ids, gauss_ids = _bin(means2d, radii, depths if order_keys is None else order_keys, tiles_x, tiles_y)
    feats = torch.cat([colors, depths[:, None]], dim=-1)  # [N,4]
    rows = []
    counts = torch.bincount(tile_ids, minlength=tiles_x * tiles_y).tolist()
    start = 0
    for tile in range(tiles_x * tiles_y):
        ty, tx = divmod(tile, tiles_x)
        y0, x0 = ty * cv.TILE, tx * cv.TILE
        y1, x1 = min(y0 + cv.TILE, height), min(x0 + cv.TILE, width)
        g = gauss_ids[start:start + counts[tile]]
        start += counts[tile]
        if g.numel() == 0:
            rows.append((y0, y1, x0, x1, None, None))
            continue
        yy, xx = torch.meshgrid(
            torch.arange(y0, y1, dtype=colors.dtype) + cv.PIXEL_OFFSET,
            torch.arange(x0, x1, dtype=colors.dtype) + cv.PIXEL_OFFSET,
            indexing="ij",
        )
        px, py = xx.reshape(-1, 1), yy.reshape(-1, 1)  # [P,1]
        dx = means2d[g, 0][None] - px                   # [P,G]
        dy = means2d[g, 1][None] - py
        a, b, c = conics[g, 0][None], conics[g, 1][None], conics[g, 2][None]
        sigma = 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy
        alpha = torch.clamp(opacities[g][None] * torch.exp(-sigma), max=cv.ALPHA_MAX)
        keep = (sigma >= 0) & (alpha >= cv.ALPHA_MIN)
        alpha = torch.where(keep, alpha, torch.zeros_like(alpha))
        with torch.no_grad():
            # A pixel stops before the Gaussian that would take T to T_MIN or below.
            alive = torch.cumprod(1 - alpha, dim=1) > cv.T_MIN
            alive = torch.cumprod(alive.to(alpha.dtype), dim=1).bool()
        alpha = torch.where(alive, alpha, torch.zeros_like(alpha))
        one_minus = 1 - alpha
        T_incl = torch.cumprod(one_minus, dim=1)
        T_excl = torch.cat([torch.ones_like(T_incl[:, :1]), T_incl[:, :-1]], dim=1)
        w = alpha * T_excl
        acc = w @ feats[g]                               # [P,4]
        rows.append((y0, y1, x0, x1, acc, T_incl[:, -1]))
    # assemble without in-place writes on tensors autograd needs
    tiles_rgb, tiles_T = [], []
    for (y0, y1, x0, x1, acc, Tf) in rows:
        h, w_ = y1 - y0, x1 - x0
        if acc is None:
            acc = torch.zeros(h * w_, 4, dtype=colors.dtype)
            Tf = torch.ones(h * w_, dtype=colors.dtype)
        tiles_rgb.append(acc.reshape(h, w_, 4))
        tiles_T.append(Tf.reshape(h, w_))
    out = torch.cat([torch.cat(tiles_rgb[r * tiles_x:(r + 1) * tiles_x], dim=1) for r in range(tiles_y)], dim=0)
    out_T = torch.cat([torch.cat(tiles_T[r * tiles_x:(r + 1) * tiles_x], dim=1) for r in range(tiles_y)], dim=0)
    rgb = out[..., :3] + out_T[..., None] * background
    return rgb, out[..., 3], 1 - out_T


def rasterize(means, quats, scales, opacities, colors, viewmat, K, width, height, background,
              radial_order: bool = False) -> RasterResult:
    """``radial_order``: front to back by distance from the camera (Spark's default), not camera z."""
    proj = project(means, quats, scales, opacities, viewmat, K, width, height)
    keys = distances_from_camera(means.detach(), viewmat) if radial_order else None
    rgb, depth_acc, alpha = composite(
        proj.means2d, proj.conics, opacities, colors, proj.depths, proj.radii, width, height, background, keys
    )
    return RasterResult(rgb=rgb, alpha=alpha, depth_acc=depth_acc, means2d=proj.means2d[None], radii=proj.radii[None])
