"""Manhattan-world vanishing points: line segments -> three orthogonal directions.

Conventions (OpenCV camera: +x right, +y down, +z forward):

- ``ManhattanFrame.R_cam_from_frame`` maps frame axes to camera coordinates (its columns
  are the three directions). Column 1 is the vertical, pointing *down* (gravity); column
  2 is the horizontal direction nearest the optical axis, pointing away from the camera;
  column 0 = y x z (right-handed). A level camera squarely facing a wall has R = I, so the
  frame reads like a levelled camera (``vertical_index`` is therefore always 1).
- ``pitch_deg`` > 0: the optical axis points above the horizon (camera looks up).
  ``roll_deg`` > 0: the camera is turned clockwise about its optical axis as seen from
  behind it (its right side dips), so the scene appears turned anticlockwise in the image.
  Camera-to-gravity-world rotation = Ry(yaw) Rx(pitch) Rz(roll) in a y-down world.
- Residuals are image-plane angles between a segment and the line from its midpoint to
  a vanishing point: they stay meaningful for points at infinity and for any focal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .panorama import pinhole_K

__all__ = ["ManhattanFrame", "FocalEstimate", "line_segments", "manhattan_frame", "estimate_focal",
           "frame_from_image", "gravity_angles", "levelling_rotation"]

THRESHOLD_DEG = 1.5        # a segment supports a direction when it points at its VP within this
FOCAL_GUESS = 0.9          # focal / long side when nothing better is known (inputs.focal_guess)
FAR_FACTOR = 5.0           # a VP farther than this many long sides from the centre counts as infinite
MIN_SUPPORT = 0.3          # total inlier segment length of a direction, in image diagonals
MIN_SIGNIFICANCE = 1.8     # a focal needs a frame this much better than random orientations


@dataclass(frozen=True)
class FocalEstimate:
    """A focal length in pixels, or None with the reason it could not be estimated."""
    value: float | None
    reason: str
    from_pair: float | None = None     # sqrt(-(v1-c).(v2-c)) of the two best finite VPs
    rel_std: float | None = None       # uncertainty of the jointly refined focal (relative)
    significance: float | None = None  # frame score / score of randomly oriented segments


@dataclass(frozen=True)
class ManhattanFrame:
    R_cam_from_frame: np.ndarray                  # 3x3 proper rotation, columns = directions in camera
    inliers: tuple[int, int, int]                 # supporting segments per column
    support: tuple[float, float, float]           # their total length in image diagonals
    vertical_index: int                           # column of the vertical (always 1 here)
    pitch_deg: float
    roll_deg: float
    confidence: float                             # in [0, 1]
    focal: float                                  # focal used (pixels)
    focal_source: str                             # "given" | "estimated" | "guess"
    focal_reason: str
    K: np.ndarray
    vanishing_points: tuple[np.ndarray | None, ...]   # pixels, None when (near) infinity
    residual_deg: float                           # weighted RMS angle of the inliers
    significance: float = 0.0                     # score / score of randomly oriented segments

    @property
    def gravity(self) -> np.ndarray:
        """Unit down direction in camera coordinates."""
        return self.R_cam_from_frame[:, self.vertical_index]

    @property
    def vertical_confident(self) -> bool:
        """The vertical is unambiguous: within 35 degrees of the image's y axis, frame trusted."""
        return self.confidence >= 0.2 and self.gravity[1] > math.cos(math.radians(35))


# --------------------------------------------------------------------------- segments

def line_segments(image, min_length_frac: float = 0.025) -> np.ndarray:
    """Straight segments [N,4] (x1,y1,x2,y2 pixels) longer than a fraction of the diagonal."""
    img = image.detach().cpu().numpy() if hasattr(image, "detach") else np.asarray(image)
    if img.dtype != np.uint8:
        img = (np.clip(img.astype(np.float32), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    gray = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else img
    h, w = gray.shape
    min_len = min_length_frac * math.hypot(w, h)
    try:
        found = cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD).detect(gray)[0]
    except (cv2.error, AttributeError):  # LSD missing from some OpenCV builds: Canny + Hough
        edges = cv2.Canny(cv2.GaussianBlur(gray, (3, 3), 0), 50, 150)
        found = cv2.HoughLinesP(edges, 1, np.pi / 720, 30, minLineLength=int(min_len), maxLineGap=2)
    if found is None:
        return np.zeros((0, 4))
    segs = found.reshape(-1, 4).astype(np.float64)
    length = np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1])
    return segs[length >= min_len]


