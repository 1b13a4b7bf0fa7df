"""A weight-free monocular depth prior: the photo popped up into a simple 3D layout.

The camera is taken as level at eye height (the horizon at the principal point, or
just below a detected sky). Below a per-column ground contact line the floor is a
plane; above it, vertical surfaces stand on the floor at the contact line's distance;
sky is far away. Edge-aware smoothing (a joint bilateral pass guided by the photo)
rounds the pieces off. The result is a plausible shape, up to scale: callers align it
to known depth wherever they have some.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from ...io.pixels import to_uint8
from ..base import DepthEstimator

__all__ = ["PopupDepth", "popup_depth"]

EYE_HEIGHT = 1.6     # units of the returned depth (metre-like)
FAR_FACTOR = 4.0     # sky = this x the farthest wall


def _sky_mask(rgb: np.ndarray) -> np.ndarray:
    """Bright, low-texture, blue-or-white pixels connected to the top edge."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV).astype(np.float32)
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
    tex = cv2.blur(np.abs(cv2.Laplacian(gray, cv2.CV_32F)), (7, 7))
    blue = (hsv[..., 0] > 85) & (hsv[..., 0] < 135) & (hsv[..., 1] > 35) & (hsv[..., 2] > 110)
    white = (hsv[..., 1] < 30) & (hsv[..., 2] > 215)
    sky = np.zeros(rgb.shape[:2], bool)
    for cand, min_top in ((blue & (tex < 5), 0.05), (white & (tex < 3), 0.6)):
        # overcast sky must span most of the top edge (white walls indoors rarely do)
        n, labels = cv2.connectedComponents(cand.astype(np.uint8), connectivity=4)
        for lab in set(np.unique(labels[0][cand[0]]).tolist()) - {0}:
            if (labels[0] == lab).mean() >= min_top:
                sky |= labels == lab
    if sky.mean() < 0.02:
        return np.zeros_like(sky)
    return sky


def _contact_line(gray: np.ndarray, horizon: float) -> np.ndarray:
    """Per column, the row where the floor meets what stands on it: the strongest
    horizontal edge between the horizon and the bottom, smoothed across columns."""
    H, W = gray.shape
    lo = int(min(H - 2, max(horizon + 0.08 * H, 1)))
    gy = np.abs(cv2.Sobel(cv2.GaussianBlur(gray, (5, 5), 1.5), cv2.CV_32F, 0, 1, ksize=3))
    band = gy[lo:H - 1]
    if band.shape[0] < 2:
        return np.full(W, H - 1.0)
    rows = np.arange(lo, H - 1, dtype=np.float32)[:, None]
    # favour edges nearer the horizon a little (the floor's far boundary), damp the noise
    score = cv2.blur(band, (9, 3)) * (1.0 - 0.3 * (rows - lo) / max(H - lo, 1))
    line = lo + np.argmax(score, axis=0).astype(np.float32)
    weak = score.max(0) < 0.5 * np.median(score.max(0)) + 1e-3
    line[weak] = lo + 0.45 * (H - lo)
    from scipy.ndimage import median_filter

    return median_filter(line, size=max(3, (W // 12) | 1), mode="nearest").astype(np.float32)


def popup_depth(rgb: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Depth [H,W] of a uint8 RGB photo with intrinsics ``K`` (float32, > 0)."""
    H, W = rgb.shape[:2]
    f, cy = float(K[1, 1]), float(K[1, 2])
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
    sky = _sky_mask(rgb)
    horizon = cy
    if sky.any():
        sky_bottom = np.percentile(np.nonzero(sky)[0], 90)
        horizon = max(cy, float(sky_bottom) + 2)
    horizon = min(horizon, H - 0.2 * H)
    contact = np.maximum(_contact_line(gray, horizon), horizon + 2)
    v = np.arange(H, dtype=np.float32)[:, None]
    ground = f * EYE_HEIGHT / np.maximum(v - horizon, 1.0)           # floor plane below the horizon
    wall = f * EYE_HEIGHT / np.maximum(contact - horizon, 1.0)[None]  # what stands on the contact line
    depth = np.where(v >= contact[None], ground, np.broadcast_to(wall, (H, W)))
    far = FAR_FACTOR * float(np.max(wall))
    depth = np.minimum(depth, far)
    depth = np.where(sky, far, depth).astype(np.float32)
    # edge-aware smoothing in inverse depth, guided by the photo
    inv = (1.0 / depth).astype(np.float32)
    guide = cv2.cvtColor(rgb, cv2.COLOR_RGB2LAB).astype(np.float32)
    try:
        smooth = cv2.ximgproc.jointBilateralFilter(guide, inv, 9, 12.0, 5.0)  # contrib builds only
    except AttributeError:
        smooth = inv
        for _ in range(2):
            smooth = cv2.bilateralFilter(smooth, 9, float(np.std(smooth)) + 1e-6, 5.0)
    return (1.0 / np.maximum(smooth, 1e-6)).astype(np.float32)


class PopupDepth(DepthEstimator):
    def __init__(self, focal_guess: float = 0.9):
        self.focal_guess = focal_guess

    def depth(self, image: torch.Tensor, K: np.ndarray | None = None) -> torch.Tensor:
        rgb = to_uint8(image)
        if K is None:
            from ...geometry.panorama import default_K

            K = default_K(rgb.shape[1], rgb.shape[0], self.focal_guess)
        return torch.from_numpy(popup_depth(rgb, K))
