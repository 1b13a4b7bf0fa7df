"""EWA projection of 3D Gaussians to screen space, differentiable, in plain torch.

Written element-wise on [N] tensors (measured ~1.7x faster on the CPU than batched 3x3
matrix products): the pure-PyTorch reference backend's, and what the CPU backend's numba projection
is tested against (:mod:`._project_grad`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from . import conventions as cv


@dataclass
class Projected:
    means2d: torch.Tensor   # [N,2] pixel coordinates (half-pixel convention)
    conics: torch.Tensor    # [N,3] inverse 2D covariance (a, b, c)
    depths: torch.Tensor    # [N] camera z
    radii: torch.Tensor     # [N,2] int32 binning half-extent in px; 0 = culled
    opacities: torch.Tensor  # [N] activated opacity
    # [N] sqrt(det(cov2d) / det(cov2d + EPS2D I)): the opacity factor of the "antialiased"
    # convention (gsplat's rasterize_mode="antialiased", Mip-Splatting, Spark's default)
    compensation: torch.Tensor | None = None


def distances_from_camera(means: torch.Tensor, viewmat: torch.Tensor) -> torch.Tensor:
    """[N] each splat centre's distance from the camera centre: Spark's default sort key."""
    return (means @ viewmat[:3, :3].T + viewmat[:3, 3]).norm(dim=-1)


def quat_to_rotmat_elements(q: torch.Tensor) -> list[torch.Tensor]:
    """Row-major rotation matrix entries [9 x (N,)] of normalised wxyz quaternions."""
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    w, x, y, z = q.unbind(-1)
    return [
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ]


def project(
    means: torch.Tensor,
    quats: torch.Tensor,
    scales: torch.Tensor,
    opacities: torch.Tensor,
    viewmat: torch.Tensor,
    K: torch.Tensor,
    width: int,
    height: int,
) -> Projected:
    """Project Gaussians with a world->camera ``viewmat`` [4,4] and pinhole ``K`` [3,3]
    given in the half-pixel convention (pixel (0,0) covers [0,1]^2)."""
    R = viewmat[:3, :3]
    t = viewmat[:3, 3]
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]

    p = means @ R.T + t
    x, y, z = p.unbind(-1)
    in_front = z > cv.NEAR
    zs = torch.where(in_front, z, torch.ones_like(z))
    rz = 1.0 / zs

    # Rotation of the Gaussian into camera space: A = R_view @ R_quat @ diag(s).
    q = quat_to_rotmat_elements(quats)
    sx, sy, sz = scales.unbind(-1)
    A = []
    for i in range(3):
        r0, r1, r2 = R[i, 0], R[i, 1], R[i, 2]
        A.append(
            [
                (r0 * q[0] + r1 * q[3] + r2 * q[6]) * sx,
                (r0 * q[1] + r1 * q[4] + r2 * q[7]) * sy,
                (r0 * q[2] + r1 * q[5] + r2 * q[8]) * sz,
            ]
        )

    # Jacobian of the pinhole at the (frustum-clamped) mean, as gsplat does.
    lim_x_pos = (width - cx) / fx + 0.3 * (0.5 * width / fx)
    lim_x_neg = cx / fx + 0.3 * (0.5 * width / fx)
    lim_y_pos = (height - cy) / fy + 0.3 * (0.5 * height / fy)
    lim_y_neg = cy / fy + 0.3 * (0.5 * height / fy)
    tx = zs * torch.minimum(lim_x_pos, torch.maximum(-lim_x_neg, x * rz))
    ty = zs * torch.minimum(lim_y_pos, torch.maximum(-lim_y_neg, y * rz))
    j00, j02 = fx * rz, -fx * tx * rz * rz
    j11, j12 = fy * rz, -fy * ty * rz * rz

    # T = J A (2x3); cov2d = T T^T.
    t0 = [j00 * A[0][k] + j02 * A[2][k] for k in range(3)]
    t1 = [j11 * A[1][k] + j12 * A[2][k] for k in range(3)]
    a = t0[0] * t0[0] + t0[1] * t0[1] + t0[2] * t0[2] + cv.EPS2D
    b = t0[0] * t1[0] + t0[1] * t1[1] + t0[2] * t1[2]
    c = t1[0] * t1[0] + t1[1] * t1[1] + t1[2] * t1[2] + cv.EPS2D
    det = a * c - b * b
    det_unblurred = (a - cv.EPS2D) * (c - cv.EPS2D) - b * b
    ok = in_front & (det > 0) & (opacities >= cv.ALPHA_MIN)
    inv_det = 1.0 / torch.where(ok, det, torch.ones_like(det))
    conics = torch.stack([c * inv_det, -b * inv_det, a * inv_det], dim=-1)
    compensation = torch.sqrt((det_unblurred * inv_det).clamp_min(0.0))

    means2d = torch.stack([fx * x * rz + cx, fy * y * rz + cy], dim=-1)

    with torch.no_grad():
        rx = torch.ceil(cv.EXTENT * torch.sqrt(a.clamp_min(0)))
        ry = torch.ceil(cv.EXTENT * torch.sqrt(c.clamp_min(0)))
        mx, my = means2d[:, 0], means2d[:, 1]
        on_screen = (mx + rx > 0) & (mx - rx < width) & (my + ry > 0) & (my - ry < height)
        keep = ok & on_screen & torch.isfinite(mx) & torch.isfinite(my)
        radii = torch.stack([rx, ry], dim=-1).nan_to_num(0.0)
        radii = torch.where(keep[:, None], radii, torch.zeros_like(radii)).to(torch.int32)

    return Projected(means2d=means2d, conics=conics, depths=z, radii=radii, opacities=opacities,
                     compensation=compensation)
