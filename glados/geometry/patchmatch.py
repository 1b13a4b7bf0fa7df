"""Dense two-view stereo: PatchMatch with slanted planes, checked both ways.

Every pixel of the reference view i holds a 3D plane (z-depth and normal in i's camera
frame). Its cost is 1 - bilateral-weighted zero-mean NCC between i's grey window and
view j sampled through the plane-induced homography ``H = K_j (R + t m^T) K_i^-1``
(the plane ``n.X = delta``, ``m = n / delta``; the usual ``R - t n^T / d`` with the
sign of d flipped). Planes start random (depth uniform in inverse depth over the range),
spread to their neighbours (red-black checkerboard, so each half-sweep runs in
parallel and reads only the other colour: deterministic for a seed) and are refined
by random perturbations that shrink every iteration (Bleyer et al., BMVC 2011;
the checkerboard and its best-of-region neighbours after Galliani et al. 2015 and
Xu & Tao 2019). It runs i -> j and j -> i, and a pixel is kept only where the two
agree (forward-backward reprojection in pixels, and relative depth).

Why PatchMatch: the pairs here have wide baselines and large rotations. Slanted
planes match the strongly foreshortened ground and facades that fronto-parallel
windows smear, and working through the homography needs no rectification (which
breaks down for such rotations, epipoles inside the image included).

Measured on the synthetic room of ``tests/helpers/synthetic_scene`` (its cameras 0 and 2,
512x384 images, default settings, 2-core CPU with another job beside it, numba compiled): median
relative depth error on the pixels that pass the checks 0.88 % / 0.95 % (views i / j) with 52 % /
54 % of pixels kept, 5.6 s for both directions at the default 384-px working size; 0.48 % / 0.50 %
and 11.6 s at 512 px. ``tests/test_patchmatch.py`` holds the 320x240 version (median < 2 %).
On a real pair, ``tnt_family`` (a statue orbited by about 36 degrees, paving and hedges around
it; 512x288, the recovered pose): 8-10 % of the pixels pass the checks (a rectified SGBM on the
same pair leaves 34 % unchecked); at the 122 verified matches the stereo depth is within 4.6 %
(median) of the triangulated one, forward-backward 0.8 px. Most of the rest is repetitive or
seen from one side only, and is left to the prior (``priors.classical.stereo_depth``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..camera import Camera
from .patchmatch_kernels import initialise_planes, sweep_planes

__all__ = ["PatchMatchSettings", "StereoDepth", "dense_stereo", "dense_stereo_pair"]

MATCH_SIGMA_PX = 0.25  # how far a confident match lies from the truth, working pixels (assumed)


@dataclass(frozen=True)
class PatchMatchSettings:
    window: int = 11              # NCC window side, pixels at the working size (odd)
    stride: int = 2               # step between the window's samples (speed)
    iterations: int = 4           # red + black sweeps
    max_size: int = 384           # long side the stereo works at; results are upsampled
    sigma_color: float = 0.1      # bilateral weight on grey differences; 0: plain ZNCC
    min_ncc: float = 0.5          # below: not confident
    max_reproj_px: float = 1.0    # forward-backward error at the working size
    max_rel_depth: float = 0.02   # |z_i->j - z_j| / z_j
    min_texture: float = 0.01     # grey std of the window (0..1) below which it is unreliable
    min_parallax_px: float = 1.0  # f |t| / d_min below this: degenerate baseline
    guide_band: float = 2.0       # with a depth guess: search within guess / band .. guess * band

    def __post_init__(self) -> None:
        if self.window < 3 or self.window % 2 == 0:
            raise ValueError(f"window must be odd and >= 3, got {self.window}")
        if not 1 <= self.stride <= self.window // 2:
            raise ValueError(f"stride must be in [1, window // 2], got {self.stride}")
        if self.iterations < 1 or self.max_size < 16:
            raise ValueError("iterations must be >= 1 and max_size >= 16")


@dataclass
class StereoDepth:
    """One view's stereo depth, at its input resolution."""
    depth: np.ndarray         # [H,W] float32 z-depth in the view's camera, 0 where invalid
    confidence: np.ndarray    # [H,W] float32 in [0,1], 0 where invalid
    normal: np.ndarray        # [H,W,3] float32 unit normals in the view's camera, facing it
    valid: np.ndarray         # [H,W] bool: passed the cost, texture and consistency checks
    reproj_error: np.ndarray  # [H,W] float32 forward-backward error, input pixels (inf: none)
    depth_sigma: np.ndarray   # [H,W] float32 modelled relative depth error (inf where invalid)


