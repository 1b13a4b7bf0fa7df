"""The CPU backend: numba projection and compositing, each with a hand-written backward."""

from __future__ import annotations

import numpy as np
import torch

from . import _binning as binning
from . import _kernels as kern
from . import conventions as cv
from ._project_grad import _np32, project_arrays, project_differentiable
from .projection import Projected, distances_from_camera
from .types import RasterResult


_NO_WEIGHTS = np.zeros(0, np.float32)


class _Composite(torch.autograd.Function):
    """Screen-space Gaussians -> colour, accumulated depth and alpha."""

    @staticmethod
    def forward(ctx, means2d, conics, opacities, colors, depths, background, radii, width, height,  # type: ignore[override]
                order_keys=None):
        tiles_x = (width + cv.TILE - 1) // cv.TILE
        tiles_y = (height + cv.TILE - 1) // cv.TILE
        tile_start, gid, packed = binning.bin_and_pack(
            _np32(means2d), _np32(conics), _np32(opacities), _np32(colors), _np32(depths),
            np.ascontiguousarray(radii.cpu().numpy().astype(np.int32)), tiles_x, tiles_y,
            None if order_keys is None else _np32(order_keys),
        )
        bg = _np32(background).astype(np.float32)
        rgb = np.empty((height, width, 3), np.float32)
        depth = np.empty((height, width), np.float32)
        T = np.empty((height, width), np.float32)
        last = np.empty((height, width), np.int64)
        kern.raster_forward(packed, tile_start, width, height, tiles_x, bg, rgb, depth, T, last, _NO_WEIGHTS)
        ctx.raster = (tile_start, gid, packed, bg, T, last, tiles_x, width, height, means2d.shape[0])
        ctx.n_isects = int(packed.shape[0])
        return torch.from_numpy(rgb), torch.from_numpy(depth), torch.from_numpy(1.0 - T)

    @staticmethod
    def backward(ctx, v_rgb, v_depth, v_alpha):  # type: ignore[override]
        tile_start, gid, packed, bg, T, last, tiles_x, width, height, n = ctx.raster
        v_rgb = _np32(v_rgb) if v_rgb is not None else np.zeros((height, width, 3), np.float32)
        v_depth = _np32(v_depth) if v_depth is not None else np.zeros((height, width), np.float32)
        v_alpha = _np32(v_alpha) if v_alpha is not None else np.zeros((height, width), np.float32)
        slots = np.zeros((packed.shape[0], binning.PACK), np.float32)
        v_bg_tiles = np.zeros((tile_start.shape[0] - 1, 3), np.float64)
        kern.raster_backward(
            packed, tile_start, width, height, tiles_x, bg, T, last, v_rgb, v_depth, v_alpha, slots, v_bg_tiles
        )
        g = torch.from_numpy(kern.reduce_slots(slots, gid, n)).to(torch.float32)
        return (
            g[:, 0:2], g[:, 2:5], g[:, 5], g[:, 6:9], g[:, 9],
            torch.from_numpy(v_bg_tiles.sum(axis=0)).to(torch.float32), None, None, None, None,
        )


def _needs_grad(*tensors: torch.Tensor) -> bool:
    return torch.is_grad_enabled() and any(t.requires_grad for t in tensors)


def _project_no_grad(means, quats, scales, opacities, viewmat, K, width, height) -> Projected:
    (m2, con, dep, rad, _), _, _ = project_arrays(means, quats, scales, opacities, viewmat, K, width, height)
    return Projected(torch.from_numpy(m2), torch.from_numpy(con), torch.from_numpy(dep), torch.from_numpy(rad), opacities)


def _join(a: Projected, b: Projected) -> Projected:
    return Projected(*(torch.cat([x, y]) for x, y in zip(
        (a.means2d, a.conics, a.depths, a.radii, a.opacities), (b.means2d, b.conics, b.depths, b.radii, b.opacities))))


def rasterize(means, quats, scales, opacities, colors, viewmat, K, width, height, background,
              fixed=None, radial_order: bool = False) -> RasterResult:
    """``fixed``: (means, quats, scales, opacities, colours) of more splats to draw that take no
    gradient; they are projected without autograd, so frozen content costs only its pixels.
    ``radial_order``: front to back by distance from the camera (Spark's default), not camera z."""
    needs_grad = _needs_grad(means, quats, scales, opacities, colors, background)
    if needs_grad:
        proj = project_differentiable(means, quats, scales, opacities, viewmat, K, width, height)
        means2d = proj.means2d[None]  # [1,N,2]: the tensor densification reads .grad from
        if means2d.requires_grad:
            means2d.retain_grad()
    else:
        proj = _project_no_grad(means, quats, scales, opacities, viewmat, K, width, height)
        means2d = proj.means2d[None]
    if fixed is not None:  # fixed splats first: the meta's means2d and radii list them first too
        f_means, f_quats, f_scales, f_opacities, f_colors = (t.detach() for t in fixed)
        proj = _join(_project_no_grad(f_means, f_quats, f_scales, f_opacities, viewmat, K, width, height), proj)
        colors = torch.cat([f_colors, colors])
        means2d = proj.means2d[None]
    keys = None
    if radial_order:
        everything = means if fixed is None else torch.cat([fixed[0], means])
        keys = distances_from_camera(everything.detach(), viewmat)
    rgb, depth_acc, alpha = _Composite.apply(
        means2d[0], proj.conics, proj.opacities, colors, proj.depths, background, proj.radii, width, height, keys
    )
    return RasterResult(rgb=rgb, alpha=alpha, depth_acc=depth_acc, means2d=means2d, radii=proj.radii[None])


