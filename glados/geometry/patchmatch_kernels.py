"""The numba kernels of PatchMatch stereo (``glados.geometry.patchmatch``): the NCC cost of a
pixel's window under a slanted plane, random initialisation, and one checkerboard half-sweep of
propagation and refinement. Random numbers come from a counter hash of (seed, pixel, draw), so a
run is the same whatever thread draws them.

Planes live in the reference camera: z-depth ``d`` at the pixel and unit normal ``n`` facing the
camera; ``A0 = K_s R K_r^-1`` and ``b = K_s t`` map a reference pixel with inverse depth ``s`` to
the source view: ``x_s ~ A0 (u, v, 1) + b s``.
"""

from __future__ import annotations

import math

from numba import njit, prange

__all__ = ["initialise_planes", "sweep_planes", "MIN_FACING"]

# cosine between a plane's normal and the ray below which it is not considered (about 75 degrees):
# the homography of a plane seen edge-on squeezes the window to a sliver that matches anything
MIN_FACING = 0.25


@njit(cache=True, inline="always")
def _mix(x):
    x = (((x >> 16) ^ x) * 0x45D9F3B) & 0xFFFFFFFF
    x = (((x >> 16) ^ x) * 0x45D9F3B) & 0xFFFFFFFF
    return (x >> 16) ^ x


@njit(cache=True, inline="always")
def _uniform(seed, pixel, draw):
    """A uniform number in [0,1) from a counter hash: the same whatever thread draws it."""
    return _mix(_mix(_mix(seed & 0xFFFFFFFF) ^ pixel) ^ draw) / 4294967296.0


@njit(cache=True, inline="always")
def _cost(u, v, d, nx, ny, nz, Ki, A0, b, src, offs, A, Wt, var_r):
    """1 - NCC of pixel (u, v)'s window under the plane (depth d, normal n); 2 when unusable."""
    m0 = Ki[0, 0] * nx + Ki[1, 0] * ny + Ki[2, 0] * nz  # m = K_i^-T n, so m.(u,v,1) = n.ray
    m1 = Ki[0, 1] * nx + Ki[1, 1] * ny + Ki[2, 1] * nz
    m2 = Ki[0, 2] * nx + Ki[1, 2] * ny + Ki[2, 2] * nz
    delta = d * (m0 * u + m1 * v + m2)
    if delta >= 0.0 or var_r[v, u] < 1e-8:
        return 2.0
    rx = Ki[0, 0] * u + Ki[0, 1] * v + Ki[0, 2]
    ry = Ki[1, 0] * u + Ki[1, 1] * v + Ki[1, 2]
    rz = Ki[2, 0] * u + Ki[2, 1] * v + Ki[2, 2]
    if -delta / d < MIN_FACING * math.sqrt(rx * rx + ry * ry + rz * rz):
        return 2.0  # seen almost edge-on: such a plane squeezes the window onto anything
    hr, wr = var_r.shape
    hs, ws = src.shape
    sa = 0.0
    sw = 0.0
    sww = 0.0
    for k in range(offs.shape[0]):
        qx = min(max(u + offs[k, 0], 0), wr - 1)
        qy = min(max(v + offs[k, 1], 0), hr - 1)
        s = (m0 * qx + m1 * qy + m2) / delta  # 1 / depth of the plane along q's ray
        hz = A0[2, 0] * qx + A0[2, 1] * qy + A0[2, 2] + b[2] * s
        if s <= 0.0 or hz <= 1e-12:
            return 2.0
        x = (A0[0, 0] * qx + A0[0, 1] * qy + A0[0, 2] + b[0] * s) / hz
        y = (A0[1, 0] * qx + A0[1, 1] * qy + A0[1, 2] + b[1] * s) / hz
        if not (0.0 <= x <= ws - 1 and 0.0 <= y <= hs - 1):
            return 2.0
        x0 = min(int(x), ws - 2)
        y0 = min(int(y), hs - 2)
        fx = x - x0
        fy = y - y0
        top = src[y0, x0] + fx * (src[y0, x0 + 1] - src[y0, x0])
        bot = src[y0 + 1, x0] + fx * (src[y0 + 1, x0 + 1] - src[y0 + 1, x0])
        val = top + fy * (bot - top)
        w = Wt[v, u, k]
        sa += A[v, u, k] * val
        sw += w * val
        sww += w * val * val
    var_s = sww - sw * sw
    if var_s < 1e-8:
        return 2.0
    return 1.0 - max(-1.0, min(1.0, sa / math.sqrt(var_r[v, u] * var_s)))


@njit(cache=True, inline="always")
def _random_normal(u, v, Ki, seed, pixel, draw):
    """A random unit normal facing the camera at pixel (u, v)."""
    z = 2.0 * _uniform(seed, pixel, draw) - 1.0
    phi = 2.0 * math.pi * _uniform(seed, pixel, draw + 1)
    r = math.sqrt(max(0.0, 1.0 - z * z))
    nx, ny, nz = r * math.cos(phi), r * math.sin(phi), z
    rx = Ki[0, 0] * u + Ki[0, 1] * v + Ki[0, 2]
    ry = Ki[1, 0] * u + Ki[1, 1] * v + Ki[1, 2]
    rz = Ki[2, 0] * u + Ki[2, 1] * v + Ki[2, 2]
    if nx * rx + ny * ry + nz * rz > 0.0:
        return -nx, -ny, -nz
    return nx, ny, nz


