"""Plane-sweep refinement of a depth map against a second calibrated view.

Where two photos overlap with a baseline, the depth interpolated between sparse
matches is only a guess; here every pixel of view i tries depths around that guess,
warps view j onto it for each, and keeps the depth whose patch agrees best (zero-mean
normalised cross-correlation). Pixels with a clear, good agreement get it; the others
keep the guess.
"""

from __future__ import annotations

import cv2
import numpy as np

from .two_view import pixel_rays

__all__ = ["plane_sweep_refine"]


def _ncc(a: np.ndarray, b: np.ndarray, k: int) -> np.ndarray:
    mean = lambda x: cv2.boxFilter(x, -1, (k, k), borderType=cv2.BORDER_REFLECT)  # noqa: E731
    ma, mb = mean(a), mean(b)
    va = mean(a * a) - ma * ma
    vb = mean(b * b) - mb * mb
    cov = mean(a * b) - ma * mb
    return cov / np.sqrt(np.maximum(va * vb, 1e-8))


def plane_sweep_refine(
    image_i: np.ndarray, depth_i: np.ndarray, K_i: np.ndarray,
    image_j: np.ndarray, K_j: np.ndarray, R: np.ndarray, t: np.ndarray,
    *, span: float = 0.35, hypotheses: int = 33, patch: int = 7, min_ncc: float = 0.6,
) -> tuple[np.ndarray, np.ndarray]:
    """Refined depth of view i and a mask of the pixels that were refined.

    ``x_j = R x_i + t``; depths are tried in ``[d/(1+span), d(1+span)]`` (log-spaced)."""
    H, W = depth_i.shape
    gi = cv2.cvtColor(image_i, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
    gj = cv2.cvtColor(image_j, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
    rays = pixel_rays(W, H, K_i)
    best = np.full((H, W), -2.0, np.float32)
    best_d = depth_i.astype(np.float32).copy()
    factors = np.exp(np.linspace(-np.log1p(span), np.log1p(span), hypotheses))
    for f in factors:
        d = depth_i * f
        X = rays * d[..., None]
        Xj = X @ R.T + t
        z = Xj[..., 2]
        front = z > 1e-6
        p = Xj @ K_j.T
        mx = np.where(front, p[..., 0] / np.where(front, z, 1), -10).astype(np.float32)
        my = np.where(front, p[..., 1] / np.where(front, z, 1), -10).astype(np.float32)
        warped = cv2.remap(gj, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=-1)
        inside = front & (mx >= 0) & (mx <= gj.shape[1] - 1) & (my >= 0) & (my <= gj.shape[0] - 1)
        score = _ncc(gi, warped, patch).astype(np.float32)
        score[~inside] = -2
        better = score > best
        best_d = np.where(better, d, best_d).astype(np.float32)
        best = np.where(better, score, best)
    texture = cv2.boxFilter(gi * gi, -1, (patch, patch)) - cv2.boxFilter(gi, -1, (patch, patch)) ** 2
    ok = (best >= min_ncc) & (texture > 1e-4)
    # a clear winner: the best depth is not at the edge of the range
    at_edge = (np.abs(best_d / np.maximum(depth_i, 1e-9) - factors[0]) < 1e-6) | \
              (np.abs(best_d / np.maximum(depth_i, 1e-9) - factors[-1]) < 1e-6)
    ok &= ~at_edge
    refined = np.where(ok, best_d, depth_i).astype(np.float32)
    refined = np.where(ok, cv2.medianBlur(refined, 5), refined)
    return refined, ok