def rasterize_modes(means, quats, scales, opacities, colors, viewmat, K, width, height, background,
                    modes: tuple[str, ...]) -> dict[str, RasterResult]:
    """The same splats composited in each of ``modes`` (see :mod:`.conventions`) from one
    projection: a fit in several conventions pays for one projection and its backward, not one
    per mode (and the antialiased modes' opacity factor is the projection's own)."""
    needs_grad = _needs_grad(means, quats, scales, opacities, colors, background)
    dimmed = any(m != "classic" for m in modes)
    if needs_grad or dimmed:  # the differentiable projection is the one that gives the opacity factor
        proj = project_differentiable(means, quats, scales, opacities, viewmat, K, width, height)
    else:
        proj = _project_no_grad(means, quats, scales, opacities, viewmat, K, width, height)
    means2d = proj.means2d[None]
    if means2d.requires_grad:
        means2d.retain_grad()
    out = {}
    for mode in modes:
        op = proj.opacities if mode == "classic" else proj.opacities * proj.compensation
        keys = distances_from_camera(means.detach(), viewmat) if mode in cv.RADIAL_MODES else None
        rgb, depth_acc, alpha = _Composite.apply(
            means2d[0], proj.conics, op, colors, proj.depths, background, proj.radii, width, height, keys
        )
        out[mode] = RasterResult(rgb=rgb, alpha=alpha, depth_acc=depth_acc, means2d=means2d, radii=proj.radii[None])
    return out


def footprints(means, quats, scales, opacities, viewmat, K, width, height) -> tuple[torch.Tensor, torch.Tensor]:
    """Screen centres [N,2] and the rasteriser's binning half-extents [N,2] (0: the splat does
    not reach the image)."""
    proj = _project_no_grad(means, quats, scales, opacities, viewmat, K, width, height)
    return proj.means2d, proj.radii


def blend_weights(means, quats, scales, opacities, viewmat, K, width, height, fixed=None) -> torch.Tensor:
    """[N] each splat's sum of blending weights alpha * T over the image, ``fixed`` splats
    (means, quats, scales, opacities) drawn with them and not weighed: one forward pass (the
    gradient of the image with respect to a colour per splat is the same, at three times the cost)."""
    proj = _project_no_grad(means, quats, scales, opacities, viewmat, K, width, height)
    n_fixed = 0
    if fixed is not None:
        proj = _join(_project_no_grad(*(t.detach() for t in fixed), viewmat, K, width, height), proj)
        n_fixed = fixed[0].shape[0]
    n = proj.means2d.shape[0]
    tiles_x = (width + cv.TILE - 1) // cv.TILE
    tiles_y = (height + cv.TILE - 1) // cv.TILE
    tile_start, gid, packed = binning.bin_and_pack(
        _np32(proj.means2d), _np32(proj.conics), _np32(proj.opacities), np.zeros((n, 3), np.float32),
        _np32(proj.depths), np.ascontiguousarray(proj.radii.numpy().astype(np.int32)), tiles_x, tiles_y)
    weights = np.zeros(packed.shape[0], np.float32)
    rgb = np.empty((height, width, 3), np.float32)
    kern.raster_forward(packed, tile_start, width, height, tiles_x, np.zeros(3, np.float32), rgb,
                        np.empty((height, width), np.float32), np.empty((height, width), np.float32),
                        np.empty((height, width), np.int64), weights)
    per_splat = np.bincount(gid, weights=weights.astype(np.float64), minlength=n)
    return torch.from_numpy(per_splat[n_fixed:]).to(torch.float32)


def coverage(means, quats, scales, opacities, viewmat, K, width, height) -> torch.Tensor:
    """[H,W] the classic render's alpha without its colours and order (see :mod:`._coverage`)."""
    import numba

    from ._coverage import transmittance

    proj = _project_no_grad(means, quats, scales, opacities, viewmat, K, width, height)
    T = transmittance(_np32(proj.means2d), _np32(proj.conics), _np32(proj.opacities),
                      np.ascontiguousarray(proj.radii.numpy().astype(np.int32)), width, height,
                      numba.get_num_threads())
    return torch.from_numpy(1.0 - T)
