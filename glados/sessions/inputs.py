"""A session's input photos: the user's file kept byte for byte, a normalised working copy,
and the manifest entry that records what was done to it."""

from __future__ import annotations

import hashlib
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..camera import Camera
from ..io.images import LoadedImage, resize_long_side, save_png

__all__ = ["InputSpec", "write_input"]


@dataclass
class InputSpec:
    """One input photo: its path and, if known, its pinhole intrinsics (for the file's pixels)
    and where they came from (recorded as the manifest entry's ``"intrinsics"``, e.g.
    ``"user"`` or ``"exif:FocalLengthIn35mmFilm"``; ``"given"`` when K comes unlabelled)."""

    path: Path
    K: np.ndarray | None = None
    K_source: str | None = None


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def write_input(folder: Path, key: str, tag: str, spec: InputSpec, img: LoadedImage, working_long_side: int) -> dict:
    """Copy one input byte for byte into ``folder/inputs``, write its working copy, and
    return its manifest entry (intrinsics moved to the working copy's pixels)."""
    inputs_dir = folder / "inputs"
    inputs_dir.mkdir(parents=True, exist_ok=True)
    suffix = spec.path.suffix.lower() if re.fullmatch(r"\.[A-Za-z0-9]{1,5}", spec.path.suffix) else ""
    original = inputs_dir / f"original_{tag}{suffix}"
    shutil.copyfile(spec.path, original)
    working = resize_long_side(img.rgb, working_long_side)
    save_png(inputs_dir / f"{key}.png", working)
    H0, W0 = img.rgb.shape[:2]
    h, w = working.shape[:2]
    K = None
    if spec.K is not None:
        # intrinsics given for the file's (oriented) pixels -> the working copy's
        K = Camera(np.asarray(spec.K, float), np.eye(4), W0, H0).resized(w, h).K.tolist()
    return {
        "original_name": spec.path.name,
        "original": f"inputs/{original.name}",
        "sha256": _sha256(original),
        "format": img.format,
        "file_size": list(img.original_size),
        "decoded_size": [W0, H0],
        "working": f"inputs/{key}.png",
        "working_size": [w, h],
        "transforms": img.notes + [f"resized {W0}x{H0} -> {w}x{h} (Lanczos)"],
        "scale": [w / W0, h / H0],
        "K": K,
        # where K came from; None when unknown. Older manifests lack the key: read it with .get
        "intrinsics": None if K is None else (spec.K_source or "given"),
    }
