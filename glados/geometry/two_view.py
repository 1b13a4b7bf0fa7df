"""Two-view geometry from verified matches: a rotation, or a rotation and a baseline.

A pure rotation (or a panorama-built anchor) explains the matches with
``p_j ~ K_j R K_i^-1 p_i`` whatever the depth; otherwise the essential matrix gives the
rotation and the direction of the baseline, and the matches triangulate. Conventions:
camera coordinates ``x_j = R x_i + t`` (OpenCV), pixel centres at integers.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from .matching import same_draws
from .panorama import rotation_from_rays

__all__ = ["TwoView", "relative_geometry", "essential_view", "rays", "pixel_rays", "estimate_shared_focal"]


@dataclass
class TwoView:
    model: str                    # "rotation" | "essential" | "none"
    R: np.ndarray                 # rotation i -> j
    t: np.ndarray                 # unit baseline direction (essential) or zeros
    pts_i: np.ndarray             # inlier pixels in i [M,2]
    pts_j: np.ndarray
    points_i: np.ndarray | None   # triangulated points in i's frame (essential), [M,3]
    residual_px: float            # median reprojection error of the model on its inliers
    parallax_deg: float           # median triangulation angle (0 for a rotation)
    notes: list[str] = field(default_factory=list)

    @property
    def n_inliers(self) -> int:
        return int(len(self.pts_i))


def rays(pts: np.ndarray, K: np.ndarray) -> np.ndarray:
    return np.c_[pts, np.ones(len(pts))] @ np.linalg.inv(K).T


def pixel_rays(width: int, height: int, K: np.ndarray) -> np.ndarray:
    """Camera-frame rays (z = 1) through every pixel of a width x height image, [H,W,3]."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    return np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T


