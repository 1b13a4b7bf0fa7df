"""A small top-down map of an anchor candidate's layout, and its one-line reading.

The bridge stage records, per candidate, where it places photo B relative to photo A
(A's camera is the world, OpenCV axes: +x right, +y down, +z forward). The map looks
down on the floor: x to the right, z (A's forward) up the image; each camera is a wedge
from its centre spanning its horizontal field of view, its forward direction projected
onto the x-z plane. A and B are filled wedges, the anchor a dashed outline.

Pure functions of the layout dict (numpy + OpenCV); no Gradio, no session.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from glados.geometry.panorama import yaw_matrix

__all__ = ["MapLayout", "normalise_layout", "layout_map", "layout_reading", "beside_map", "COLOURS", "BACKGROUND"]

COLOURS = {"A": (31, 119, 180), "B": (255, 127, 14), "anchor": (44, 160, 44)}  # RGB
BACKGROUND = (250, 250, 247)
FILL_ALPHA = 0.35
OVERLAP_READING = "the photos overlap: B placed by their matches"
NOMINAL_CX = 50.0  # synthetic K for layouts that give only angles: width = 2 cx + 1


@dataclass
class MapLayout:
    """What the map and the reading need, whatever kind of layout dict it came from."""

    reading: str
    K_a: np.ndarray
    R_b: np.ndarray | None = None          # world-to-camera of B (None: not known, e.g. overlapping photos)
    centre_b: np.ndarray | None = None     # B's camera centre in A's camera frame
    K_b: np.ndarray | None = None
    K_anchor: np.ndarray | None = None
    R_anchor: np.ndarray | None = None     # world-to-camera of the anchor (its centre is A's)
    anchor_size: tuple[int, int] | None = None
    kind: str = "rotation"                 # "rotation" | "field of view" | "overlap" | "unknown"


def _K_of_half_fov(half_deg: float) -> np.ndarray:
    half = float(np.clip(half_deg, 3.0, 85.0))
    f = (NOMINAL_CX + 0.5) / math.tan(math.radians(half))
    return np.array([[f, 0.0, NOMINAL_CX], [0.0, f, NOMINAL_CX], [0.0, 0.0, 1.0]])


def _width(K: np.ndarray) -> float:
    return 2.0 * float(K[0, 2]) + 1.0


def half_fov_deg(K: np.ndarray, width: float | None = None) -> float:
    """Half the horizontal field of view of ``K`` over ``width`` pixels (default 2 cx + 1)."""
    w = _width(K) if width is None else float(width)
    return math.degrees(math.atan(0.5 * w / float(K[0, 0])))


def _yaw_of(R: np.ndarray) -> float:
    """Degrees B's forward is turned right of A's (+ right), on the floor plane."""
    f = np.asarray(R, float).T @ np.array([0.0, 0.0, 1.0])
    return math.degrees(math.atan2(f[0], f[2]))


def _turn_text(yaw: float) -> str:
    if abs(yaw) < 2:
        return "B faces the same way as A"
    return f"B is turned {abs(yaw):.0f}° {'right' if yaw > 0 else 'left'} of A"


def normalise_layout(layout: dict[str, Any] | None) -> MapLayout:
    """Any of the bridge's layout dicts as one shape: rotations (vanishing points or
    recorded matrices), field-of-view guesses (angles only), or overlapping photos."""
    layout = layout or {}
    text = layout.get("layout") if isinstance(layout.get("layout"), str) else None
    if layout.get("R_b") is not None:
        R_b = np.asarray(layout["R_b"], float)
        centre = np.asarray(layout.get("centre_b") or [0.0, 0.0, 0.0], float)
        K_a = np.asarray(layout["K_a"], float) if layout.get("K_a") is not None else _K_of_half_fov(30.0)
        K_b = np.asarray(layout["K_b"], float) if layout.get("K_b") is not None else K_a
        K_anchor = np.asarray(layout["K_anchor"], float) if layout.get("K_anchor") is not None else None
        R_anchor = np.asarray(layout["R_anchor"], float) if layout.get("R_anchor") is not None else None
        size = tuple(int(v) for v in layout["anchor_size"]) if layout.get("anchor_size") else None
        if text and text.startswith("B "):
            reading = text
        else:
            d = float(np.linalg.norm(centre))
            reading = _turn_text(_yaw_of(R_b)) + (f", {d:.1f} m away" if d > 1e-6 else ", standing where A stood")
        return MapLayout(reading, K_a, R_b, centre, K_b, K_anchor, R_anchor, size, "rotation")
    if layout.get("yaw_b_deg") is not None:
        yaw_b = float(layout["yaw_b_deg"])
        yaw_anchor = float(layout.get("yaw_anchor_deg", yaw_b / 2))
        gap = float(layout.get("gap_deg", 0.0))
        # the panoramic bridge turns the anchor by A's half field of view and half the gap,
        # and B by A's half, the gap and B's half: the fields of view follow from the angles
        half_a = abs(yaw_anchor) - gap / 2 if gap else abs(yaw_b) / 2
        half_b = abs(yaw_b) - half_a - gap if gap else half_a
        half_a = half_a if half_a > 3 else 30.0
        half_b = half_b if half_b > 3 else half_a
        K_a = _K_of_half_fov(half_a)
        reading = _turn_text(yaw_b) + ", standing where A stood (field-of-view guess)"
        return MapLayout(reading, K_a, yaw_matrix(yaw_b).T, np.zeros(3), _K_of_half_fov(half_b), K_a.copy(),
                         yaw_matrix(yaw_anchor).T, None, "field of view")
    if layout.get("turn") is not None or (text and "overlap" in text):
        return MapLayout(OVERLAP_READING, _K_of_half_fov(30.0), kind="overlap")
    return MapLayout(text or "layout not recorded", _K_of_half_fov(30.0), kind="unknown")


def layout_reading(layout: dict[str, Any] | None) -> str:
    """The one-line reading of a layout, e.g. "B is turned 107° right of A, standing where A stood"."""
    return normalise_layout(layout).reading


# --- drawing ------------------------------------------------------------------------------------
def _wedge(R: np.ndarray, centre: np.ndarray, half_deg: float, length: float, steps: int = 24) -> np.ndarray:
    """Floor-plane (x, z) points of a camera's field-of-view wedge: its centre, then its arc."""
    th = np.radians(np.linspace(-half_deg, half_deg, steps))
    rays_cam = np.stack([np.sin(th), np.zeros_like(th), np.cos(th)], 1)
    rays = rays_cam @ np.asarray(R, float)  # rows: R^T d, camera-to-world directions
    pts = centre[None, [0, 2]] + length * rays[:, [0, 2]]
    return np.concatenate([centre[None, [0, 2]], pts], 0)


