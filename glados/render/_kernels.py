"""numba kernels of the CPU rasteriser: compositing, forward and backward.

The trick that makes a 2-core CPU fast enough: for each Gaussian in a tile, solve the
conic's quadratic once for its row range and once per row for the x-span where
alpha >= 1/255, and visit only those pixels (5-18x fewer Gaussian-pixel pairs than
testing every pixel of the tile, as the CUDA kernels do). The span is padded by a
hundredth of a pixel and the alpha test repeated inside it, so the set of pixels is the
same as a whole-tile evaluation's.

Backward walks each tile back to front, recovering the transmittance by division (as
the CUDA kernels do) and writing gradients into one slot per (tile, Gaussian)
intersection, so threads never share an output and no atomics are needed.
Binning and packing live in ``_binning``; the viewer's projection in ``_project_kernel``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from ._binning import P_B, P_CA, P_CB, P_CC, P_G, P_MX, P_MY, P_OP, P_R, P_Z
from .conventions import ALPHA_MAX, ALPHA_MIN, T_MIN, TILE

SPAN_PAD = 0.01  # px, so rounding never drops a pixel the alpha test would keep

_F_HALF = np.float32(0.5)
_F_ONE = np.float32(1.0)
_F_ZERO = np.float32(0.0)
_F_AMAX = np.float32(ALPHA_MAX)
_F_AMIN = np.float32(ALPHA_MIN)
_F_TMIN = np.float32(T_MIN)
_LOG255 = math.log(255.0)


@njit(cache=True, inline="always")
def _row_range(my, ca, cc, cb, op, y0, y1):
    """Rows [lo, hi] of the tile rows [y0, y1) where the Gaussian can reach alpha_min."""
    q = 2.0 * (math.log(op) + _LOG255)
    det = ca * cc - cb * cb
    if q <= 0.0 or det <= 0.0 or ca <= 0.0:
        return 1, 0, 0.0, 0.0
    hy = math.sqrt(q * ca / det) + SPAN_PAD
    lo = max(y0, int(math.ceil(my - hy - 0.5)))
    hi = min(y1 - 1, int(math.floor(my + hy - 0.5)))
    return lo, hi, q, det


@njit(cache=True, inline="always")
def _col_range(mx, ca, cb, dy, q, det, x0, x1):
    disc = ca * q - det * dy * dy
    hx = math.sqrt(max(disc, 0.0)) / ca + SPAN_PAD
    xc = mx - cb * dy / ca
    lo = max(x0, int(math.ceil(xc - hx - 0.5)))
    hi = min(x1 - 1, int(math.floor(xc + hx - 0.5)))
    return lo, hi


@njit(cache=True, inline="always")
def pixel_alpha(j, mx, ca, cb_dy, half_cc_dy2, op):
    """A splat's alpha at pixel column ``j`` of a row (``cb_dy``, ``half_cc_dy2``: the row's
    terms of its conic), clamped at ALPHA_MAX; 0 where the compositor skips it (under
    ALPHA_MIN, or a conic that is not positive there)."""
    dx = np.float32(j) + _F_HALF - mx
    sigma = _F_HALF * ca * dx * dx + half_cc_dy2 + cb_dy * dx
    if sigma < _F_ZERO:
        return _F_ZERO
    alpha = min(_F_AMAX, op * math.exp(-sigma))
    if alpha < _F_AMIN:
        return _F_ZERO
    return alpha


@njit(parallel=True, cache=True)
def raster_forward(packed, tile_start, width, height, tiles_x, background, out_rgb, out_depth, out_T, out_last,
                   out_weights):
    """Front-to-back compositing. Writes colour (with background), accumulated depth,
    final transmittance and the last contributing intersection of each pixel; and, where
    ``out_weights`` has one entry per intersection (not none), each intersection's sum of
    blending weights alpha * T over its tile's pixels."""
    n_tiles = tile_start.shape[0] - 1
    weigh = out_weights.shape[0] > 0
    for tile in prange(n_tiles):
        ty = tile // tiles_x
        tx = tile - ty * tiles_x
        x0 = tx * TILE
        y0 = ty * TILE
        x1 = min(x0 + TILE, width)
        y1 = min(y0 + TILE, height)
        n_pix = (x1 - x0) * (y1 - y0)
        T = np.ones(TILE * TILE, np.float32)
        acc = np.zeros((TILE * TILE, 4), np.float32)
        last = np.full(TILE * TILE, -1, np.int64)
        done = np.zeros(TILE * TILE, np.bool_)
        n_done = 0
        for k in range(tile_start[tile], tile_start[tile + 1]):
            if n_done >= n_pix:
                break
            mx = packed[k, P_MX]
            my = packed[k, P_MY]
            ca = packed[k, P_CA]
            cb = packed[k, P_CB]
            cc = packed[k, P_CC]
            op = packed[k, P_OP]
            ylo, yhi, q, det = _row_range(my, ca, cc, cb, op, y0, y1)
            if ylo > yhi:
                continue
            cr = packed[k, P_R]
            cg = packed[k, P_G]
            cbl = packed[k, P_B]
            cz = packed[k, P_Z]
            for i in range(ylo, yhi + 1):
                dy = np.float32(i) + _F_HALF - my
                xlo, xhi = _col_range(mx, ca, cb, dy, q, det, x0, x1)
                row = (i - y0) * TILE - x0
                half_cc_dy2 = _F_HALF * cc * dy * dy
                cb_dy = cb * dy
                for j in range(xlo, xhi + 1):
                    pix = row + j
                    if done[pix]:
                        continue
                    alpha = pixel_alpha(j, mx, ca, cb_dy, half_cc_dy2, op)
                    if alpha == _F_ZERO:
                        continue
                    t_cur = T[pix]
                    t_next = t_cur * (_F_ONE - alpha)
                    if t_next <= _F_TMIN:
                        done[pix] = True
                        n_done += 1
                        continue
                    w = alpha * t_cur
                    if weigh:
                        out_weights[k] += w
                    acc[pix, 0] += w * cr
                    acc[pix, 1] += w * cg
                    acc[pix, 2] += w * cbl
                    acc[pix, 3] += w * cz
                    T[pix] = t_next
                    last[pix] = k
        for i in range(y0, y1):
            for j in range(x0, x1):
                pix = (i - y0) * TILE + (j - x0)
                t_fin = T[pix]
                out_rgb[i, j, 0] = acc[pix, 0] + t_fin * background[0]
                out_rgb[i, j, 1] = acc[pix, 1] + t_fin * background[1]
                out_rgb[i, j, 2] = acc[pix, 2] + t_fin * background[2]
                out_depth[i, j] = acc[pix, 3]
                out_T[i, j] = t_fin
                out_last[i, j] = last[pix]


