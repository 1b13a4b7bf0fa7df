"""A tour: K photos in the order given, and the K - 1 links between consecutive ones.

Two photos are the simplest tour (one link). Photo ``i`` is named ``view_i`` in sessions,
stage outputs and cameras.json; the anchor that bridges link ``l`` (photos ``l`` and
``l + 1``) is ``anchor_l``. Sessions written before tours (manifest version 1) named them
``view_a``, ``view_b`` and ``anchor``: :data:`LEGACY_KEYS` maps those names.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from .camera import Camera, trajectory

__all__ = ["MIN_PHOTOS", "MAX_PHOTOS", "photo_key", "anchor_key", "photo_keys", "link_views", "view_order",
           "is_photo_key", "photo_index", "anchor_link", "LEGACY_KEYS", "legacy_key", "TourPath", "tour_path"]

MIN_PHOTOS, MAX_PHOTOS = 2, 8

# manifest version 1 (two photos) -> the names of a tour
LEGACY_KEYS = {"view_a": "view_0", "view_b": "view_1", "anchor": "anchor_0"}

_PHOTO_RE = re.compile(r"^view_(\d+)$")
_ANCHOR_RE = re.compile(r"^anchor_(\d+)$")


def photo_key(i: int) -> str:
    return f"view_{i}"


def anchor_key(link: int) -> str:
    return f"anchor_{link}"


def photo_keys(n_photos: int) -> list[str]:
    return [photo_key(i) for i in range(n_photos)]


def link_views(link: int) -> tuple[str, str, str]:
    """The link's first photo, its anchor and its second photo."""
    return photo_key(link), anchor_key(link), photo_key(link + 1)


def view_order(n_photos: int, with_anchors: bool | list[bool] = True) -> list[str]:
    """Photos and anchors along the tour: view_0, anchor_0, view_1, anchor_1, ... (view_0
    first: the world frame is its camera's); ``with_anchors`` per link, or for all."""
    has = with_anchors if isinstance(with_anchors, list) else [with_anchors] * (n_photos - 1)
    names = [photo_key(0)]
    for link in range(n_photos - 1):
        names += ([anchor_key(link)] if has[link] else []) + [photo_key(link + 1)]
    return names


def is_photo_key(key: str) -> bool:
    return _PHOTO_RE.match(key) is not None


def photo_index(key: str) -> int:
    m = _PHOTO_RE.match(key)
    if m is None:
        raise ValueError(f"{key!r} names no photo (photos are view_0, view_1, ...)")
    return int(m.group(1))


def anchor_link(key: str) -> int:
    """The link whose anchor ``key`` is (``anchor_2`` -> 2)."""
    m = _ANCHOR_RE.match(key)
    if m is None:
        raise ValueError(f"{key!r} names no anchor (anchors are anchor_0, anchor_1, ...)")
    return int(m.group(1))


def legacy_key(key: str) -> str:
    return LEGACY_KEYS.get(key, key)


@dataclass
class TourPath:
    """Poses through every photo's camera in order, and the link each pose lies on."""

    cameras: list[Camera]
    links: list[int]

    def __len__(self) -> int:
        return len(self.cameras)

    def interior(self) -> "TourPath":
        """Without the first and last pose (the tour's first and last photo)."""
        return TourPath(self.cameras[1:-1], self.links[1:-1])


def tour_path(photos: list[Camera], per_link: int) -> TourPath:
    """``per_link`` poses from each photo to the next (LERP of the centres, SLERP of the
    rotations), the shared photo pose between two links counted once: with two photos,
    exactly ``trajectory(photos[0], photos[1], per_link)``."""
    if len(photos) < 2:
        raise ValueError("a tour path needs at least two photos")
    cams: list[Camera] = []
    links: list[int] = []
    for link, (a, b) in enumerate(zip(photos[:-1], photos[1:])):
        leg = trajectory(a, b, per_link)
        if link:
            leg = leg[1:]
        cams += leg
        links += [link] * len(leg)
    return TourPath(cams, links)
