"""Small helpers the stages share: sizes, resampling, visibility tests."""

from __future__ import annotations

from typing import TYPE_CHECKING

import cv2
import numpy as np
import torch

from ..camera import Camera
from ..optim import Frame
from ..render import blend_weights

if TYPE_CHECKING:
    from ..config import Config
    from ..state import SceneState

__all__ = ["scene_size", "resize_image", "occludes_views", "psnr", "seen_by", "prune_visible_in", "unobserved_mask",
           "supervision"]


def scene_size(size: tuple[int, int], long_side: int) -> tuple[int, int]:
    """(width, height) scaled so the long side is ``long_side`` (never enlarged)."""
    w, h = size
    s = min(1.0, long_side / max(w, h))
    return max(8, round(w * s)), max(8, round(h * s))


def resize_image(image: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    w, h = size
    if image.shape[1] == w and image.shape[0] == h:
        return image.clone()
    arr = image.detach().cpu().numpy().astype(np.float32)
    interp = cv2.INTER_AREA if w < image.shape[1] else cv2.INTER_LANCZOS4
    return torch.from_numpy(np.clip(cv2.resize(arr, (w, h), interpolation=interp), 0.0, 1.0))


def occludes_views(points: np.ndarray, cameras: list[Camera], depths: list[np.ndarray], margin: float = 0.03) -> np.ndarray:
    """Points that would sit in front of what a ground-truth view sees (and so hide it)."""
    hide = np.zeros(len(points), bool)
    for cam, depth in zip(cameras, depths):
        uv, z = cam.project(points.astype(np.float64))
        u = np.round(uv[:, 0]).astype(int)
        v = np.round(uv[:, 1]).astype(int)
        inside = (z > 0) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
        d = np.full(len(points), np.inf)
        d[inside] = depth[v[inside], u[inside]]
        hide |= inside & (z < d * (1.0 - margin))
    return hide


def psnr(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor | None = None) -> float:
    err = (a.detach().float() - b.detach().float()) ** 2
    if mask is not None:
        err = err[mask.bool()]
    mse = float(err.mean())
    return float("inf") if mse == 0 else -10.0 * float(np.log10(mse))


def seen_by(gaussians, cameras: list[Camera], threshold: float, backend=None) -> torch.Tensor:
    """[N] bool: the Gaussians whose blending weights in any of ``cameras`` sum to more than
    ``threshold`` pixels."""
    seen = torch.zeros(len(gaussians), dtype=torch.bool)
    for cam in cameras:
        seen |= blend_weights(gaussians, cam, backend=backend) > threshold
    return seen


def prune_visible_in(gaussians, cameras: list[Camera], which: torch.Tensor, max_weight: float = 0.25, backend=None):
    """Drop the Gaussians flagged in ``which`` that show in any of ``cameras`` (the
    ground-truth views: generated content must not paint over a photo), also those whose
    centre lies outside the photo but whose footprint reaches into it (on the eval's
    tum_office_desk they cost view A 4 dB and filled no hole)."""
    drop = which & seen_by(gaussians, cameras, max_weight, backend)
    return gaussians.select(~drop), int(drop.sum())


def unobserved_mask(gaussians, camera: Camera, threshold: float = 0.7, backend=None) -> torch.Tensor:
    """Pixels of ``camera`` that the observed Gaussians do not cover: where an anchor
    shows something of its own (elsewhere it only repeats the photos, resampled)."""
    from ..render import render
    from ..splats import Provenance

    observed = gaussians.select(Provenance.is_observed(gaussians.provenance))
    with torch.no_grad():
        return render(observed, camera, backend=backend).alpha < threshold


def supervision(state: "SceneState", cfg: "Config") -> list[Frame]:
    """The ground-truth views, and the anchor where it shows what they do not, as
    fitting frames at the scene size."""
    frames = []
    for key, weight in (("view_a", 2.0), ("view_b", 2.0)):
        cam = state.cameras[key]
        frames.append(Frame(resize_image(getattr(state, key), (cam.width, cam.height)), cam, weight=weight, name=key))
    if state.anchor is not None and "anchor" in state.cameras:
        cam = state.cameras["anchor"]
        own = unobserved_mask(state.gaussians, cam, cfg.coarse.cover_alpha, cfg.render_backend)
        frames.append(Frame(resize_image(state.anchor, (cam.width, cam.height)), cam, mask=own, weight=1.0,
                            name="anchor"))
    return frames
