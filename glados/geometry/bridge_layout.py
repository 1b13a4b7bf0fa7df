"""Where view B stands relative to view A, as the bridge stage's anchors encode it.

A layout is B's rotation relative to A (A's camera is the world) with B standing at A's
spot, and the anchor view that bridges them: from the same spot, turned half-way from A
to B, its field of view widened until it overlaps each photo by ``min_overlap_deg``.
Standing at one spot is the placement the anchor can make exact (a rotation maps pixels
by a homography whatever the depth), so the coarse stage recovers from the anchor the
very rotation the layout says; two disjoint photos carry no evidence of the distance
between their cameras that a classical prior could trust. With ``orbits`` each turn also
comes with B walked round what both photos are centred on (``orbit_layout``), its anchor
made half-way along that baseline from the photos' depth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from .panorama import warp_rotation

__all__ = ["RotationLayout", "anchor_view", "best_frame", "optical_axis_angle_deg", "orbit_centre", "orbit_layout",
           "placed_layout", "widened_view", "MAX_ANCHOR_HALF_FOV_DEG", "MIN_OVERLAP_DEG"]

MAX_ANCHOR_HALF_FOV_DEG = 72.0   # wider pinholes need too many pixels at their edges
MIN_OVERLAP_DEG = 18.0           # of each photo's field of view inside the anchor


@dataclass
class RotationLayout:
    """B turned by ``R_b`` (world-to-camera, A = world) at A's spot, and its anchor."""

    R_b: np.ndarray                  # 3x3
    K_a: np.ndarray                  # intrinsics the layout was worked out with
    K_b: np.ndarray
    K_anchor: np.ndarray
    R_anchor: np.ndarray             # world-to-camera of the anchor
    anchor_size: tuple[int, int]     # (width, height): wide anchors are wider than the photos
    yaw_deg: float                   # + = B turned right of A
    source: str                      # "manhattan" (vanishing points) or "field of view"
    notes: dict[str, Any] = field(default_factory=dict)
    b_in_a: np.ndarray | None = None  # the author's placement of B (4x4, A = world), when placed

    def describe(self) -> str:
        side = "right" if self.yaw_deg > 0 else "left"
        turn = "B faces the same way as A" if abs(self.yaw_deg) < 2 else \
            f"B is turned {abs(self.yaw_deg):.0f}° {side} of A"
        if self.source == "placement":
            return f"{turn}, where the author placed it"
        if self.notes.get("placement") == "orbit":
            return f"{turn}, both centred on one thing"
        return f"{turn}, standing where A stood"

    @property
    def apart(self) -> bool:
        """B stands away from A (a placement with a baseline)."""
        return self.b_in_a is not None and float(self.notes.get("baseline", 0.0)) > 0

    def to_dict(self) -> dict[str, Any]:
        return {"layout": self.describe(), "source": self.source, "yaw_b_deg": round(float(self.yaw_deg), 3),
                "R_b": np.round(self.R_b, 8).tolist(), "centre_b": [0.0, 0.0, 0.0],
                "K_a": self.K_a.tolist(), "K_b": self.K_b.tolist(), "K_anchor": self.K_anchor.tolist(),
                "R_anchor": np.round(self.R_anchor, 8).tolist(), "anchor_size": list(self.anchor_size), **self.notes}


def view_overlap(R_b: np.ndarray, K_a: np.ndarray, K_b: np.ndarray, size_a: tuple[int, int],
                 size_b: tuple[int, int]) -> float:
    """The share of A's pixels whose directions B also sees when turned by ``R_b``."""
    seen = np.ones((size_b[1], size_b[0]), np.uint8)
    _, inside = warp_rotation(seen, np.asarray(K_b, float), R_b, np.asarray(K_a, float), np.eye(3), size_a)
    return float(inside.mean())


