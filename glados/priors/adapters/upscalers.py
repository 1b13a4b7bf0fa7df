"""Super-resolution models: Real-ESRGAN (and kin) through spandrel, or any ONNX model.

spandrel imports torchvision at module level for two architectures we never use (LaMa,
RestoreFormer), and torchvision cannot be installed beside the CPU torch here. So a
stand-in ``torchvision`` exists in ``sys.modules`` only while spandrel is imported and
is removed right after (left there, it breaks ``import transformers``). Where a real
torchvision is installed, it is used as is. spandrel does not tile; we do.
"""

from __future__ import annotations

import importlib.util
import sys
import types
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np
import torch

from ..base import PriorError, Upscaler
from ..manager import ModelManager
from .onnx_models import OnnxSessionModel
from .torch_device import pick_device

__all__ = ["SpandrelUpscaler", "OnnxUpscaler", "import_spandrel", "tiled"]


@contextmanager
def _torchvision_standin() -> Iterator[None]:
    if importlib.util.find_spec("torchvision") is not None or "torchvision" in sys.modules:
        yield
        return

    def unavailable(*args, **kwargs):
        raise RuntimeError("torchvision is not installed; this spandrel architecture needs it")

    names = ["torchvision", "torchvision.transforms", "torchvision.transforms.functional"]
    mods = {n: types.ModuleType(n) for n in names}
    mods["torchvision"].transforms = mods["torchvision.transforms"]
    mods["torchvision.transforms"].functional = mods["torchvision.transforms.functional"]
    fn = mods["torchvision.transforms.functional"]
    fn.InterpolationMode = types.SimpleNamespace(NEAREST="nearest", BILINEAR="bilinear", BICUBIC="bicubic")
    fn.rotate = unavailable
    fn.normalize = unavailable
    sys.modules.update(mods)
    try:
        yield
    finally:
        for n in names:
            if sys.modules.get(n) is mods[n]:
                del sys.modules[n]


def import_spandrel():
    with _torchvision_standin():
        import spandrel

    return spandrel


def tiled(fn, image: torch.Tensor, scale: int, tile: int, overlap: int) -> torch.Tensor:
    """Run ``fn`` (BCHW -> BCHW x scale) over overlapping tiles, blending the seams."""
    _, _, H, W = image.shape
    if H <= tile and W <= tile:
        return fn(image)
    out = torch.zeros(1, 3, H * scale, W * scale)
    weight = torch.zeros(1, 1, H * scale, W * scale)
    step = tile - overlap
    for y in range(0, max(H - overlap, 1), step):
        for x in range(0, max(W - overlap, 1), step):
            y0, x0 = min(y, max(H - tile, 0)), min(x, max(W - tile, 0))
            patch = image[:, :, y0:y0 + tile, x0:x0 + tile]
            res = fn(patch)
            h, w = res.shape[2], res.shape[3]
            ramp_y = torch.ones(h)
            ramp_x = torch.ones(w)
            ov = overlap * scale
            if ov > 0:
                edge = torch.linspace(0.05, 1.0, min(ov, h))
                if y0 > 0:
                    ramp_y[: len(edge)] = edge
                if y0 + tile < H:
                    ramp_y[-len(edge):] = edge.flip(0)
                edge = torch.linspace(0.05, 1.0, min(ov, w))
                if x0 > 0:
                    ramp_x[: len(edge)] = edge
                if x0 + tile < W:
                    ramp_x[-len(edge):] = edge.flip(0)
            wgt = (ramp_y[:, None] * ramp_x[None, :])[None, None]
            out[:, :, y0 * scale:y0 * scale + h, x0 * scale:x0 * scale + w] += res * wgt
            weight[:, :, y0 * scale:y0 * scale + h, x0 * scale:x0 * scale + w] += wgt
    return out / weight.clamp_min(1e-8)


def _resize_to(image: torch.Tensor, H: int, W: int) -> torch.Tensor:
    if image.shape[0] == H and image.shape[1] == W:
        return image
    return torch.nn.functional.interpolate(image.permute(2, 0, 1)[None], size=(H, W), mode="bicubic",
                                           align_corners=False)[0].permute(1, 2, 0).clamp(0, 1)


class SpandrelUpscaler(Upscaler):
    def __init__(self, location: str, options: dict, cfg, manager: ModelManager):
        self.path = str(Path(location).expanduser())
        self.tile = int(options.get("tile", 256))
        self.overlap = int(options.get("overlap", 16))
        self.device = pick_device(options)
        self.manager = manager

    @property
    def model(self):
        def load():
            spandrel = import_spandrel()
            desc = spandrel.ModelLoader(device="cpu").load_from_file(self.path)
            if not isinstance(desc, spandrel.ImageModelDescriptor):
                raise PriorError(f"{self.path} is not an image super-resolution model ({type(desc).__name__})")
            return desc.to(self.device).eval()

        return self.manager.get(f"spandrel:{self.path}:{self.device}", load)

    def upscale(self, image: torch.Tensor, factor: int) -> torch.Tensor:
        if factor == 1:
            return image.detach().cpu().float().clone()
        desc = self.model
        x = image.detach().float().permute(2, 0, 1)[None]

        def run(t: torch.Tensor) -> torch.Tensor:
            with torch.no_grad():
                return desc(t.to(self.device)).float().cpu().clamp(0, 1)

        out = tiled(run, x, int(desc.scale), self.tile, self.overlap)[0].permute(1, 2, 0)
        H, W = image.shape[0] * factor, image.shape[1] * factor
        return _resize_to(out, H, W)  # the model's own scale may differ from the one asked


class OnnxUpscaler(OnnxSessionModel, Upscaler):
    def __init__(self, location: str, options: dict, cfg, manager: ModelManager):
        super().__init__(location, options, cfg, manager)
        self.tile = int(options.get("tile", 256))
        self.overlap = int(options.get("overlap", 16))
        self._scale: int | None = None

    def _model_scale(self, session, name: str) -> int:
        """The model's own factor, from one tiny probe the first time."""
        if self._scale is None:
            probe = np.asarray(session.run(None, {name: np.zeros((1, 3, 8, 8), np.float32)})[0])
            self._scale = max(1, probe.shape[-1] // 8)
        return self._scale

    def upscale(self, image: torch.Tensor, factor: int) -> torch.Tensor:
        if factor == 1:
            return image.detach().cpu().float().clone()
        session = self.session
        name = session.get_inputs()[0].name
        x = image.detach().float().permute(2, 0, 1)[None]
        scale = self._model_scale(session, name)

        def run(t: torch.Tensor) -> torch.Tensor:
            return torch.from_numpy(np.asarray(session.run(None, {name: t.numpy().astype(np.float32)})[0])).clamp(0, 1)

        out = tiled(run, x, scale, self.tile, self.overlap)[0].permute(1, 2, 0)
        return _resize_to(out, image.shape[0] * factor, image.shape[1] * factor)