@njit(parallel=True, cache=True)
def initialise_planes(depth, normal, cost, dmin, dmax, start, seed, Ki, A0, b, src, offs, A, Wt, var_r):
    """Planes to start from: ``start``'s depth facing the camera where it is positive (a guess,
    e.g. from sparse matches), else a random depth (uniform in inverse depth over the pixel's
    range ``dmin``..``dmax``) and a random normal; and their costs."""
    h, w = depth.shape
    for v in prange(h):
        for u in range(w):
            p = v * w + u
            if start[v, u] > 0.0:
                rx = Ki[0, 0] * u + Ki[0, 1] * v + Ki[0, 2]
                ry = Ki[1, 0] * u + Ki[1, 1] * v + Ki[1, 2]
                rz = Ki[2, 0] * u + Ki[2, 1] * v + Ki[2, 2]
                norm = math.sqrt(rx * rx + ry * ry + rz * rz)
                d, nx, ny, nz = start[v, u], -rx / norm, -ry / norm, -rz / norm
            else:
                inv = 1.0 / dmax[v, u] + _uniform(seed, p, 0) * (1.0 / dmin[v, u] - 1.0 / dmax[v, u])
                d = 1.0 / inv
                nx, ny, nz = _random_normal(u, v, Ki, seed, p, 1)
            depth[v, u] = d
            normal[v, u, 0], normal[v, u, 1], normal[v, u, 2] = nx, ny, nz
            cost[v, u] = _cost(u, v, d, nx, ny, nz, Ki, A0, b, src, offs, A, Wt, var_r)


@njit(parallel=True, cache=True)
def sweep_planes(colour, it, depth, normal, cost, dmin, dmax, seed, regions, Ki, A0, b, src, offs, A, Wt, var_r):
    """Propagation then random refinement for the pixels of one checkerboard colour."""
    h, w = depth.shape
    scale = 0.5 ** it
    for v in prange(h):
        for u in range((v + colour) % 2, w, 2):
            p = v * w + u
            bc, bd = cost[v, u], depth[v, u]
            bx, by, bz = normal[v, u, 0], normal[v, u, 1], normal[v, u, 2]
            rx = Ki[0, 0] * u + Ki[0, 1] * v + Ki[0, 2]
            ry = Ki[1, 0] * u + Ki[1, 1] * v + Ki[1, 2]
            rz = Ki[2, 0] * u + Ki[2, 1] * v + Ki[2, 2]
            # propagation: from each region of the other colour, its cheapest plane
            for g in range(regions.shape[0]):
                sel_c, sx, sy = 3.0, -1, -1
                for k in range(regions.shape[1]):
                    x, y = u + regions[g, k, 0], v + regions[g, k, 1]
                    if 0 <= x < w and 0 <= y < h and cost[y, x] < sel_c:
                        sel_c, sx, sy = cost[y, x], x, y
                if sx < 0 or sel_c >= 2.0:
                    continue
                nx, ny, nz = normal[sy, sx, 0], normal[sy, sx, 1], normal[sy, sx, 2]
                qx = Ki[0, 0] * sx + Ki[0, 1] * sy + Ki[0, 2]
                qy = Ki[1, 0] * sx + Ki[1, 1] * sy + Ki[1, 2]
                qz = Ki[2, 0] * sx + Ki[2, 1] * sy + Ki[2, 2]
                den = nx * rx + ny * ry + nz * rz
                if den >= 0.0:
                    continue
                d = depth[sy, sx] * (nx * qx + ny * qy + nz * qz) / den  # its plane along our ray
                if dmin[v, u] <= d <= dmax[v, u]:
                    c = _cost(u, v, d, nx, ny, nz, Ki, A0, b, src, offs, A, Wt, var_r)
                    if c < bc:
                        bc, bd, bx, by, bz = c, d, nx, ny, nz
            # refinement: a fresh depth, a fresh normal, and two shrinking perturbations
            for k in range(4):
                draw = 64 * (2 * it + colour + 1) + 16 * k  # init used draws 0-2
                d, nx, ny, nz = bd, bx, by, bz
                if k == 0:
                    inv = 1.0 / dmax[v, u] + _uniform(seed, p, draw) * (1.0 / dmin[v, u] - 1.0 / dmax[v, u])
                    d = 1.0 / inv
                elif k == 1:
                    nx, ny, nz = _random_normal(u, v, Ki, seed, p, draw)
                else:
                    s = scale * (0.25 if k == 3 else 1.0)
                    d = bd * math.exp(0.3 * s * (2.0 * _uniform(seed, p, draw) - 1.0))
                    nx += s * (2.0 * _uniform(seed, p, draw + 1) - 1.0)
                    ny += s * (2.0 * _uniform(seed, p, draw + 2) - 1.0)
                    nz += s * (2.0 * _uniform(seed, p, draw + 3) - 1.0)
                    norm = math.sqrt(nx * nx + ny * ny + nz * nz)
                    nx, ny, nz = nx / norm, ny / norm, nz / norm
                if not dmin[v, u] <= d <= dmax[v, u] or nx * rx + ny * ry + nz * rz >= 0.0:
                    continue
                c = _cost(u, v, d, nx, ny, nz, Ki, A0, b, src, offs, A, Wt, var_r)
                if c < bc:
                    bc, bd, bx, by, bz = c, d, nx, ny, nz
            cost[v, u], depth[v, u] = bc, bd
            normal[v, u, 0], normal[v, u, 1], normal[v, u, 2] = bx, by, bz
