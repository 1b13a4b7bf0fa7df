"""Pairwise pointmaps without a network: matches, two-view geometry, and depth.

For a pair (i, j): affine-covariant SIFT matches (ASIFT, for wide baselines) verified by
MAGSAC; a pair with too few of them, or too low an inlier ratio, carries no
information (repetitive facades produce consistent-looking false matches). The
geometry is a rotation when that explains the matches, otherwise an essential matrix.
Depth: with a baseline, PatchMatch stereo between the two photos where it is confident,
the monocular prior aligned to it elsewhere (``stereo_depth``); where stereo finds
nothing, the triangulated matches densified edge-aware (a sparse least-squares solve
with image-guided smoothness) on top of the prior aligned to them; with a rotation, depth carries over exactly where the views overlap
(same centre: same distance along the ray), the prior aligned to it elsewhere. Each
view's depth is worked out once, by the first pair of the scene that sees it, and
reused (rescaled) by the others, so all pairs agree on its shape and global alignment
can reconcile them; ``new_scene`` starts the next scene afresh. Output in DUSt3R's
shape: both pointmaps in i's camera frame.
"""

from __future__ import annotations

from collections import OrderedDict

import cv2
import numpy as np

from ...geometry.depth import align_scale_shift, densify_edge_aware, resize_depth
from ...geometry.matching import Features, sift, verified_matches
from ...io.pixels import to_uint8
from ...geometry.panorama import default_K, pinhole_K
from ...geometry.two_view import TwoView, estimate_shared_focal, pixel_rays, rays, relative_geometry
from ..base import PairPointmaps, PointmapModel
from .depth import popup_depth
from .memo import content_key
from .stereo_depth import agree_with_other, fuse_stereo, pair_stereo, shrunk_view

__all__ = ["ClassicalPointmaps", "asift"]

# below this long side (px) stereo's window is too large a share of the photo: at the test preset's
# 128 px, a three-photo tour's photos came back at 24.3 / 24.1 / 22.8 dB with it, 26.7 / 27.4 / 25.6 without
MIN_STEREO_SIDE = 200

_ASIFT = None


def asift(image: np.ndarray) -> Features:
    global _ASIFT
    if _ASIFT is None:
        _ASIFT = cv2.AffineFeature_create(cv2.SIFT_create(contrastThreshold=0.02))
    gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    kps, desc = _ASIFT.detectAndCompute(gray, None)
    pts = np.array([k.pt for k in kps], np.float64).reshape(-1, 2)
    desc = np.zeros((0, 128), np.float32) if desc is None else desc.astype(np.float32)
    return Features(pts, desc, (gray.shape[1], gray.shape[0]))


