"""The one conversion between the library's float images and 8-bit pixels.

Inside the library an image is float32 [H,W,3] in [0, 1]; at the edges (files, OpenCV,
the UI) it is uint8. Values are clipped to [0, 1] and rounded to the nearest level.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["to_uint8", "from_uint8"]


def to_uint8(image: torch.Tensor | np.ndarray) -> np.ndarray:
    """uint8 pixels of a float image (a uint8 array passes through), C-contiguous."""
    if isinstance(image, torch.Tensor):
        image = image.detach().cpu().numpy()
    if image.dtype != np.uint8:
        image = (np.clip(image, 0, 1) * 255 + 0.5).astype(np.uint8)
    return np.ascontiguousarray(image)


def from_uint8(image: np.ndarray) -> torch.Tensor:
    """A float32 image in [0, 1] from uint8 pixels."""
    return torch.from_numpy(image.astype(np.float32) / 255.0)
