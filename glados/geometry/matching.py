"""Feature matching with geometric verification (OpenCV SIFT + MAGSAC).

Images come in as float [H,W,3] tensors or uint8 arrays; features are cached per
array identity within a call site by passing :class:`Features` around.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from ..io.pixels import to_uint8

__all__ = ["Features", "Matches", "sift", "match", "nearest_two", "same_draws", "verify", "verified_matches",
           "to_gray"]


def to_gray(image: torch.Tensor | np.ndarray) -> np.ndarray:
    return cv2.cvtColor(to_uint8(image), cv2.COLOR_RGB2GRAY)


@dataclass
class Features:
    points: np.ndarray        # [N,2] pixel coordinates (OpenCV: centres at integers)
    descriptors: np.ndarray   # [N,128] float32
    size: tuple[int, int]     # (width, height)


@dataclass
class Matches:
    pts_a: np.ndarray         # [M,2] all ratio-test matches
    pts_b: np.ndarray
    inliers: np.ndarray       # [M] bool, geometrically verified
    model: str                # "homography" | "fundamental" | "none"
    matrix: np.ndarray | None

    @property
    def n_inliers(self) -> int:
        return int(self.inliers.sum())

    def inlier_points(self) -> tuple[np.ndarray, np.ndarray]:
        return self.pts_a[self.inliers], self.pts_b[self.inliers]


_SIFT = None


def sift(image: torch.Tensor | np.ndarray, max_features: int = 8000, mask: np.ndarray | None = None) -> Features:
    """SIFT with a low contrast threshold: photos of walls and floors have little texture."""
    global _SIFT
    if _SIFT is None:
        _SIFT = cv2.SIFT_create(nfeatures=max_features, contrastThreshold=0.02)
    gray = to_gray(image)
    kps, desc = _SIFT.detectAndCompute(gray, None if mask is None else mask.astype(np.uint8))
    pts = np.array([k.pt for k in kps], dtype=np.float64).reshape(-1, 2)
    if desc is None:
        desc = np.zeros((0, 128), np.float32)
    return Features(points=pts, descriptors=desc.astype(np.float32), size=(gray.shape[1], gray.shape[0]))


def nearest_two(desc_a: np.ndarray, desc_b: np.ndarray, chunk: int = 2048
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Exact L2 nearest neighbours by brute force, as one matrix product per chunk of rows:
    for each row of ``desc_a`` its nearest and second-nearest distance in ``desc_b`` and the
    nearest's index, and for each row of ``desc_b`` the index of its nearest in ``desc_a``
    (the way back, for a mutual check) from the same distances. About 3x OpenCV's
    BFMatcher on two cores, with the same neighbours."""
    A = torch.from_numpy(np.ascontiguousarray(desc_a, np.float32))
    B = torch.from_numpy(np.ascontiguousarray(desc_b, np.float32))
    bb, BT = (B * B).sum(1), B.T.contiguous()
    nearest = np.empty(len(A), np.int64)
    d1, d2 = np.empty(len(A), np.float32), np.empty(len(A), np.float32)
    back_d, back = torch.full((len(B),), float("inf")), torch.zeros(len(B), dtype=torch.long)
    with torch.no_grad():
        for s in range(0, len(A), chunk):
            Ac = A[s:s + chunk]
            d = torch.addmm(bb[None], Ac, BT, alpha=-2.0) + (Ac * Ac).sum(1, keepdim=True)  # squared distances
            v, i = d.topk(2, dim=1, largest=False)
            v = v.clamp_min(0).sqrt()
            nearest[s:s + chunk], d1[s:s + chunk], d2[s:s + chunk] = i[:, 0].numpy(), v[:, 0].numpy(), v[:, 1].numpy()
            cm, ca = d.min(0)
            closer = cm < back_d
            back_d[closer], back[closer] = cm[closer], ca[closer] + s
    return nearest, d1, d2, back.numpy()


