"""Stable Diffusion inpainting through diffusers, from a local folder only.

Two roles use it: the anchor generator (the panoramic canvas of the classical bridge,
its gap painted by SD with the prompt) and the RGB inpainter of the expansion stage.
Real pixels are pasted back outside the mask, so the photos' content stays exact.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from PIL import Image

from ...io.pixels import from_uint8, to_uint8
from ...geometry.panorama import default_K
from ..base import AnchorCandidate, AnchorGenerator, Inpainter
from ..classical.anchor import compose_anchor, compose_view, fov_layouts
from ..manager import ModelManager
from .torch_device import pick_device, pick_dtype

__all__ = ["load_inpaint_pipeline", "DiffusersAnchorGenerator", "DiffusersInpainter", "sd_inpaint"]


def load_inpaint_pipeline(path: str, device: torch.device, dtype: torch.dtype):
    from diffusers import AutoPipelineForInpainting

    if not (Path(path) / "model_index.json").is_file():
        raise FileNotFoundError(f"{path} is not a diffusers pipeline folder (no model_index.json)")
    pipe = AutoPipelineForInpainting.from_pretrained(path, dtype=dtype, local_files_only=True,
                                                     safety_checker=None, requires_safety_checker=False)
    pipe.set_progress_bar_config(disable=True)
    return pipe.to(device)


def _multiple_of_8(x: int) -> int:
    return max(8, (x // 8) * 8)


def sd_inpaint(pipe, image: np.ndarray, hole: np.ndarray, prompt: str, seed: int, steps: int, guidance: float,
               device: torch.device) -> np.ndarray:
    """Inpaint ``hole`` of a uint8 image at a size the UNet accepts; real pixels are kept."""
    h, w = image.shape[:2]
    H, W = _multiple_of_8(h), _multiple_of_8(w)
    img = Image.fromarray(image).resize((W, H), Image.Resampling.LANCZOS)
    mask = Image.fromarray((hole * 255).astype(np.uint8)).resize((W, H), Image.Resampling.NEAREST)
    gen = torch.Generator(device="cpu").manual_seed(int(seed))
    out = pipe(prompt=prompt or "", image=img, mask_image=mask, height=H, width=W, num_inference_steps=steps,
               guidance_scale=guidance, generator=gen, output_type="np").images[0]
    out = (np.clip(out, 0, 1) * 255 + 0.5).astype(np.uint8)
    if (W, H) != (w, h):
        out = np.asarray(Image.fromarray(out).resize((w, h), Image.Resampling.LANCZOS))
    result = image.copy()
    result[hole] = out[hole]
    return result


class _SDBase:
    def __init__(self, location: str, options: dict, cfg, manager: ModelManager):
        self.path = str(Path(location).expanduser())
        self.options = options
        self.manager = manager
        self.device = pick_device(options)
        self.dtype = pick_dtype(options, self.device)
        self.steps = int(options.get("steps", 30))
        self.guidance = float(options.get("guidance", 7.5))

    @property
    def pipe(self):
        return self.manager.get(f"sd-inpaint:{self.path}:{self.device}:{self.dtype}",
                                lambda: load_inpaint_pipeline(self.path, self.device, self.dtype))


class DiffusersAnchorGenerator(_SDBase, AnchorGenerator):
    def __init__(self, location, options, cfg, manager):
        super().__init__(location, options, cfg, manager)
        self.gaps = tuple(cfg.prior_settings.anchor.gap_fractions)
        self.focal_guess = cfg.inputs.focal_guess

    def generate(self, image_a, image_b, prompt, m, seed, K_a=None, K_b=None, layouts=None) -> list[AnchorCandidate]:
        a, b = to_uint8(image_a), to_uint8(image_b)
        out = []
        for i, lay in enumerate(layouts or []):  # one per layout hypothesis: the gap painted in each
            canvas, hole, shares = compose_view(a, b, lay.K_a, lay.K_b, lay.R_b, lay.K_anchor, lay.R_anchor,
                                                lay.anchor_size)
            filled = sd_inpaint(self.pipe, canvas, hole, prompt, seed * 1000 + i, self.steps, self.guidance, self.device)
            out.append(AnchorCandidate(from_uint8(filled), {**lay.to_dict(), **shares}))
        if out:
            return out
        K_a = default_K(a.shape[1], a.shape[0], self.focal_guess) if K_a is None else K_a
        K_b = default_K(b.shape[1], b.shape[0], self.focal_guess) if K_b is None else K_b
        for i, lay in enumerate(fov_layouts(self.gaps, seed, m)):
            canvas, hole, geo = compose_anchor(a, b, K_a, K_b, lay)
            filled = sd_inpaint(self.pipe, canvas, hole, prompt, seed * 1000 + i, self.steps, self.guidance, self.device)
            out.append(AnchorCandidate(from_uint8(filled), {"layout": lay.describe(), **geo}))
        return out


class DiffusersInpainter(_SDBase, Inpainter):
    def inpaint(self, image, mask, prompt="", seed=0) -> torch.Tensor:
        hole = mask.detach().cpu().numpy().astype(bool) if isinstance(mask, torch.Tensor) else np.asarray(mask, bool)
        out = sd_inpaint(self.pipe, to_uint8(image), hole, prompt, seed, self.steps, self.guidance, self.device)
        result = torch.from_numpy(out.astype(np.float32) / 255.0)
        return torch.where(torch.from_numpy(hole)[..., None], result, image.detach().cpu().float())
