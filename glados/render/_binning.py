"""Binning for the CPU rasteriser: which Gaussians touch which 16x16 tile, in depth order,
and their data packed per intersection so the compositor streams through memory."""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .conventions import TILE

# Packed per-intersection record: mean (2), conic (3), opacity, colour (3), depth.
P_MX, P_MY, P_CA, P_CB, P_CC, P_OP, P_R, P_G, P_B, P_Z = range(10)
PACK = 10


@njit(cache=True, inline="always")
def tile_rect(mx, my, rx, ry, tiles_x, tiles_y):
    """The tiles [x0, x1) x [y0, y1) a splat's binning extent (``rx``, ``ry`` px about its centre) touches."""
    x0 = min(max(0, int(math.floor((mx - rx) / TILE))), tiles_x)
    x1 = min(max(0, int(math.ceil((mx + rx) / TILE))), tiles_x)
    y0 = min(max(0, int(math.floor((my - ry) / TILE))), tiles_y)
    y1 = min(max(0, int(math.ceil((my + ry) / TILE))), tiles_y)
    return x0, x1, y0, y1


@njit(cache=True)
def bin_by_tile(means2d, radii, order, tiles_x, tiles_y):
    """Sort (tile, Gaussian) intersections by tile, then depth.

    ``order`` is the front-to-back order of the Gaussians (one argsort by depth);
    a stable counting sort by tile then gives the same order as sorting (tile, depth)
    keys, without an M log M sort. Returns tile_start [n_tiles+1] and the Gaussian id
    of each intersection [M].
    """
    n = means2d.shape[0]
    n_tiles = tiles_x * tiles_y
    rect = np.zeros((n, 4), np.int32)
    tile_start = np.zeros(n_tiles + 1, np.int64)
    for g in range(n):
        rx = radii[g, 0]
        ry = radii[g, 1]
        if rx <= 0 or ry <= 0:
            continue
        x0, x1, y0, y1 = tile_rect(means2d[g, 0], means2d[g, 1], rx, ry, tiles_x, tiles_y)
        rect[g, 0] = x0
        rect[g, 1] = x1
        rect[g, 2] = y0
        rect[g, 3] = y1
        for ty in range(y0, y1):
            for tx in range(x0, x1):
                tile_start[ty * tiles_x + tx + 1] += 1
    for t in range(n_tiles):
        tile_start[t + 1] += tile_start[t]
    cursor = tile_start[:n_tiles].copy()
    gid = np.empty(tile_start[n_tiles], np.int32)
    for idx in range(order.shape[0]):
        g = order[idx]
        for ty in range(rect[g, 2], rect[g, 3]):
            for tx in range(rect[g, 0], rect[g, 1]):
                t = ty * tiles_x + tx
                gid[cursor[t]] = g
                cursor[t] += 1
    return tile_start, gid


@njit(parallel=True, cache=True)
def pack(gid, means2d, conics, opacities, colors, depths):
    """Copy each intersection's Gaussian data next to its neighbours in the tile list,
    so the compositor streams through memory."""
    m = gid.shape[0]
    packed = np.empty((m, PACK), np.float32)
    for k in prange(m):
        g = gid[k]
        packed[k, 0] = means2d[g, 0]
        packed[k, 1] = means2d[g, 1]
        packed[k, 2] = conics[g, 0]
        packed[k, 3] = conics[g, 1]
        packed[k, 4] = conics[g, 2]
        packed[k, 5] = opacities[g]
        packed[k, 6] = colors[g, 0]
        packed[k, 7] = colors[g, 1]
        packed[k, 8] = colors[g, 2]
        packed[k, 9] = depths[g]
    return packed


def bin_and_pack(means2d, conics, opacities, colors, depths, radii, tiles_x, tiles_y, order_keys=None):
    """Binning plus packing: tile_start [n_tiles+1], Gaussian ids [M], packed [M,10].
    ``order_keys``: what sorts each tile front to back (default: the depths)."""
    visible = np.flatnonzero((radii[:, 0] > 0) & (radii[:, 1] > 0))
    keys = depths if order_keys is None else order_keys
    order = visible[np.argsort(keys[visible], kind="stable")]  # numpy's sort is ~7x numba's
    tile_start, gid = bin_by_tile(means2d, radii, order, tiles_x, tiles_y)
    return tile_start, gid, pack(gid, means2d, conics, opacities, colors, depths)
