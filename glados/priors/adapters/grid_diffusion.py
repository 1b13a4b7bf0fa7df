"""Joint 2x2-grid inpainting with Stable Diffusion 1.5 (NeRFiller's recipe).

Each cell is ``cell`` px (256: the grid is one 512-px input); holes are grey (0.5);
denoising starts at the given noise level and runs down to zero; at every step the
noise prediction is the average of K passes, each with the cells permuted within the
grid (so every cell sees every neighbour), followed by exactly one scheduler step.
Known latents are re-imposed outside the mask after each step; at the end only masked
pixels are pasted back, so the photo cells come back bit-identical.
"""

from __future__ import annotations

import math
from itertools import permutations

import numpy as np
import torch
import torch.nn.functional as F

from ..base import GridInpainter
from ..manager import ModelManager
from .diffusers_inpaint import load_inpaint_pipeline
from .torch_device import pick_device, pick_dtype

__all__ = ["DiffusionGridInpainter", "cell_permutations", "permute_cells"]


def cell_permutations(k: int, seed: int) -> list[tuple[int, ...]]:
    """``k`` orders of the four cells: the identity first, then distinct shuffles."""
    others = [p for p in permutations(range(4)) if p != (0, 1, 2, 3)]
    rng = np.random.default_rng(seed)
    picked = [others[i] for i in rng.permutation(len(others))[: max(0, k - 1)]]
    return [(0, 1, 2, 3)] + picked


def permute_cells(x: torch.Tensor, perm: tuple[int, ...]) -> torch.Tensor:
    """Rearrange the 2x2 blocks of a [B,C,2h,2w] tensor: block perm[i] goes to slot i."""
    h, w = x.shape[2] // 2, x.shape[3] // 2
    blocks = [x[:, :, :h, :w], x[:, :, :h, w:], x[:, :, h:, :w], x[:, :, h:, w:]]
    b = [blocks[p] for p in perm]
    return torch.cat([torch.cat(b[:2], 3), torch.cat(b[2:], 3)], 2)


def unpermute_cells(x: torch.Tensor, perm: tuple[int, ...]) -> torch.Tensor:
    inverse = tuple(int(i) for i in np.argsort(perm))
    return permute_cells(x, inverse)


class DiffusionGridInpainter(GridInpainter):
    def __init__(self, location: str, options: dict, cfg, manager: ModelManager):
        from pathlib import Path

        self.path = str(Path(location).expanduser())
        self.cell = int(options.get("cell", 256))
        self.passes = int(cfg.prior_settings.grid_inpaint.passes)
        self.steps = int(options.get("steps", 20))
        self.device = pick_device(options)
        self.dtype = pick_dtype(options, self.device)
        self.manager = manager
        self.unet_calls = 0
        self.step_calls = 0

    @property
    def pipe(self):
        return self.manager.get(f"sd-inpaint:{self.path}:{self.device}:{self.dtype}",
                                lambda: load_inpaint_pipeline(self.path, self.device, self.dtype))

    def _embed(self, prompt: str) -> torch.Tensor:
        pipe = self.pipe
        ids = pipe.tokenizer([prompt], padding="max_length", max_length=pipe.tokenizer.model_max_length,
                             truncation=True, return_tensors="pt").input_ids.to(self.device)
        with torch.no_grad():
            return pipe.text_encoder(ids)[0]

    def inpaint_grid(self, cells, masks, prompt, strength, seed) -> list[torch.Tensor]:
        pipe = self.pipe
        vae, unet, sched = pipe.vae, pipe.unet, pipe.scheduler
        H, W = cells[0].shape[:2]
        c = self.cell
        to_cell = lambda img: F.interpolate(img.permute(2, 0, 1)[None].float(), size=(c, c), mode="bilinear",  # noqa: E731
                                            align_corners=False)[0]
        imgs = [to_cell(x.detach().cpu()) for x in cells]
        ms = [F.interpolate(m.detach().cpu().float()[None, None], size=(c, c), mode="nearest")[0] for m in masks]
        grey = [torch.where(m > 0.5, torch.full_like(x, 0.5), x) for x, m in zip(imgs, ms)]
        grid = torch.cat([torch.cat(grey[:2], 2), torch.cat(grey[2:], 2)], 1)[None]       # [1,3,2c,2c]
        mgrid = torch.cat([torch.cat(ms[:2], 2), torch.cat(ms[2:], 2)], 1)[None]           # [1,1,2c,2c]
        sf = vae.config.scaling_factor
        with torch.no_grad():
            known = vae.encode((grid * 2 - 1).to(self.device, self.dtype)).latent_dist.mean * sf
        lat_size = known.shape[2:]
        mask_lat = F.interpolate(mgrid, size=lat_size, mode="nearest").to(self.device, self.dtype)
        emb = self._embed(prompt or "")
        sched.set_timesteps(self.steps, device=self.device)
        n_run = max(1, min(self.steps, math.ceil(self.steps * float(strength))))
        timesteps = sched.timesteps[self.steps - n_run:]
        gen = torch.Generator(device="cpu").manual_seed(int(seed))
        noise = torch.randn(known.shape, generator=gen).to(self.device, self.dtype)
        latents = sched.add_noise(known, noise, timesteps[:1])
        perms = cell_permutations(self.passes, seed)
        nine = unet.config.in_channels == 9
        for i, t in enumerate(timesteps):
            eps = torch.zeros_like(latents)
            for perm in perms:
                lp = permute_cells(sched.scale_model_input(latents, t), perm)
                inp = torch.cat([lp, permute_cells(mask_lat, perm), permute_cells(known, perm)], 1) if nine else lp
                with torch.no_grad():
                    out = unet(inp, t, encoder_hidden_states=emb).sample
                eps = eps + unpermute_cells(out, perm)
                self.unet_calls += 1
            latents = sched.step(eps / len(perms), t, latents).prev_sample
            self.step_calls += 1
            # outside the holes the grid is what it was: re-impose it at the current noise level
            nxt = timesteps[i + 1: i + 2]
            target = sched.add_noise(known, noise, nxt) if len(nxt) else known
            latents = torch.where(mask_lat > 0.5, latents, target)
        with torch.no_grad():
            decoded = vae.decode(latents / sf).sample.float().cpu()
        decoded = ((decoded + 1) / 2).clamp(0, 1)[0]
        blocks = [decoded[:, :c, :c], decoded[:, :c, c:], decoded[:, c:, :c], decoded[:, c:, c:]]
        result = []
        for cell, mask, block in zip(cells, masks, blocks):
            cell = cell.detach().cpu().float()
            if not bool(mask.any()):
                result.append(cell)  # photos (and untouched views) come back exactly
                continue
            back = F.interpolate(block[None], size=(H, W), mode="bilinear", align_corners=False)[0].permute(1, 2, 0)
            result.append(torch.where(mask.detach().cpu().bool()[..., None], back, cell))
        return result
