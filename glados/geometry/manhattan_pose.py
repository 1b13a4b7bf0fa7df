"""Two-view geometry with the rotation taken from the photos' Manhattan frames.

An essential matrix from a few hundred affine-SIFT matches is often degenerate indoors:
the matches lie on one desk or wall (a plane explains them under many rotations), and the
five-point solution lands tens of degrees off. The photos' vanishing points fix the
rotation up to the frame's symmetries (4 turns about a shared vertical, or 24), each to
a degree or two; the matches then only have to pick the turn and give the baseline's
direction, which is linear once the rotation is known (``t . (R x_i x x_j) = 0``).
Conventions as in ``two_view``: ``x_j = R x_i + t``, pixel centres at integers.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

from .layout import gravity_shared, relative_rotations, rotation_angle_deg
from .panorama import pinhole_K
from .two_view import TwoView, essential_view, rays

__all__ = ["translation_given_rotation", "manhattan_relative_pose", "prefer_manhattan", "focal_by_frames"]

RANSAC_ITERS = 300
AGREE_DEG = 3.0        # an essential matrix this close to a frame's turn is kept as it is
MIN_SUPPORT = 0.8      # of the essential matrix's inliers a frame's turn must explain to replace it
FOCAL_BAND = 1.3       # the focal search's reach either side of its centre (a factor)
FOCAL_STEP = 1.04      # and its step: the support's peak is about +-5 % wide


def _epipolar_px(ri: np.ndarray, rj: np.ndarray, R: np.ndarray, t: np.ndarray, f_i: float, f_j: float) -> np.ndarray:
    """Each match's mean distance (pixels) from its epipolar lines in both images, for one
    baseline ``t`` [3] (-> [N]) or many [T,3] (-> [T,N])."""
    ts = np.atleast_2d(t)
    skew = np.zeros((len(ts), 3, 3))
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -ts[:, 2], ts[:, 1], -ts[:, 0]
    skew -= skew.transpose(0, 2, 1)
    E = skew @ R
    lj, li = np.einsum("kab,nb->kna", E, ri), np.einsum("kba,nb->kna", E, rj)
    dj = np.abs((rj * lj).sum(-1)) / np.maximum(np.hypot(lj[..., 0], lj[..., 1]), 1e-12)
    di = np.abs((ri * li).sum(-1)) / np.maximum(np.hypot(li[..., 0], li[..., 1]), 1e-12)
    out = 0.5 * (dj * f_j + di * f_i)
    return out[0] if np.ndim(t) == 1 else out


def _in_front(ri: np.ndarray, rj: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Whether each match triangulates in front of both cameras: in j's frame i's centre is
    at ``t``, and ``t + s R r_i`` nearest ``u r_j`` (least squares) needs s > 0 and u > 0."""
    a = ri @ R.T
    aa, bb, ab = (a * a).sum(1), (rj * rj).sum(1), (a * rj).sum(1)
    at, bt = a @ t, rj @ t
    det = aa * bb - ab * ab
    det = np.where(np.abs(det) < 1e-12, 1e-12, det)
    s = (ab * bt - bb * at) / det
    u = (aa * bt - ab * at) / det
    return (s > 0) & (u > 0)


