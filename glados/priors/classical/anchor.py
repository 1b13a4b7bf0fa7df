"""Panoramic bridging: the two views on one panorama, the gap between them filled.

Both photos are treated as taken from one spot: view B is turned by the width of A's
half field of view, a gap and B's half field of view (to the right of A, or to the
left: which side is which is unknown), and the anchor is the pinhole view looking into
the middle of the gap. A and B are warped into it exactly (a rotation is a homography,
whatever the depth), so each candidate carries real pixels of both views at its
sides, geometrically consistent with them; PatchMatch fills the gap from their
patches, ``cv2.inpaint`` closes hairline seams.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from ...geometry.matching import to_uint8_rgb
from ...geometry.panorama import default_K, half_hfov, warp_rotation, yaw_matrix
from ..base import AnchorGenerator
from .inpaint import fill_holes

__all__ = ["PanoramicBridge", "BridgeLayout", "layouts", "compose_anchor"]


@dataclass(frozen=True)
class BridgeLayout:
    order: int        # +1: B to the right of A, -1: to the left
    gap: float        # gap width as a fraction of the anchor's field of view
    patch_size: int   # PatchMatch patch radius

    def describe(self) -> str:
        return f"B {'right' if self.order > 0 else 'left'} of A, gap {self.gap:.2f}, patch {self.patch_size}"


def layouts(gaps: tuple[float, ...], seed: int, m: int) -> list[BridgeLayout]:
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
    R_a = np.eye(3)
    R_anchor = yaw_matrix(yaw_anchor).T  # world-to-camera
    R_b = yaw_matrix(yaw_b).T
    wa, ma = warp_rotation(a, K_a, R_a, K_anchor, R_anchor, (w, h))
    wb, mb = warp_rotation(b, K_b, R_b, K_anchor, R_anchor, (w, h))
    out = np.zeros_like(a)
    out[ma] = wa[ma]
    only_b = mb & ~ma
    out[only_b] = wb[only_b]
    hole = ~(ma | mb)
    geometry = {"yaw_anchor_deg": yaw_anchor, "yaw_b_deg": yaw_b, "gap_deg": gap_deg,
                "share_a": float(ma.mean()), "share_b": float(mb.mean())}
    return out, hole, geometry


class PanoramicBridge(AnchorGenerator):
    def __init__(self, gaps: tuple[float, ...] = (0.25, 0.4, 0.55), focal_guess: float = 0.9):
        self.gaps = gaps
        self.focal_guess = focal_guess
        self.last_layouts: list[dict] = []

    def generate(self, image_a, image_b, prompt, m, seed, K_a=None, K_b=None) -> list[torch.Tensor]:
        a, b = to_uint8_rgb(image_a), to_uint8_rgb(image_b)
        K_a = default_K(a.shape[1], a.shape[0], self.focal_guess) if K_a is None else K_a
        K_b = default_K(b.shape[1], b.shape[0], self.focal_guess) if K_b is None else K_b
        out = []
        self.last_layouts = []
        for i, lay in enumerate(layouts(self.gaps, seed, m)):
            img, hole, geo = compose_anchor(a, b, K_a, K_b, lay)
            filled = fill_holes(img, hole, patch_size=lay.patch_size, seed=seed * 7919 + i)
            out.append(torch.from_numpy(filled.astype(np.float32) / 255.0))
            self.last_layouts.append({"layout": lay.describe(), **geo})
        return out
