"""The CUDA backend: gsplat's ``rasterization`` with our conventions.

Imported only when CUDA is available: importing gsplat's CUDA extension on a CPU-only
machine launches a JIT compile that fails.
"""

from __future__ import annotations


from . import conventions as cv
from .types import RasterResult


def rasterize(means, quats, scales, opacities, colors, viewmat, K, width, height, background) -> RasterResult:
    from gsplat import rasterization

    colors_out, alphas, meta = rasterization(
        means, quats, scales, opacities, colors,
        viewmats=viewmat[None], Ks=K[None], width=width, height=height,
        near_plane=cv.NEAR, eps2d=cv.EPS2D, packed=False, tile_size=cv.TILE,
        backgrounds=background[None], render_mode="RGB+D", rasterize_mode="classic",
    )
    return RasterResult(
        rgb=colors_out[0, ..., :3],
        alpha=alphas[0, ..., 0],
        depth_acc=colors_out[0, ..., 3],
        means2d=meta["means2d"],
        radii=meta["radii"],
    )
