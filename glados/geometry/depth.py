"""Depth maps: aligning a predicted depth to known depth, densifying sparse depth,
propagating residuals into holes, and finding depth edges.

All functions take and return numpy float arrays [H,W] (z-depth) and bool masks.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

__all__ = [
    "aligned_depth",
    "ScaleShift", "align_scale_shift", "densify_edge_aware", "propagate_residual", "depth_edges",
    "resize_depth",
]


@dataclass
class ScaleShift:
    scale: float
    shift: float
    method: str      # "least-squares" | "median-ratio" | "identity"
    n: int           # pixels used

    def apply(self, depth: np.ndarray) -> np.ndarray:
        return depth * self.scale + self.shift


def align_scale_shift(pred: np.ndarray, target: np.ndarray, mask: np.ndarray, *, min_pixels: int = 20,
                      weights: np.ndarray | None = None) -> ScaleShift:
    """Least-squares ``scale * pred + shift`` ~ ``target`` on ``mask``.

    Falls back to the median ratio (no shift) when the least-squares scale is not
    positive, the fit is degenerate (too few pixels, no spread in ``pred``) or its shift
    would take most of the depth away anywhere in ``pred``, and to the identity when
    there is nothing to fit.
    """
    m = mask & np.isfinite(pred) & np.isfinite(target) & (target > 0) & (pred > 0)
    n = int(m.sum())
    if n == 0:
        return ScaleShift(1.0, 0.0, "identity", 0)
    p, t = pred[m].astype(np.float64), target[m].astype(np.float64)
    ratio = ScaleShift(float(np.median(t / p)), 0.0, "median-ratio", n)
    if n < min_pixels or p.std() < 1e-6 * max(abs(p.mean()), 1e-12):
        return ratio
    w = np.ones_like(p) if weights is None else weights[m].astype(np.float64)
    A = np.stack([p, np.ones_like(p)], 1) * np.sqrt(w)[:, None]
    sol, *_ = np.linalg.lstsq(A, t * np.sqrt(w), rcond=None)
    scale, shift = float(sol[0]), float(sol[1])
    if not np.isfinite(scale) or scale <= 0:
        return ratio
    fitted = scale * p + shift
    if np.any(fitted <= 0) and np.mean(fitted <= 0) > 0.05:  # a shift that flips depths is not a fit
        return ratio
    # callers apply the fit to every pixel of ``pred``, not only the fitted ones: a negative
    # shift that takes more than half the depth away out there squashes the unfitted part
    # towards the camera (a wall seen by one view only came out 200x too near)
    if shift < 0:
        whole = pred[np.isfinite(pred) & (pred > 0)].astype(np.float64)
        if np.mean(-shift > 0.5 * scale * whole) > 0.05:
            return ratio
    return ScaleShift(scale, shift, "least-squares", n)


def _grid_laplacian(guide: np.ndarray, sigma: float) -> sp.csr_matrix:
    """Image-weighted 4-neighbour graph Laplacian: smooth inside regions, free across edges."""
    H, W = guide.shape[:2]
    idx = np.arange(H * W).reshape(H, W)
    g = guide.reshape(H, W, -1).astype(np.float64)
    rows, cols, vals = [], [], []
    for di, dj in ((0, 1), (1, 0)):
        a = idx[: H - di, : W - dj].ravel()
        b = idx[di:, dj:].ravel()
        diff = ((g[: H - di, : W - dj] - g[di:, dj:]) ** 2).sum(-1).ravel()
        w = np.exp(-diff / (2 * sigma**2)) + 1e-3
        rows += [a, b]
        cols += [b, a]
        vals += [w, w]
    Wm = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(H * W, H * W))
    deg = np.asarray(Wm.sum(1)).ravel()
    return sp.diags(deg) - Wm


def _solve_inverse_depth(inv_sparse, weight, guide, inv_prior, prior_weight, sigma):
    H, W = weight.shape
    L = _grid_laplacian(guide, sigma)
    rhs = (weight * inv_sparse).ravel() + prior_weight * inv_prior.ravel()
    A = (L + sp.diags(weight.ravel() + prior_weight)).tocsc()
    return spla.spsolve(A, rhs).reshape(H, W)


def densify_edge_aware(
    sparse: np.ndarray,
    sparse_mask: np.ndarray,
    guide: np.ndarray,
    prior: np.ndarray | None = None,
    *,
    data_weight: float = 50.0,
    prior_weight: float = 0.02,
    sigma: float = 0.08,
    coarse_long_side: int = 48,
) -> np.ndarray:
    """Dense depth from sparse samples, smooth where the image is smooth.

    Solves ``min sum_s w_d (d - sparse)^2 + sum_edges w_ij (d_i - d_j)^2 + w_p (d - prior)^2``
    in inverse depth (which interpolates perspective surfaces better), with an
    image-weighted Laplacian so depth edges stay at image edges. Sparse samples alone
    make spikes (a point constraint decays fast in 2D), so the solve runs twice: first
    on a coarse grid, where the samples cover a good share of the cells, then at full
    size with that coarse answer as the prior. ``guide`` is RGB in [0,1]; ``prior`` (a
    monocular guess, already aligned) only matters far from every sample.
    """
    H, W = sparse.shape
    if prior is None:
        fill = float(np.median(sparse[sparse_mask])) if sparse_mask.any() else 1.0
        prior = np.full((H, W), fill, np.float32)
    inv_prior = 1.0 / np.maximum(prior, 1e-6)
    inv_sparse = np.where(sparse_mask, 1.0 / np.maximum(sparse, 1e-6), 0.0)
    # coarse: average the samples per cell
    s = min(1.0, coarse_long_side / max(H, W))
    if s < 1.0 and sparse_mask.any():
        cw, ch = max(4, round(W * s)), max(4, round(H * s))
        count = cv2.resize(sparse_mask.astype(np.float32), (cw, ch), interpolation=cv2.INTER_AREA)
        total = cv2.resize(inv_sparse.astype(np.float32), (cw, ch), interpolation=cv2.INTER_AREA)
        has = count > 0
        inv_c = np.where(has, total / np.maximum(count, 1e-9), 0.0)
        weight_c = np.where(has, data_weight * np.minimum(1.0, count * (W * H) / (cw * ch)), 0.0)
        guide_c = cv2.resize(guide.astype(np.float32), (cw, ch), interpolation=cv2.INTER_AREA)
        prior_c = cv2.resize(inv_prior.astype(np.float32), (cw, ch), interpolation=cv2.INTER_AREA)
        coarse = _solve_inverse_depth(inv_c, weight_c, guide_c, prior_c, prior_weight * 0.1, sigma)
        inv_prior = cv2.resize(np.maximum(coarse, 1e-6).astype(np.float32), (W, H), interpolation=cv2.INTER_LINEAR)
    weight = np.where(sparse_mask, data_weight, 0.0)
    inv = _solve_inverse_depth(inv_sparse, weight, guide, inv_prior, prior_weight, sigma)
    return (1.0 / np.maximum(inv, 1e-6)).astype(np.float32)


def propagate_residual(residual: np.ndarray, known: np.ndarray, *, iterations: int = 100, kernel: int = 15) -> np.ndarray:
    """Spread a residual from ``known`` pixels into the others: repeated box blur with
    the known values reset after every pass (a harmonic fill, as VistaDream does)."""
    out = np.where(known, residual, 0.0).astype(np.float32)
    if known.all() or not known.any():
        return out if known.any() else np.zeros_like(out)
    # start the unknown pixels from the nearest known value, then smooth
    _, (iy, ix) = _nearest(known)
    out = np.where(known, out, out[iy, ix])
    for _ in range(iterations):
        out = cv2.blur(out, (kernel, kernel), borderType=cv2.BORDER_REFLECT)
        out[known] = residual[known]
    return out


def _nearest(known: np.ndarray):
    from scipy.ndimage import distance_transform_edt

    return distance_transform_edt(~known, return_distances=True, return_indices=True)


def depth_edges(depth: np.ndarray, threshold: float = 0.08, window: int = 5) -> np.ndarray:
    """Pixels whose ``window`` x ``window`` max-min exceeds ``threshold`` x the depth range."""
    finite = np.isfinite(depth) & (depth > 0)
    if not finite.any():
        return np.zeros_like(finite)
    d = np.where(finite, depth, np.median(depth[finite])).astype(np.float32)
    k = np.ones((window, window), np.uint8)
    span = cv2.dilate(d, k) - cv2.erode(d, k)
    lo, hi = np.percentile(d[finite], [2, 98])
    return span > threshold * max(hi - lo, 1e-6)


def resize_depth(depth: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resample a depth map to (width, height) in inverse depth (area-weighted when shrinking)."""
    w, h = size
    if depth.shape[1] == w and depth.shape[0] == h:
        return depth.astype(np.float32)
    inv = 1.0 / np.maximum(depth.astype(np.float32), 1e-6)
    interp = cv2.INTER_AREA if w < depth.shape[1] else cv2.INTER_LINEAR
    return (1.0 / np.maximum(cv2.resize(inv, (w, h), interpolation=interp), 1e-6)).astype(np.float32)


