"""A textured synthetic room made of Gaussians, and cameras that look into it."""

from __future__ import annotations

import numpy as np
import torch

from glados.camera import Camera, look_at
from glados.splats import Gaussians


def _plane(origin, u, v, nu, nv, rng, scale):
    a, b = np.meshgrid(np.linspace(0, 1, nu), np.linspace(0, 1, nv))
    pts = origin + a.reshape(-1, 1) * u + b.reshape(-1, 1) * v
    jitter = rng.normal(0, 0.15 / max(nu, nv), pts.shape)
    return pts + jitter * (np.abs(u) + np.abs(v)).clip(0, 1)


def textured_room(seed: int = 0, density: int = 120) -> Gaussians:
    """Floor, back and side walls, and two boxes, with blotchy multi-scale texture."""
    rng = np.random.default_rng(seed)
    parts = [
        _plane(np.array([-2.0, 1.0, 1.0]), np.array([4.0, 0, 0]), np.array([0, 0, 4.0]), density, density, rng, 1),
        _plane(np.array([-2.0, -1.5, 5.0]), np.array([4.0, 0, 0]), np.array([0, 2.5, 0]), density, density // 2, rng, 1),
        _plane(np.array([-2.0, -1.5, 1.0]), np.array([0, 0, 4.0]), np.array([0, 2.5, 0]), density, density // 2, rng, 1),
        _plane(np.array([2.0, -1.5, 1.0]), np.array([0, 0, 4.0]), np.array([0, 2.5, 0]), density, density // 2, rng, 1),
        _plane(np.array([-0.8, 0.2, 2.6]), np.array([0.7, 0, 0]), np.array([0, 0.8, 0]), 30, 30, rng, 1),
        _plane(np.array([0.6, -0.3, 3.4]), np.array([0.6, 0, 0]), np.array([0, 1.3, 0]), 25, 45, rng, 1),
    ]
    pts = np.concatenate(parts)
    # colour: smooth random fields at several scales, evaluated at the 3D position
    col = np.full((len(pts), 3), 0.5)
    for freq, amp in ((1.0, 0.25), (3.0, 0.18), (9.0, 0.12), (25.0, 0.08)):
        phase = rng.uniform(0, 2 * np.pi, (3, 3))
        dirs = rng.normal(0, 1, (3, 3))
        for c in range(3):
            col[:, c] += amp * np.sin(freq * pts @ dirs[c] + phase[c, 0]) * np.cos(freq * pts @ dirs[(c + 1) % 3] + phase[c, 1])
    col = np.clip(col, 0.02, 0.98)
    n = len(pts)
    scale = np.full((n, 3), 4.0 / density * 0.6)
    return Gaussians.from_params(
        torch.tensor(pts, dtype=torch.float32), torch.tensor(scale, dtype=torch.float32),
        torch.tensor(col, dtype=torch.float32), torch.full((n,), 0.95),
    )


def three_cameras(width: int = 512, height: int = 384, fov_y_deg: float = 52.0) -> list[Camera]:
    """Three views of the room: a few tenths of a unit apart, 10-20 degrees turned."""
    target = np.array([0.0, 0.0, 3.5])
    eyes = [np.array([-0.6, -0.2, -0.2]), np.array([0.1, -0.35, 0.1]), np.array([0.7, -0.1, -0.1])]
    targets = [target + [-0.4, 0, 0], target, target + [0.5, 0.1, 0]]
    return [look_at(e, t, width=width, height=height, fov_y_deg=fov_y_deg) for e, t in zip(eyes, targets)]