# --- numpy helpers ---------------------------------------------------------------------
def _regions() -> np.ndarray:
    """Eight neighbour regions of the other checkerboard colour (odd Manhattan offsets):
    four near V shapes and four far strips, each as 8 offsets [8,8,2]."""
    near = [(0, -1), (-1, -2), (1, -2), (-2, -3), (2, -3), (-3, -4), (3, -4), (0, -3)]
    far = [(0, -k) for k in range(5, 21, 2)]
    out = []
    for shape in (near, far):
        for rot in range(4):  # up, right, down, left
            pts = shape
            for _ in range(rot):
                pts = [(-y, x) for x, y in pts]
            out.append(pts)
    return np.array(out, np.int64)


def _window_offsets(settings: PatchMatchSettings) -> np.ndarray:
    r = settings.window // 2
    steps = np.arange(-r, r + 1, settings.stride)
    return np.array([(dx, dy) for dy in steps for dx in steps], np.int64)


def _reference_stats(grey: np.ndarray, offs: np.ndarray, sigma_color: float, radius: int):
    """Per pixel and window sample: bilateral weights (summing to 1), the weighted
    zero-mean reference values, and the weighted reference variance."""
    h, w = grey.shape
    pad = np.pad(grey, radius, mode="edge")
    vals = np.stack([pad[radius + dy:radius + dy + h, radius + dx:radius + dx + w] for dx, dy in offs], -1)
    spatial = np.exp(-(offs ** 2).sum(1) / (2.0 * max(radius, 1) ** 2))
    weights = spatial * (np.exp(-np.abs(vals - grey[..., None]) / sigma_color) if sigma_color > 0
                         else np.ones_like(vals))
    weights /= weights.sum(-1, keepdims=True)
    centred = vals - (weights * vals).sum(-1, keepdims=True)
    A = weights * centred
    return A.astype(np.float32), weights.astype(np.float32), (A * centred).sum(-1).astype(np.float64)


def _texture(grey: np.ndarray, window: int) -> np.ndarray:
    mean = cv2.blur(grey, (window, window))
    return np.sqrt(np.maximum(cv2.blur(grey * grey, (window, window)) - mean * mean, 0.0))


