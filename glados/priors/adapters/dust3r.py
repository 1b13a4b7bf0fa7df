"""DUSt3R / MASt3R pointmaps from a local clone and checkpoint.

Neither is on PyPI: the user points ``--prior pointmap=dust3r:/path/to/dust3r`` at a
clone (with its ``croco`` submodule) and ``prior_options.pointmap.checkpoint`` at the
weights. Our own pre-processing mirrors DUSt3R's ``load_images`` (long side to 512,
centre crop to multiples of 16, square images cropped to 4:3, pixels to [-1, 1]) and
records every resize and crop, so the returned pointmaps land on the right pixels of
the images we were given; pixels outside the crop get zero confidence.
"""

from __future__ import annotations

import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from ...io.pixels import to_uint8
from ..base import PairPointmaps, PointmapModel, PriorError
from ..manager import ModelManager
from .torch_device import pick_device

__all__ = ["Dust3rPointmaps", "Dust3rCrop", "dust3r_preprocess", "uncrop_map"]


@dataclass(frozen=True)
class Dust3rCrop:
    """How an input image became the network's input: resize by ``scale`` to
    ``resized`` (w, h), then keep ``box`` = (x0, y0, w, h) of that."""

    original: tuple[int, int]
    scale: float
    resized: tuple[int, int]
    box: tuple[int, int, int, int]


def dust3r_preprocess(image: np.ndarray, size: int = 512) -> tuple[torch.Tensor, Dust3rCrop]:
    """uint8 RGB -> [1,3,h,w] in [-1,1] and the crop record (DUSt3R's conventions)."""
    H, W = image.shape[:2]
    if size == 224:  # the 224 models resize the short side and crop a square
        s = 224 / min(W, H)
    else:
        s = size / max(W, H)
    rw, rh = max(16, round(W * s)), max(16, round(H * s))
    resized = cv2.resize(image, (rw, rh), interpolation=cv2.INTER_LANCZOS4 if s > 1 else cv2.INTER_AREA)
    cx, cy = rw // 2, rh // 2
    if size == 224:
        half = min(cx, cy)
        hw = hh = half
    else:
        hw, hh = ((2 * cx) // 16) * 8, ((2 * cy) // 16) * 8
        if rw == rh:  # square inputs are cropped to 4:3
            hh = 3 * hw // 4
    box = (cx - hw, cy - hh, 2 * hw, 2 * hh)
    crop = resized[box[1]:box[1] + box[3], box[0]:box[0] + box[2]]
    x = torch.from_numpy(crop.astype(np.float32) / 255.0).permute(2, 0, 1)[None]
    return (x - 0.5) / 0.5, Dust3rCrop((W, H), s, (rw, rh), box)


def uncrop_map(arr: np.ndarray, crop: Dust3rCrop, fill: float = 0.0) -> np.ndarray:
    """A map over the network's crop -> the same map over the original image's pixels."""
    x0, y0, w, h = crop.box
    rw, rh = crop.resized
    full = np.full((rh, rw) + arr.shape[2:], fill, dtype=np.float32)
    full[y0:y0 + h, x0:x0 + w] = arr
    W, H = crop.original
    interp = cv2.INTER_NEAREST
    if full.ndim == 3:
        return np.stack([cv2.resize(full[..., c], (W, H), interpolation=interp) for c in range(full.shape[2])], -1)
    return cv2.resize(full, (W, H), interpolation=interp)


class Dust3rPointmaps(PointmapModel):
    def __init__(self, location: str, options: dict, cfg, manager: ModelManager):
        self.repo = Path(location).expanduser()
        ckpt = options.get("checkpoint")
        if not ckpt:
            raise PriorError("the dust3r pointmap prior needs prior_options.pointmap.checkpoint "
                             "(a .pth file or a folder with config.json + model.safetensors)")
        self.checkpoint = Path(str(ckpt)).expanduser()
        if not self.checkpoint.exists():
            raise PriorError(f"the dust3r pointmap prior wants the checkpoint {self.checkpoint}, which does not exist")
        if not (self.repo / "dust3r").is_dir():
            raise PriorError(f"{self.repo} is not a clone of naver/dust3r (no dust3r/ package inside)")
        self.size = int(options.get("image_size", 512))
        self.device = pick_device(options)
        self.manager = manager

    def _import(self):
        if str(self.repo) not in sys.path:
            sys.path.insert(0, str(self.repo))
        from dust3r.inference import inference
        from dust3r.model import AsymmetricCroCo3DStereo

        return AsymmetricCroCo3DStereo, inference

    @property
    def model(self):
        def load():
            model_cls, _ = self._import()
            return model_cls.from_pretrained(str(self.checkpoint)).to(self.device).eval()

        return self.manager.get(f"dust3r:{self.checkpoint}:{self.device}", load)

    def pair(self, image_i, image_j, K_i=None, K_j=None) -> PairPointmaps:
        a, b = to_uint8(image_i), to_uint8(image_j)
        xi, ci = dust3r_preprocess(a, self.size)
        xj, cj = dust3r_preprocess(b, self.size)
        views = [
            {"img": xi, "true_shape": torch.tensor([[xi.shape[2], xi.shape[3]]]), "idx": 0, "instance": "0"},
            {"img": xj, "true_shape": torch.tensor([[xj.shape[2], xj.shape[3]]]), "idx": 1, "instance": "1"},
        ]
        _, inference = self._import()
        with torch.no_grad():
            out = inference([tuple(views)], self.model, self.device, batch_size=1, verbose=False)
        p1, p2 = out["pred1"], out["pred2"]
        pts_i = p1["pts3d"][0].detach().cpu().numpy()
        pts_j = p2["pts3d_in_other_view"][0].detach().cpu().numpy()
        conf_i = p1["conf"][0].detach().cpu().numpy()
        conf_j = p2["conf"][0].detach().cpu().numpy()
        # DUSt3R's confidence is 1 + exp(x) >= 1; ours is >= 0, 0 meaning "no information"
        conf_i, conf_j = np.maximum(conf_i - 1.0, 0.0), np.maximum(conf_j - 1.0, 0.0)
        return PairPointmaps(
            uncrop_map(pts_i, ci), uncrop_map(pts_j, cj), uncrop_map(conf_i, ci), uncrop_map(conf_j, cj),
            info={"model": "dust3r", "crop_i": asdict(ci), "crop_j": asdict(cj), "estimates_focal": True,
                  "trusted": True},
        )
