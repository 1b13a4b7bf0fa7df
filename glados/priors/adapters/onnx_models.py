"""ONNX models through onnxruntime: any depth network, and LaMa-style inpainting.

Conventions differ between exporters, so the input names and sizes are read from the
model and the rest comes from ``prior_options``: ``size`` / ``multiple_of`` for
dynamic inputs, ``mean`` / ``std`` for the normalisation, ``output`` = ``depth`` or
``disparity``, and for inpainting ``output_range`` = ``auto`` | ``unit`` | ``byte``.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from ...io.pixels import to_uint8
from ..base import DepthEstimator, Inpainter
from ..manager import ModelManager

__all__ = ["OnnxDepth", "OnnxInpainter", "onnx_session"]


def onnx_session(path: str):
    import onnxruntime as ort

    providers = ["CPUExecutionProvider"]
    if "CUDAExecutionProvider" in ort.get_available_providers():
        providers.insert(0, "CUDAExecutionProvider")
    return ort.InferenceSession(path, providers=providers)


def _fixed(dim) -> int | None:
    return int(dim) if isinstance(dim, (int, np.integer)) and int(dim) > 0 else None


class OnnxSessionModel:
    """A model run by onnxruntime from a local file; the session is loaded once, through the manager."""

    def __init__(self, location: str, options: dict, cfg, manager: ModelManager):
        self.path = str(Path(location).expanduser())
        self.options = options
        self.manager = manager

    @property
    def session(self):
        return self.manager.get(f"onnx:{self.path}", lambda: onnx_session(self.path))


class OnnxDepth(OnnxSessionModel, DepthEstimator):
    def _input_size(self, H: int, W: int, shape) -> tuple[int, int]:
        fh, fw = _fixed(shape[2]), _fixed(shape[3])
        if fh and fw:
            return fh, fw
        size = int(self.options.get("size", 518))
        mult = int(self.options.get("multiple_of", 14))
        s = size / min(H, W)
        return (max(mult, int(round(H * s / mult)) * mult), max(mult, int(round(W * s / mult)) * mult))

    def depth(self, image, K=None) -> torch.Tensor:
        img = to_uint8(image)
        H, W = img.shape[:2]
        inp = self.session.get_inputs()[0]
        h, w = self._input_size(H, W, inp.shape)
        x = cv2.resize(img, (w, h), interpolation=cv2.INTER_CUBIC).astype(np.float32) / 255.0
        mean = np.array(self.options.get("mean", (0.485, 0.456, 0.406)), np.float32)
        std = np.array(self.options.get("std", (0.229, 0.224, 0.225)), np.float32)
        x = ((x - mean) / std).transpose(2, 0, 1)[None].astype(np.float32)
        out = np.asarray(self.session.run(None, {inp.name: x})[0], np.float32)
        out = out.reshape(out.shape[-2], out.shape[-1])
        out = cv2.resize(out, (W, H), interpolation=cv2.INTER_LINEAR)
        if self.options.get("output", "disparity") == "depth":
            return torch.from_numpy(np.maximum(out, 1e-4))
        disp = out - out.min()
        return torch.from_numpy((1.0 / (disp + 0.05 * max(float(disp.max()), 1e-6))).astype(np.float32))


class OnnxInpainter(OnnxSessionModel, Inpainter):
    """LaMa exports: inputs ``image`` (1,3,H,W) in [0,1] and ``mask`` (1,1,H,W), 1 = hole."""

    def inpaint(self, image, mask, prompt="", seed=0) -> torch.Tensor:
        img = to_uint8(image)
        hole = mask.detach().cpu().numpy().astype(bool) if isinstance(mask, torch.Tensor) else np.asarray(mask, bool)
        H, W = img.shape[:2]
        inputs = {i.name: i for i in self.session.get_inputs()}
        names = list(inputs)
        img_name = next((n for n in names if "image" in n.lower() or "img" in n.lower()), names[0])
        mask_name = next((n for n in names if "mask" in n.lower()), names[-1])
        shape = inputs[img_name].shape
        h, w = (_fixed(shape[2]) or (H + 7) // 8 * 8), (_fixed(shape[3]) or (W + 7) // 8 * 8)
        x = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32).transpose(2, 0, 1)[None] / 255.0
        m = cv2.resize(hole.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(np.float32)[None, None]
        out = np.asarray(self.session.run(None, {img_name: x, mask_name: m})[0], np.float32)[0].transpose(1, 2, 0)
        mode = self.options.get("output_range", "auto")
        if mode == "byte" or (mode == "auto" and out.max() > 1.5):
            out = out / 255.0
        out = cv2.resize(np.clip(out, 0, 1), (W, H), interpolation=cv2.INTER_LINEAR)
        result = torch.from_numpy(out.astype(np.float32))
        return torch.where(torch.from_numpy(hole)[..., None], result, image.detach().cpu().float())