def _grey(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    g = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
    if (g.shape[1], g.shape[0]) != size:
        g = cv2.resize(g, size, interpolation=cv2.INTER_AREA)
    return g.astype(np.float32) / 255.0


def _work_size(shape: tuple[int, ...], max_size: int) -> tuple[int, int]:
    h, w = shape[:2]
    s = min(1.0, max_size / max(h, w))
    return max(int(round(w * s)), 8), max(int(round(h * s)), 8)


def _rays(K: np.ndarray, w: int, h: int) -> np.ndarray:
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    return np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T


@dataclass
class _View:
    grey: np.ndarray
    K: np.ndarray      # at the working size
    depth: np.ndarray  # [h,w] planes: depth and normal
    normal: np.ndarray
    cost: np.ndarray


def _search_range(depth_range, guide: np.ndarray | None, shape, band: float) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel, the depths searched: the pair's range, narrowed around the guess where one is."""
    lo, hi = np.full(shape, depth_range[0]), np.full(shape, depth_range[1])
    if guide is not None:
        g = cv2.resize(guide.astype(np.float32), (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST)
        has = np.isfinite(g) & (g > 0)
        lo = np.where(has, np.clip(g / band, lo, hi), lo)
        hi = np.where(has, np.clip(g * band, lo, hi), hi)
        ok = hi > lo * 1.001
        lo, hi = np.where(ok, lo, depth_range[0]), np.where(ok, hi, depth_range[1])
    return np.ascontiguousarray(lo), np.ascontiguousarray(hi)


def _patchmatch(ref: np.ndarray, K_r, src: np.ndarray, K_s, R, t, depth_range, settings, seed,
                guide: np.ndarray | None = None) -> _View:
    """One direction: planes of ``ref`` matched against ``src`` (x_s = R x_r + t), started from
    and searched around ``guide`` (a depth guess, 0 where none) where given."""
    offs = _window_offsets(settings)
    A, Wt, var_r = _reference_stats(ref, offs, settings.sigma_color, settings.window // 2)
    Ki = np.linalg.inv(K_r)
    A0, b = K_s @ R @ Ki, K_s @ t
    h, w = ref.shape
    depth, normal, cost = np.zeros((h, w)), np.zeros((h, w, 3)), np.zeros((h, w))
    dmin, dmax = _search_range(depth_range, guide, (h, w), settings.guide_band)
    start = np.zeros((h, w)) if guide is None else np.where(
        (dmin < dmax), cv2.resize(guide.astype(np.float64), (w, h), interpolation=cv2.INTER_NEAREST), 0.0)
    start = np.ascontiguousarray(np.where(np.isfinite(start) & (start > dmin) & (start < dmax), start, 0.0))
    geo = (Ki, A0, b, src, offs, A, Wt, var_r)
    initialise_planes(depth, normal, cost, dmin, dmax, start, seed, *geo)
    regions = _regions()
    for it in range(settings.iterations):
        for colour in (0, 1):
            sweep_planes(colour, it, depth, normal, cost, dmin, dmax, seed, regions, *geo)
    return _View(ref, K_r, depth, normal, cost)


def _plane_depth(view: _View, x: np.ndarray, y: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Depth along the ray of sub-pixel (x, y) (camera ``K``) of the nearest pixel's plane."""
    h, w = view.depth.shape
    xi, yi = np.clip(np.rint(x), 0, w - 1).astype(int), np.clip(np.rint(y), 0, h - 1).astype(int)
    n = view.normal[yi, xi]
    ray_at = np.stack([xi, yi, np.ones_like(xi)], -1) @ np.linalg.inv(view.K).T
    ray = np.stack([x, y, np.ones_like(x)], -1) @ np.linalg.inv(K).T
    delta = view.depth[yi, xi] * (n * ray_at).sum(-1)
    den = (n * ray).sum(-1)
    return np.where(den < -1e-9, delta / np.where(den < -1e-9, den, -1.0), view.depth[yi, xi])


def _forward_backward(a: _View, b: _View, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each pixel of a: reprojection error (px) after a -> b -> a, and relative depth
    disagreement in b; inf where the pixel falls outside b or behind it."""
    h, w = a.depth.shape
    X = _rays(a.K, w, h) * a.depth[..., None]
    Xb = X @ R.T + t
    z = Xb[..., 2]
    front = z > 1e-9
    p = Xb @ b.K.T
    x, y = p[..., 0] / np.where(front, z, 1.0), p[..., 1] / np.where(front, z, 1.0)
    hb, wb = b.depth.shape
    inside = front & (x >= -0.5) & (x <= wb - 0.5) & (y >= -0.5) & (y <= hb - 0.5)
    x, y = np.where(inside, x, 0.0), np.where(inside, y, 0.0)
    zb = _plane_depth(b, x, y, b.K)
    Xb2 = np.stack([x, y, np.ones_like(x)], -1) @ np.linalg.inv(b.K).T * zb[..., None]
    q = (Xb2 - t) @ R @ a.K.T  # R^T (X_b - t), row-wise, then K_a
    qz = np.where(np.abs(q[..., 2]) > 1e-12, q[..., 2], 1e-12)
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    err = np.hypot(q[..., 0] / qz - u, q[..., 1] / qz - v)
    rel = np.abs(z - zb) / np.maximum(zb, 1e-12)
    bad = ~inside | (zb <= 0) | (q[..., 2] <= 0)
    return np.where(bad, np.inf, err), np.where(bad, np.inf, rel)


def _parallax(view: _View, R: np.ndarray, t: np.ndarray, K_other: np.ndarray) -> np.ndarray:
    """Pixels the other view's image of each pixel moves per unit of relative depth: how well the
    pair pins depth there (far points and points near the epipole move little)."""
    h, w = view.depth.shape
    X = _rays(view.K, w, h) * np.maximum(view.depth, 1e-9)[..., None]
    moved = []
    for s in (1.0, 1.0 + 1e-3):
        p = (X * s) @ R.T + t
        z = np.where(p[..., 2] > 1e-9, p[..., 2], 1e-9)
        q = p @ K_other.T
        moved.append(np.stack([q[..., 0] / z, q[..., 1] / z], -1))
    return np.linalg.norm(moved[1] - moved[0], axis=-1) / 1e-3


def _ramp(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    return np.clip((x - lo) / (hi - lo), 0.0, 1.0)


def _confidence(view: _View, err: np.ndarray, rel: np.ndarray, settings: PatchMatchSettings):
    """Cost, consistency and texture, each a factor in [0,1]; zero where a check fails."""
    ncc = 1.0 - view.cost
    texture = _texture(view.grey, settings.window)
    valid = (ncc >= settings.min_ncc) & (err <= settings.max_reproj_px) & (rel <= settings.max_rel_depth) \
        & (texture >= settings.min_texture)
    conf = np.sqrt(_ramp(ncc, settings.min_ncc, 0.5 * (1 + settings.min_ncc))) \
        * (1.0 - (np.minimum(err / settings.max_reproj_px, 1.0)) ** 2) \
        * _ramp(texture, settings.min_texture, 3 * settings.min_texture)
    return np.where(valid, conf, 0.0), valid


def _upsample(view: _View, conf, valid, err, sigma, size: tuple[int, int]) -> StereoDepth:
    """Input-resolution result: each pixel evaluates the plane of its nearest working pixel
    along its own ray (the working K is the input K rescaled, so the rays agree)."""
    W, H = size
    h, w = view.depth.shape
    sx, sy = w / W, h / H
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    x, y = (u + 0.5) * sx - 0.5, (v + 0.5) * sy - 0.5
    xi, yi = np.clip(np.rint(x), 0, w - 1).astype(int), np.clip(np.rint(y), 0, h - 1).astype(int)
    depth = _plane_depth(view, x, y, view.K)
    ok = valid[yi, xi] & (depth > 0)
    return StereoDepth(
        depth=np.where(ok, depth, 0.0).astype(np.float32),
        confidence=np.where(ok, conf[yi, xi], 0.0).astype(np.float32),
        normal=view.normal[yi, xi].astype(np.float32),
        valid=ok,
        reproj_error=(err[yi, xi] / min(sx, sy)).astype(np.float32),
        depth_sigma=np.where(ok, sigma[yi, xi], np.inf).astype(np.float32),
    )


# --- entry points ----------------------------------------------------------------------
def _check_inputs(image_i, image_j, K_i, K_j, R, t, depth_range):
    for name, im in (("image_i", image_i), ("image_j", image_j)):
        im = np.asarray(im)
        if im.dtype != np.uint8 or im.ndim != 3 or im.shape[2] != 3 or min(im.shape[:2]) < 16:
            raise ValueError(f"{name} must be a uint8 HxWx3 image of at least 16x16, got {im.dtype} {im.shape}")
    mats = []
    for name, m, shape in (("K_i", K_i, (3, 3)), ("K_j", K_j, (3, 3)), ("R", R, (3, 3)), ("t", t, (3,))):
        m = np.asarray(m, np.float64)
        if m.shape != shape or not np.all(np.isfinite(m)):
            raise ValueError(f"{name} must be a finite array of shape {shape}, got {m.shape}")
        mats.append(m)
    K_i, K_j, R, t = mats
    if min(K_i[0, 0], K_i[1, 1], K_j[0, 0], K_j[1, 1]) <= 0 or K_i[2, 2] != 1 or K_j[2, 2] != 1:
        raise ValueError("K_i and K_j must have positive focal lengths and K[2,2] == 1")
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or np.linalg.det(R) <= 0:
        raise ValueError("R must be a proper rotation")
    if depth_range is not None:
        d0, d1 = (float(d) for d in depth_range)
        if not (np.isfinite(d0) and np.isfinite(d1) and 0 < d0 < d1):
            raise ValueError(f"depth_range must be 0 < d_min < d_max, got {depth_range}")
    return K_i, K_j, R, t


def _depth_range(K, t, depth_range, settings) -> tuple[float, float]:
    """The caller's range, or one from the baseline: from half of it to where the
    parallax falls to half a pixel (capped at 500 baselines)."""
    base = float(np.linalg.norm(t))
    f = float(min(K[0, 0], K[1, 1]))
    if base <= 1e-12:
        raise ValueError("degenerate baseline: |t| = 0, the pair is a pure rotation and gives no depth")
    d0, d1 = depth_range if depth_range is not None else (0.5 * base, base * min(2.0 * f, 500.0))
    if f * base / d0 < settings.min_parallax_px:
        raise ValueError(f"degenerate baseline: |t| = {base:.3g} moves a point at d_min = {d0:.3g} by "
                         f"{f * base / d0:.2g} px < {settings.min_parallax_px} px; stereo is ill-posed")
    return float(d0), float(d1)


def dense_stereo_pair(image_i: np.ndarray, image_j: np.ndarray, K_i: np.ndarray, K_j: np.ndarray, R: np.ndarray,
                      t: np.ndarray, depth_range: tuple[float, float] | None = None, *,
                      settings: PatchMatchSettings = PatchMatchSettings(), seed: int = 0,
                      guides: tuple[np.ndarray | None, np.ndarray | None] = (None, None)
                      ) -> tuple[StereoDepth, StereoDepth]:
    """Stereo depth of both views (i's and j's), each checked against the other.

    ``x_j = R x_i + t`` (OpenCV cameras, pixel centres at integers); ``depth_range``:
    z-depths the scene spans (both views), e.g. from sparse matches; None: from the
    baseline (see ``_depth_range``). Raises ValueError for malformed input and for a
    degenerate baseline (|t| = 0, or a parallax under ``settings.min_parallax_px`` pixels
    at d_min): an ill-posed pair is refused rather than answered with noise.
    ``guides``: a depth guess per view ([H,W] z-depth at its input size, 0 where none, e.g. the
    matches densified): planes start there and search within ``settings.guide_band`` of it, which
    keeps repetitive texture (paving, brick) from matching its neighbour's copy.
    Deterministic for a given ``seed``.
    """
    K_i, K_j, R, t = _check_inputs(image_i, image_j, K_i, K_j, R, t, depth_range)
    size_i, size_j = _work_size(image_i.shape, settings.max_size), _work_size(image_j.shape, settings.max_size)
    # each view's K at its working size (pixel centres at integers)
    Kw_i = Camera(K_i, np.eye(4), image_i.shape[1], image_i.shape[0]).resized(*size_i).K
    Kw_j = Camera(K_j, np.eye(4), image_j.shape[1], image_j.shape[0]).resized(*size_j).K
    rng = _depth_range(Kw_i, t, depth_range, settings)
    g_i, g_j = _grey(image_i, size_i), _grey(image_j, size_j)
    a = _patchmatch(g_i, Kw_i, g_j, Kw_j, R, t, rng, settings, seed, guides[0])
    b = _patchmatch(g_j, Kw_j, g_i, Kw_i, R.T, -R.T @ t, rng, settings, seed + 1, guides[1])
    out = []
    for view, other, Rv, tv, image in ((a, b, R, t, image_i), (b, a, R.T, -R.T @ t, image_j)):
        err, rel = _forward_backward(view, other, Rv, tv)
        conf, valid = _confidence(view, err, rel, settings)
        # a match is good to a fraction of a working pixel, worse where the check disagreed
        sigma = (MATCH_SIGMA_PX + 0.5 * np.where(np.isfinite(err), err, 0.0)) / np.maximum(
            _parallax(view, Rv, tv, other.K), 1e-6)
        out.append(_upsample(view, conf, valid, err, sigma, (image.shape[1], image.shape[0])))
    return out[0], out[1]


def dense_stereo(image_i: np.ndarray, image_j: np.ndarray, K_i: np.ndarray, K_j: np.ndarray, R: np.ndarray,
                 t: np.ndarray, depth_range: tuple[float, float] | None = None, *,
                 settings: PatchMatchSettings = PatchMatchSettings(), seed: int = 0,
                 guides: tuple[np.ndarray | None, np.ndarray | None] = (None, None)) -> StereoDepth:
    """Stereo depth of view i from the pair (i, j); see ``dense_stereo_pair`` (it runs both
    directions either way, for the consistency check)."""
    return dense_stereo_pair(image_i, image_j, K_i, K_j, R, t, depth_range, settings=settings, seed=seed,
                             guides=guides)[0]
