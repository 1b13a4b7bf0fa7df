"""Monocular depth through transformers: DepthPro or Depth Anything, from a local folder.

Pre- and post-processing are our own (DepthPro's image processor needs torchvision,
which cannot be installed beside the CPU torch here): DepthPro gets [-1, 1] pixels at
its square input size and returns inverse depth plus a field of view; Depth Anything
gets ImageNet-normalised pixels with sides a multiple of 14 and returns metric depth
or relative disparity, as its config says.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from ...io.pixels import to_uint8
from ..base import DepthEstimator, PriorError
from ..manager import ModelManager
from .torch_device import pick_device

__all__ = ["TransformersDepth"]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
DEFAULT_FOV_DEG = 60.0


def _json(path: Path) -> dict:
    return json.loads(path.read_text()) if path.is_file() else {}


class TransformersDepth(DepthEstimator):
    def __init__(self, location: str, options: dict, cfg, manager: ModelManager):
        self.path = Path(location).expanduser()
        config = _json(self.path / "config.json")
        if not config:
            raise PriorError(f"the transformers depth prior wants {self.path / 'config.json'}, which does not exist")
        self.kind = config.get("model_type", "")
        if self.kind not in ("depth_pro", "depth_anything", "dpt"):
            raise PriorError(f"{self.path}: model_type {self.kind!r} is not DepthPro or Depth Anything")
        self.config = config
        self.preprocessor = _json(self.path / "preprocessor_config.json")
        self.options = options
        self.device = pick_device(options)
        self.manager = manager

    @property
    def model(self):
        def load():
            from transformers import AutoModelForDepthEstimation

            return AutoModelForDepthEstimation.from_pretrained(str(self.path), local_files_only=True).to(self.device).eval()

        return self.manager.get(f"hf-depth:{self.path}:{self.device}", load)

    # --- DepthPro ---------------------------------------------------------------------------
    def _depthpro_size(self) -> tuple[int, int]:
        size = self.preprocessor.get("size") or {}
        if "height" in size and "width" in size:
            return int(size["height"]), int(size["width"])
        patch = int(self.config.get("patch_size", 384))
        ratios = self.config.get("scaled_images_ratios") or [1.0]
        side = int(round(patch / min(ratios)))
        return side, side

    def _depthpro(self, img: np.ndarray, K: np.ndarray | None) -> np.ndarray:
        H, W = img.shape[:2]
        x = torch.from_numpy(img.astype(np.float32) / 255.0).permute(2, 0, 1)[None]
        x = (x - 0.5) / 0.5
        x = F.interpolate(x, size=self._depthpro_size(), mode="bilinear", align_corners=False).to(self.device)
        with torch.no_grad():
            out = self.model(pixel_values=x)
        pred = out.predicted_depth.float().cpu()  # canonical inverse depth
        if K is not None:
            f_px = float(K[0, 0])
        else:
            fov = getattr(out, "field_of_view", None)
            fov_deg = float(fov.reshape(-1)[0]) if fov is not None else float("nan")
            if not math.isfinite(fov_deg) or not 1.0 < fov_deg < 179.0:
                fov_deg = float(self.options.get("fov_deg", DEFAULT_FOV_DEG))
            f_px = 0.5 * W / math.tan(0.5 * math.radians(fov_deg))
        inv = F.interpolate((pred * W / f_px)[:, None] if pred.ndim == 3 else (pred * W / f_px),
                            size=(H, W), mode="bilinear", align_corners=False)[0, 0]
        return (1.0 / inv.clamp(1e-4, 1e4)).numpy()

    # --- Depth Anything -----------------------------------------------------------------------
    def _depth_anything(self, img: np.ndarray) -> np.ndarray:
        H, W = img.shape[:2]
        size = self.preprocessor.get("size") or {}
        target = int(self.options.get("size", size.get("height", 518)))
        mult = int(self.preprocessor.get("ensure_multiple_of", 14))
        s = target / min(H, W)
        h = max(mult, int(round(H * s / mult)) * mult)
        w = max(mult, int(round(W * s / mult)) * mult)
        x = torch.from_numpy(img.astype(np.float32) / 255.0).permute(2, 0, 1)[None]
        x = F.interpolate(x, size=(h, w), mode="bicubic", align_corners=False).clamp(0, 1)
        mean = torch.tensor(self.preprocessor.get("image_mean", IMAGENET_MEAN)).view(1, 3, 1, 1)
        std = torch.tensor(self.preprocessor.get("image_std", IMAGENET_STD)).view(1, 3, 1, 1)
        with torch.no_grad():
            pred = self.model(pixel_values=((x - mean) / std).to(self.device)).predicted_depth.float().cpu()
        pred = F.interpolate(pred[:, None] if pred.ndim == 3 else pred, size=(H, W), mode="bilinear",
                             align_corners=False)[0, 0]
        if self.config.get("depth_estimation_type", "relative") == "metric":
            return pred.clamp_min(1e-4).numpy()
        disparity = pred - pred.min()  # relative models predict disparity up to scale and shift
        return (1.0 / (disparity + 0.05 * disparity.max().clamp_min(1e-6))).numpy()

    def depth(self, image, K=None) -> torch.Tensor:
        img = to_uint8(image)
        d = self._depthpro(img, K) if self.kind == "depth_pro" else self._depth_anything(img)
        return torch.from_numpy(np.ascontiguousarray(d, dtype=np.float32))