def translation_given_rotation(ri: np.ndarray, rj: np.ndarray, R: np.ndarray, f_i: float, f_j: float,
                               threshold_px: float = 2.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The unit baseline that explains the most matches under rotation ``R`` (2-point
    RANSAC, then least squares on the inliers, the sign that puts them in front), and the
    mask of those it explains."""
    n = len(ri)
    A = np.cross(ri @ R.T, rj)
    A /= np.maximum(np.linalg.norm(A, axis=1, keepdims=True), 1e-12)
    rng = np.random.default_rng(seed)
    k, l = (rng.random((2, RANSAC_ITERS)) * n).astype(int)
    ts = np.cross(A[k], A[l])
    norms = np.linalg.norm(ts, axis=1)
    ts = ts[norms > 1e-9] / norms[norms > 1e-9, None]
    best_t, best = np.array([1.0, 0.0, 0.0]), np.zeros(n, bool)
    if len(ts):
        counts = (_epipolar_px(ri, rj, R, ts, f_i, f_j) < threshold_px).sum(1)
        best_t = ts[int(np.argmax(counts))]
        best = _epipolar_px(ri, rj, R, best_t, f_i, f_j) < threshold_px
    if best.sum() >= 3:
        best_t = np.linalg.svd(A[best])[2][-1]
        best = _epipolar_px(ri, rj, R, best_t, f_i, f_j) < threshold_px
    front_pos, front_neg = _in_front(ri, rj, R, best_t), _in_front(ri, rj, R, -best_t)
    if (best & front_neg).sum() > (best & front_pos).sum():
        best_t, front_pos = -best_t, front_neg
    return best_t, best & front_pos


def manhattan_relative_pose(pts_i: np.ndarray, pts_j: np.ndarray, K_i: np.ndarray, K_j: np.ndarray,
                            frame_i, frame_j, threshold_px: float = 2.0) -> TwoView | None:
    """Of the rotations the two Manhattan frames allow, the one under which a baseline
    explains the most matches, as an "essential" model; None with fewer than 8 matches."""
    if len(pts_i) < 8:
        return None
    ri, rj = rays(pts_i, K_i), rays(pts_j, K_j)
    best = None
    for hyp in relative_rotations(frame_i, frame_j, gravity_shared(frame_i, frame_j)):
        t, mask = translation_given_rotation(ri, rj, hyp.R_ba, K_i[0, 0], K_j[0, 0], threshold_px)
        if best is None or mask.sum() > best[2].sum():
            best = (hyp, t, mask)
    hyp, t, mask = best
    if mask.sum() < 8:
        return None
    view = essential_view(pts_i[mask], pts_j[mask], K_i, K_j, hyp.R_ba, t)
    view.notes.append(f"rotation from the vanishing points (turn {hyp.yaw_deg:.1f} deg), baseline from "
                      f"{int(mask.sum())} matches")
    return view


def prefer_manhattan(essential: TwoView, manhattan: TwoView | None) -> tuple[TwoView, str | None]:
    """The frames' model where the essential matrix disagrees with every turn they allow and
    a turn explains nearly as many matches (with three fewer degrees of freedom): the
    essential matrix was then degenerate. Otherwise the essential matrix. With the verdict:
    "replaced", "agrees" (the essential matrix is within ``AGREE_DEG`` of the frames' turn),
    or None (the frames say nothing either way)."""
    if manhattan is None or essential.model != "essential":
        return essential, None
    apart = rotation_angle_deg(essential.R, manhattan.R)
    if apart <= AGREE_DEG:
        return essential, "agrees"
    if manhattan.n_inliers < MIN_SUPPORT * essential.n_inliers:
        return essential, None
    manhattan.notes.append(f"the essential matrix ({essential.n_inliers} inliers) was {apart:.1f} deg from it")
    return manhattan, "replaced"


def focal_by_frames(pts_i: np.ndarray, pts_j: np.ndarray, size: tuple[int, int],
                    frames_at: Callable[[np.ndarray], tuple[Any, Any]], centre: float,
                    band: float = FOCAL_BAND, step: float = FOCAL_STEP) -> tuple[float, TwoView] | None:
    """The focal two photos of one size share, found as the one under which their Manhattan
    frames and a baseline explain the most matches (ties: the smaller residual), searched
    from ``centre / band`` to ``centre * band`` in steps of ``step``; with the model there.
    ``frames_at(K) -> (frame_i, frame_j)`` (None where a photo has no confident frame).

    Self-calibration from an essential matrix has five free parameters to absorb a wrong
    focal; three fewer leave it nowhere to hide: on the bundled tour the support peaks
    within 5 % of the true focal (73 and 131 matches there, at most 59 and 119 elsewhere)."""
    w, h = size
    n = int(round(math.log(band) / math.log(step)))
    # on one grid of focals for every pair (powers of ``step`` times the long side), so that
    # the photo two links share is looked at with the same intrinsics by both
    k0 = int(round(math.log(centre / max(w, h)) / math.log(step)))
    best = None
    for k in range(k0 - n, k0 + n + 1):
        f = max(w, h) * step ** k
        K = pinhole_K(w, h, f)
        fi, fj = frames_at(K)
        view = None if fi is None or fj is None else manhattan_relative_pose(pts_i, pts_j, K, K, fi, fj)
        if view is not None and (best is None or (view.n_inliers, -view.residual_px) > (best[1].n_inliers, -best[1].residual_px)):
            best = (f, view)
    return best
