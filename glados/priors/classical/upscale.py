"""Classical super-resolution: Lanczos resampling and an unsharp mask."""

from __future__ import annotations

import cv2
import numpy as np
import torch

from ..base import Upscaler

__all__ = ["LanczosUpscaler"]


class LanczosUpscaler(Upscaler):
    def __init__(self, amount: float = 0.5, sigma: float = 1.0):
        self.amount = amount
        self.sigma = sigma

    def upscale(self, image: torch.Tensor, factor: int) -> torch.Tensor:
        if factor == 1:
            return image.detach().cpu().float().clone()
        img = image.detach().cpu().numpy().astype(np.float32)
        h, w = img.shape[:2]
        big = cv2.resize(img, (w * factor, h * factor), interpolation=cv2.INTER_LANCZOS4)
        blur = cv2.GaussianBlur(big, (0, 0), self.sigma * factor / 2)
        sharp = cv2.addWeighted(big, 1 + self.amount, blur, -self.amount, 0)
        return torch.from_numpy(np.clip(sharp, 0.0, 1.0))
