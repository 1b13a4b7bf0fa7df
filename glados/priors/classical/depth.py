"""A weight-free monocular depth prior: the photo popped up into a simple 3D layout.

Below a per-column ground contact line the floor is a plane at eye height; above it,
vertical surfaces stand on the floor at the contact point's distance; sky is far away.
Edge-aware smoothing (a joint bilateral pass guided by the photo) rounds the pieces off.
The result is a plausible shape, up to scale: callers align it to known depth wherever
they have some.

Without a measured vertical the camera is taken as level (the horizon at the principal
point's row, or just below a detected sky). Given the camera's down direction
(``gravity``, camera coordinates) the same layout is built in the levelled frame: the
horizon is the image line where rays are horizontal (tilted by roll, shifted by pitch)
and the floor is the plane at eye height below the camera along gravity.
``PopupDepth`` measures that vertical from the photo's vanishing points when they are
trustworthy.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict

import cv2
import numpy as np
import torch

from ...io.pixels import to_uint8
from ..base import DepthEstimator

__all__ = ["PopupDepth", "popup_depth", "horizon_rows"]

EYE_HEIGHT = 1.6     # units of the returned depth (metre-like)
FAR_FACTOR = 4.0     # sky = this x the farthest wall
FRAME_CACHE = 256    # measured verticals kept by PopupDepth (one small vector per image)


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


def _contact_line_per_column(gray: np.ndarray, horizon: np.ndarray) -> np.ndarray:
    """``_contact_line`` with a horizon row per column (a tilted horizon): each column
    searches below its own horizon. A constant horizon gives ``_contact_line``'s answer."""
    H, W = gray.shape
    lo = np.clip(horizon + 0.08 * H, 1, H - 2).astype(np.int64)
    top = int(lo.min())
    gy = np.abs(cv2.Sobel(cv2.GaussianBlur(gray, (5, 5), 1.5), cv2.CV_32F, 0, 1, ksize=3))
    band = gy[top:H - 1]
    if band.shape[0] < 2:
        return np.full(W, H - 1.0, np.float32)
    rows = np.arange(top, H - 1, dtype=np.float32)[:, None]
    lo_f = lo.astype(np.float32)[None]
    score = cv2.blur(band, (9, 3)) * (1.0 - 0.3 * (rows - lo_f) / np.maximum(H - lo_f, 1))
    score = np.where(rows >= lo_f, score, -1.0)          # only below this column's horizon
    line = top + np.argmax(score, axis=0).astype(np.float32)
    peak = score.max(0)
    weak = peak < 0.5 * np.median(peak) + 1e-3
    line[weak] = (lo_f[0] + 0.45 * (H - lo_f[0]))[weak]
    from scipy.ndimage import median_filter

    return median_filter(line, size=max(3, (W // 12) | 1), mode="nearest").astype(np.float32)


def _smooth(rgb: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Edge-aware smoothing in inverse depth, guided by the photo."""
    inv = (1.0 / depth).astype(np.float32)
    guide = cv2.cvtColor(rgb, cv2.COLOR_RGB2LAB).astype(np.float32)
    try:
        smooth = cv2.ximgproc.jointBilateralFilter(guide, inv, 9, 12.0, 5.0)  # contrib builds only
    except AttributeError:
        smooth = inv
        for _ in range(2):
            smooth = cv2.bilateralFilter(smooth, 9, float(np.std(smooth)) + 1e-6, 5.0)
    return (1.0 / np.maximum(smooth, 1e-6)).astype(np.float32)


def _horizon_line(K: np.ndarray, gravity: np.ndarray) -> np.ndarray:
    """l with l . [u, v, 1] = r . g for the ray r = K^-1 [u, v, 1] (z = 1) and unit gravity g."""
    g = np.asarray(gravity, np.float64).reshape(3)
    g = g / np.linalg.norm(g)
    return np.linalg.inv(np.asarray(K, np.float64)).T @ g


def horizon_rows(K: np.ndarray, gravity: np.ndarray, width: int) -> np.ndarray:
    """Per image column, the (fractional) row of the true horizon: where the ray
    K^-1 [u, v, 1] is orthogonal to ``gravity`` (camera coordinates, pointing down)."""
    l = _horizon_line(K, gravity)
    if l[1] <= 0:
        raise ValueError("gravity must point down the image (a positive y component)")
    return (-(l[0] * np.arange(width) + l[2]) / l[1]).astype(np.float64)


def _popup_level(rgb: np.ndarray, K: np.ndarray) -> np.ndarray:
    """The level-camera pop-up (horizon at the principal point's row or below the sky)."""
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
    return _smooth(rgb, depth)


def _popup_levelled(rgb: np.ndarray, K: np.ndarray, gravity: np.ndarray) -> np.ndarray:
    """The pop-up in the levelled frame of a camera whose down direction is ``gravity``.

    With r = K^-1 [u, v, 1] (z = 1) and s = r . g - delta (delta >= 0 only where a sky
    pushes the horizon down, as the level path does): the horizon is the line s = 0, the
    floor has z_cam = EYE_HEIGHT / s, and above a column's contact point (u, c) stands a
    surface at the contact point's horizontal distance d_h, z_cam = d_h / |r_h| with r_h
    the ray's part orthogonal to g. For g = (0, 1, 0) this is the level pop-up."""
    H, W = rgb.shape[:2]
    g = np.asarray(gravity, np.float64).reshape(3)
    g = g / np.linalg.norm(g)
    Kinv = np.linalg.inv(np.asarray(K, np.float64))
    l = Kinv.T @ g
    if l[1] <= 0:
        raise ValueError("gravity must point down the image (a positive y component)")
    u = np.arange(W, dtype=np.float64)
    v = np.arange(H, dtype=np.float64)[:, None]
    rg = l[0] * u[None] + l[1] * v + l[2]                     # r . g per pixel, grows downwards
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
    sky = _sky_mask(rgb)
    delta = 0.0
    if sky.any():  # the horizon at least 2 px below most of the sky (as the level path)
        delta = max(0.0, float(np.percentile(rg[sky], 90)) + 2 * l[1])
    # ... and nowhere below 80 % of the image height (room for the contact search)
    delta = min(delta, min(0.0, l[0] * (W - 1)) + l[1] * 0.8 * H + l[2])
    horizon = (delta - l[0] * u - l[2]) / l[1]                # per column, where s = 0
    contact = np.maximum(_contact_line_per_column(gray, horizon).astype(np.float64), horizon + 2)
    s = rg - delta
    ground = EYE_HEIGHT / np.maximum(s, l[1])                 # floor: s >= one pixel's worth
    # the contact points on the floor, their horizontal distance from the camera
    rc = np.stack([u, contact, np.ones(W)], 0)
    rc = Kinv @ rc
    rc = rc / rc[2:3]
    rcg = g @ rc
    z_c = EYE_HEIGHT / np.maximum(rcg - delta, l[1])
    d_h = z_c * np.sqrt(np.maximum((rc ** 2).sum(0) - rcg ** 2, 1e-12))
    # every pixel's ray: horizontal length (z = 1 rays)
    rays = np.stack(np.broadcast_arrays(u[None], v, np.ones((1, 1))), -1) @ Kinv.T
    rays = rays / rays[..., 2:3]
    r_h = np.sqrt(np.maximum((rays ** 2).sum(-1) - (rays @ g) ** 2, 1e-12))
    wall = d_h[None] / r_h
    depth = np.where(v >= contact[None], ground, wall)
    far = FAR_FACTOR * float(np.max(z_c))
    depth = np.minimum(depth, far)
    depth = np.where(sky, far, depth).astype(np.float32)
    return _smooth(rgb, depth)


def popup_depth(rgb: np.ndarray, K: np.ndarray, gravity: np.ndarray | None = None) -> np.ndarray:
    """Depth [H,W] of a uint8 RGB photo with intrinsics ``K`` (float32, > 0).

    ``gravity``: the unit down direction in camera coordinates (e.g. a Manhattan
    frame's), pointing down the image; None takes the camera as level."""
    if gravity is None:
        return _popup_level(rgb, K)
    return _popup_levelled(rgb, K, gravity)


class PopupDepth(DepthEstimator):
    """The pop-up prior; with ``level_from_lines`` the photo's vertical is measured from
    its vanishing points (``geometry.vanishing``) and used when it is confident."""

    def __init__(self, focal_guess: float = 0.9, level_from_lines: bool = True):
        self.focal_guess = focal_guess
        self.level_from_lines = level_from_lines
        self._gravity: OrderedDict[str, np.ndarray | None] = OrderedDict()

    def gravity(self, rgb: np.ndarray, K: np.ndarray | None, K_used: np.ndarray) -> np.ndarray | None:
        """The measured down direction for intrinsics ``K_used``, or None (level);
        cached per image bytes and K."""
        h = hashlib.sha1(rgb.tobytes())
        h.update(repr(rgb.shape).encode())
        h.update(b"none" if K is None else np.asarray(K, np.float64).tobytes())
        h.update(np.asarray(K_used, np.float64).tobytes())
        key = h.hexdigest()
        if key in self._gravity:
            self._gravity.move_to_end(key)
            return self._gravity[key]
        from ...geometry.vanishing import frame_from_image

        fr = frame_from_image(rgb, None if K is None else np.asarray(K, np.float64))
        g = None
        if fr is not None and fr.vertical_confident:
            # keep the measured horizon line where it is in the image, whatever K the
            # frame used (its own focal estimate when K was not given)
            g = np.asarray(K_used, np.float64).T @ np.linalg.inv(fr.K).T @ fr.gravity
            g = g / np.linalg.norm(g)
            if _horizon_line(K_used, g)[1] <= 0:
                g = None
        self._gravity[key] = g
        while len(self._gravity) > FRAME_CACHE:
            self._gravity.popitem(last=False)
        return g

    def depth(self, image: torch.Tensor, K: np.ndarray | None = None) -> torch.Tensor:
        rgb = to_uint8(image)
        K_used = K
        if K_used is None:
            from ...geometry.panorama import default_K

            K_used = default_K(rgb.shape[1], rgb.shape[0], self.focal_guess)
        g = self.gravity(rgb, K, K_used) if self.level_from_lines else None
        return torch.from_numpy(popup_depth(rgb, K_used, g))