def _geometry(segs: np.ndarray):
    """Midpoints, unit directions, lengths."""
    mid = 0.5 * (segs[:, :2] + segs[:, 2:])
    d = segs[:, 2:] - segs[:, :2]
    length = np.linalg.norm(d, axis=1)
    return mid, d / np.maximum(length, 1e-9)[:, None], length


def _with_focal(K: np.ndarray, f: float) -> np.ndarray:
    out = np.array(K, dtype=np.float64)
    out[0, 0] = out[1, 1] = f
    return out


def _residuals(mid, u, V: np.ndarray, dtype=np.float64) -> np.ndarray:
    """|sin| of the angle between each segment and the line from its midpoint m to each VP v.
    V: [H, 3, 3] (or [3, 3]) homogeneous VPs as columns -> [N, H, 3] (or [N, 3]).

    With w = v_xy - m v_z (the direction m -> v, also for v at infinity) and the segment's
    own line l = (n, -n.m), n = u rotated 90 degrees: u x w = l.v, so everything is a
    matrix product."""
    P = np.moveaxis(V.reshape(-1, 3, 3), 0, 1).reshape(3, -1).astype(dtype)   # [3, H*3]
    n = np.stack([-u[:, 1], u[:, 0]], 1)
    lines = np.c_[n, -(n * mid).sum(1)].astype(dtype)
    mid = mid.astype(dtype)
    cross = lines @ P
    w2 = (P[:2] ** 2).sum(0) - 2 * P[2] * (mid @ P[:2]) + (mid ** 2).sum(1)[:, None] * P[2] ** 2
    res = np.abs(cross) / np.sqrt(np.maximum(w2, 1e-24))
    return res.reshape(len(mid), *V.shape[:-2], 3)


def _score(res: np.ndarray, length: np.ndarray, tau: float) -> np.ndarray:
    """MSAC-like support: inlier length weighted by how well it fits (higher is better).
    res [N, ..., 3] -> [...]."""
    best = np.minimum(np.minimum(res[..., 0], res[..., 1]), res[..., 2])
    return np.tensordot(length, np.clip(1 - (best / tau) ** 2, 0, None), axes=(0, 0))


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def _hypotheses(segs, K, length, rng, n_hyp: int) -> np.ndarray:
    """Rotations [H,3,3] from 3 random segments: d1 = n_i x n_j, d2 in plane k, d3 = d1 x d2."""
    ones, Kinv = np.ones(len(segs)), np.linalg.inv(K)
    n = np.cross(np.c_[segs[:, :2], ones] @ Kinv.T, np.c_[segs[:, 2:], ones] @ Kinv.T)   # plane normals
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    prob = length / length.sum()  # long segments are more precise and more often structural
    i, j, k = (rng.choice(len(segs), n_hyp, p=prob) for _ in range(3))
    d1 = np.cross(n[i], n[j])
    d2 = np.cross(d1, n[k])
    ok = (np.linalg.norm(d1, axis=1) > 1e-3) & (np.linalg.norm(d2, axis=1) > 1e-6 * np.linalg.norm(d1, axis=1))
    d1, d2 = d1[ok], d2[ok]
    d1 /= np.linalg.norm(d1, axis=1, keepdims=True)
    d2 /= np.linalg.norm(d2, axis=1, keepdims=True)
    return np.stack([d1, d2, np.cross(d1, d2)], axis=-1)


