"""Multi-view consistency of a scene: neighbouring views warped into each other.

Each view's pixels are lifted with the view's rendered depth, projected into its
neighbour and compared with the neighbour's render where both see the same surface
(both opaque, the depths agreeing). A scene whose content changes with the viewpoint
(floaters, smeared splats, semi-transparent layers) scores worse.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from ..camera import Camera
from ..render import render

__all__ = ["pair_warp_error", "consistency_error"]


def pair_warp_error(rgb_i, depth_i, alpha_i, cam_i: Camera, rgb_j, depth_j, alpha_j, cam_j: Camera,
                    alpha_min: float = 0.5, depth_tol: float = 0.05) -> tuple[float, int]:
    """(sum of mean-abs RGB error, pixel count) of view i warped into view j."""
    ok = alpha_i > alpha_min
    if not ok.any():
        return 0.0, 0
    pts = cam_i.unproject(np.where(ok, depth_i, 1.0))[ok]
    uv, z = cam_j.project(pts)
    mx, my = uv[:, 0].astype(np.float32), uv[:, 1].astype(np.float32)
    inside = (z > 0) & (mx >= 0) & (mx <= cam_j.width - 1) & (my >= 0) & (my <= cam_j.height - 1)
    if not inside.any():
        return 0.0, 0
    def sample(img: np.ndarray) -> np.ndarray:
        # remap wants a 2D map under 32767 wide: lay the points out in rows of 1024
        n = len(mx)
        rows = -(-n // 1024)
        pad = rows * 1024 - n
        gx = np.pad(mx, (0, pad), constant_values=-1).reshape(rows, 1024)
        gy = np.pad(my, (0, pad), constant_values=-1).reshape(rows, 1024)
        out = cv2.remap(img.astype(np.float32), gx, gy, cv2.INTER_LINEAR)
        return out.reshape(rows * 1024, *img.shape[2:])[:n]

    a_j = sample(alpha_j)
    d_j = sample(depth_j)
    c_j = sample(rgb_j)
    valid = inside & (a_j > alpha_min) & (np.abs(d_j - z) < depth_tol * np.maximum(z, 1e-9))
    if not valid.any():
        return 0.0, 0
    err = np.abs(rgb_i[ok][valid] - c_j[valid]).mean(-1)
    return float(err.sum()), int(valid.sum())


def consistency_error(gaussians, cameras: list[Camera], backend=None) -> float:
    """Mean photometric error between neighbouring cameras, both ways (0..1 RGB units)."""
    with torch.no_grad():
        outs = [render(gaussians, c, backend=backend) for c in cameras]
    arr = [(o.rgb.clamp(0, 1).numpy(), o.depth.numpy(), o.alpha.numpy()) for o in outs]
    total, count = 0.0, 0
    for i in range(len(cameras) - 1):
        for a, b in ((i, i + 1), (i + 1, i)):
            s, n = pair_warp_error(*arr[a], cameras[a], *arr[b], cameras[b])
            total += s
            count += n
    return total / count if count else float("nan")