def optical_axis_angle_deg(R_b: np.ndarray) -> float:
    """Angle between A's and B's optical axes."""
    z_b = R_b.T @ np.array([0.0, 0.0, 1.0])
    return math.degrees(math.acos(float(np.clip(z_b[2], -1.0, 1.0))))


def _half_fov_deg(K: np.ndarray, width: int) -> float:
    return math.degrees(math.atan(0.5 * width / K[0, 0]))


def anchor_view(R_b: np.ndarray, K_a: np.ndarray, K_b: np.ndarray, size_a: tuple[int, int],
                size_b: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, tuple[int, int]] | None:
    """(R_anchor, K_anchor, size) of the bridge view, or None when no pinhole view of at most
    ``MAX_ANCHOR_HALF_FOV_DEG`` overlaps both photos (B nearly behind A).

    When A's field of view is enough, the anchor is A's camera turned. A wider anchor keeps
    A's height and focal where the photos land in it, near its sides (a pinhole magnifies
    its edges by 1 / cos^2 of the angle): its focal shrinks by that factor and its width
    grows until the field of view fits, so the photos' pixels stay about their own size."""
    R_anchor = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([np.eye(3), R_b])))([0.5]).as_matrix()[0]
    half_a, half_b = _half_fov_deg(K_a, size_a[0]), _half_fov_deg(K_b, size_b[0])
    need = optical_axis_angle_deg(R_b) / 2 - min(half_a, half_b) + MIN_OVERLAP_DEG
    if need <= half_a:
        return R_anchor, np.asarray(K_a, float).copy(), tuple(size_a)
    if need > MAX_ANCHOR_HALF_FOV_DEG:
        return None
    return (R_anchor, *widened_view(K_a, size_a, need))


def widened_view(K: np.ndarray, size: tuple[int, int], half_fov_deg: float) -> tuple[np.ndarray, tuple[int, int]]:
    """(K, size) of a centred pinhole of ``half_fov_deg`` across that keeps the photo's
    height, and its pixel size where the photos land in it, near its sides (a pinhole
    magnifies its edges by 1 / cos^2 of the angle): its focal shrinks by that factor and its
    width grows until the field of view fits."""
    edge = math.radians(half_fov_deg - MIN_OVERLAP_DEG / 2)   # where the photos sit in the anchor
    f = float(K[0, 0]) * math.cos(edge) ** 2
    w = int(2 * math.ceil(f * math.tan(math.radians(half_fov_deg))))
    h = size[1]
    return np.array([[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]]), (w, h)


MAX_VIEW_OVERLAP = 0.2   # photos without verified matches cannot share more of A's view than this
FRAME_CONFIDENT = 0.3    # a photo's Manhattan frame is trusted from this confidence on (clutter: <= 0.26)


def _frame_summary(frame) -> dict[str, Any]:
    if frame is None:
        return {"found": False}
    return {"found": True, "confidence": round(float(frame.confidence), 3), "pitch_deg": round(frame.pitch_deg, 2),
            "roll_deg": round(frame.roll_deg, 2), "focal": round(float(frame.focal), 2),
            "focal_source": frame.focal_source, "inliers": list(frame.inliers),
            "vertical_confident": bool(frame.vertical_confident)}


FRAME_TRIES = 3  # RANSAC restarts per photo: the most confident frame is kept


def best_frame(image: np.ndarray, K: np.ndarray | None, seed: int, segments: np.ndarray | None = None):
    """The most confident of a few seeded frame searches (a single search sometimes settles
    on a weaker set of lines in a cluttered photo); ``segments``: the photo's line segments
    when already found."""
    from .vanishing import line_segments, manhattan_frame

    segs = line_segments(image) if segments is None else segments
    size = (image.shape[1], image.shape[0])
    frames = [f for s in range(FRAME_TRIES) if (f := manhattan_frame(segs, K, size, seed=seed + s)) is not None]
    return max(frames, key=lambda f: f.confidence) if frames else None


