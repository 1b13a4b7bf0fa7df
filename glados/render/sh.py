"""Real spherical harmonics up to degree 3 (the 3DGS basis), in torch."""

from __future__ import annotations

import torch

C0 = 0.28209479177387814
C1 = 0.4886025119029199
C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
C3 = (
    -0.5900435899266435,
    2.890611442640554,
    -0.4570457994644658,
    0.3731763325901154,
    -0.4570457994644658,
    1.445305721320277,
    -0.5900435899266435,
)


def eval_sh(sh: torch.Tensor, dirs: torch.Tensor | None, degree: int) -> torch.Tensor:
    """Colour [N,3] from SH coefficients [N,K,3] seen along unit ``dirs`` [N,3].

    Returns the raw SH value (viewers add 0.5 and clamp at 0 afterwards).
    """
    out = C0 * sh[:, 0]
    if degree == 0:
        return out
    x, y, z = dirs[:, 0:1], dirs[:, 1:2], dirs[:, 2:3]
    out = out - C1 * y * sh[:, 1] + C1 * z * sh[:, 2] - C1 * x * sh[:, 3]
    if degree == 1:
        return out
    xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
    out = (
        out
        + C2[0] * xy * sh[:, 4]
        + C2[1] * yz * sh[:, 5]
        + C2[2] * (2.0 * zz - xx - yy) * sh[:, 6]
        + C2[3] * xz * sh[:, 7]
        + C2[4] * (xx - yy) * sh[:, 8]
    )
    if degree == 2:
        return out
    return (
        out
        + C3[0] * y * (3 * xx - yy) * sh[:, 9]
        + C3[1] * xy * z * sh[:, 10]
        + C3[2] * y * (4 * zz - xx - yy) * sh[:, 11]
        + C3[3] * z * (2 * zz - 3 * xx - 3 * yy) * sh[:, 12]
        + C3[4] * x * (4 * zz - xx - yy) * sh[:, 13]
        + C3[5] * z * (xx - yy) * sh[:, 14]
        + C3[6] * x * (xx - 3 * yy) * sh[:, 15]
    )


def keep_colours_in_range(sh: torch.Tensor) -> torch.Tensor:
    """``sh`` [N, K, 3] changed in place (and returned) so that every splat's base colour (the
    DC term, 0.5 + C0 * sh[:, 0]) lies in [0, 1]. Formats that store that colour in 8 bits
    (.splat, SPZ, Spark's packed splats) clip it at 0 and 1; the higher terms they store apart
    (SPZ, Spark) or not at all (.splat), so only the DC term needs to fit; they are left as
    they are."""
    with torch.no_grad():
        sh[:, 0] = ((C0 * sh[:, 0] + 0.5).clamp(0.0, 1.0) - 0.5) / C0
    return sh