@njit(parallel=True, cache=True)
def raster_backward(
    packed, tile_start, width, height, tiles_x, background, final_T, last_idx, v_rgb, v_depth, v_alpha, slots, v_bg_tiles
):
    """Back-to-front gradients. ``slots[k]`` receives, for intersection k, the
    gradient w.r.t. (mean x, mean y, conic a, b, c, opacity, r, g, b, depth); it must
    come in zeroed, since intersections behind a tile's last contribution are skipped."""
    n_tiles = tile_start.shape[0] - 1
    for tile in prange(n_tiles):
        ty = tile // tiles_x
        tx = tile - ty * tiles_x
        x0 = tx * TILE
        y0 = ty * TILE
        x1 = min(x0 + TILE, width)
        y1 = min(y0 + TILE, height)
        T = np.zeros(TILE * TILE, np.float64)
        T_fin = np.zeros(TILE * TILE, np.float64)
        S = np.zeros((TILE * TILE, 4), np.float64)   # what lies behind: sum of w*c, plus T*bg
        vC = np.zeros((TILE * TILE, 4), np.float64)
        vA = np.zeros(TILE * TILE, np.float64)
        last = np.full(TILE * TILE, -1, np.int64)
        kmax = -1
        bg0 = 0.0
        bg1 = 0.0
        bg2 = 0.0
        for i in range(y0, y1):
            for j in range(x0, x1):
                pix = (i - y0) * TILE + (j - x0)
                t = final_T[i, j]
                T[pix] = t
                T_fin[pix] = t
                S[pix, 0] = t * background[0]
                S[pix, 1] = t * background[1]
                S[pix, 2] = t * background[2]
                vC[pix, 0] = v_rgb[i, j, 0]
                vC[pix, 1] = v_rgb[i, j, 1]
                vC[pix, 2] = v_rgb[i, j, 2]
                vC[pix, 3] = v_depth[i, j]
                vA[pix] = v_alpha[i, j]
                bg0 += t * v_rgb[i, j, 0]
                bg1 += t * v_rgb[i, j, 1]
                bg2 += t * v_rgb[i, j, 2]
                lk = last_idx[i, j]
                last[pix] = lk
                if lk > kmax:
                    kmax = lk
        v_bg_tiles[tile, 0] = bg0
        v_bg_tiles[tile, 1] = bg1
        v_bg_tiles[tile, 2] = bg2
        for k in range(kmax, tile_start[tile] - 1, -1):
            mx = packed[k, P_MX]
            my = packed[k, P_MY]
            ca = packed[k, P_CA]
            cb = packed[k, P_CB]
            cc = packed[k, P_CC]
            op = packed[k, P_OP]
            g_mx = 0.0
            g_my = 0.0
            g_ca = 0.0
            g_cb = 0.0
            g_cc = 0.0
            g_op = 0.0
            g_r = 0.0
            g_g = 0.0
            g_b = 0.0
            g_z = 0.0
            ylo, yhi, q, det = _row_range(my, ca, cc, cb, op, y0, y1)
            if ylo <= yhi:
                cr = packed[k, P_R]
                cg = packed[k, P_G]
                cbl = packed[k, P_B]
                cz = packed[k, P_Z]
                for i in range(ylo, yhi + 1):
                    dy = np.float32(i) + _F_HALF - my
                    xlo, xhi = _col_range(mx, ca, cb, dy, q, det, x0, x1)
                    row = (i - y0) * TILE - x0
                    half_cc_dy2 = _F_HALF * cc * dy * dy
                    cb_dy = cb * dy
                    for j in range(xlo, xhi + 1):
                        pix = row + j
                        if k > last[pix]:
                            continue
                        dx = np.float32(j) + _F_HALF - mx
                        sigma = _F_HALF * ca * dx * dx + half_cc_dy2 + cb_dy * dx
                        if sigma < _F_ZERO:
                            continue
                        vis = math.exp(-sigma)
                        raw = op * vis
                        alpha = min(_F_AMAX, raw)
                        if alpha < _F_AMIN:
                            continue
                        ra = 1.0 / (1.0 - alpha)
                        t_k = T[pix] * ra          # transmittance in front of this Gaussian
                        w = alpha * t_k
                        v0 = vC[pix, 0]
                        v1 = vC[pix, 1]
                        v2 = vC[pix, 2]
                        v3 = vC[pix, 3]
                        g_r += w * v0
                        g_g += w * v1
                        g_b += w * v2
                        g_z += w * v3
                        v_al = (
                            (cr * t_k - S[pix, 0] * ra) * v0
                            + (cg * t_k - S[pix, 1] * ra) * v1
                            + (cbl * t_k - S[pix, 2] * ra) * v2
                            + (cz * t_k - S[pix, 3] * ra) * v3
                            + vA[pix] * T_fin[pix] * ra
                        )
                        S[pix, 0] += w * cr
                        S[pix, 1] += w * cg
                        S[pix, 2] += w * cbl
                        S[pix, 3] += w * cz
                        T[pix] = t_k
                        if raw <= _F_AMAX:
                            g_op += vis * v_al
                            v_sig = -raw * v_al
                            g_ca += 0.5 * dx * dx * v_sig
                            g_cb += dx * dy * v_sig
                            g_cc += 0.5 * dy * dy * v_sig
                            # sigma depends on the mean through -(d) = mean - pixel
                            g_mx -= (ca * dx + cb * dy) * v_sig
                            g_my -= (cb * dx + cc * dy) * v_sig
            slots[k, 0] = g_mx
            slots[k, 1] = g_my
            slots[k, 2] = g_ca
            slots[k, 3] = g_cb
            slots[k, 4] = g_cc
            slots[k, 5] = g_op
            slots[k, 6] = g_r
            slots[k, 7] = g_g
            slots[k, 8] = g_b
            slots[k, 9] = g_z


@njit(cache=True)
def reduce_slots(slots, gid, n):
    """Sum the per-intersection gradients of each Gaussian -> [n, 10]."""
    out = np.zeros((n, 10), np.float64)
    for k in range(slots.shape[0]):
        g = gid[k]
        for c in range(10):
            out[g, c] += slots[k, c]
    return out