ORBIT_MIN_TURN_DEG = 20.0  # photos turned less than this are not taken to look at one thing


def orbit_centre(R_b: np.ndarray) -> np.ndarray:
    """B's centre (A's frame) when both photos are centred on one thing at the same distance,
    1: the point one unit along A's axis is one unit along B's."""
    axis = np.array([0.0, 0.0, 1.0])
    return axis - np.asarray(R_b, float).T @ axis


def orbit_layout(layout: RotationLayout, size_a: tuple[int, int], size_b: tuple[int, int]) -> RotationLayout | None:
    """``layout``'s turn with B orbiting what both photos are centred on (``orbit_centre``, in
    units of the photos' median depth: ``notes["distance_unit"]``), its anchor made half-way
    along that baseline; None for turns under ``ORBIT_MIN_TURN_DEG``.

    With the datasets' rotations, this puts B's direction from A within 2.0-7.9 degrees of
    the truth on the five disjoint posed shared scenes (their photographers walked round
    what they photographed; B across the room facing back is the same rule at 180 degrees)."""
    if optical_axis_angle_deg(layout.R_b) < ORBIT_MIN_TURN_DEG:
        return None
    T = np.eye(4)
    T[:3, :3] = layout.R_b
    T[:3, 3] = -layout.R_b @ orbit_centre(layout.R_b)
    placed = placed_layout(T, layout.K_a, layout.K_b, size_a, size_b)
    if placed is None:
        return None
    notes = {**layout.notes, **{k: v for k, v in placed.notes.items() if k != "metric"},
             "placement": "orbit", "distance_unit": "median depth"}
    return RotationLayout(layout.R_b, layout.K_a, layout.K_b, placed.K_anchor, placed.R_anchor, placed.anchor_size,
                          layout.yaw_deg, layout.source, notes, T)


def manhattan_layouts(image_a: np.ndarray, image_b: np.ndarray, K_a: np.ndarray | None, K_b: np.ndarray | None,
                      max_layouts: int = 4, seed: int = 0, orbits: bool = False) -> tuple[list[RotationLayout], dict[str, Any]]:
    """B's rotations relative to A that the photos' shared Manhattan frame allows, each with
    its anchor view; empty (with the reason in the report) when a frame is not confident.

    With both verticals trusted, the four turns about the vertical; otherwise the frame's
    24 symmetries, those that keep B's vertical first. A turn whose anchor cannot overlap
    both photos (B nearly behind A) has no layout here, and the report says so. ``orbits``:
    after each turn, the same turn with B orbiting what both photos show (``orbit_layout``)."""
    from .layout import gravity_shared, relative_rotations

    frames = [best_frame(image_a, K_a, seed), best_frame(image_b, K_b, seed)]
    report: dict[str, Any] = {"frames": {"view_a": _frame_summary(frames[0]), "view_b": _frame_summary(frames[1])}}
    confident = all(f is not None and f.confidence >= FRAME_CONFIDENT for f in frames)
    report["frame_confident"] = bool(confident)
    if not confident:
        report["reason"] = "no confident Manhattan frame in both photos"
        return [], report
    fa, fb = frames
    sizes = [(image_a.shape[1], image_a.shape[0]), (image_b.shape[1], image_b.shape[0])]
    Ks = []
    for K, f, (w, h) in zip((K_a, K_b), frames, sizes):
        Ks.append(np.asarray(K, float) if K is not None else
                  np.array([[f.focal, 0, (w - 1) / 2], [0, f.focal, (h - 1) / 2], [0, 0, 1.0]]))
    use_vertical = gravity_shared(fa, fb)
    report["symmetry"] = "4 turns about the vertical" if use_vertical else "24 rotations of the cube"
    layouts, behind, overlapping = [], [], []
    for hyp in relative_rotations(fa, fb, use_vertical):
        # the bridge is for photos that share nothing: a layout that makes them share much
        # of their view contradicts that (an overlapping pair is placed by its matches)
        shared = view_overlap(hyp.R_ba, Ks[0], Ks[1], sizes[0], sizes[1])
        if shared > MAX_VIEW_OVERLAP:
            overlapping.append(round(hyp.yaw_deg, 1))
            continue
        view = anchor_view(hyp.R_ba, Ks[0], Ks[1], sizes[0], sizes[1])
        if view is None:
            behind.append(round(hyp.yaw_deg, 1))
            if not orbits:
                continue
        turn = RotationLayout(hyp.R_ba, Ks[0], Ks[1], *((view[1], view[0], view[2]) if view is not None else
                                                        (Ks[0], np.eye(3), sizes[0])), hyp.yaw_deg, "manhattan",
                              {"hypothesis": hyp.index, "pitch_change_deg": round(hyp.pitch_deg, 2),
                               "roll_change_deg": round(hyp.roll_deg, 2),
                               "view_overlap": round(shared, 3),
                               # each photo's frame, for cues on which way its surfaces face
                               "frame_a": np.round(fa.R_cam_from_frame, 8).tolist(),
                               "frame_b": np.round(fb.R_cam_from_frame, 8).tolist()})
        if view is not None:   # B facing back at A's spot has no anchor; orbiting, it has
            layouts.append(turn)
        orbit = orbit_layout(turn, sizes[0], sizes[1]) if orbits else None
        if orbit is not None:
            layouts.append(orbit)
        if sum(lay.notes.get("placement") != "orbit" for lay in layouts) == max_layouts:
            break
    if behind:
        report["no_anchor_for_yaw_deg"] = behind
    if overlapping:
        report["photos_would_overlap_for_yaw_deg"] = overlapping
    return layouts, report


