"""Test images made on the fly (no third-party data)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image


def textured(width: int, height: int, seed: int = 0) -> np.ndarray:
    """A photo-like test image: smooth colour gradients plus blobs and stripes."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:height, 0:width].astype(np.float32)
    img = np.zeros((height, width, 3), np.float32)
    for c in range(3):
        fx, fy, ph = rng.uniform(0.01, 0.08, 2).tolist() + [rng.uniform(0, 6.28)]
        img[..., c] = 0.5 + 0.25 * np.sin(fx * x + ph) * np.cos(fy * y)
    for _ in range(12):
        cx, cy, r = rng.uniform(0, width), rng.uniform(0, height), rng.uniform(3, 0.15 * width)
        col = rng.uniform(0, 1, 3)
        m = ((x - cx) ** 2 + (y - cy) ** 2) < r * r
        img[m] = 0.6 * img[m] + 0.4 * col
    # multi-scale blotches: corners and blobs at every scale, as feature detectors like
    import cv2

    for sigma, amp in ((1.0, 0.12), (2.5, 0.15), (6.0, 0.12)):
        noise = cv2.GaussianBlur(rng.normal(0, 1, (height, width)).astype(np.float32), (0, 0), sigma)
        img += amp * (noise / (noise.std() + 1e-6))[..., None] * rng.uniform(0.5, 1.0, 3)
    return (np.clip(img, 0, 1) * 255).astype(np.uint8)


def write(path: Path, rgb: np.ndarray, **save_kwargs) -> Path:
    Image.fromarray(rgb).save(path, **save_kwargs)
    return path


def write_pair(folder: Path, width: int, height: int, seed: int) -> tuple[Path, Path]:
    """Two unrelated made-up photos ``a.png`` (seed) and ``b.png`` (seed + 1) in ``folder``."""
    return (write(folder / "a.png", textured(width, height, seed=seed), format="PNG"),
            write(folder / "b.png", textured(width, height, seed=seed + 1), format="PNG"))
