"""A view's depth from a pair that overlaps: PatchMatch stereo where it is confident, the
monocular prior aligned to it (edge-aware) where it is not.

Why stereo and not the triangulated matches: a few hundred matches spread over a pop-up give
each photo its own guess of the surface between them, and two guesses of one wall are two walls
(the scene tears where a visitor stands between the photos). Stereo measures every textured
pixel both photos see, checked both ways, so the two views' depths describe one surface; the
prior only fills what stereo cannot see or match (textureless walls, what one photo alone sees),
pinned to the stereo depth around it. See ``glados.geometry.patchmatch`` for the matcher and its
measured error.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ...camera import Camera
from ...geometry.depth import align_scale_shift, densify_edge_aware, resize_depth
from ...geometry.patchmatch import PatchMatchSettings, StereoDepth, dense_stereo_pair
from .depth import popup_depth

__all__ = ["FusedDepth", "pair_stereo", "fuse_stereo", "shrunk_view", "MIN_STEREO_SHARE"]

MIN_STEREO_SHARE = 0.02  # below this share of a view's pixels, stereo found nothing to trust


@dataclass
class FusedDepth:
    depth: np.ndarray       # [H,W] float32 z-depth, the pair's units
    confidence: np.ndarray  # [H,W] float32: stereo's where it measured, ``fill_confidence`` elsewhere
    measured: np.ndarray    # [H,W] bool: where the depth is stereo's own


def pair_stereo(image_i: np.ndarray, image_j: np.ndarray, K_i: np.ndarray, K_j: np.ndarray, R: np.ndarray,
                t: np.ndarray, z_i: np.ndarray, z_j: np.ndarray, guides=(None, None),
                settings: PatchMatchSettings = PatchMatchSettings(), seed: int = 0
                ) -> tuple[StereoDepth, StereoDepth] | None:
    """Both views' stereo depth (``x_j = R x_i + t``), searched over the depths the triangulated
    matches span (``z_i``, ``z_j``: their depths in each view) with a margin, and around
    ``guides`` (each view's depth guess, e.g. the matches densified); None when the pair is
    ill-posed for stereo (no baseline to speak of) or too few matches bound the search."""
    z = np.concatenate([z_i[z_i > 0], z_j[z_j > 0]])
    if len(z) < 8:
        return None
    lo, hi = np.percentile(z, [2, 98])
    try:
        return dense_stereo_pair(image_i, image_j, K_i, K_j, R, t, (0.5 * float(lo), 2.0 * float(hi)),
                                 settings=settings, seed=seed, guides=guides)
    except ValueError:  # a degenerate baseline: the caller keeps the matches' depth
        return None


def shrunk_view(image: np.ndarray, K: np.ndarray, long_side: int) -> tuple[np.ndarray, np.ndarray, float]:
    """``image`` resampled (area) to at most ``long_side`` px, its K for those pixels (centres at
    integers, as K is), and the horizontal scale."""
    H, W = image.shape[:2]
    s = min(1.0, long_side / max(H, W))
    w, h = max(8, round(W * s)), max(8, round(H * s))
    small = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)
    return small, Camera(np.asarray(K, np.float64), np.eye(4), W, H).resized(w, h).K, w / W


def fuse_stereo(image: np.ndarray, K: np.ndarray, stereo: StereoDepth, long_side: int = 256,
                fill_confidence: float = 0.05, prior: np.ndarray | None = None) -> FusedDepth | None:
    """``image``'s depth: stereo where valid; elsewhere ``prior`` (a depth in the pair's units,
    e.g. the matches densified; None: the pop-up prior aligned to stereo), blended edge-aware
    (at ``long_side`` px) so the fill meets the measured depth without a step. None when stereo
    measured less than ``MIN_STEREO_SHARE`` of the view."""
    valid = stereo.valid & (stereo.depth > 0)
    if valid.mean() < MIN_STEREO_SHARE:
        return None
    H, W = image.shape[:2]
    small, Ks, _ = shrunk_view(image, K, long_side)
    h, w = small.shape[:2]
    # a small pixel is measured when most of what it covers is
    share = cv2.resize(valid.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)
    depth_sum = cv2.resize(np.where(valid, stereo.depth, 0).astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)
    measured_small = share >= 0.5
    stereo_small = np.where(measured_small, depth_sum / np.maximum(share, 1e-6), 0).astype(np.float32)
    floor = 1e-3 * float(np.median(stereo.depth[valid]))
    if prior is None:
        popup = popup_depth(small, Ks)
        prior_small = align_scale_shift(popup, stereo_small, measured_small).apply(popup)
    else:
        prior_small = resize_depth(prior.astype(np.float32), (w, h))
    # a guess with no depth somewhere (0, inf) would pull the solve there to nothing
    fallback = float(np.median(stereo.depth[valid]))
    prior_small = np.where(np.isfinite(prior_small) & (prior_small > 0), prior_small, fallback)
    prior_aligned = np.maximum(prior_small, floor).astype(np.float32)
    dense = densify_edge_aware(stereo_small, measured_small, small.astype(np.float32) / 255.0, prior_aligned)
    filled = resize_depth(np.maximum(dense, floor).astype(np.float32), (W, H))
    depth = np.where(valid, stereo.depth, filled).astype(np.float32)
    conf = np.where(valid, 0.5 + 0.5 * stereo.confidence, fill_confidence).astype(np.float32)
    return FusedDepth(depth, conf, valid)


def forward_warp_depth(depth_i: np.ndarray, K_i: np.ndarray, R: np.ndarray, t: np.ndarray, K_j: np.ndarray,
                       size_j: tuple[int, int]) -> np.ndarray:
    """View i's surface as view j sees it: each pixel of ``depth_i`` moved into j (``x_j = R x_i
    + t``), the nearest kept per pixel, one-pixel gaps closed from their nearest neighbour; 0
    where i's surface does not reach."""
    W, H = size_j
    h, w = depth_i.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    X = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K_i).T * depth_i[..., None]
    p = (X @ R.T + t) @ K_j.T
    z = p[..., 2]
    ok = (depth_i > 0) & (z > 1e-9)
    x = np.round(p[..., 0] / np.where(ok, z, 1.0)).astype(np.int64)
    y = np.round(p[..., 1] / np.where(ok, z, 1.0)).astype(np.int64)
    ok &= (x >= 0) & (x < W) & (y >= 0) & (y < H)
    inv = np.zeros(H * W)
    np.maximum.at(inv, (y[ok] * W + x[ok]), 1.0 / z[ok])  # the nearest surface wins
    inv = inv.reshape(H, W)
    grown = cv2.dilate(inv.astype(np.float32), np.ones((3, 3), np.uint8))
    inv = np.where(inv > 0, inv, grown)
    return np.where(inv > 0, 1.0 / np.maximum(inv, 1e-12), 0.0).astype(np.float32)


def agree_with_other(fused: FusedDepth, other_depth: np.ndarray, K_other: np.ndarray, R: np.ndarray,
                     t: np.ndarray, K: np.ndarray, tolerance: float = 0.05) -> FusedDepth:
    """``fused`` (view j's depth) taking the other view's surface (``other_depth``, its z-depth;
    ``x_j = R x_other + t``) where stereo did not measure j and that surface is nearer than j's
    own guess or within ``tolerance`` of it: where both photos see one surface, they describe it
    with one depth. Where j's guess is nearer by more than that, j sees something in front of
    it (an occluder the other view does not see as such) and keeps its own."""
    H, W = fused.depth.shape
    seen = forward_warp_depth(other_depth, K_other, R, t, K, (W, H))
    take = ~fused.measured & (seen > 0) & (seen < fused.depth * (1 + tolerance))
    return FusedDepth(np.where(take, seen, fused.depth).astype(np.float32), fused.confidence, fused.measured)
