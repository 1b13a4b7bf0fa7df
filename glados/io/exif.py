"""The focal length of a photo from its EXIF tags, in pixels of the image as loaded.

"As loaded" means after the EXIF orientation is applied, exactly as
:func:`glados.io.images.load_image` does: a photo stored landscape with Orientation 6
(rotate 90°) loads portrait, so its width and height swap. A rotation by multiples of
90° leaves the focal length in pixels unchanged (square pixels), only the image size,
and so the centred principal point, changes.

Two sources, in this order:

1. ``FocalLengthIn35mmFilm`` (0xA405): the 35 mm equivalent focal length. "Equivalent"
   means the same field of view across the *diagonal* as on a 36 x 24 mm frame (the
   definition CIPA DC-008 and the camera makers use, which also makes it independent of
   the aspect ratio and of the orientation), so ``f_px = f35 * hypot(W, H) / hypot(36, 24)``.
2. ``FocalLength`` (0x920A, mm) with ``FocalPlaneXResolution`` (0xA20E, sensor pixels per
   unit along the sensor's x) and ``FocalPlaneResolutionUnit`` (0xA210): ``f_px = f_mm *
   pixels_per_mm``, for the image size the tags were written for (``PixelXDimension``,
   0xA002, when present), rescaled to the stored width.

Anything else (no tags, zero or broken rationals, a focal length outside
``[0.2, 10]`` x the long side) gives ``None``: better no K than a wrong one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

__all__ = ["FocalFromExif", "focal_from_exif", "oriented_size"]

TAG_ORIENTATION = 0x0112
TAG_EXIF_IFD = 0x8769
TAG_FOCAL_LENGTH = 0x920A
TAG_FOCAL_35MM = 0xA405
TAG_FOCAL_PLANE_XRES = 0xA20E
TAG_FOCAL_PLANE_UNIT = 0xA210
TAG_PIXEL_X_DIMENSION = 0xA002
TAG_PIXEL_Y_DIMENSION = 0xA003

# FocalPlaneResolutionUnit -> millimetres per unit (EXIF 2.3: 1 none, 2 inch, 3 cm;
# 4 mm and 5 µm are written by some cameras). 1 (no absolute unit) is unusable.
_MM_PER_UNIT = {2: 25.4, 3: 10.0, 4: 1.0, 5: 0.001}
_DIAGONAL_35MM = math.hypot(36.0, 24.0)  # 43.27 mm
MIN_FOCAL_FACTOR, MAX_FOCAL_FACTOR = 0.2, 10.0  # x the long side, in pixels


@dataclass(frozen=True)
class FocalFromExif:
    focal_px: float   # for the image as loaded (EXIF orientation applied)
    source: str       # "FocalLengthIn35mmFilm" or "FocalLength+FocalPlaneXResolution"
    width: int        # the loaded image's size the focal is for
    height: int

    def K(self, width: int | None = None, height: int | None = None) -> np.ndarray:
        """OpenCV-convention K (pixel centres at integers, centred principal point at
        ((W-1)/2, (H-1)/2)) for the loaded image, or for a resampled copy of it."""
        W = self.width if width is None else int(width)
        H = self.height if height is None else int(height)
        fx = self.focal_px * W / self.width
        fy = self.focal_px * H / self.height
        return np.array([[fx, 0.0, (W - 1) / 2.0], [0.0, fy, (H - 1) / 2.0], [0.0, 0.0, 1.0]])


def _number(value) -> float | None:
    """A finite positive float from an EXIF value (int, IFDRational, (num, den) tuple)."""
    if value is None:
        return None
    try:
        if isinstance(value, tuple) and len(value) == 2:
            value = value[0] / value[1]
        x = float(value)
    except (TypeError, ValueError, ZeroDivisionError, OverflowError):
        return None
    return x if math.isfinite(x) and x > 0 else None


def _swaps(orientation) -> bool:
    """Orientations 5-8 turn the image by 90°: width and height swap on loading."""
    try:
        return int(orientation) in (5, 6, 7, 8)
    except (TypeError, ValueError):
        return False


def _read(image: Image.Image) -> tuple[Image.Exif, dict]:
    exif = image.getexif()
    try:
        sub = dict(exif.get_ifd(TAG_EXIF_IFD))
    except Exception:  # a broken Exif IFD pointer: use what IFD0 has
        sub = {}
    return exif, sub


def _focal(image: Image.Image) -> FocalFromExif | None:
    try:
        exif, sub = _read(image)
    except Exception:  # unreadable EXIF is no EXIF
        return None

    def tag(t):  # the Exif IFD is where these belong; some writers put them in IFD0
        return sub.get(t, exif.get(t))

    stored_w, stored_h = image.size
    swap = _swaps(exif.get(TAG_ORIENTATION))
    W, H = (stored_h, stored_w) if swap else (stored_w, stored_h)
    long_side = max(W, H)

    focal_px, source = None, None
    f35 = _number(tag(TAG_FOCAL_35MM))
    if f35 is not None:
        focal_px, source = f35 * math.hypot(W, H) / _DIAGONAL_35MM, "FocalLengthIn35mmFilm"
    else:
        f_mm = _number(tag(TAG_FOCAL_LENGTH))
        xres = _number(tag(TAG_FOCAL_PLANE_XRES))
        unit_value = tag(TAG_FOCAL_PLANE_UNIT)
        try:
            unit = 2 if unit_value is None else int(unit_value)  # EXIF's default unit is the inch
        except (TypeError, ValueError):
            unit = None
        if f_mm is not None and xres is not None and unit in _MM_PER_UNIT:
            px_per_mm = xres / _MM_PER_UNIT[unit]
            # the resolution is for the pixel grid the camera wrote (PixelXDimension wide,
            # along the sensor's x = the stored image's x); rescale to the stored image
            exif_w = _number(tag(TAG_PIXEL_X_DIMENSION))
            exif_h = _number(tag(TAG_PIXEL_Y_DIMENSION))
            counterpart = stored_w
            if exif_w is not None and exif_h is not None and \
                    abs(exif_w * stored_w - exif_h * stored_h) < abs(exif_w * stored_h - exif_h * stored_w):
                counterpart = stored_h  # the dimensions were written for the image turned by 90°
            scale = counterpart / exif_w if exif_w is not None else 1.0
            focal_px, source = f_mm * px_per_mm * scale, "FocalLength+FocalPlaneXResolution"
    if focal_px is None or not (MIN_FOCAL_FACTOR * long_side <= focal_px <= MAX_FOCAL_FACTOR * long_side):
        return None
    return FocalFromExif(focal_px=float(focal_px), source=source, width=int(W), height=int(H))


def focal_from_exif(image: str | Path | Image.Image) -> FocalFromExif | None:
    """The focal length in pixels from ``image``'s EXIF (a path or an open PIL image, whose
    EXIF orientation, if still present, is taken as applied on loading), or ``None``.

    Never raises for a missing or unreadable file: the image loader reports those.
    """
    if isinstance(image, Image.Image):
        return _focal(image)
    try:
        with Image.open(image) as im:
            return _focal(im)
    except Exception:
        return None


def oriented_size(path: str | Path) -> tuple[int, int] | None:
    """(width, height) of ``path`` once its EXIF orientation is applied, from the header
    alone; ``None`` when the file cannot be opened (the image loader says why)."""
    try:
        with Image.open(path) as im:
            w, h = im.size
            return (h, w) if _swaps(im.getexif().get(TAG_ORIENTATION)) else (w, h)
    except Exception:
        return None