def match(fa: Features, fb: Features, ratio: float = 0.8, mutual: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Lowe's ratio test (optionally with a mutual-nearest check); returns matched points.
    Geometric verification removes what the ratio test lets through."""
    if len(fa.points) < 2 or len(fb.points) < 2:
        return np.zeros((0, 2)), np.zeros((0, 2))
    # for the tens of thousands of affine-SIFT features a KD-tree forest (FLANN) is an order
    # of magnitude faster than brute force at the same ratio-test result
    if len(fa.points) * len(fb.points) > 25_000_000:
        return _match_flann(fa, fb, ratio, mutual)
    nearest, d1, d2, back = nearest_two(fa.descriptors, fb.descriptors)
    keep = d1 < ratio * d2
    if mutual:
        keep &= back[nearest] == np.arange(len(nearest))
    ia = np.flatnonzero(keep)
    return fa.points[ia], fb.points[nearest[ia]]


def _match_flann(fa: Features, fb: Features, ratio: float, mutual: bool) -> tuple[np.ndarray, np.ndarray]:
    same_draws()  # the forest's trees are random
    flann = cv2.FlannBasedMatcher({"algorithm": 1, "trees": 4}, {"checks": 64})
    ab = flann.knnMatch(fa.descriptors, fb.descriptors, k=2)
    back = {m.queryIdx: m.trainIdx for m in flann.match(fb.descriptors, fa.descriptors)} if mutual else {}
    ia, ib = [], []
    for pair in ab:
        if len(pair) < 2:
            continue
        m, n = pair
        if m.distance < ratio * n.distance and (not mutual or back.get(m.trainIdx) == m.queryIdx):
            ia.append(m.queryIdx)
            ib.append(m.trainIdx)
    return fa.points[ia], fb.points[ib]


def same_draws() -> None:
    """Reset the calling thread's OpenCV RNG to its start state. FLANN's randomised trees
    and the USAC estimators (MAGSAC) draw from it, so without this a pair's matches, and
    every pose and focal built on them, depend on how many draws the process made before:
    a booth's second visitor, or a tour's second link, would get another scene than a
    fresh process gives. Called before each such step."""
    cv2.setRNGSeed(0)  # 0 is OpenCV's default state (0xffffffff), what a fresh thread starts with


def verify(pts_a: np.ndarray, pts_b: np.ndarray, threshold: float = 2.0) -> Matches:
    """Keep the matches a homography or a fundamental matrix explains (MAGSAC),
    whichever explains more: the first covers rotations and planes, the second parallax."""
    n = len(pts_a)
    none = Matches(pts_a, pts_b, np.zeros(n, bool), "none", None)
    if n < 8:
        return none
    best = none
    try:
        same_draws()
        H, mh = cv2.findHomography(pts_a, pts_b, cv2.USAC_MAGSAC, threshold, maxIters=5000, confidence=0.999)
    except cv2.error:
        H, mh = None, None
    if H is not None and mh is not None:
        best = Matches(pts_a, pts_b, mh.ravel().astype(bool), "homography", H)
    try:
        same_draws()
        F, mf = cv2.findFundamentalMat(pts_a, pts_b, cv2.USAC_MAGSAC, threshold, 0.999, 5000)
    except cv2.error:  # degenerate sets (e.g. all points on a line) make MAGSAC assert
        F, mf = None, None
    if F is not None and mf is not None and F.shape == (3, 3):
        cand = Matches(pts_a, pts_b, mf.ravel().astype(bool), "fundamental", F)
        # a fundamental matrix fits a homography's matches too; prefer H unless F explains clearly more
        if cand.n_inliers > 1.1 * best.n_inliers + 4:
            best = cand
    return best


def verified_matches(image_a, image_b, *, features_a: Features | None = None, features_b: Features | None = None,
                     threshold: float = 2.0, mutual: bool = False) -> Matches:
    """The ratio-test matches of two images (``pts_a``, all of them) and which of them one
    geometric model verifies; ``mutual``: each match also the other image's best."""
    fa = features_a or sift(image_a)
    fb = features_b or sift(image_b)
    pa, pb = match(fa, fb, mutual=mutual)
    return verify(pa, pb, threshold)