def _refine(R, K0, mid, u, length, tau, fit_focal: bool, iters: int = 12):
    """Robust Gauss-Newton on (rotation, log focal) of the image-plane residuals; each
    segment is assigned to its nearest direction at every step. Updating R by small
    rotations keeps the three directions exactly orthogonal (no re-orthogonalising).
    Returns R, K, score, assignment, residual-of-assignment, relative std of f."""
    s = math.log(K0[0, 0])
    rel_std = None
    for _ in range(iters):
        K = _with_focal(K0, math.exp(s)) if fit_focal else K0
        V = K @ R
        w = V[None, :2, :] - mid[:, :, None] * V[None, 2:3, :]          # [N,2,3]
        c = np.stack([-u[:, 1], u[:, 0]], 1)
        nw = np.maximum(np.linalg.norm(w, axis=1), 1e-12)
        signed = np.einsum("nk,nkc->nc", c, w) / nw
        a = np.abs(signed).argmin(1)
        idx = np.arange(len(a))
        r, wa, na = signed[idx, a], w[idx, :, a], nw[idx, a]
        wt = length * np.clip(1 - (r / tau) ** 2, 0, None) ** 2         # Tukey: outliers weigh nothing
        if wt.sum() <= 0:
            break
        drdw = c / na[:, None] - r[:, None] * wa / na[:, None] ** 2       # [N,2]
        G = np.stack([K @ (-R @ _skew(np.eye(3)[e])) for e in range(3)])[a]   # dv/domega [N,3,3]
        dwdx = G[:, :2, :] - mid[:, :, None] * G[:, 2:3, :]
        J = np.einsum("nk,nkp->np", drdw, dwdx)
        if fit_focal:
            d = R[:, a].T
            dv = math.exp(s) * d[:, :2]                                   # dv/dlog f (x, y only)
            J = np.c_[J, np.einsum("nk,nk->n", drdw, dv)]
        H = J.T @ (wt[:, None] * J)
        g = J.T @ (wt * r)
        step = -np.linalg.solve(H + 1e-9 * np.trace(H) * np.eye(len(H)), g)
        R = R @ cv2.Rodrigues(step[:3])[0]
        if fit_focal:
            s += float(np.clip(step[3], -0.2, 0.2))
            dof = max((wt > 0).sum() - 4, 1)
            var = (wt * r ** 2).sum() / dof * np.linalg.inv(H + 1e-12 * np.eye(4))[3, 3]
            rel_std = math.sqrt(max(var, 0.0))
        if np.linalg.norm(step) < 1e-7:
            break
    K = _with_focal(K0, math.exp(s)) if fit_focal else K0
    res = _residuals(mid, u, K @ R)
    a = res.argmin(1)
    return R, K, float(_score(res, length, tau)), a, res[np.arange(len(a)), a], rel_std


def _search(segs, K, rng, tau, n_hyp, top=4, iters=12):
    """RANSAC with intrinsics K, then refine the best few hypotheses."""
    mid, u, length = _geometry(segs)
    hyps = _hypotheses(segs, K, length, rng, n_hyp)
    if len(hyps) == 0:
        return None
    # float32 is plenty to rank hypotheses; refinement runs in float64
    scores = np.concatenate([_score(_residuals(mid, u, K @ hyps[i:i + 256], np.float32), length, tau)
                             for i in range(0, len(hyps), 256)])
    best = None
    for i in np.argsort(-scores)[:top]:
        out = _refine(hyps[i], K, mid, u, length, tau, False, iters)
        if best is None or out[2] > best[2]:
            best = out
    return best


def _null_score(segs: np.ndarray, K: np.ndarray, rng, tau: float) -> float:
    """Best score on the segments turned to random orientations about their midpoints."""
    mid, _, length = _geometry(segs)
    ang = rng.uniform(0, np.pi, len(segs))
    half = 0.5 * length[:, None] * np.c_[np.cos(ang), np.sin(ang)]
    out = _search(np.c_[mid - half, mid + half], K, rng, tau, 1500)
    return 0.0 if out is None else out[2]


# --------------------------------------------------------------------------- frame

def gravity_angles(g: np.ndarray) -> tuple[float, float]:
    """(pitch, roll) in degrees of a camera whose down direction in camera coordinates is g."""
    g = g / np.linalg.norm(g)
    return math.degrees(math.atan2(-g[2], math.hypot(g[0], g[1]))), math.degrees(math.atan2(g[0], g[1]))