class ClassicalPointmaps(PointmapModel):
    def __init__(self, min_matches: int = 80, min_inlier_ratio: float = 0.18, depth_long_side: int = 256,
                 focal_guess: float = 0.9, affine_features: bool = True, vanishing_points: bool = True,
                 dense_stereo: bool = True, one_surface: bool = False):
        self.dense_stereo, self.one_surface = dense_stereo, one_surface
        self.min_matches = min_matches
        self.vanishing_points = vanishing_points
        self.affine_features = affine_features
        self.min_inlier_ratio = min_inlier_ratio
        self.depth_long_side = depth_long_side
        self.focal_guess = focal_guess
        self.enough_matches = 1000
        self._features: OrderedDict = OrderedDict()
        self._pairs: OrderedDict = OrderedDict()
        self._depths: OrderedDict = OrderedDict()  # (image key, K) -> depth worked out for that view
        self._measured: dict = {}                  # (image key, K) -> stereo's confidence of that depth
        self._frames: OrderedDict = OrderedDict()  # (image key, K or None) -> Manhattan frame or None
        self._segments: OrderedDict = OrderedDict()  # image key -> its line segments
        self._focals: dict = {}                    # (image key, image key) -> (focal, how) or None

    def sharing_features_of(self, other: "ClassicalPointmaps") -> "ClassicalPointmaps":
        """Take ``other``'s cache of image features: an image one of them has described is
        not described again by the other. The matches stay each one's own: the ratio test
        looks from the first image of a pair, so a pair matched the other way round by
        someone else would not be the pair this one would have matched."""
        self._features = other._features
        self._frames = other._frames  # an image's line segments and frames, like its features, are its own
        self._segments = other._segments
        return self

    def new_scene(self) -> None:
        # the depths are the scene's (in the units of its first pair); features and matches
        # depend on the images alone and stay
        self._depths.clear()
        self._measured.clear()

    # --- caches (six ordered pairs of three images share features and geometry) --------------
    def _feat(self, img: np.ndarray, key, kind: str) -> Features:
        if (key, kind) not in self._features:
            self._features[(key, kind)] = asift(img) if kind == "asift" else sift(img)
            while len(self._features) > 12:
                self._features.popitem(last=False)
        return self._features[(key, kind)]

    def _frame(self, img: np.ndarray, K: np.ndarray | None):
        """The photo's confident Manhattan frame found with intrinsics ``K`` (None: focal
        estimated from its vanishing points), else None."""
        from ...geometry.bridge_layout import FRAME_CONFIDENT, best_frame
        from ...geometry.vanishing import line_segments

        key = content_key(img)
        cache = (key, None if K is None else np.asarray(K, float).tobytes())
        if cache not in self._frames:
            if key not in self._segments:
                self._segments[key] = line_segments(img)
                while len(self._segments) > 8:
                    self._segments.popitem(last=False)
            frame = best_frame(img, K, seed=0, segments=self._segments[key])
            self._frames[cache] = frame if frame is not None and frame.confidence >= FRAME_CONFIDENT else None
            while len(self._frames) > 96:  # a focal search asks each photo at 14 focals
                self._frames.popitem(last=False)
        return self._frames[cache]

    def _try(self, a, b, ki, kj, kind: str):
        m = verified_matches(a, b, features_a=self._feat(a, ki, kind), features_b=self._feat(b, kj, kind), mutual=True)
        ratio = m.n_inliers / max(len(m.pts_a), 1)
        trusted = m.n_inliers >= self.min_matches and ratio >= self.min_inlier_ratio
        return m, len(m.pts_a), ratio, trusted

    def matches(self, image_i, image_j) -> tuple[np.ndarray, np.ndarray, dict]:
        """Verified matches of a pair and why they are (not) trusted. Plain SIFT first
        (enough for an anchor that carries warped copies of the views); affine-simulated
        SIFT only when that fails, for real pairs seen from very different angles."""
        a, b = to_uint8(image_i), to_uint8(image_j)
        ki, kj = content_key(a), content_key(b)
        cache = (ki, kj)
        if cache not in self._pairs:
            kind = "sift"
            m, n_raw, ratio, trusted = self._try(a, b, ki, kj, kind)
            if self.affine_features and m.n_inliers < self.enough_matches:  # depth needs many: ASIFT finds more
                alt = self._try(a, b, ki, kj, "asift")
                if alt[3] and (not trusted or alt[0].n_inliers > m.n_inliers) or not trusted:
                    kind = "asift"
                    m, n_raw, ratio, trusted = alt
            info = {"features": kind, "raw_matches": int(n_raw), "verified": m.n_inliers,
                    "inlier_ratio": round(ratio, 3), "trusted": bool(trusted)}
            if not trusted:
                info["reason"] = (f"{m.n_inliers} verified matches (need {self.min_matches}) with inlier ratio "
                                  f"{ratio:.2f} (need {self.min_inlier_ratio})")
            ia, ib = m.inlier_points()
            self._pairs[cache] = (ia, ib, info)
            self._pairs[(kj, ki)] = (ib, ia, dict(info))
            while len(self._pairs) > 16:
                self._pairs.popitem(last=False)
        return self._pairs[cache]

    def intrinsics(self, image_i, image_j, K_i, K_j) -> tuple[np.ndarray, np.ndarray, str]:
        """Known intrinsics; for a trusted pair of unknown ones, the focal under which both
        photos' vanishing points and the matches agree (``_focal_by_frames``), else a shared
        focal self-calibrated from the matches; otherwise the guess."""
        a, b = to_uint8(image_i), to_uint8(image_j)
        gi = default_K(a.shape[1], a.shape[0], self.focal_guess) if K_i is None else K_i
        gj = default_K(b.shape[1], b.shape[0], self.focal_guess) if K_j is None else K_j
        if K_i is not None and K_j is not None:
            return gi, gj, "given"
        pi, pj, info = self.matches(a, b)
        if not info["trusted"] or a.shape != b.shape:
            return gi, gj, "guess"
        found = self._focal_by_frames(a, b, pi, pj, gi[0, 0]) if K_i is None and K_j is None else None
        if found is not None:
            f, how = found
        else:
            f, how = estimate_shared_focal(pi, pj, (a.shape[1], a.shape[0]), gi[0, 0])
        # built as the focal search builds its K: a frame it cached for this focal is found again
        gi = pinhole_K(a.shape[1], a.shape[0], f) if K_i is None else gi
        gj = pinhole_K(b.shape[1], b.shape[0], f) if K_j is None else gj
        return gi, gj, how

    def _focal_by_frames(self, a, b, pi, pj, guess: float) -> tuple[float, str] | None:
        """The shared focal ``manhattan_pose.focal_by_frames`` finds around the photos' own
        vanishing-point focals (the guess where they have none), when the frames' model there
        explains nearly as many matches as an essential matrix does; else None. Cached per pair."""
        from ...geometry.manhattan_pose import MIN_SUPPORT, focal_by_frames

        if not self.vanishing_points:
            return None
        cache = (content_key(a), content_key(b))
        if cache not in self._focals:
            own = [fr.focal for fr in (self._frame(a, None), self._frame(b, None))
                   if fr is not None and fr.focal_source == "estimated"]
            centre = float(np.exp(np.mean(np.log(own)))) if own else guess
            best = focal_by_frames(pi, pj, (a.shape[1], a.shape[0]),
                                   lambda K: (self._frame(a, K), self._frame(b, K)), centre)
            result = None
            if best is not None:
                f, view = best
                K = pinhole_K(a.shape[1], a.shape[0], f)
                ess = relative_geometry(pi, pj, K, K)
                if ess.model != "essential" or view.n_inliers >= MIN_SUPPORT * ess.n_inliers:
                    result = (f, f"vanishing points and {view.n_inliers} matches")
            self._focals[cache] = self._focals[cache[::-1]] = result
        return self._focals[cache]

    # --- depth ------------------------------------------------------------------------------------
    def _small(self, img: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        return shrunk_view(img, K, self.depth_long_side)

    def _dense_from_sparse(self, img: np.ndarray, K: np.ndarray, pts: np.ndarray, z: np.ndarray) -> np.ndarray:
        small, Ks, s = self._small(img, K)
        h, w = small.shape[:2]
        prior = popup_depth(small, Ks)
        sparse = np.zeros((h, w), np.float32)
        mask = np.zeros((h, w), bool)
        uv = np.round((pts + 0.5) * s - 0.5).astype(int)
        ok = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h) & (z > 0)
        sparse[uv[ok, 1], uv[ok, 0]] = z[ok]
        mask[uv[ok, 1], uv[ok, 0]] = True
        fit = align_scale_shift(prior, sparse, mask)
        prior_aligned = np.maximum(fit.apply(prior), 1e-3 * float(np.median(z[ok])) if ok.any() else 1e-3)
        dense = densify_edge_aware(sparse, mask, small.astype(np.float32) / 255.0, prior_aligned)
        return resize_depth(dense, (img.shape[1], img.shape[0]))

    def _depth_at_scale(self, img: np.ndarray, K: np.ndarray, pts: np.ndarray, z: np.ndarray) -> np.ndarray:
        """The view's depth in this pair's units: its known depth rescaled to the
        triangulated points, or (first time) those points densified."""
        known = self._cached(img, K)
        if known is None:
            return self._store(img, K, self._dense_from_sparse(img, K, pts, z))
        uv = np.clip(np.round(pts).astype(int), 0, [img.shape[1] - 1, img.shape[0] - 1])
        ratio = z / np.maximum(known[uv[:, 1], uv[:, 0]], 1e-9)
        return known * float(np.median(ratio[z > 0])) if (z > 0).any() else known

    def _prior(self, img: np.ndarray, K: np.ndarray) -> np.ndarray:
        small, Ks, _ = self._small(img, K)
        return resize_depth(popup_depth(small, Ks), (img.shape[1], img.shape[0]))

    def _cached(self, img: np.ndarray, K: np.ndarray) -> np.ndarray | None:
        return self._depths.get((content_key(img), K.tobytes()))

    def _store(self, img: np.ndarray, K: np.ndarray, depth: np.ndarray,
               measured: np.ndarray | None = None) -> np.ndarray:
        key = (content_key(img), K.tobytes())
        self._depths[key] = depth
        if measured is not None:
            self._measured[key] = measured
        while len(self._depths) > 8:
            self._measured.pop(self._depths.popitem(last=False)[0], None)
        return depth

    def _stereo_depths(self, a, b, Ki, Kj, geo, zi, zj, fresh_i: bool, fresh_j: bool) -> None:
        """Stereo's depth (``stereo_depth``) for the views of the pair seen here first; a view
        stereo cannot measure is left to the matches."""
        small = min(max(a.shape[:2]), max(b.shape[:2])) < MIN_STEREO_SIDE
        if small or not (self.dense_stereo and (fresh_i or fresh_j)):
            return
        # the matches' own depth guides the search and fills what stereo cannot measure
        guides = (self._guess(a, Ki, geo.pts_i, zi), self._guess(b, Kj, geo.pts_j, zj))
        both = pair_stereo(a, b, Ki, Kj, geo.R, geo.t, zi, zj, guides)
        if both is None:
            return
        fused = [fuse_stereo(img, K, stereo, self.depth_long_side, prior=guide) if fresh else None
                 for fresh, img, K, stereo, guide in ((fresh_i, a, Ki, both[0], guides[0]),
                                                      (fresh_j, b, Kj, both[1], guides[1]))]
        # one surface where both see it: the fresh view takes the other's depth where stereo left it
        # unmeasured (j takes i's when both are fresh: i is the earlier photo)
        if self.one_surface and fused[1] is not None:
            depth_i = fused[0].depth if fused[0] is not None else guides[0]
            fused[1] = agree_with_other(fused[1], depth_i, Ki, geo.R, geo.t, Kj)
        elif self.one_surface and fused[0] is not None:
            fused[0] = agree_with_other(fused[0], guides[1], Kj, geo.R.T, -geo.R.T @ geo.t, Ki)
        for img, K, f in ((a, Ki, fused[0]), (b, Kj, fused[1])):
            if f is not None:
                self._store(img, K, f.depth, f.confidence)

    def _guess(self, img: np.ndarray, K: np.ndarray, pts: np.ndarray, z: np.ndarray) -> np.ndarray:
        """The view's depth before stereo, in this pair's units: what is known of it rescaled to
        the matches, or the matches densified (stored by neither)."""
        known = self._cached(img, K)
        return self._dense_from_sparse(img, K, pts, z) if known is None else self._depth_at_scale(img, K, pts, z)

    def _measured_confidence(self, img: np.ndarray, K: np.ndarray, sparse: np.ndarray) -> np.ndarray:
        stereo = self._measured.get((content_key(img), K.tobytes()))
        return sparse if stereo is None else np.maximum(sparse, stereo)

    def _transfer(self, depth_i: np.ndarray, K_i: np.ndarray, R: np.ndarray, img_j: np.ndarray, K_j: np.ndarray) -> np.ndarray:
        """j's depth from i's across a pure rotation: exact where j looks into i's image,
        j's own prior (aligned to that part) elsewhere, blended edge-aware."""
        from ...geometry.panorama import warp_rotation

        Hi, Wi = depth_i.shape
        Hj, Wj = img_j.shape[:2]
        dist_i = depth_i * np.linalg.norm(pixel_rays(Wi, Hi, K_i), axis=-1)
        dist_j, seen = warp_rotation(dist_i.astype(np.float32), K_i, np.eye(3), K_j, R, (Wj, Hj), cv2.INTER_NEAREST)
        z_j = dist_j / np.linalg.norm(pixel_rays(Wj, Hj, K_j), axis=-1)
        prior = self._prior(img_j, K_j)
        if not seen.any():
            return prior
        fit = align_scale_shift(prior, z_j.astype(np.float32), seen)
        prior = np.maximum(fit.apply(prior), 1e-3 * float(np.median(z_j[seen])))
        if seen.all():
            return z_j.astype(np.float32)
        small, _, s = self._small(img_j, K_j)
        h, w = small.shape[:2]
        zs = resize_depth(np.where(seen, z_j, prior).astype(np.float32), (w, h))
        seen_s = cv2.resize(seen.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
        blended = densify_edge_aware(zs, seen_s, small.astype(np.float32) / 255.0, resize_depth(prior, (w, h)))
        out = resize_depth(blended, (Wj, Hj))
        return np.where(seen, z_j, out).astype(np.float32)

    @staticmethod
    def _confidence(shape: tuple[int, int], pts: np.ndarray, base: float, peak: float) -> np.ndarray:
        """Higher near the matched pixels (their depth is measured), ``base`` elsewhere."""
        h, w = shape
        conf = np.zeros((h, w), np.float32)
        uv = np.clip(np.round(pts).astype(int), [0, 0], [w - 1, h - 1])
        conf[uv[:, 1], uv[:, 0]] = 1.0
        sigma = 0.015 * max(h, w)
        near = cv2.GaussianBlur(conf, (0, 0), sigma)
        near = near / (near.max() + 1e-9)
        return (base + (peak - base) * near).astype(np.float32)

    def _geometry(self, a, b, Ki, Kj, pi, pj) -> tuple[TwoView, str | None]:
        """The pair's two-view model: the essential matrix, or the rotation both photos'
        Manhattan frames allow with the baseline the matches give where the essential matrix
        was degenerate; and what the frames said (``manhattan_pose.prefer_manhattan``)."""
        from ...geometry.manhattan_pose import manhattan_relative_pose, prefer_manhattan

        geo = relative_geometry(pi, pj, Ki, Kj)
        if geo.model != "essential" or not self.vanishing_points:
            return geo, None
        fi, fj = self._frame(a, Ki), self._frame(b, Kj)
        if fi is None or fj is None:
            return geo, None
        return prefer_manhattan(geo, manhattan_relative_pose(pi, pj, Ki, Kj, fi, fj))

    def confirmed_by_frames(self, image_i, image_j, K_i=None, K_j=None) -> bool:
        """Whether the pair's rotation is one its photos' vanishing points allow (the frames
        replaced a degenerate essential matrix, or agree with it): independent evidence that
        the matches place the photos right, whatever share of them is verified."""
        a, b = to_uint8(image_i), to_uint8(image_j)
        Ki, Kj, _ = self.intrinsics(a, b, K_i, K_j)
        pi, pj, info = self.matches(a, b)
        return bool(info["trusted"]) and self._geometry(a, b, Ki, Kj, pi, pj)[1] is not None

    # --- the role ----------------------------------------------------------------------------------
    def pair(self, image_i, image_j, K_i=None, K_j=None) -> PairPointmaps:
        a, b = to_uint8(image_i), to_uint8(image_j)
        Hi, Wi = a.shape[:2]
        Hj, Wj = b.shape[:2]
        Ki, Kj, k_how = self.intrinsics(a, b, K_i, K_j)
        pi, pj, info = self.matches(a, b)
        info = {**info, "K_i": Ki.tolist(), "K_j": Kj.tolist(), "intrinsics": k_how}
        empty = lambda h, w: (np.zeros((h, w, 3), np.float32), np.zeros((h, w), np.float32))  # noqa: E731
        if not info["trusted"]:
            (Pi, Ci), (Pj, Cj) = empty(Hi, Wi), empty(Hj, Wj)
            return PairPointmaps(Pi, Pj, Ci, Cj, {**info, "model": "none"})
        geo, frames_say = self._geometry(a, b, Ki, Kj, pi, pj)
        if frames_say is not None:
            info["vanishing_points"] = frames_say
        info.update(model=geo.model, R=geo.R.tolist(), t=geo.t.tolist(), n_inliers=geo.n_inliers,
                    residual_px=round(geo.residual_px, 3), parallax_deg=round(geo.parallax_deg, 3), notes=geo.notes)
        if geo.model == "none":
            (Pi, Ci), (Pj, Cj) = empty(Hi, Wi), empty(Hj, Wj)
            return PairPointmaps(Pi, Pj, Ci, Cj, info)
        if geo.model == "essential":
            zi = geo.points_i[:, 2]
            zj = (geo.points_i @ geo.R.T + geo.t)[:, 2]
            fresh_i, fresh_j = self._cached(a, Ki) is None, self._cached(b, Kj) is None
            # where the views overlap, photo-consistency beats interpolating the matches
            self._stereo_depths(a, b, Ki, Kj, geo, zi, zj, fresh_i, fresh_j)
            di = self._depth_at_scale(a, Ki, geo.pts_i, zi)
            dj = self._depth_at_scale(b, Kj, geo.pts_j, zj)
            ci = self._measured_confidence(a, Ki, self._confidence((Hi, Wi), geo.pts_i, 0.05, 1.0))
            cj = self._measured_confidence(b, Kj, self._confidence((Hj, Wj), geo.pts_j, 0.05, 1.0))
        else:
            di, dj = self._cached(a, Ki), self._cached(b, Kj)
            if di is None and dj is None:
                di = self._store(a, Ki, self._prior(a, Ki))
            if dj is None:
                dj = self._store(b, Kj, self._transfer(di, Ki, geo.R, b, Kj))
            elif di is None:
                di = self._store(a, Ki, self._transfer(dj, Kj, geo.R.T, a, Ki))
            # same centre: a matched point lies at the same distance along both rays
            ri, rj = rays(geo.pts_i, Ki), rays(geo.pts_j, Kj)
            ui = np.clip(np.round(geo.pts_i).astype(int), 0, [Wi - 1, Hi - 1])
            uj = np.clip(np.round(geo.pts_j).astype(int), 0, [Wj - 1, Hj - 1])
            dist_i = di[ui[:, 1], ui[:, 0]] * np.linalg.norm(ri, axis=1)
            dist_j = dj[uj[:, 1], uj[:, 0]] * np.linalg.norm(rj, axis=1)
            dj = dj * float(np.median(dist_i / np.maximum(dist_j, 1e-9)))
            ci = self._confidence((Hi, Wi), geo.pts_i, 0.05, 0.6)
            cj = self._confidence((Hj, Wj), geo.pts_j, 0.05, 0.6)
        Pi = (pixel_rays(Wi, Hi, Ki) * di[..., None]).astype(np.float32)
        Xj_cam = pixel_rays(Wj, Hj, Kj) * dj[..., None]
        Pj = ((Xj_cam - geo.t) @ geo.R).astype(np.float32)  # j's camera frame -> i's
        return PairPointmaps(Pi, Pj, ci, cj, info)
