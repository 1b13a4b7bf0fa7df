"""Panoramic bridging: the two views on one panorama, the gap between them filled.

Disjoint photos are treated as taken from one spot: view B is turned by the width of
A's half field of view, a gap and B's half field of view (to the right of A, or to
the left: which side is which is unknown), and the anchor is the pinhole view looking
into the middle of the gap. A and B are warped into it exactly (a rotation is a
homography, whatever the depth), so each candidate carries real pixels of both views
at its sides, geometrically consistent with them; PatchMatch fills the gap from their
patches, ``cv2.inpaint`` closes hairline seams.

When the two photos do share verified content, their real relation is used instead:
the anchor is view A turned part of the way to B's orientation, A warped in exactly
and B's pixels rendered in from its depth, so the anchor agrees with the geometry the
coarse stage recovers from the same matches.

Where the author placed the photos apart (a placement with a baseline), the anchor stands
half-way along it, the photos lifted with their depth (``placed_anchor``): the author's
word is taken before the matches'.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import torch

from ...io.pixels import from_uint8, to_uint8
from ...geometry.panorama import default_K, half_hfov, warp_rotation, yaw_matrix
from ..base import AnchorCandidate, AnchorGenerator
from .depth import PopupDepth
from .inpaint import fill_holes_at
from .memo import content_key
from .placed_anchor import placed_anchor

__all__ = ["PanoramicBridge", "BridgeLayout", "fov_layouts", "compose_anchor", "compose_view"]


@dataclass(frozen=True)
class BridgeLayout:
    order: int        # +1: B to the right of A, -1: to the left
    gap: float        # gap width as a fraction of the anchor's field of view
    patch_size: int   # PatchMatch patch radius

    def describe(self) -> str:
        return f"B {'right' if self.order > 0 else 'left'} of A, gap {self.gap:.2f}, patch {self.patch_size}"


def fov_layouts(gaps: tuple[float, ...], seed: int, m: int) -> list[BridgeLayout]:
    """``m`` distinct layouts (both orders, every gap) in a seed-dependent order."""
    rng = np.random.default_rng(seed)
    all_layouts = [BridgeLayout(o, g, p) for g in gaps for o in (1, -1) for p in (3, 4)]
    order = rng.permutation(len(all_layouts))
    picked: list[BridgeLayout] = []
    seen: set[tuple[int, float]] = set()
    for i in order:  # prefer layouts that differ in order and gap before repeating them
        lay = all_layouts[i]
        if (lay.order, lay.gap) not in seen:
            picked.append(lay)
            seen.add((lay.order, lay.gap))
        if len(picked) == m:
            return picked
    for i in order:
        if all_layouts[i] not in picked:
            picked.append(all_layouts[i])
        if len(picked) == m:
            break
    while len(picked) < m:  # more candidates than layouts: repeat with other fills
        picked.append(picked[len(picked) % len(all_layouts)])
    return picked


def compose_view(a: np.ndarray, b: np.ndarray, K_a: np.ndarray, K_b: np.ndarray, R_b: np.ndarray,
                 K_view: np.ndarray, R_view: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, dict]:
    """A and B (B turned by the world-to-camera rotation ``R_b``; A is the world) warped
    exactly into a view ``R_view`` from the same spot: pixels (A's where both see), the
    hole mask, and the share of the view each photo covers."""
    wa, ma = warp_rotation(a, K_a, np.eye(3), K_view, R_view, size)
    wb, mb = warp_rotation(b, K_b, R_b, K_view, R_view, size)
    out = np.zeros((size[1], size[0], 3), np.uint8)
    out[ma] = wa[ma]
    only_b = mb & ~ma
    out[only_b] = wb[only_b]
    return out, ~(ma | mb), {"share_a": float(ma.mean()), "share_b": float(mb.mean())}


def compose_anchor(a: np.ndarray, b: np.ndarray, K_a: np.ndarray, K_b: np.ndarray, layout: BridgeLayout) -> tuple[np.ndarray, np.ndarray, dict]:
    """The anchor view of ``layout`` before filling: pixels, hole mask, and its geometry."""
    h, w = a.shape[:2]
    K_anchor = K_a.copy()
    alpha_a = half_hfov(K_a, w)
    alpha_b = half_hfov(K_b, b.shape[1])
    alpha = half_hfov(K_anchor, w)
    gap_deg = layout.gap * 2 * alpha
    yaw_anchor = layout.order * (alpha_a + gap_deg / 2)
    yaw_b = layout.order * (alpha_a + gap_deg + alpha_b)
    R_anchor = yaw_matrix(yaw_anchor).T  # world-to-camera
    R_b = yaw_matrix(yaw_b).T
    out, hole, shares = compose_view(a, b, K_a, K_b, R_b, K_anchor, R_anchor, (w, h))
    geometry = {"yaw_anchor_deg": yaw_anchor, "yaw_b_deg": yaw_b, "gap_deg": gap_deg, **shares}
    return out, hole, geometry


TURNS = (0.5, 0.35, 0.65)  # how far the anchor turns from A towards B, when A and B overlap


def turned_anchor(a: np.ndarray, b: np.ndarray, pair, tau: float) -> tuple[np.ndarray, np.ndarray, dict]:
    """The view from A's centre turned a fraction ``tau`` of the way to B's orientation.

    A's pixels are warped in exactly (a rotation needs no depth); where A does not see,
    B's pixels, lifted to 3D with the depth of its pointmap, are rendered in; the rest
    is left as a hole. So the anchor relates to A by a pure rotation and to B by the
    same baseline as A does."""
    from scipy.spatial.transform import Rotation, Slerp

    from ...camera import Camera
    from ...render import render
    from ...splats import Gaussians

    K_a, K_b = np.array(pair.info["K_i"]), np.array(pair.info["K_j"])
    R, t = np.array(pair.info["R"]), np.array(pair.info["t"])
    h, w = a.shape[:2]
    R_anchor = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([np.eye(3), R])))([tau]).as_matrix()[0]
    warped, seen_a = warp_rotation(a, K_a, np.eye(3), K_a, R_anchor, (w, h))
    w2c = np.eye(4)
    w2c[:3, :3] = R_anchor
    cam = Camera(K_a, w2c, w, h)
    w2c_b = np.eye(4)
    w2c_b[:3, :3], w2c_b[:3, 3] = R, t
    cam_b = Camera(K_b, w2c_b, b.shape[1], b.shape[0])
    depth_b = (pair.pts_j.reshape(-1, 3) @ R.T + t)[:, 2].reshape(b.shape[:2]).astype(np.float32)
    g = Gaussians.from_pixels(torch.from_numpy(b.astype(np.float32) / 255), torch.from_numpy(depth_b), cam_b, 1,
                              opacity=0.95)
    g.log_scales += float(np.log(1.6))  # a little larger: no cracks when seen from elsewhere
    with torch.no_grad():
        layer = render(g, cam)
    alpha = layer.alpha.numpy()
    seen_b = ~seen_a & (alpha > 0.6)
    out = np.zeros((h, w, 3), np.uint8)
    out[seen_a] = warped[seen_a]
    rgb_b = (layer.rgb.numpy() / np.maximum(alpha[..., None], 1e-6)).clip(0, 1)
    out[seen_b] = (rgb_b[seen_b] * 255 + 0.5).astype(np.uint8)
    hole = ~(seen_a | seen_b)
    return out, hole, {"turn": tau, "share_a": float(seen_a.mean()), "share_b": float(seen_b.mean()),
                       "hole": float(hole.mean())}


FILL_LONG_SIDE = 320  # the gap is filled at this size (the scene is fitted at 256-512 px)


def _fill_all(jobs: list[tuple[np.ndarray, np.ndarray, int, int]]) -> list[torch.Tensor]:
    """Inpaint the candidates side by side: PatchMatch runs in C without the GIL, and each
    call is deterministic on its own, so the threads change the time, not the images."""
    def one(job):
        img, hole, patch, s = job
        return from_uint8(fill_holes_at(img, hole, FILL_LONG_SIDE, patch_size=patch, seed=s))

    workers = max(1, min(len(jobs), os.cpu_count() or 1))
    if workers == 1:
        return [one(j) for j in jobs]
    with ThreadPoolExecutor(workers) as pool:
        return list(pool.map(one, jobs))


class PanoramicBridge(AnchorGenerator):
    def __init__(self, gaps: tuple[float, ...] = (0.25, 0.4, 0.55), focal_guess: float = 0.9, pointmaps=None,
                 min_matches: int = 80, affine_features: bool = True, depth=None):
        self.gaps = gaps
        self.affine_features = affine_features
        self.focal_guess = focal_guess
        self._pointmaps = pointmaps
        if pointmaps is not None:
            # the anchors' warps and their scores were tuned on the matches' depth, and they need no
            # more: stereo (seconds a pair) would change which candidate wins for no measured gain
            pointmaps.dense_stereo = False
        self.min_matches = min_matches
        # the photos' depth where the author placed them apart: the depth role's when given
        self.depth_prior = depth if depth is not None else PopupDepth(focal_guess)
        self._placed_memo: dict = {}
        self._depth_memo: dict = {}

    @property
    def pointmaps(self):
        if self._pointmaps is None:
            from .pointmap import ClassicalPointmaps

            self._pointmaps = ClassicalPointmaps(min_matches=self.min_matches, focal_guess=self.focal_guess,
                                                 affine_features=self.affine_features, dense_stereo=False)
        return self._pointmaps

    def _placed(self, a: np.ndarray, b: np.ndarray, lay) -> tuple[np.ndarray, np.ndarray, dict]:
        """A placed layout's anchor from the baseline's middle (``placed_anchor``); every
        candidate shares the composed view (the photos' depth does not change), each is
        filled with its own draw."""
        key = (content_key(a), content_key(b), np.round(lay.b_in_a, 10).tobytes(), lay.K_anchor.tobytes())
        if key not in self._placed_memo:
            self._placed_memo = {key: placed_anchor(a, b, lay.K_a, lay.K_b, lay.b_in_a, lay.K_anchor, lay.anchor_size,
                                                    self._depth(a, lay.K_a), self._depth(b, lay.K_b),
                                                    bool(lay.notes.get("metric")),
                                                    in_depth_units=lay.notes.get("distance_unit") == "median depth")}
        img, hole, geo = self._placed_memo[key]
        return img.copy(), hole.copy(), dict(geo)

    def _depth(self, img: np.ndarray, K: np.ndarray) -> np.ndarray:
        key = (content_key(img), np.asarray(K, float).tobytes())
        if key not in self._depth_memo:
            if len(self._depth_memo) >= 4:
                self._depth_memo.clear()
            self._depth_memo[key] = self.depth_prior.depth(from_uint8(img), K).numpy()
        return self._depth_memo[key]

    def generate(self, image_a, image_b, prompt, m, seed, K_a=None, K_b=None, layouts=None) -> list[AnchorCandidate]:
        a, b = to_uint8(image_a), to_uint8(image_b)
        self.pointmaps.new_scene()  # a link's candidates never depend on the links made before
        jobs, described = [], []
        # the author's word goes before the matches'
        placed = bool(layouts) and all(getattr(lay, "source", None) == "placement" for lay in layouts)
        pair = None if placed else self.pointmaps.pair(a, b, K_a, K_b)
        if pair is not None and pair.info.get("model") in ("essential", "rotation"):
            taus = [TURNS[i % len(TURNS)] for i in np.random.default_rng(seed).permutation(max(m, 3))[:m]]
            for i, tau in enumerate(taus):
                img, hole, geo = turned_anchor(a, b, pair, tau)
                jobs.append((img, hole, 3, seed * 7919 + i))
                described.append({"layout": f"A turned {tau:.2f} of the way to B (the views overlap)", **geo})
        elif layouts:  # one candidate per layout hypothesis, each its own anchor view
            for i, lay in enumerate(layouts):
                if getattr(lay, "apart", False):  # B away from A: seen from the baseline's middle
                    img, hole, shares = self._placed(a, b, lay)
                else:
                    img, hole, shares = compose_view(a, b, lay.K_a, lay.K_b, lay.R_b, lay.K_anchor, lay.R_anchor,
                                                     lay.anchor_size)
                jobs.append((img, hole, 3 + i % 2, seed * 7919 + i))
                described.append({**lay.to_dict(), **shares})
        else:
            K_a = default_K(a.shape[1], a.shape[0], self.focal_guess) if K_a is None else K_a
            K_b = default_K(b.shape[1], b.shape[0], self.focal_guess) if K_b is None else K_b
            for i, lay in enumerate(fov_layouts(self.gaps, seed, m)):
                img, hole, geo = compose_anchor(a, b, K_a, K_b, lay)
                jobs.append((img, hole, lay.patch_size, seed * 7919 + i))
                described.append({"layout": lay.describe(), **geo})
        return [AnchorCandidate(image, layout) for image, layout in zip(_fill_all(jobs), described)]