def levelling_rotation(pitch_deg: float, roll_deg: float) -> np.ndarray:
    """L = Rx(pitch) Rz(roll): camera coordinates -> a level frame of the same heading."""
    p, r = math.radians(pitch_deg), math.radians(roll_deg)
    Rx = np.array([[1, 0, 0], [0, math.cos(p), -math.sin(p)], [0, math.sin(p), math.cos(p)]])
    Rz = np.array([[math.cos(r), -math.sin(r), 0], [math.sin(r), math.cos(r), 0], [0, 0, 1]])
    return Rx @ Rz


def _canonical(R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reorder/sign columns: [x, y = down-most, z = forward-most]; returns R and the column order."""
    v = int(np.abs(R[1]).argmax())
    rest = [i for i in range(3) if i != v]
    z = max(rest, key=lambda i: (abs(R[2, i]), -i))
    y = R[:, v] * np.sign(R[1, v])
    zc = R[:, z] * (np.sign(R[2, z]) or 1.0)
    out = np.stack([np.cross(y, zc), y, zc], axis=1)
    return out, np.array([3 - v - z, v, z])


def manhattan_frame(segments: np.ndarray, K: np.ndarray | None, size: tuple[int, int], *,
                    seed: int = 0, threshold_deg: float = THRESHOLD_DEG) -> ManhattanFrame | None:
    """Three orthogonal vanishing directions by RANSAC; K None: focal estimated or guessed.
    ``size`` = (width, height). None when there are too few segments to try."""
    segs = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    if len(segs) < 6:
        return None
    w, h = size
    tau = math.sin(math.radians(threshold_deg))
    rng = np.random.default_rng(seed)
    if K is not None:
        f, source, reason = float(np.sqrt(K[0, 0] * K[1, 1])), "given", "given"
    else:
        est = estimate_focal(segs, size, seed=seed, threshold_deg=threshold_deg)
        f = est.value if est.value is not None else FOCAL_GUESS * max(w, h)
        source, reason = ("estimated" if est.value is not None else "guess"), est.reason
    Kf = np.array(K, dtype=np.float64) if K is not None else pinhole_K(*size, f)
    out = _search(segs, Kf, rng, tau, 1500)
    if out is None:
        return None
    R, _, _, a, r, _ = out
    R, order = _canonical(R)
    length = _geometry(segs)[2]
    diag = math.hypot(w, h)
    inl = r < tau
    cols = [(a == order[c]) & inl for c in range(3)]
    counts = tuple(int(m.sum()) for m in cols)
    support = tuple(float(length[m].sum() / diag) for m in cols)
    ms = (length[inl] * r[inl] ** 2).sum() / max(length[inl].sum(), 1e-9)
    rms = math.degrees(math.asin(min(1.0, math.sqrt(ms))))
    # Significance: how much better than the same segments with random orientations (any
    # clutter lets RANSAC find *some* three directions). Two directions fix a rotation, so
    # the second-best supported one must be real too; a tight fit helps a little.
    significance = out[2] / max(_null_score(segs, Kf, rng, tau), 1e-9)
    second = sorted(support)[1]
    confidence = (float(np.clip((significance - 1.2) / 1.8, 0, 1)) * (1 - math.exp(-second / MIN_SUPPORT))
                  * max(0.0, 1 - 0.5 * rms / threshold_deg))
    if source == "guess":
        confidence *= 0.5
    vps = tuple(_finite(Kf @ R[:, c], Kf[:2, 2], max(w, h)) for c in range(3))
    pitch, roll = gravity_angles(R[:, 1])
    return ManhattanFrame(R, counts, support, 1, pitch, roll, float(np.clip(confidence, 0, 1)), f, source,
                          reason, Kf, vps, rms, float(significance))


# --------------------------------------------------------------------------- focal

def _finite(v: np.ndarray, centre: np.ndarray, long_side: int) -> np.ndarray | None:
    """A homogeneous VP in pixels, or None when it is (near) infinity for this image."""
    if abs(v[2]) < 1e-12 or np.linalg.norm(v[:2] / v[2] - centre) > FAR_FACTOR * long_side:
        return None
    return v[:2] / v[2]


def _fit_vp(segs: np.ndarray, length: np.ndarray) -> np.ndarray:
    """Least-squares homogeneous intersection of segments' lines (unit-normal lines, length weights)."""
    ones = np.ones(len(segs))
    lines = np.cross(np.c_[segs[:, :2], ones], np.c_[segs[:, 2:], ones])
    lines /= np.linalg.norm(lines[:, :2], axis=1, keepdims=True)
    return np.linalg.eigh(lines.T @ (length[:, None] * lines))[1][:, 0]


def estimate_focal(segments: np.ndarray, size: tuple[int, int], *, seed: int = 0,
                   threshold_deg: float = THRESHOLD_DEG) -> FocalEstimate:
    """Focal from two finite orthogonal VPs (principal point at the centre):
    f^2 = -(v1 - c).(v2 - c). Searches the Manhattan frame over candidate focals, refines
    (R, f) jointly, then checks that two well-supported VPs really are finite."""
    segs = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    if len(segs) < 6:
        return FocalEstimate(None, "too few line segments")
    w, h = size
    long_side, diag = max(w, h), math.hypot(w, h)
    tau = math.sin(math.radians(threshold_deg))
    rng = np.random.default_rng(seed)
    mid, u, length = _geometry(segs)
    # coarse search: fov from ~110 to ~20 degrees across the long side
    focals = long_side * np.geomspace(0.35, 2.8, 14)
    grid = [_search(segs, pinhole_K(*size, f), rng, tau, 400, top=2, iters=6) for f in focals]
    grid = [g for g in grid if g is not None]
    if not grid:
        return FocalEstimate(None, "no Manhattan frame found")
    best = None
    for g in sorted(grid, key=lambda t: -t[2])[:3]:  # refine the three best focals jointly
        out = _refine(g[0], g[1], mid, u, length, tau, fit_focal=True, iters=25)
        if best is None or out[2] > best[2]:
            best = out
    R, Kb, score, a, r, rel_std = best
    f = float(Kb[0, 0])
    sig = score / max(_null_score(segs, Kb, rng, tau), 1e-9)
    if sig < MIN_SIGNIFICANCE:
        return FocalEstimate(None, "cannot estimate: the lines are barely more aligned than random clutter",
                             significance=sig)
    c = np.array([(w - 1) / 2, (h - 1) / 2])
    finite = []
    for d in range(3):
        m = (a == d) & (r < tau)
        if length[m].sum() / diag < MIN_SUPPORT or m.sum() < 4:
            continue
        v = _finite(_fit_vp(segs[m], length[m]), c, long_side)
        if v is not None:
            finite.append((length[m].sum(), v))
    if len(finite) < 2:
        return FocalEstimate(None, f"cannot estimate: {len(finite)} well-supported finite vanishing point(s), "
                                   "need two (the others are near infinity, e.g. a fronto-parallel view)")
    (_, v1), (_, v2) = sorted(finite, key=lambda t: -t[0])[:2]
    prod = -float(np.dot(v1 - c, v2 - c))
    if prod <= 0:
        return FocalEstimate(None, "cannot estimate: -(v1-c).(v2-c) is not positive (VPs not orthogonal "
                                   "for any focal with the centre as principal point)")
    pair = math.sqrt(prod)
    if rel_std is None or rel_std > 0.1 or not 0.2 * long_side < f < 5 * long_side:
        return FocalEstimate(None, "cannot estimate: focal poorly constrained", pair, rel_std, sig)
    return FocalEstimate(f, f"estimated from {len(finite)} finite vanishing points", pair, rel_std, sig)


def frame_from_image(image, K: np.ndarray | None = None, *, seed: int = 0) -> ManhattanFrame | None:
    """Segments + Manhattan frame of one photo (uint8 or float [0,1], HxWx3), deterministic."""
    h, w = image.shape[:2]
    return manhattan_frame(line_segments(image), K, (w, h), seed=seed)