def _forward_xz(R: np.ndarray) -> np.ndarray:
    return (np.asarray(R, float).T @ np.array([0.0, 0.0, 1.0]))[[0, 2]]


def _dashed(img: np.ndarray, pts: np.ndarray, colour, dash: float = 5.0, gap: float = 3.0,
            closed: bool = True) -> None:
    ends = np.roll(pts, -1, 0) if closed else pts[1:]
    for p, q in zip(pts, ends):
        seg = q - p
        n = float(np.hypot(*seg))
        if n < 1e-9:
            continue
        t = 0.0
        while t < n:
            e = min(t + dash, n)
            a, b = p + seg * (t / n), p + seg * (e / n)
            cv2.line(img, tuple(int(round(v)) for v in a), tuple(int(round(v)) for v in b), colour, 1, cv2.LINE_AA)
            t = e + gap


def layout_map(layout: dict[str, Any] | None, size: tuple[int, int] = (160, 160)) -> np.ndarray:
    """A top-down map (HxWx3 uint8, ``size`` = (width, height)) of where the layout puts
    A's, B's and the anchor's cameras: x right, A's forward up the image."""
    w, h = int(size[0]), int(size[1])
    m = normalise_layout(layout)
    img = np.full((h, w, 3), BACKGROUND, np.uint8)
    I = np.eye(3)
    zero = np.zeros(3)
    cams = []  # (name, R, centre, half fov, length, filled)
    if m.K_anchor is not None and m.R_anchor is not None:
        width = m.anchor_size[0] if m.anchor_size else None
        cams.append(("anchor", m.R_anchor, zero, half_fov_deg(m.K_anchor, width), 0.72, False))
    cams.append(("A", I, zero, half_fov_deg(m.K_a), 1.0, True))
    if m.R_b is not None:
        cams.append(("B", m.R_b, m.centre_b if m.centre_b is not None else zero, half_fov_deg(m.K_b), 1.0, True))
    # fit every wedge (and its label) into the map, keeping A's centre in the middle when it can
    pts = np.concatenate([_wedge(R, c, hf, 1.3 * ln) for _, R, c, hf, ln, _ in cams], 0)
    span = max(float(np.abs(pts).max()), 1e-6)
    margin = 6
    scale = (min(w, h) / 2 - margin) / span
    if float(np.abs(pts).max()) > 1.45 * 1.3:  # B far away: centre the bounding box instead
        mid = (pts.max(0) + pts.min(0)) / 2
        scale = (min(w, h) - 2 * margin) / max(float((pts.max(0) - pts.min(0)).max()), 1e-6)
    else:
        mid = np.zeros(2)

    def to_px(xz: np.ndarray) -> np.ndarray:
        xz = np.atleast_2d(xz)
        return np.stack([w / 2 + scale * (xz[:, 0] - mid[0]), h / 2 - scale * (xz[:, 1] - mid[1])], 1)

    # faint cross through A's spot: its forward (up) and right
    o = to_px(np.zeros(2))[0].round().astype(int)
    grid = tuple(int(0.9 * c) for c in BACKGROUND)
    cv2.line(img, (0, int(o[1])), (w - 1, int(o[1])), grid, 1)
    cv2.line(img, (int(o[0]), 0), (int(o[0]), h - 1), grid, 1)
    if m.centre_b is not None and float(np.linalg.norm(m.centre_b[[0, 2]])) > 1e-6:  # B stands elsewhere
        _dashed(img, to_px(np.stack([np.zeros(2), m.centre_b[[0, 2]]])), (150, 150, 150), 3.0, 3.0, closed=False)
    for name, R, c, hf, ln, filled in cams:
        poly = to_px(_wedge(R, c, hf, ln))
        colour = COLOURS[name]
        if filled:
            mask = np.zeros((h, w), np.uint8)
            cv2.fillPoly(mask, [poly.round().astype(np.int32)], 255, cv2.LINE_AA)
            a = (mask.astype(np.float32) / 255 * FILL_ALPHA)[..., None]
            img[:] = (img * (1 - a) + np.asarray(colour, np.float32) * a + 0.5).astype(np.uint8)
            cv2.polylines(img, [poly.round().astype(np.int32)], True, colour, 1, cv2.LINE_AA)
        else:
            _dashed(img, poly, colour)
    font = cv2.FONT_HERSHEY_SIMPLEX
    for name, R, c, hf, ln, _ in cams:  # labels beyond each wedge's tip, inside the map
        tip = to_px(np.asarray(c)[[0, 2]] + (ln + 0.16) * _forward_xz(R))[0]
        fs = 0.33 if name == "anchor" else 0.42
        (tw, th), _ = cv2.getTextSize(name, font, fs, 1)
        x = int(np.clip(tip[0] - tw / 2, 1, w - tw - 1))
        y = int(np.clip(tip[1] + th / 2, th + 1, h - 2))
        cv2.putText(img, name, (x, y), font, fs, COLOURS[name], 1, cv2.LINE_AA)
    for name, R, c, *_ in cams:
        if name != "anchor":
            p = to_px(np.asarray(c)[[0, 2]])[0].round().astype(int)
            cv2.circle(img, (int(p[0]), int(p[1])), 2, COLOURS[name], -1, cv2.LINE_AA)
    if m.kind in ("overlap", "unknown"):
        note = "B: by the matches" if m.kind == "overlap" else "B: not recorded"
        cv2.putText(img, note, (4, h - 6), font, 0.33, (110, 110, 110), 1, cv2.LINE_AA)
    cv2.rectangle(img, (0, 0), (w - 1, h - 1), (200, 200, 200), 1)
    return img


def beside_map(candidate: np.ndarray, layout: dict[str, Any] | None, gap: int = 4) -> np.ndarray:
    """The candidate with its layout's map (as tall as the candidate) to its right."""
    h = candidate.shape[0]
    side = max(h, 64)
    canvas = np.full((max(h, side), candidate.shape[1] + gap + side, 3), 255, np.uint8)
    canvas[:h, : candidate.shape[1]] = candidate[..., :3]
    canvas[:side, candidate.shape[1] + gap:] = layout_map(layout, (side, side))
    return canvas
