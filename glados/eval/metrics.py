"""Metrics of the evaluation protocol, as pure functions over renders and cameras."""

from __future__ import annotations

import cv2
import numpy as np
import torch

from ..camera import Camera, rotation_angle_deg
from ..geometry.consistency import consistency_error
from ..fitting.fit import ssim as _ssim
from ..render import render
from ..splats import Gaussians, Provenance, rgb_to_sh
from ..stages.common import psnr  # one PSNR for stages, tests and the report (optionally masked)

__all__ = [
    "psnr", "ssim", "hole_fraction", "coverage_along", "photo_error", "rotation_error_deg", "generated_share",
    "consistency_error",
]


def ssim(a: torch.Tensor, b: torch.Tensor) -> float:
    return float(_ssim(a.float(), b.float()))


def hole_fraction(alpha: torch.Tensor, threshold: float = 0.5) -> float:
    return float((alpha < threshold).float().mean())


def coverage_along(g: Gaussians, cameras: list[Camera], threshold: float = 0.5, backend=None) -> list[float]:
    """Hole fraction (alpha < threshold) of every camera of a path."""
    with torch.no_grad():
        return [hole_fraction(render(g, c, backend=backend).alpha, threshold) for c in cameras]


def _sample(img: np.ndarray, mx: np.ndarray, my: np.ndarray) -> np.ndarray:
    n = len(mx)
    rows = -(-n // 1024)
    pad = rows * 1024 - n
    gx = np.pad(mx, (0, pad), constant_values=-1).reshape(rows, 1024).astype(np.float32)
    gy = np.pad(my, (0, pad), constant_values=-1).reshape(rows, 1024).astype(np.float32)
    return cv2.remap(img.astype(np.float32), gx, gy, cv2.INTER_LINEAR).reshape(rows * 1024, *img.shape[2:])[:n]


def photo_error(rgb: np.ndarray, depth: np.ndarray, alpha: np.ndarray, cam: Camera, photo: np.ndarray,
                photo_cam: Camera, alpha_min: float = 0.5) -> tuple[float, int]:
    """The paper's Photo metric for one generated view: warp it into a real camera with
    its rendered depth; MSE against the real photo over the pixels that land in it with
    valid depth, and their count. ``photo`` is [H,W,3] in [0,1] at ``photo_cam``'s size."""
    ok = (alpha > alpha_min) & np.isfinite(depth) & (depth > 0)
    if not ok.any():
        return float("nan"), 0
    pts = cam.unproject(np.where(ok, depth, 1.0))[ok]
    uv, z = photo_cam.project(pts)
    inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= photo_cam.width - 1) & (uv[:, 1] >= 0) & \
             (uv[:, 1] <= photo_cam.height - 1)
    if not inside.any():
        return float("nan"), 0
    real = _sample(photo, uv[inside, 0], uv[inside, 1])
    mse = float(((rgb[ok][inside] - real) ** 2).mean())
    return mse, int(inside.sum())


def rotation_error_deg(ours_a: np.ndarray, ours_b: np.ndarray, true_a: np.ndarray, true_b: np.ndarray) -> float:
    """Angle between our relative rotation A->B and the dataset's (world-to-camera 4x4s)."""
    return rotation_angle_deg(true_b[:3, :3] @ true_a[:3, :3].T, ours_b[:3, :3] @ ours_a[:3, :3].T)


def generated_share(g: Gaussians, cameras: list[Camera], backend=None) -> dict[str, float]:
    """Shares of the Gaussians, and of what the path shows, that are observed, anchor or generated."""
    codes = g.provenance
    counts = {
        "observed": float(Provenance.is_observed(codes).float().mean()) if len(g) else 0.0,
        "anchor": float(Provenance.is_anchor(codes).float().mean()) if len(g) else 0.0,
        "generated": float(Provenance.is_generated(codes).float().mean()) if len(g) else 0.0,
    }
    tint = torch.zeros(len(g), 3)
    tint[Provenance.is_observed(codes), 0] = 1
    tint[Provenance.is_anchor(codes), 1] = 1
    tint[Provenance.is_generated(codes), 2] = 1
    painted = Gaussians(g.means, g.log_scales, g.quats, g.opacity_logits, rgb_to_sh(tint)[:, None, :], g.provenance)
    totals = torch.zeros(3)
    with torch.no_grad():
        for c in cameras:
            totals += render(painted, c, backend=backend).rgb.reshape(-1, 3).sum(0)
    area = totals / totals.sum().clamp_min(1e-9)
    return {**{f"{k}_gaussians": round(v, 5) for k, v in counts.items()},
            "observed_area": round(float(area[0]), 5), "anchor_area": round(float(area[1]), 5),
            "generated_area": round(float(area[2]), 5)}