def placed_layout(b_in_a: np.ndarray, K_a: np.ndarray, K_b: np.ndarray, size_a: tuple[int, int],
                  size_b: tuple[int, int], metric: bool = False, from_baseline: bool = True) -> RotationLayout | None:
    """The layout of a link whose photos the author placed: B's world-to-camera ``b_in_a``
    (4x4, A's camera as the world), its anchor turned half-way, with the field of view that
    overlaps both photos from one spot. None when no such view exists (B nearly behind A)
    and B stands at A's spot; with a baseline, the widest view then.
    The baseline is carried in the notes (``centre_b``, ``baseline``; ``metric`` when the
    author's units are metres); where it is not zero the anchor generator stands the anchor
    half-way along it (``priors.classical.placed_anchor``), else (or without ``from_baseline``)
    at A's spot."""
    R_b = np.asarray(b_in_a, float)[:3, :3]
    centre = -R_b.T @ np.asarray(b_in_a, float)[:3, 3]
    view = anchor_view(R_b, K_a, K_b, size_a, size_b)
    if view is None and np.linalg.norm(centre) > 0 and from_baseline:
        # from the baseline's middle the photos' content may still be in sight: the widest
        # view, which the anchor generator turns towards it
        R_half = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([np.eye(3), R_b])))([0.5]).as_matrix()[0]
        view = (R_half, *widened_view(np.asarray(K_a, float), size_a, MAX_ANCHOR_HALF_FOV_DEG))
    if view is None:
        return None
    z_b = R_b.T @ np.array([0.0, 0.0, 1.0])
    yaw = math.degrees(math.atan2(z_b[0], z_b[2]))
    notes = {"centre_b": np.round(centre, 8).tolist(), "baseline": round(float(np.linalg.norm(centre)), 8),
             "view_overlap": round(view_overlap(R_b, K_a, K_b, size_a, size_b), 3), "metric": bool(metric)}
    return RotationLayout(R_b, np.asarray(K_a, float), np.asarray(K_b, float), view[1], view[0], view[2], yaw,
                          "placement", notes, np.asarray(b_in_a, float) if from_baseline else None)
