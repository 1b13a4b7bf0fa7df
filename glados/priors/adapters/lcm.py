"""The LCM consistency denoiser through diffusers, driven step by step by the MCS loop.

A local diffusers folder with an LCM-distilled UNet (or SD1.5 plus an LCM-LoRA given as
``prior_options.denoiser.lora``), its VAE, text encoder and tokenizer. All views go
through the UNet in one batch; the scheduler's step index is set by hand before every
step (schedulers keep state: one ``step()`` per view would silently advance it); no
classifier-free guidance.
"""

from __future__ import annotations

from pathlib import Path

import torch

from ..base import ConsistencyDenoiser, PriorError
from ..manager import ModelManager
from .torch_device import pick_device, pick_dtype

__all__ = ["LCMDenoiser", "load_lcm"]


def load_lcm(path: str, lora: str | None, device: torch.device, dtype: torch.dtype):
    from diffusers import AutoencoderKL, LCMScheduler, UNet2DConditionModel
    from transformers import CLIPTextModel, CLIPTokenizer

    root = Path(path)
    unet = UNet2DConditionModel.from_pretrained(root / "unet", local_files_only=True)
    if lora:
        from diffusers import StableDiffusionPipeline

        pipe = StableDiffusionPipeline.from_pretrained(str(root), unet=unet, safety_checker=None,
                                                       requires_safety_checker=False, local_files_only=True)
        pipe.load_lora_weights(lora, adapter_name="lcm")
        pipe.fuse_lora()
        unet = pipe.unet
    parts = {
        "unet": unet.to(device, dtype).eval(),
        "vae": AutoencoderKL.from_pretrained(root / "vae", local_files_only=True).to(device, dtype).eval(),
        "text_encoder": CLIPTextModel.from_pretrained(root / "text_encoder", local_files_only=True).to(device, dtype).eval(),
        "tokenizer": CLIPTokenizer.from_pretrained(root / "tokenizer", local_files_only=True),
        "scheduler": LCMScheduler.from_pretrained(root / "scheduler", local_files_only=True),
    }
    return parts


class LCMDenoiser(ConsistencyDenoiser):
    def __init__(self, location: str, options: dict, cfg, manager: ModelManager):
        self.path = str(Path(location).expanduser())
        for sub in ("unet", "vae", "text_encoder", "tokenizer", "scheduler"):
            if not (Path(self.path) / sub).is_dir():
                raise PriorError(f"the LCM denoiser wants {Path(self.path) / sub}, which does not exist "
                                 "(a diffusers SD1.5-layout folder)")
        self.lora = options.get("lora")
        if self.lora and not Path(str(self.lora)).expanduser().exists():
            raise PriorError(f"the LCM denoiser wants the LoRA {self.lora}, which does not exist")
        self.guidance_embedding = float(options.get("guidance_embedding", 8.0))
        self.device = pick_device(options)
        self.dtype = pick_dtype(options, self.device)
        self.manager = manager
        self._emb: dict[tuple[str, int], torch.Tensor] = {}
        self._offset = 0
        self.step_calls = 0  # scheduler steps taken (one per timestep, whatever the batch size)

    @property
    def parts(self):
        return self.manager.get(f"lcm:{self.path}:{self.lora}:{self.device}:{self.dtype}",
                                lambda: load_lcm(self.path, self.lora, self.device, self.dtype))

    @property
    def scheduler(self):
        return self.parts["scheduler"]

    def timesteps(self, schedule_steps: int, start_step: int) -> list[int]:
        self.scheduler.set_timesteps(schedule_steps, device=self.device)
        all_steps = [int(t) for t in self.scheduler.timesteps]
        if not 1 <= start_step <= len(all_steps):
            raise ValueError(f"start step must be in 1..{len(all_steps)}")
        self._offset = len(all_steps) - start_step
        return all_steps[self._offset:]

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        vae = self.parts["vae"]
        x = (images.permute(0, 3, 1, 2) * 2 - 1).to(self.device, self.dtype)
        with torch.no_grad():
            lat = vae.encode(x).latent_dist.mean * vae.config.scaling_factor
        return lat.float().cpu()

    def decode(self, latents: torch.Tensor) -> torch.Tensor:
        vae = self.parts["vae"]
        with torch.no_grad():
            x = vae.decode((latents / vae.config.scaling_factor).to(self.device, self.dtype)).sample
        return ((x.float().cpu() + 1) / 2).clamp(0, 1).permute(0, 2, 3, 1)

    def alpha_bar(self, t: int) -> float:
        return float(self.scheduler.alphas_cumprod[int(t)])

    def _prompt_embedding(self, prompt: str, n: int) -> torch.Tensor:
        key = (prompt, n)
        if key not in self._emb:
            tok, enc = self.parts["tokenizer"], self.parts["text_encoder"]
            ids = tok([prompt] * n, padding="max_length", max_length=tok.model_max_length, truncation=True,
                      return_tensors="pt").input_ids.to(self.device)
            with torch.no_grad():
                self._emb[key] = enc(ids)[0]
        return self._emb[key]

    def _guidance_cond(self, n: int) -> torch.Tensor | None:
        dim = self.parts["unet"].config.time_cond_proj_dim
        if dim is None:
            return None
        w = torch.full((n,), self.guidance_embedding - 1.0) * 1000.0
        half = dim // 2
        freqs = torch.exp(-torch.log(torch.tensor(10000.0)) * torch.arange(half) / max(half - 1, 1))
        emb = w[:, None] * freqs[None]
        emb = torch.cat([torch.sin(emb), torch.cos(emb)], dim=1)
        if dim % 2:
            emb = torch.nn.functional.pad(emb, (0, 1))
        return emb.to(self.device, self.dtype)

    def predict(self, noisy: torch.Tensor, t: int, prompt: str) -> tuple[torch.Tensor, torch.Tensor]:
        unet, sched = self.parts["unet"], self.scheduler
        n = noisy.shape[0]
        x = noisy.to(self.device, self.dtype)
        with torch.no_grad():
            eps = unet(sched.scale_model_input(x, t), t, encoder_hidden_states=self._prompt_embedding(prompt, n),
                       timestep_cond=self._guidance_cond(n)).sample.float().cpu()
        ab = self.alpha_bar(t)
        pred_x0 = (noisy - (1 - ab) ** 0.5 * eps) / ab**0.5
        c_skip, c_out = sched.get_scalings_for_boundary_condition_discrete(t)
        return (c_out * pred_x0 + c_skip * noisy).float(), eps

    def step(self, eps: torch.Tensor, t: int, noisy: torch.Tensor, index: int, generator: torch.Generator) -> torch.Tensor:
        sched = self.scheduler
        sched._step_index = self._offset + index  # set by hand: one step for the whole batch
        out = sched.step(eps.to(self.device, self.dtype), t, noisy.to(self.device, self.dtype), generator=generator)
        self.step_calls += 1
        return out.prev_sample.float().cpu()
