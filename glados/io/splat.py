"""antimatter15's ``.splat``: 32 bytes a splat, DC colour only.

Per record: position float32 x3, scale float32 x3 (activated), RGBA uint8 (colour from
the DC term, alpha = opacity), rotation uint8 x4 (normalised wxyz * 128 + 128).
Records are sorted by ``-volume * opacity`` as the reference converter does.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from ..splats import Gaussians
from .atomic import atomic_write_bytes

__all__ = ["write_splat", "read_splat", "SPLAT_DTYPE"]

SPLAT_DTYPE = np.dtype([("position", "<f4", 3), ("scale", "<f4", 3), ("rgba", "u1", 4), ("rot", "u1", 4)])
assert SPLAT_DTYPE.itemsize == 32


def encode_splat(g: Gaussians) -> np.ndarray:
    scales = g.scales().detach().cpu().numpy().astype(np.float32)
    opac = g.opacities().detach().cpu().numpy()
    order = np.argsort(-(scales.prod(axis=1) * opac), kind="stable")
    rgb = g.rgb().detach().cpu().numpy()
    quats = g.unit_quats().detach().cpu().numpy()
    rec = np.zeros(len(g), SPLAT_DTYPE)
    rec["position"] = g.means.detach().cpu().numpy()[order]
    rec["scale"] = scales[order]
    rgba = np.concatenate([rgb, opac[:, None]], axis=1)[order]
    rec["rgba"] = np.clip(np.round(rgba * 255), 0, 255).astype(np.uint8)
    rec["rot"] = np.clip(np.round(quats[order] * 128 + 128), 0, 255).astype(np.uint8)
    return rec


def write_splat(path: str | os.PathLike, gaussians: Gaussians) -> Path:
    return atomic_write_bytes(path, encode_splat(gaussians).tobytes())


def read_splat(path: str | os.PathLike) -> Gaussians:
    """Decode a ``.splat`` back into Gaussians (within its 8-bit quantisation)."""
    raw = Path(path).read_bytes()
    if len(raw) % SPLAT_DTYPE.itemsize:
        raise ValueError(f"{path}: size {len(raw)} is not a multiple of 32 bytes; not a .splat file")
    rec = np.frombuffer(raw, SPLAT_DTYPE)
    rgba = rec["rgba"].astype(np.float32) / 255.0
    quats = (rec["rot"].astype(np.float32) - 128.0) / 128.0
    quats[np.linalg.norm(quats, axis=1) == 0] = (1, 0, 0, 0)
    return Gaussians.from_params(
        torch.from_numpy(rec["position"].copy()),
        torch.from_numpy(np.maximum(rec["scale"], 1e-12).copy()),
        torch.from_numpy(rgba[:, :3].copy()),
        torch.from_numpy(rgba[:, 3].copy()),
        quats=torch.from_numpy(quats),
        provenance=250,
    )
