"""Tiny randomly initialised diffusers/transformers models, built and saved by tests.

Only the shapes are real: enough to run every line of an adapter offline, in seconds.
"""

from __future__ import annotations

import json
from pathlib import Path


def tiny_clip_tokenizer_dir(folder: Path) -> Path:
    """A byte-level CLIP tokenizer written from scratch (no download)."""
    from tokenizers import pre_tokenizers

    folder.mkdir(parents=True, exist_ok=True)
    alphabet = sorted(pre_tokenizers.ByteLevel.alphabet())
    vocab = {"<|startoftext|>": 0, "<|endoftext|>": 1}
    for sym in alphabet:
        vocab.setdefault(sym, len(vocab))
    for sym in alphabet:
        vocab.setdefault(sym + "</w>", len(vocab))
    (folder / "vocab.json").write_text(json.dumps(vocab))
    (folder / "merges.txt").write_text("#version: 0.2\n")
    (folder / "tokenizer_config.json").write_text(json.dumps({"model_max_length": 16, "tokenizer_class": "CLIPTokenizer"}))
    return folder


def tiny_text_encoder_and_tokenizer(folder: Path):
    from transformers import CLIPTextConfig, CLIPTextModel, CLIPTokenizer

    tok = CLIPTokenizer.from_pretrained(str(tiny_clip_tokenizer_dir(folder / "tok")))
    enc = CLIPTextModel(CLIPTextConfig(
        vocab_size=len(tok), hidden_size=16, intermediate_size=32, num_attention_heads=2, num_hidden_layers=1,
        max_position_embeddings=16, bos_token_id=0, eos_token_id=1, pad_token_id=1,
    ))
    return enc, tok


def tiny_vae():
    from diffusers import AutoencoderKL

    return AutoencoderKL(
        block_out_channels=(8, 8, 16, 16), norm_num_groups=4, layers_per_block=1, latent_channels=4,
        down_block_types=("DownEncoderBlock2D",) * 4, up_block_types=("UpDecoderBlock2D",) * 4,
    )


def tiny_unet(in_channels: int, time_cond_proj_dim: int | None = None):
    from diffusers import UNet2DConditionModel

    return UNet2DConditionModel(
        sample_size=16, in_channels=in_channels, out_channels=4, layers_per_block=1, block_out_channels=(16, 32),
        norm_num_groups=8, cross_attention_dim=16, attention_head_dim=4,
        down_block_types=("DownBlock2D", "CrossAttnDownBlock2D"), up_block_types=("CrossAttnUpBlock2D", "UpBlock2D"),
        time_cond_proj_dim=time_cond_proj_dim,
    )


def save_tiny_sd_inpaint(folder: Path) -> Path:
    """A tiny SD1.5-layout inpainting pipeline (9-channel UNet, x8 VAE) saved to ``folder``."""
    import torch
    from diffusers import DDIMScheduler, StableDiffusionInpaintPipeline

    torch.manual_seed(0)
    enc, tok = tiny_text_encoder_and_tokenizer(folder.parent / (folder.name + "_parts"))
    pipe = StableDiffusionInpaintPipeline(
        vae=tiny_vae(), text_encoder=enc, tokenizer=tok, unet=tiny_unet(9),
        scheduler=DDIMScheduler(steps_offset=1, clip_sample=False), safety_checker=None,
        feature_extractor=None, requires_safety_checker=False,
    )
    pipe.save_pretrained(str(folder))
    return folder


def save_tiny_lcm(folder: Path) -> Path:
    """A tiny SD1.5-layout folder with an LCM-distilled-style UNet (time_cond_proj_dim)."""
    import torch
    from diffusers import LCMScheduler, StableDiffusionPipeline

    torch.manual_seed(0)
    enc, tok = tiny_text_encoder_and_tokenizer(folder.parent / (folder.name + "_parts"))
    pipe = StableDiffusionPipeline(
        vae=tiny_vae(), text_encoder=enc, tokenizer=tok, unet=tiny_unet(4, time_cond_proj_dim=8),
        scheduler=LCMScheduler(steps_offset=1), safety_checker=None, feature_extractor=None, requires_safety_checker=False,
    )
    pipe.save_pretrained(str(folder))
    return folder


def save_tiny_esrgan(path: Path, scale: int = 4) -> Path:
    """A Real-ESRGAN-layout state dict (nf=8, gc=32, one block) that spandrel detects."""
    import torch

    nf, gc = 8, 32
    g = torch.Generator().manual_seed(0)
    sd = {}

    def conv(name, out_c, in_c):
        sd[f"{name}.weight"] = 0.02 * torch.randn(out_c, in_c, 3, 3, generator=g)
        sd[f"{name}.bias"] = torch.zeros(out_c)

    conv("conv_first", nf, 3)
    for r in (1, 2, 3):
        for k in range(1, 5):
            conv(f"body.0.rdb{r}.conv{k}", gc, nf + (k - 1) * gc)
        conv(f"body.0.rdb{r}.conv5", nf, nf + 4 * gc)
    conv("conv_body", nf, nf)
    conv("conv_up1", nf, nf)
    conv("conv_up2", nf, nf)
    conv("conv_hr", nf, nf)
    conv("conv_last", 3, nf)
    torch.save({"params_ema": sd}, str(path))
    return path
