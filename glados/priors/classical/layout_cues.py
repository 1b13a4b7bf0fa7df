"""What a candidate's layout lets the judge measure: the photos laid exactly where the
layout puts them inside the anchor, and the evidence for or against that placement.

- agreement: the candidate shows each photo's own pixels where the layout lays them
  (a generator that repaints them, or a placement that cannot hold, does not);
- overlap: where the layout makes the two photos see the same directions, their pixels
  agree (two photos with no verified matches cannot share much of their view);
- join: where the two photos touch with no gap between them, the image continues across
  the join (colour and edges no rougher than inside the photos);
- facing: walls the layout makes face the same way in both photos look alike (they are
  the same wall, or share its light): a layout that turns a sunlit wall of A into the
  same facing as a shaded one of B is unlikely. Needs each photo's Manhattan frame.
Only layouts that are rotations from one spot can be laid exactly; the others get None.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ...geometry.orientation import facing_surfaces
from ...geometry.panorama import warp_rotation
from .memo import content_key

__all__ = ["LaidPhotos", "lay_photos", "agreement", "overlap_agreement", "join_roughness", "facing_distance",
           "facing_term"]

AGREE_LAB = 14.0   # Lab distance (8-bit units) under which two pixels show the same thing


@dataclass
class LaidPhotos:
    a: np.ndarray        # A warped into the candidate, uint8
    b: np.ndarray
    mask_a: np.ndarray   # where A lands
    mask_b: np.ndarray


def lay_photos(a: np.ndarray, b: np.ndarray, layout: dict | None, size: tuple[int, int]) -> LaidPhotos | None:
    """A and B warped into the candidate's camera as ``layout`` says, or None (also where B
    stands away from A: a rotation no longer lays its pixels)."""
    if not layout or not all(k in layout for k in ("R_b", "K_a", "K_b", "K_anchor", "R_anchor")):
        return None
    if np.linalg.norm(np.asarray(layout.get("centre_b", (0.0, 0.0, 0.0)), float)) > 0:
        return None
    K_a, K_b, K_c = (np.array(layout[k], float) for k in ("K_a", "K_b", "K_anchor"))
    R_b, R_c = np.array(layout["R_b"], float), np.array(layout["R_anchor"], float)
    wa, ma = warp_rotation(a, K_a, np.eye(3), K_c, R_c, size)
    wb, mb = warp_rotation(b, K_b, R_b, K_c, R_c, size)
    return LaidPhotos(wa, wb, ma, mb)


def _lab(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(cv2.GaussianBlur(img, (5, 5), 1.0), cv2.COLOR_RGB2LAB).astype(np.float32)


def agreement(candidate: np.ndarray, laid: LaidPhotos) -> float:
    """The smaller of the two photos' shares of laid pixels the candidate reproduces."""
    c = _lab(candidate)
    shares = []
    for img, mask in ((laid.a, laid.mask_a), (laid.b, laid.mask_b)):
        inner = cv2.erode(mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
        if inner.sum() < 50:
            return 0.0
        shares.append(float((np.linalg.norm(c - _lab(img), axis=-1)[inner] < AGREE_LAB).mean()))
    return min(shares)


def overlap_agreement(laid: LaidPhotos) -> tuple[float, float]:
    """(overlap share of the candidate, fraction of it where A and B agree); agreement is
    1 where they hardly overlap (nothing to disagree about)."""
    both = cv2.erode((laid.mask_a & laid.mask_b).astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    share = float(both.mean())
    if both.sum() < 200:
        return share, 1.0
    d = np.linalg.norm(_lab(laid.a) - _lab(laid.b), axis=-1)
    return share, float((d[both] < AGREE_LAB).mean())


def join_roughness(candidate: np.ndarray, laid: LaidPhotos) -> tuple[float, int]:
    """(colour jump across the line where A and B touch / the typical jump inside the
    candidate, the line's length in pixels); (1.0, 0) where they do not touch."""
    ma = laid.mask_a
    mb = laid.mask_b & ~ma
    k = np.ones((3, 3), np.uint8)
    seam = cv2.dilate(ma.astype(np.uint8), k).astype(bool) & mb
    if seam.sum() < 0.05 * candidate.shape[0]:
        return 1.0, int(seam.sum())
    lab = _lab(candidate)
    # the jump across the seam: each seam pixel against its neighbours on A's side
    grown_a = cv2.dilate(lab * ma[..., None], k) / np.maximum(cv2.dilate(ma.astype(np.float32), k), 1e-6)[..., None]
    across = np.linalg.norm(lab - grown_a, axis=-1)[seam]
    typical = np.concatenate([np.linalg.norm(np.diff(lab, axis=1), axis=-1).ravel(),
                              np.linalg.norm(np.diff(lab, axis=0), axis=-1).ravel()])
    return float(np.median(across) / (np.median(typical) + 1.0)), int(seam.sum())


def join_term(ratio: float, free: float = 2.0, scale: float = 2.0) -> float:
    """1 for a join no rougher than ``free`` x the typical jump, falling off past it."""
    return math.exp(-max(0.0, ratio - free) / scale)


SAME_FACING = 0.9        # cosine between two walls' normals that counts as facing the same way
WALL_MAX_UP = 0.7        # |cosine| with the vertical under which a surface is a wall, not a floor


@dataclass
class _Wall:
    normal_cam: np.ndarray   # unit normal in the photo's camera, pointing at it
    share: float             # fraction of the photo's pixels
    colour: np.ndarray       # mean Lab colour


def _walls(image: np.ndarray, frame: np.ndarray, K: np.ndarray, memo: dict | None) -> list[_Wall]:
    """The photo's surfaces in its own camera with their colours; a layout only turns them.
    ``memo`` keeps them across the candidates of one scoring (the photos and frames repeat)."""
    key = (content_key(image), frame.tobytes(), K.tobytes())
    if memo is not None and key in memo:
        return memo[key]
    lab = _lab(image)
    walls = [_Wall(s.normal, float(s.mask.mean()), lab[s.mask].mean(0))
             for s in facing_surfaces(image, frame, K, np.eye(3)) if s.mask.any()]
    if memo is not None:
        memo[key] = walls
    return walls


def facing_distance(a: np.ndarray, b: np.ndarray, layout: dict | None,
                    memo: dict | None = None) -> tuple[float | None, int]:
    """(Lab distance between the mean colours of the walls that ``layout`` makes face the
    same way in A and in B, weighted by their size; the number of such pairs). None where
    the layout carries no frames or no wall of A faces the way one of B does."""
    if not layout or not all(k in layout for k in ("frame_a", "frame_b", "R_b", "K_a", "K_b")):
        return None, 0
    frame_a, frame_b = np.array(layout["frame_a"], float), np.array(layout["frame_b"], float)
    up = frame_a[:, 1]   # the frame's vertical column, in A's camera = the world
    R_world_from_b = np.array(layout["R_b"], float).T
    in_a = [(w.normal_cam, w) for w in _walls(a, frame_a, np.array(layout["K_a"], float), memo)]
    in_b = [(R_world_from_b @ w.normal_cam, w) for w in _walls(b, frame_b, np.array(layout["K_b"], float), memo)]
    is_wall = lambda n: abs(float(n @ up)) < WALL_MAX_UP  # noqa: E731
    in_a, in_b = [x for x in in_a if is_wall(x[0])], [x for x in in_b if is_wall(x[0])]
    dists, weights = [], []
    for na, wa in in_a:
        for nb, wb in in_b:
            if float(na @ nb) > SAME_FACING:
                dists.append(float(np.linalg.norm(wa.colour - wb.colour)))
                weights.append(min(wa.share, wb.share))
    if not dists:
        return None, 0
    return float(np.average(dists, weights=weights)), len(dists)


def facing_term(distance: float | None, free: float = 20.0, scale: float = 15.0) -> float:
    """1 where the same-facing walls differ no more than ``free`` Lab units (or none were
    found: no evidence either way), falling off past it."""
    return 1.0 if distance is None else math.exp(-max(0.0, distance - free) / scale)