def _project(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    p = points @ K.T
    return p[:, :2] / p[:, 2:3]


def _rotation_fit(pts_i, pts_j, K_i, K_j, threshold: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Robust rotation: 2-point RANSAC over ray pairs, then Kabsch on the inliers."""
    ri, rj = rays(pts_i, K_i), rays(pts_j, K_j)
    n = len(ri)
    rng = np.random.default_rng(0)
    best_mask = np.zeros(n, bool)
    for _ in range(200):
        s = rng.choice(n, 2, replace=False)
        R = rotation_from_rays(ri[s], rj[s])
        err = np.linalg.norm(_project(ri @ R.T, K_j) - pts_j, axis=1)
        mask = err < threshold
        if mask.sum() > best_mask.sum():
            best_mask = mask
    if best_mask.sum() < 3:
        return np.eye(3), best_mask, float("inf")
    for _ in range(3):  # refine on the inliers
        R = rotation_from_rays(ri[best_mask], rj[best_mask])
        err = np.linalg.norm(_project(ri @ R.T, K_j) - pts_j, axis=1)
        best_mask = err < threshold
        if best_mask.sum() < 3:
            return R, best_mask, float("inf")
    return R, best_mask, float(np.median(err[best_mask]))


def _triangulate(pts_i, pts_j, K_i, K_j, R, t) -> np.ndarray:
    P_i = K_i @ np.c_[np.eye(3), np.zeros(3)]
    P_j = K_j @ np.c_[R, t]
    X = cv2.triangulatePoints(P_i, P_j, pts_i.T.astype(np.float64), pts_j.T.astype(np.float64))
    return (X[:3] / X[3]).T


def essential_view(pts_i: np.ndarray, pts_j: np.ndarray, K_i: np.ndarray, K_j: np.ndarray,
                   R: np.ndarray, t: np.ndarray) -> TwoView:
    """The "essential" model of inlier matches under a known rotation and unit baseline: the
    matches triangulated, their median reprojection error and triangulation angle."""
    X = _triangulate(pts_i, pts_j, K_i, K_j, R, t)
    ray_j = X - (-R.T @ t)  # from j's centre, in i's frame
    cosang = (X * ray_j).sum(1) / (np.linalg.norm(X, axis=1) * np.linalg.norm(ray_j, axis=1))
    parallax = float(np.degrees(np.median(np.arccos(np.clip(cosang, -1, 1)))))
    Xj = X @ R.T + t
    res = np.r_[np.linalg.norm(_project(X, K_i) - pts_i, axis=1), np.linalg.norm(_project(Xj, K_j) - pts_j, axis=1)]
    return TwoView("essential", R, t, pts_i, pts_j, X, float(np.median(res)), parallax)


def relative_geometry(
    pts_i: np.ndarray, pts_j: np.ndarray, K_i: np.ndarray, K_j: np.ndarray, *,
    threshold_px: float = 2.0, rotation_px: float = 1.5, min_parallax_deg: float = 1.0,
) -> TwoView:
    """The model that explains the matches best: a rotation when it fits to
    ``rotation_px`` and explains nearly all the essential matrix's inliers."""
    n = len(pts_i)
    none = TwoView("none", np.eye(3), np.zeros(3), pts_i[:0], pts_j[:0], None, float("inf"), 0.0)
    if n < 8:
        none.notes.append(f"only {n} matches")
        return none
    R_rot, rot_mask, rot_res = _rotation_fit(pts_i, pts_j, K_i, K_j, threshold_px)

    ni = cv2.undistortPoints(pts_i.reshape(-1, 1, 2).astype(np.float64), K_i, None).reshape(-1, 2)
    nj = cv2.undistortPoints(pts_j.reshape(-1, 1, 2).astype(np.float64), K_j, None).reshape(-1, 2)
    f = 0.5 * (K_i[0, 0] + K_j[0, 0])
    ess = None
    try:
        same_draws()
        E, mask = cv2.findEssentialMat(ni, nj, np.eye(3), cv2.USAC_MAGSAC, 0.999, threshold_px / f)
    except cv2.error:
        E, mask = None, None
    if E is not None and E.shape == (3, 3) and mask is not None and mask.sum() >= 8:
        _, R_e, t_e, mpose = cv2.recoverPose(E, ni, nj, np.eye(3), mask=mask.copy())
        m = mpose.ravel() > 0
        if m.sum() >= 8:
            ess = essential_view(pts_i[m], pts_j[m], K_i, K_j, R_e, t_e.ravel() / np.linalg.norm(t_e))

    rotation = TwoView("rotation", R_rot, np.zeros(3), pts_i[rot_mask], pts_j[rot_mask], None, rot_res, 0.0)
    if ess is None:
        rotation.notes.append("no essential matrix")
        return rotation if rotation.n_inliers >= 8 else none
    if rot_res <= rotation_px and rotation.n_inliers >= 0.8 * ess.n_inliers:
        rotation.notes.append(f"a rotation explains {rotation.n_inliers}/{ess.n_inliers} matches to {rot_res:.2f} px")
        return rotation
    if ess.parallax_deg < min_parallax_deg:
        rotation.notes.append(f"parallax {ess.parallax_deg:.2f} deg is too small to triangulate")
        return rotation if rotation.n_inliers >= 8 else none
    return ess


def estimate_shared_focal(pts_i: np.ndarray, pts_j: np.ndarray, size: tuple[int, int], guess: float,
                          *, max_error_px: float = 2.0) -> tuple[float, str]:
    """A focal length both cameras share, from the matches (poselib's 6-point solver with
    refinement); the guess when the estimate is implausible. Returns (focal, how)."""
    w, h = size
    try:
        import poselib
    except ImportError:  # pragma: no cover - a dependency, but degrade gracefully
        return guess, "guess (poselib unavailable)"
    if len(pts_i) < 12:
        return guess, "guess (too few matches)"
    pp = np.array([(w - 1) / 2, (h - 1) / 2])
    pair, info = poselib.estimate_shared_focal_relative_pose(
        pts_i.astype(np.float64), pts_j.astype(np.float64), pp, {"max_epipolar_error": max_error_px}
    )
    f = float(pair.camera1.focal())
    inliers = int(np.sum(info.get("inliers", [])))
    long_side = max(w, h)
    if not np.isfinite(f) or not 0.4 * long_side <= f <= 2.5 * long_side or inliers < 0.6 * len(pts_i):
        return guess, f"guess (estimate {f:.0f} px with {inliers} inliers rejected)"
    return f, f"estimated from {inliers} matches"
