"""Which way the surfaces in a photo face, from its Manhattan frame.

A plane whose lines run along two of the frame's directions faces along the third: a
wall crossed by verticals and by one horizontal direction faces the other horizontal
one. So a pixel swept by segments of two directions (and none of the third) lies on a
surface facing the third: the classic orientation map, here from line segments alone.
Its sign is the side that faces the camera (a visible surface faces its viewer).

Pixel convention: OpenCV's (pixel centres at integers), as in ``vanishing``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .vanishing import _geometry, _residuals, line_segments

__all__ = ["FacingSurface", "segment_directions", "orientation_map", "facing_surfaces"]

SEGMENT_TOL_DEG = 2.0     # a segment runs along a direction when it points at its VP this closely
SWEEP_FRAC = 0.04         # how far (share of the diagonal) a segment's plane reaches either side
MIN_REGION = 0.01         # smallest share of the image a surface must cover


@dataclass(frozen=True)
class FacingSurface:
    """The pixels of one photo that face one way."""

    axis: int                  # frame column the surface faces along
    normal: np.ndarray         # unit normal in the world (pointing at the camera), 3
    mask: np.ndarray           # bool HxW


def segment_directions(segments: np.ndarray, R_cam_from_frame: np.ndarray, K: np.ndarray,
                       tol_deg: float = SEGMENT_TOL_DEG) -> np.ndarray:
    """Per segment the frame column it runs along, -1 for none: the angle between the
    segment and the line from its midpoint to that direction's vanishing point (the frame
    search's own residual)."""
    if len(segments) == 0:
        return np.zeros(0, int)
    mid, u, _ = _geometry(segments)
    sines = _residuals(mid, u, np.asarray(K, float) @ np.asarray(R_cam_from_frame, float))  # VPs as columns
    label = sines.argmin(1)
    label[sines.min(1) > math.sin(math.radians(tol_deg))] = -1
    return label


def orientation_map(image: np.ndarray, R_cam_from_frame: np.ndarray, K: np.ndarray,
                    sweep_frac: float = SWEEP_FRAC) -> dict[int, np.ndarray]:
    """Frame column -> bool mask of the pixels on surfaces facing along it."""
    h, w = image.shape[:2]
    segments = line_segments(image)
    labels = segment_directions(segments, R_cam_from_frame, K)
    reach = max(1, int(sweep_frac * math.hypot(w, h)))
    kernel = np.ones((2 * reach + 1, 2 * reach + 1), np.uint8)
    swept = []
    for k in range(3):
        drawn = np.zeros((h, w), np.uint8)
        for x1, y1, x2, y2 in segments[labels == k]:
            cv2.line(drawn, (int(round(x1)), int(round(y1))), (int(round(x2)), int(round(y2))), 1, 1)
        swept.append(cv2.dilate(drawn, kernel).astype(bool))
    out = {}
    for k in range(3):
        i, j = (a for a in range(3) if a != k)
        region = swept[i] & swept[j] & ~swept[k]
        if region.mean() >= MIN_REGION:
            out[k] = region
    return out


def facing_surfaces(image: np.ndarray, R_cam_from_frame: np.ndarray, K: np.ndarray,
                    R_world_from_cam: np.ndarray) -> list[FacingSurface]:
    """The photo's surfaces with their normals in the world."""
    h, w = image.shape[:2]
    ys, xs = np.mgrid[0:h, 0:w]
    rays = np.stack([xs, ys, np.ones_like(xs)], -1).astype(np.float64) @ np.linalg.inv(K).T
    out = []
    for k, mask in orientation_map(image, R_cam_from_frame, K).items():
        axis = np.asarray(R_cam_from_frame, float)[:, k]
        towards_camera = -np.sign(float((rays[mask] @ axis).mean())) or 1.0
        out.append(FacingSurface(k, np.asarray(R_world_from_cam, float) @ (towards_camera * axis), mask))
    return out
