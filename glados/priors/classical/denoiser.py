"""An image-space stand-in for the LCM denoiser of multi-view consistency sampling.

Latents are the images themselves (scaled to [-1, 1]); the schedule is Stable
Diffusion's (scaled-linear betas over 1000 steps) on LCM's timestep grid; a noisy
image is denoised by an edge-preserving filter whose strength follows the noise level
of the step (a bilateral filter after a matched Gaussian pre-blur); steps are DDIM's
deterministic update. What makes the views agree is the 3D fusion of the MCS loop,
which this denoiser feeds exactly as the network would.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from ..base import ConsistencyDenoiser

__all__ = ["ClassicalDenoiser", "sd_alphas_cumprod", "lcm_timesteps"]


def sd_alphas_cumprod(n: int = 1000, beta_start: float = 0.00085, beta_end: float = 0.012) -> np.ndarray:
    betas = np.linspace(beta_start**0.5, beta_end**0.5, n) ** 2
    return np.cumprod(1.0 - betas)


def lcm_timesteps(schedule_steps: int, start_step: int, n_train: int = 1000) -> list[int]:
    """LCM's grid (999, 979, ..., 19 for 50 steps) from ``start_step`` steps before the end."""
    stride = n_train // schedule_steps
    grid = [n_train - 1 - k * stride for k in range(schedule_steps)]
    if not 1 <= start_step <= schedule_steps:
        raise ValueError(f"start step must be in 1..{schedule_steps}, got {start_step}")
    return grid[-start_step:]


class ClassicalDenoiser(ConsistencyDenoiser):
    def __init__(self):
        self.alphas_cumprod = sd_alphas_cumprod()
        self._timesteps: list[int] = []

    def timesteps(self, schedule_steps: int, start_step: int) -> list[int]:
        self._timesteps = lcm_timesteps(schedule_steps, start_step)
        return list(self._timesteps)

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        return images.permute(0, 3, 1, 2) * 2.0 - 1.0

    def decode(self, latents: torch.Tensor) -> torch.Tensor:
        return ((latents + 1.0) / 2.0).clamp(0.0, 1.0).permute(0, 2, 3, 1)

    def alpha_bar(self, t: int) -> float:
        return float(self.alphas_cumprod[int(t)])

    @staticmethod
    def _denoise(y: np.ndarray, sigma: float) -> np.ndarray:
        """y: [H,W,3] in [-1,1] plus noise of std ``sigma``."""
        img = ((y + 1.0) / 2.0).astype(np.float32)
        s = sigma / 2.0  # noise std in [0,1] units
        pre = cv2.GaussianBlur(img, (0, 0), max(0.5, 2.0 * s)) if s > 0.02 else img
        out = cv2.bilateralFilter(pre, 5, float(min(0.5, 3.0 * s + 0.02)), 3.0)
        return np.clip(out, 0.0, 1.0) * 2.0 - 1.0

    def predict(self, noisy: torch.Tensor, t: int, prompt: str) -> tuple[torch.Tensor, torch.Tensor]:
        ab = self.alpha_bar(t)
        sigma = float(np.sqrt((1 - ab) / ab))
        y = (noisy / np.sqrt(ab)).permute(0, 2, 3, 1).numpy()
        x0 = torch.from_numpy(np.stack([self._denoise(v, sigma) for v in y])).permute(0, 3, 1, 2)
        eps = (noisy - np.sqrt(ab) * x0) / np.sqrt(1 - ab)
        return x0.float(), eps.float()

    def step(self, eps: torch.Tensor, t: int, noisy: torch.Tensor, index: int, generator: torch.Generator) -> torch.Tensor:
        ab = self.alpha_bar(t)
        x0 = (noisy - np.sqrt(1 - ab) * eps) / np.sqrt(ab)
        if index + 1 >= len(self._timesteps):
            return x0
        ab_prev = self.alpha_bar(self._timesteps[index + 1])
        return np.sqrt(ab_prev) * x0 + np.sqrt(1 - ab_prev) * eps
