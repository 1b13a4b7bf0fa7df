"""The CPU backend's differentiable projection: the numba forward of :mod:`._project_kernel`
and a hand-written backward, as one autograd function.

The torch projection (:func:`.projection.project`, still the reference backend's and the
oracle of the tests) runs about a hundred element-wise ops forward and twice that backward,
each a pass over memory of every splat; this kernel makes one pass each way. Gradients
flow only to the splats the projection keeps (non-zero radii): the rasteriser gives the
culled ones none, so the torch projection's are zero there too.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from numba import njit, prange

from . import conventions as cv
from ._project_kernel import project_forward_only, rotation_of
from .projection import Projected


@njit(parallel=True, cache=True)
def project_backward(means, quats, scales, viewmat, fx, fy, cx, cy, width, height, eps2d, radii,
                     v_means2d, v_conics, v_depths, v_comp, out_v_means, out_v_quats, out_v_scales):
    """Gradients of ``project``'s means2d, conics, depths and opacity factor with respect to
    the means, the (unnormalised) quaternions and the scales, for the kept splats."""
    n = means.shape[0]
    lim_xp = (width - cx) / fx + 0.3 * (0.5 * width / fx)
    lim_xn = cx / fx + 0.3 * (0.5 * width / fx)
    lim_yp = (height - cy) / fy + 0.3 * (0.5 * height / fy)
    lim_yn = cy / fy + 0.3 * (0.5 * height / fy)
    for g in prange(n):
        for k in range(3):
            out_v_means[g, k] = 0.0
            out_v_scales[g, k] = 0.0
        for k in range(4):
            out_v_quats[g, k] = 0.0
        if radii[g, 0] == 0 and radii[g, 1] == 0:
            continue
        px, py, pz = means[g, 0], means[g, 1], means[g, 2]
        x = viewmat[0, 0] * px + viewmat[0, 1] * py + viewmat[0, 2] * pz + viewmat[0, 3]
        y = viewmat[1, 0] * px + viewmat[1, 1] * py + viewmat[1, 2] * pz + viewmat[1, 3]
        z = viewmat[2, 0] * px + viewmat[2, 1] * py + viewmat[2, 2] * pz + viewmat[2, 3]
        qn = math.sqrt(quats[g, 0] ** 2 + quats[g, 1] ** 2 + quats[g, 2] ** 2 + quats[g, 3] ** 2)
        if qn < 1e-12:
            qn = 1e-12
        qw, qx, qy, qz = quats[g, 0] / qn, quats[g, 1] / qn, quats[g, 2] / qn, quats[g, 3] / qn
        r = np.empty(9)
        rotation_of(qw, qx, qy, qz, r)
        # B = R_view @ R_quat; A = B diag(s)
        B = np.empty((3, 3))
        A = np.empty((3, 3))
        for i in range(3):
            for k in range(3):
                B[i, k] = viewmat[i, 0] * r[k] + viewmat[i, 1] * r[3 + k] + viewmat[i, 2] * r[6 + k]
                A[i, k] = B[i, k] * scales[g, k]
        rz = 1.0 / z
        ux = x * rz
        uy = y * rz
        cl_x = min(lim_xp, max(-lim_xn, ux))
        cl_y = min(lim_yp, max(-lim_yn, uy))
        tx = z * cl_x
        ty = z * cl_y
        j00 = fx * rz
        j02 = -fx * tx * rz * rz
        j11 = fy * rz
        j12 = -fy * ty * rz * rz
        t0 = np.empty(3)
        t1 = np.empty(3)
        a = eps2d
        b = 0.0
        c = eps2d
        for k in range(3):
            t0[k] = j00 * A[0, k] + j02 * A[2, k]
            t1[k] = j11 * A[1, k] + j12 * A[2, k]
            a += t0[k] * t0[k]
            b += t0[k] * t1[k]
            c += t1[k] * t1[k]
        det = a * c - b * b
        inv = 1.0 / det
        inv2 = inv * inv
        # conics (c, -b, a) / det -> a, b, c
        g0, g1, g2 = v_conics[g, 0], v_conics[g, 1], v_conics[g, 2]
        va = -g0 * c * c * inv2 + g1 * b * c * inv2 + g2 * (inv - a * c * inv2)
        vb = 2 * g0 * b * c * inv2 - g1 * (inv + 2 * b * b * inv2) + 2 * g2 * a * b * inv2
        vc = g0 * (inv - a * c * inv2) + g1 * a * b * inv2 - g2 * a * a * inv2
        # the opacity factor sqrt(unblurred / det)
        unblurred = (a - eps2d) * (c - eps2d) - b * b
        if unblurred > 0 and v_comp[g] != 0:
            vr = v_comp[g] * 0.5 / math.sqrt(unblurred * inv)
            va += vr * ((c - eps2d) * det - unblurred * c) * inv2
            vc += vr * ((a - eps2d) * det - unblurred * a) * inv2
            vb += vr * (-2 * b * det + unblurred * 2 * b) * inv2
        # a, b, c -> the rows of T = J A
        vj00 = 0.0
        vj02 = 0.0
        vj11 = 0.0
        vj12 = 0.0
        vA = np.empty((3, 3))
        for k in range(3):
            vt0 = 2 * va * t0[k] + vb * t1[k]
            vt1 = vb * t0[k] + 2 * vc * t1[k]
            vA[0, k] = vt0 * j00
            vA[1, k] = vt1 * j11
            vA[2, k] = vt0 * j02 + vt1 * j12
            vj00 += vt0 * A[0, k]
            vj02 += vt0 * A[2, k]
            vj11 += vt1 * A[1, k]
            vj12 += vt1 * A[2, k]
        # J -> rz, tx, ty -> x, y, z
        v_rz = vj00 * fx + vj11 * fy - vj02 * fx * tx * 2 * rz - vj12 * fy * ty * 2 * rz
        v_tx = -vj02 * fx * rz * rz
        v_ty = -vj12 * fy * rz * rz
        v_x = 0.0
        v_y = 0.0
        v_z = v_tx * cl_x + v_ty * cl_y
        if -lim_xn < ux < lim_xp:
            v_x += v_tx * z * rz
            v_rz += v_tx * z * x
        if -lim_yn < uy < lim_yp:
            v_y += v_ty * z * rz
            v_rz += v_ty * z * y
        # means2d = (fx x rz + cx, fy y rz + cy), depth = z
        vu, vv = v_means2d[g, 0], v_means2d[g, 1]
        v_x += vu * fx * rz
        v_y += vv * fy * rz
        v_rz += vu * fx * x + vv * fy * y
        v_z += v_depths[g] - v_rz * rz * rz
        for j in range(3):
            out_v_means[g, j] = viewmat[0, j] * v_x + viewmat[1, j] * v_y + viewmat[2, j] * v_z
        # A = B diag(s), B = R_view R_quat -> the scales and the rotation's entries
        vr9 = np.empty(9)
        for k in range(3):
            vs = 0.0
            for i in range(3):
                vs += vA[i, k] * B[i, k]
            out_v_scales[g, k] = vs
            for j in range(3):
                vr9[3 * j + k] = scales[g, k] * (viewmat[0, j] * vA[0, k] + viewmat[1, j] * vA[1, k]
                                                  + viewmat[2, j] * vA[2, k])
        vw = 2 * (-qz * vr9[1] + qy * vr9[2] + qz * vr9[3] - qx * vr9[5] - qy * vr9[6] + qx * vr9[7])
        vx = 2 * (qy * vr9[1] + qz * vr9[2] + qy * vr9[3] - 2 * qx * vr9[4] - qw * vr9[5] + qz * vr9[6]
                  + qw * vr9[7] - 2 * qx * vr9[8])
        vy = 2 * (-2 * qy * vr9[0] + qx * vr9[1] + qw * vr9[2] + qx * vr9[3] + qz * vr9[5] - qw * vr9[6]
                  + qz * vr9[7] - 2 * qy * vr9[8])
        vz = 2 * (-2 * qz * vr9[0] - qw * vr9[1] + qx * vr9[2] + qw * vr9[3] - 2 * qz * vr9[4] + qy * vr9[5]
                  + qx * vr9[6] + qy * vr9[7])
        # through the normalisation q / |q|
        dot = qw * vw + qx * vx + qy * vy + qz * vz
        out_v_quats[g, 0] = (vw - qw * dot) / qn
        out_v_quats[g, 1] = (vx - qx * dot) / qn
        out_v_quats[g, 2] = (vy - qy * dot) / qn
        out_v_quats[g, 3] = (vz - qz * dot) / qn


def _np32(t: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(t.detach().cpu().numpy(), dtype=np.float32)


def _camera(viewmat: torch.Tensor, K: torch.Tensor) -> tuple[np.ndarray, float, float, float, float]:
    k = K.detach().double().cpu().numpy()
    return viewmat.detach().double().cpu().numpy(), k[0, 0], k[1, 1], k[0, 2], k[1, 2]


def project_arrays(means, quats, scales, opacities, viewmat, K, width, height):
    """The numba projection's outputs as arrays: means2d, conics, depths, radii, opacity
    factor; and the float32 (means, quats, scales) and camera it read."""
    n = means.shape[0]
    arrays = _np32(means), _np32(quats), _np32(scales)
    cam = _camera(viewmat, K)
    m2 = np.zeros((n, 2), np.float32)
    con = np.zeros((n, 3), np.float32)
    dep = np.zeros(n, np.float32)
    rad = np.zeros((n, 2), np.int32)
    comp = np.zeros(n, np.float32)
    project_forward_only(*arrays, _np32(opacities), *cam, width, height, cv.EPS2D, cv.NEAR, cv.EXTENT,
                         m2, con, dep, rad, comp)
    return (m2, con, dep, rad, comp), arrays, cam


class _Project(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means, quats, scales, opacities, viewmat, K, width, height):  # type: ignore[override]
        (m2, con, dep, rad, comp), arrays, cam = project_arrays(means, quats, scales, opacities, viewmat, K,
                                                                width, height)
        ctx.saved = (arrays, cam, width, height, rad)
        ctx.mark_non_differentiable(radii := torch.from_numpy(rad))
        return torch.from_numpy(m2), torch.from_numpy(con), torch.from_numpy(dep), torch.from_numpy(comp), radii

    @staticmethod
    def backward(ctx, v_means2d, v_conics, v_depths, v_comp, _v_radii):  # type: ignore[override]
        (means, quats, scales), cam, width, height, rad = ctx.saved
        n = means.shape[0]
        out = np.empty((n, 3), np.float32), np.empty((n, 4), np.float32), np.empty((n, 3), np.float32)
        grads = [_np32(v) if v is not None else np.zeros(shape, np.float32)
                 for v, shape in ((v_means2d, (n, 2)), (v_conics, (n, 3)), (v_depths, (n,)), (v_comp, (n,)))]
        project_backward(means, quats, scales, *cam, width, height, cv.EPS2D, rad, *grads, *out)
        v_means, v_quats, v_scales = (torch.from_numpy(o) for o in out)
        return v_means, v_quats, v_scales, None, None, None, None, None


def project_differentiable(means, quats, scales, opacities, viewmat, K, width, height) -> Projected:
    """:func:`.projection.project` (the same outputs for the splats it keeps) with its
    backward in one numba kernel; gradients reach the means, quaternions and scales."""
    means2d, conics, depths, comp, radii = _Project.apply(means, quats, scales, opacities, viewmat, K, width, height)
    return Projected(means2d=means2d, conics=conics, depths=depths, radii=radii, opacities=opacities,
                     compensation=comp)
