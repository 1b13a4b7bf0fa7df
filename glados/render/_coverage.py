"""numba kernel of the coverage render: each pixel's alpha, 1 - prod(1 - alpha_i), in any order.

A hole search needs only how covered each pixel is, and coverage does not depend on the
order the splats are drawn in: no depth sort, no tile lists, one pass over the splats. Each
splat visits the pixels the tile compositor would draw it on (the tiles its binning extent
touches, and in them the rows and spans where alpha >= 1/255, with the same float32
arithmetic), so a pixel's alpha equals the classic render's up to the order its factors are
multiplied in, except where the compositor stopped a pixel (transmittance under T_MIN): both
are at least 0.99 there. Each thread multiplies into its own transmittance image; the images
are multiplied together at the end.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ._binning import tile_rect
from ._kernels import _col_range, _row_range, pixel_alpha
from .conventions import TILE

_F_HALF = np.float32(0.5)
_F_ONE = np.float32(1.0)


@njit(parallel=True, cache=True)
def transmittance(means2d, conics, opacities, radii, width, height, n_parts):
    """[height, width] prod(1 - alpha_i) over every splat, from the projection's arrays
    (float32 means2d [N,2], conics [N,3], opacities [N]; int32 radii [N,2])."""
    n = means2d.shape[0]
    tiles_x = (width + TILE - 1) // TILE
    tiles_y = (height + TILE - 1) // TILE
    parts = np.ones((n_parts, height, width), np.float32)
    per = (n + n_parts - 1) // n_parts
    for part in prange(n_parts):
        T = parts[part]
        for g in range(part * per, min(n, (part + 1) * per)):
            rx = radii[g, 0]
            ry = radii[g, 1]
            if rx <= 0 or ry <= 0:
                continue
            mx = means2d[g, 0]
            my = means2d[g, 1]
            # the pixels of the tiles the compositor's binning puts it in
            tx0, tx1, ty0, ty1 = tile_rect(mx, my, rx, ry, tiles_x, tiles_y)
            x0, x1 = tx0 * TILE, min(tx1 * TILE, width)
            y0, y1 = ty0 * TILE, min(ty1 * TILE, height)
            if x0 >= x1 or y0 >= y1:
                continue
            ca = conics[g, 0]
            cb = conics[g, 1]
            cc = conics[g, 2]
            op = opacities[g]
            ylo, yhi, q, det = _row_range(my, ca, cc, cb, op, y0, y1)
            for i in range(ylo, yhi + 1):
                dy = np.float32(i) + _F_HALF - my
                xlo, xhi = _col_range(mx, ca, cb, dy, q, det, x0, x1)
                half_cc_dy2 = _F_HALF * cc * dy * dy
                cb_dy = cb * dy
                for j in range(xlo, xhi + 1):
                    T[i, j] *= _F_ONE - pixel_alpha(j, mx, ca, cb_dy, half_cc_dy2, op)
    out = parts[0].copy()
    for part in range(1, n_parts):
        out *= parts[part]
    return out
