"""The projection of ``projection.project`` as one numba kernel, without autograd: the
viewer and other no-grad renders use it, and the CPU backend's autograd projection
(:mod:`._project_grad`) runs it forward."""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .conventions import ALPHA_MIN


@njit(cache=True, inline="always")
def rotation_of(qw, qx, qy, qz, r):
    """The row-major entries of the rotation of the unit quaternion (w, x, y, z), into ``r`` [9]."""
    r[0] = 1 - 2 * (qy * qy + qz * qz)
    r[1] = 2 * (qx * qy - qw * qz)
    r[2] = 2 * (qx * qz + qw * qy)
    r[3] = 2 * (qx * qy + qw * qz)
    r[4] = 1 - 2 * (qx * qx + qz * qz)
    r[5] = 2 * (qy * qz - qw * qx)
    r[6] = 2 * (qx * qz - qw * qy)
    r[7] = 2 * (qy * qz + qw * qx)
    r[8] = 1 - 2 * (qx * qx + qy * qy)


@njit(parallel=True, cache=True)
def project_forward_only(means, quats, scales, opacities, viewmat, fx, fy, cx, cy, width, height, eps2d, near, extent,
                         out_means2d, out_conics, out_depths, out_radii, out_comp):
    """The projection of ``projection.project`` without autograd. Splats it culls keep zero
    conics, radii and ``out_comp`` (the antialiased convention's opacity factor)."""
    n = means.shape[0]
    tan_x = 0.5 * width / fx
    tan_y = 0.5 * height / fy
    lim_xp = (width - cx) / fx + 0.3 * tan_x
    lim_xn = cx / fx + 0.3 * tan_x
    lim_yp = (height - cy) / fy + 0.3 * tan_y
    lim_yn = cy / fy + 0.3 * tan_y
    for g in prange(n):
        out_radii[g, 0] = 0
        out_radii[g, 1] = 0
        out_comp[g] = 0.0
        px, py, pz = means[g, 0], means[g, 1], means[g, 2]
        x = viewmat[0, 0] * px + viewmat[0, 1] * py + viewmat[0, 2] * pz + viewmat[0, 3]
        y = viewmat[1, 0] * px + viewmat[1, 1] * py + viewmat[1, 2] * pz + viewmat[1, 3]
        z = viewmat[2, 0] * px + viewmat[2, 1] * py + viewmat[2, 2] * pz + viewmat[2, 3]
        out_depths[g] = z
        if z <= near or opacities[g] < ALPHA_MIN:
            continue
        qw, qx, qy, qz = quats[g, 0], quats[g, 1], quats[g, 2], quats[g, 3]
        qn = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        if qn < 1e-12:
            qn = 1e-12
        qw /= qn
        qx /= qn
        qy /= qn
        qz /= qn
        r = np.empty(9)
        rotation_of(qw, qx, qy, qz, r)
        s = (scales[g, 0], scales[g, 1], scales[g, 2])
        A = np.empty((3, 3))
        for i in range(3):
            for kk in range(3):
                A[i, kk] = (viewmat[i, 0] * r[kk] + viewmat[i, 1] * r[3 + kk] + viewmat[i, 2] * r[6 + kk]) * s[kk]
        rz = 1.0 / z
        tx = z * min(lim_xp, max(-lim_xn, x * rz))
        ty = z * min(lim_yp, max(-lim_yn, y * rz))
        j00 = fx * rz
        j02 = -fx * tx * rz * rz
        j11 = fy * rz
        j12 = -fy * ty * rz * rz
        a = eps2d
        b = 0.0
        c = eps2d
        for kk in range(3):
            t0 = j00 * A[0, kk] + j02 * A[2, kk]
            t1 = j11 * A[1, kk] + j12 * A[2, kk]
            a += t0 * t0
            b += t0 * t1
            c += t1 * t1
        det = a * c - b * b
        if det <= 0:
            continue
        mx = fx * x * rz + cx
        my = fy * y * rz + cy
        rx = math.ceil(extent * math.sqrt(a))
        ry = math.ceil(extent * math.sqrt(c))
        if mx + rx <= 0 or mx - rx >= width or my + ry <= 0 or my - ry >= height:
            continue
        out_means2d[g, 0] = mx
        out_means2d[g, 1] = my
        out_conics[g, 0] = c / det
        out_conics[g, 1] = -b / det
        out_conics[g, 2] = a / det
        out_radii[g, 0] = int(rx)
        out_radii[g, 1] = int(ry)
        unblurred = (a - eps2d) * (c - eps2d) - b * b
        out_comp[g] = math.sqrt(unblurred / det) if unblurred > 0 else 0.0