def aligned_depth(pred: np.ndarray, rendered: np.ndarray, known: np.ndarray, iterations: int,
                  behind: bool = False) -> tuple[np.ndarray, dict]:
    """Predicted depth made to agree with the rendered depth where the scene is known.

    ``behind``: a hole opened by moving past a foreground edge shows what lies behind
    it, so hole pixels take at least the depth of the far side of their surroundings
    (otherwise the residual of the foreground spills in and the fill floats in front)."""
    fit_ = align_scale_shift(pred, rendered, known)
    depth = fit_.apply(pred)
    if known.any():
        residual = np.where(known, rendered - depth, 0.0).astype(np.float32)
        depth = depth + propagate_residual(residual, known, iterations=iterations)
        if behind and not known.all():
            far = np.where(known, rendered, 0.0).astype(np.float32)
            kernel = np.ones((7, 7), np.uint8)
            for _ in range(3):
                grown = cv2.dilate(far, kernel)
                far = np.where(far > 0, far, grown)
            depth = np.where(known, depth, np.maximum(depth, far))
    floor = 0.05 * float(np.median(rendered[known])) if known.any() else 1e-3
    return np.maximum(depth, floor).astype(np.float32), {"scale": fit_.scale, "shift": fit_.shift, "method": fit_.method}
