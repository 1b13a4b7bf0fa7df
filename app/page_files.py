"""Images the page shows, handed to Gradio as files written once per content.

Gradio caches an image returned as an array under the hash of its bytes and writes that
file again, in place, each time the same image is returned. Booth visitors who use the
example get the very same photos, candidates and previews at the same moments, so one
visitor's download read a file another's rewrite had just truncated ("peer closed
connection without sending complete message body", once in the 12-visitor load bench).
A file path takes Gradio's other road: a copy under a temporary name, renamed into place,
never rewritten. So each image is written here once, the same way, and passed as a path.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["page_file", "PAGE_FILES"]

PAGE_FILES = Path(tempfile.gettempdir()) / f"glados-page-images-{os.getpid()}"
KEEP_S = 3600.0       # Gradio has its own copy within seconds; ours go after an hour
_SWEEP_EVERY = 200    # writes between two sweeps of old files
_writes = 0


def _sweep(folder: Path, now: float) -> None:
    for p in folder.glob("*.png"):
        try:
            if now - p.stat().st_mtime > KEEP_S:
                p.unlink()
        except OSError:  # another thread got there first
            pass


def page_file(image: np.ndarray, folder: Path = PAGE_FILES) -> str:
    """The path of a PNG holding ``image`` (uint8 [H,W,3|4]), written once per content."""
    from PIL import Image

    global _writes
    image = np.ascontiguousarray(image)
    digest = hashlib.sha256(repr((image.shape, image.dtype.str)).encode() + image.tobytes()).hexdigest()[:32]
    path = folder / f"{digest}.png"
    if path.exists():
        return str(path)
    folder.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, suffix=".part")
    with os.fdopen(fd, "wb") as fh:
        Image.fromarray(image).save(fh, format="PNG")
    os.replace(tmp, path)  # whole or not at all, for a reader at any moment
    _writes += 1
    if _writes % _SWEEP_EVERY == 0:
        _sweep(folder, time.time())
    return str(path)
