"""Safe image loading: any common photo in, an 8-bit RGB array out, or a clear error.

Accepts JPEG, PNG, WebP, TIFF, BMP, GIF (first frame) and HEIC/HEIF when
``pillow-heif`` is installed. Applies the EXIF orientation; converts grey, palette,
CMYK, 16-bit and alpha images to RGB; refuses files that are not images, truncated
files, decompression bombs and absurd sizes, naming the file and the problem.
The user's file is only ever read.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image, ImageOps, UnidentifiedImageError

__all__ = ["ImageInputError", "LoadedImage", "load_image", "resize_long_side", "save_png", "read_png"]

try:  # optional HEIC support
    from pillow_heif import register_heif_opener

    register_heif_opener()
    HEIF_AVAILABLE = True
except ImportError:  # pragma: no cover - depends on the environment
    HEIF_AVAILABLE = False

MAX_ASPECT = 8.0


class ImageInputError(ValueError):
    """An input image cannot be used; the message names the file and the problem."""

    def __init__(self, path: str | Path, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{Path(path).name}: {problem}")


@dataclass
class LoadedImage:
    rgb: np.ndarray                  # [H,W,3] uint8
    path: Path
    format: str
    original_size: tuple[int, int]   # (width, height) as stored in the file
    notes: list[str] = field(default_factory=list)  # conversions applied, for the manifest

    @property
    def size(self) -> tuple[int, int]:
        return self.rgb.shape[1], self.rgb.shape[0]


def _sniff_problem(path: Path, head: bytes) -> str:
    if head[:4] in (b"ftyp", b"\x00\x00\x00\x18", b"\x00\x00\x00\x1c", b"\x00\x00\x00 ") or b"ftypheic" in head[:16] \
            or b"ftypmif1" in head[:16]:
        if not HEIF_AVAILABLE:
            return "looks like a HEIC/HEIF photo; install HEIC support with `pip install pillow-heif`"
    try:
        text = head.decode("utf-8")
        if text and all(ch.isprintable() or ch in "\r\n\t" for ch in text[:200]):
            return "is not an image (the file contains text)"
    except UnicodeDecodeError:
        pass
    return "is not an image in a format GLADOS can read (JPEG, PNG, WebP, TIFF, BMP, GIF, HEIC)"


def _to_rgb(im: Image.Image, notes: list[str]) -> np.ndarray:
    mode = im.mode
    if mode in ("I;16", "I;16B", "I;16L", "I;16N", "I"):
        arr = np.asarray(im, dtype=np.float64)
        peak = 65535.0 if mode.startswith("I;16") or arr.max() > 255 else 255.0
        notes.append(f"converted {mode} ({'16' if peak > 255 else '8'}-bit) to 8-bit")
        arr = np.clip(arr / peak * 255.0 + 0.5, 0, 255).astype(np.uint8)
        return np.repeat(arr[..., None], 3, axis=2)
    if mode == "F":
        arr = np.asarray(im, dtype=np.float64)
        finite = arr[np.isfinite(arr)]
        hi = float(finite.max()) if finite.size else 1.0
        scale = 255.0 if hi <= 1.0 else 255.0 / hi
        notes.append("converted a floating-point image to 8-bit")
        arr = np.clip(np.nan_to_num(arr) * scale + 0.5, 0, 255).astype(np.uint8)
        return np.repeat(arr[..., None], 3, axis=2)
    if mode == "P" and "transparency" in im.info:
        im = im.convert("RGBA")
        mode = "RGBA"
    if mode in ("RGBA", "LA", "PA", "RGBa", "La"):
        rgba = im.convert("RGBA")
        if np.asarray(rgba)[..., 3].min() < 255:
            notes.append("flattened transparency onto white")
        white = Image.new("RGBA", rgba.size, (255, 255, 255, 255))
        return np.asarray(Image.alpha_composite(white, rgba).convert("RGB"))
    if mode != "RGB":
        notes.append(f"converted {mode} to RGB")
    return np.asarray(im.convert("RGB"))


def load_image(path: str | Path, *, max_pixels: int = 100_000_000, min_side: int = 32) -> LoadedImage:
    """Load ``path`` as RGB uint8 or raise :class:`ImageInputError`."""
    path = Path(path)
    if not path.exists():
        raise ImageInputError(path, "file not found")
    if path.is_dir():
        raise ImageInputError(path, "is a folder, not an image file")
    try:
        size = path.stat().st_size
        if size == 0:
            raise ImageInputError(path, "is empty (0 bytes)")
        with open(path, "rb") as fh:
            head = fh.read(256)
    except PermissionError:
        raise ImageInputError(path, "cannot be read (permission denied)") from None
    notes: list[str] = []
    with warnings.catch_warnings():
        warnings.simplefilter("error", Image.DecompressionBombWarning)
        try:
            im = Image.open(path)
        except UnidentifiedImageError:
            raise ImageInputError(path, _sniff_problem(path, head)) from None
        except (Image.DecompressionBombError, Image.DecompressionBombWarning):
            raise ImageInputError(path, f"declares more pixels than the {max_pixels / 1e6:.0f} MP limit "
                                  "(a decompression bomb or an absurd size)") from None
        except OSError as exc:
            raise ImageInputError(path, f"cannot be opened ({exc})") from None
        with im:
            w, h = im.size
            fmt = im.format or "unknown"
            if w * h > max_pixels:
                raise ImageInputError(path, f"is {w}x{h} pixels ({w * h / 1e6:.0f} MP), above the "
                                      f"{max_pixels / 1e6:.0f} MP limit")
            if getattr(im, "n_frames", 1) > 1:
                notes.append(f"used the first of {im.n_frames} frames")
                im.seek(0)
            try:
                im.load()
                oriented = ImageOps.exif_transpose(im)
            except (Image.DecompressionBombError, Image.DecompressionBombWarning):
                raise ImageInputError(path, "is too large to decode safely") from None
            except (OSError, SyntaxError, ValueError) as exc:
                msg = str(exc)
                if "truncated" in msg or "broken" in msg.lower() or isinstance(exc, SyntaxError):
                    raise ImageInputError(path, f"is truncated or corrupt ({msg})") from None
                raise ImageInputError(path, f"cannot be decoded ({msg})") from None
            if oriented is not im:
                notes.append("applied the EXIF orientation")
            rgb = _to_rgb(oriented, notes)
    H, W = rgb.shape[:2]
    if min(W, H) < min_side:
        raise ImageInputError(path, f"is {W}x{H} pixels; GLADOS needs at least {min_side} px on each side")
    if max(W, H) / min(W, H) > MAX_ASPECT:
        raise ImageInputError(path, f"is {W}x{H} pixels; an aspect ratio above {MAX_ASPECT:.0f}:1 is not a photo "
                              "GLADOS can use (crop it first)")
    return LoadedImage(rgb=np.ascontiguousarray(rgb), path=path, format=fmt, original_size=(w, h), notes=notes)


def resize_long_side(rgb: np.ndarray, long_side: int) -> np.ndarray:
    """Resample so the long side is ``long_side`` (Lanczos), keeping the aspect ratio."""
    H, W = rgb.shape[:2]
    s = long_side / max(W, H)
    size = (max(1, round(W * s)), max(1, round(H * s)))
    if size == (W, H):
        return rgb.copy()
    return np.asarray(Image.fromarray(rgb).resize(size, Image.Resampling.LANCZOS))


def save_png(path: str | Path, image: np.ndarray) -> None:
    """Write an 8-bit PNG atomically (RGB [H,W,3] or grey [H,W])."""
    from io import BytesIO

    from .atomic import atomic_write_bytes

    buf = BytesIO()
    Image.fromarray(image).save(buf, format="PNG")
    atomic_write_bytes(path, buf.getvalue())


def read_png(path: str | Path) -> np.ndarray:
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB") if im.mode not in ("L", "RGB") else im).copy()
