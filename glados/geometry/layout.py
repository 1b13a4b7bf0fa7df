"""Layout hypotheses for a pair of photos from their Manhattan frames.

Two photos of one building see the same three orthogonal directions, so B's rotation
relative to A is fixed up to the frame's symmetries:

    R_ba = R_b_frame . S . R_a_frame^T      (x_b = R_ba x_a for directions)

with S in the cube group (24 signed permutations of det +1), or, when both photos know
where gravity is, in its 4 rotations by k x 90 degrees about the vertical. ``R_ba`` is the
world-to-camera rotation of B times that of A transposed, as in ``R_b w2c . R_a w2c^T``.

Yaw sign: positive = B turned to the right of A, as ``panorama.yaw_matrix`` (for level
cameras ``R_ba = yaw_matrix(yaw).T``). Pitch and roll follow ``vanishing``'s conventions.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field, replace

import numpy as np

from .vanishing import ManhattanFrame, gravity_angles, levelling_rotation

__all__ = ["LayoutHypothesis", "symmetry_group", "relative_rotations", "rotation_angle_deg",
           "decompose", "gravity_shared", "place_b"]


@dataclass(frozen=True)
class LayoutHypothesis:
    index: int                     # rank after the deterministic sort
    R_ba: np.ndarray               # 3x3: A camera directions -> B camera directions
    yaw_deg: float                 # B's heading minus A's about the vertical, (-180, 180], + = right
    pitch_deg: float               # B's pitch minus A's (+ = B looks further up)
    roll_deg: float                # B's roll minus A's
    tilt_change_deg: float         # how far this S moves B's own vertical (0 when gravity is kept)
    gravity_a: np.ndarray          # A's down direction in A's camera (what "level" means here)
    S: np.ndarray                  # the frame symmetry that gave it
    centre_b: np.ndarray = field(default_factory=lambda: np.zeros(3))  # B's centre, A's camera frame

    def describe(self) -> str:
        """One line, e.g. 'B is turned 90° right of A'."""
        y = self.yaw_deg
        if abs(y) < 0.5:
            text = "B faces the same way as A"
        elif abs(y) > 179.5:
            text = "B faces back towards A (turned 180°)"
        else:
            text = f"B is turned {abs(y):.0f}° {'right' if y > 0 else 'left'} of A"
        if abs(self.pitch_deg) >= 2:
            text += f", looking {abs(self.pitch_deg):.0f}° {'higher' if self.pitch_deg > 0 else 'lower'}"
        if self.tilt_change_deg > 1:
            text += f" (B's vertical reinterpreted by {self.tilt_change_deg:.0f}°)"
        return text

    def with_centre(self, centre_b: np.ndarray) -> "LayoutHypothesis":
        return replace(self, centre_b=np.asarray(centre_b, dtype=np.float64).reshape(3))


def rotation_angle_deg(R1: np.ndarray, R2: np.ndarray) -> float:
    """Geodesic angle between two rotations (of R1 R2^T), degrees."""
    c = (np.trace(R1 @ R2.T) - 1.0) / 2.0
    return math.degrees(math.acos(float(np.clip(c, -1.0, 1.0))))


def symmetry_group(use_vertical: bool) -> list[np.ndarray]:
    """Rotations mapping the frame's axes onto themselves: 4 about the vertical (y) or all 24."""
    if use_vertical:
        return [np.rint(np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]]))
                for a in np.radians([0, 90, 180, 270])]
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1, -1), repeat=3):
            S = np.zeros((3, 3))
            S[list(range(3)), list(perm)] = signs
            if np.linalg.det(S) > 0:
                out.append(S)
    return out


def decompose(R_ba: np.ndarray, gravity_a: np.ndarray) -> tuple[float, float, float]:
    """(yaw, relative pitch, relative roll) of B against A; B's gravity is R_ba g_a.

    Level both cameras (L = Rx(pitch) Rz(roll) each); what is left, L_b R_ba L_a^T, is a
    pure turn about the vertical, equal to yaw_matrix(yaw)^T."""
    g_b = R_ba @ gravity_a
    pa, ra = gravity_angles(gravity_a)
    pb, rb = gravity_angles(g_b)
    M = levelling_rotation(pb, rb) @ R_ba @ levelling_rotation(pa, ra).T
    yaw = math.degrees(math.atan2(M[2, 0] - M[0, 2], M[0, 0] + M[2, 2]))
    if yaw <= -180 + 1e-9:
        yaw += 360.0
    return yaw, pb - pa, rb - ra


def gravity_shared(frame_a: ManhattanFrame, frame_b: ManhattanFrame) -> bool:
    """Use the 4 gravity-fixed hypotheses only when both photos trust their vertical."""
    return frame_a.vertical_confident and frame_b.vertical_confident


def relative_rotations(frame_a: ManhattanFrame, frame_b: ManhattanFrame,
                       use_vertical: bool) -> list[LayoutHypothesis]:
    """All rotations of B relative to A that the two frames allow, sorted: gravity kept
    first, then by |yaw|, right turns before left ones (deterministic)."""
    Ra, Rb = frame_a.R_cam_from_frame, frame_b.R_cam_from_frame
    g_a = frame_a.gravity
    rows = []
    for S in symmetry_group(use_vertical):
        R = Rb @ S @ Ra.T
        yaw, pitch, roll = decompose(R, g_a)
        tilt = math.degrees(math.acos(float(np.clip(np.dot(R @ g_a, frame_b.gravity), -1, 1))))
        rows.append((round(tilt, 3), round(abs(yaw), 3), yaw < 0, R, yaw, pitch, roll, tilt, S))
    rows.sort(key=lambda r: r[:3])
    return [LayoutHypothesis(i, r[3], r[4], r[5], r[6], r[7], g_a.copy(), r[8]) for i, r in enumerate(rows)]


def place_b(hyp: LayoutHypothesis, depth_a_median: float, depth_b_median: float | None = None) -> np.ndarray:
    """A proposed centre for B in A's camera frame (a starting point; the integrator decides).

    - |yaw| <= 100°: people turn on the spot to photograph the next wall, so B stands where
      A stood (a rotation-only pair, bridged like a panorama).
    - |yaw| > 135°: the photos face each other; B stands across the room, looking back at A's
      spot. Its distance is about what A sees ahead (A's median depth), taken along A's
      levelled forward direction so both stand at one height. B's median depth bounds it:
      B sees past A's spot to the wall behind it, so the gap cannot exceed B's depth.
    - in between: blended linearly, an honest "somewhere aside" until matching decides.
    """
    t = float(np.clip((abs(hyp.yaw_deg) - 100.0) / 35.0, 0.0, 1.0))
    if t == 0.0:
        return np.zeros(3)
    g = hyp.gravity_a / np.linalg.norm(hyp.gravity_a)
    forward = np.array([0.0, 0.0, 1.0]) - g[2] * g       # optical axis with its vertical part removed
    n = np.linalg.norm(forward)
    forward = forward / n if n > 1e-6 else np.array([0.0, 0.0, 1.0])
    dist = depth_a_median if depth_b_median is None else min(depth_a_median, depth_b_median)
    return t * dist * forward
