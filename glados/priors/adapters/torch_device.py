"""Device and dtype choice shared by the torch adapters."""

from __future__ import annotations

import torch


def pick_device(options: dict) -> torch.device:
    name = options.get("device")
    if name:
        return torch.device(name)
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def pick_dtype(options: dict, device: torch.device) -> torch.dtype:
    name = options.get("dtype")
    if name:
        return {"float16": torch.float16, "fp16": torch.float16, "bfloat16": torch.bfloat16,
                "float32": torch.float32, "fp32": torch.float32}[str(name)]
    return torch.float16 if device.type == "cuda" else torch.float32
