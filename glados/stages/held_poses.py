"""The poses the coarse stage holds instead of aligning them: where the author placed the
photos, or, without a placement, where a picked layout that stands B away from A put them.

Two disjoint photos carry no evidence of where one stood from the other, so the place a
layout gives B (an orbit round what both show) is all there is; its anchor was made from
that very place (``priors.classical.placed_anchor``), and the coarse stage keeps both there,
as it keeps the author's. Photo 0's camera is the world; positions count up to scale.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..state import SceneState
from ..tour import anchor_key, is_photo_key, photo_index, photo_key

__all__ = ["HeldPoses", "held_poses"]


@dataclass
class HeldPoses:
    """World-to-camera per held view (not photo 0, the world), and whose word holds them."""

    poses: dict[str, np.ndarray] = field(default_factory=dict)
    by: str | None = None   # "author" | "layout" | None

    def views(self) -> set[str]:
        """The held views with photo 0, and each anchor between two held photos (the alignment
        follows from those): none is failed for disagreeing with the pairs."""
        if not self.poses:
            return set()
        photos = {0} | {photo_index(k) for k in self.poses if is_photo_key(k)}
        between = {anchor_key(l) for l in range(max(photos)) if {l, l + 1} <= photos}
        return {photo_key(i) for i in photos} | between | {k for k in self.poses if not is_photo_key(k)}


def _b_in_a(layout: dict) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.asarray(layout["R_b"], float)
    T[:3, 3] = -T[:3, :3] @ np.asarray(layout["centre_b"], float)
    return T


def held_poses(state: SceneState) -> HeldPoses:
    """The author's placement (the placed photos, and the anchors made where it put them:
    ``anchor_in_a``); else the chain from photo 0 of links whose picked layout stands B
    away from A (each link's photo and anchor, up to the first link without one)."""
    links = state.links or []
    if state.placement is not None and len(state.placement.placed) >= 2:
        w2c = state.placement.world_to_camera
        out = {photo_key(i): T for i, T in w2c.items() if i > 0}
        for l, link in enumerate(links):
            layout = link.layout if link.anchor is not None else None
            if layout is not None and "anchor_in_a" in layout and {l, l + 1} <= set(w2c):
                out[anchor_key(l)] = np.asarray(layout["anchor_in_a"], float) @ np.asarray(w2c[l], float)
        return HeldPoses(out, "author")
    out, T = {}, np.eye(4)
    for l, link in enumerate(links):
        layout = link.layout if link.anchor is not None else None
        if layout is None or "anchor_in_a" not in layout:
            break
        out[anchor_key(l)] = np.asarray(layout["anchor_in_a"], float) @ T
        T = _b_in_a(layout) @ T
        out[photo_key(l + 1)] = T
    return HeldPoses(out, "layout" if out else None)
