"""MP4 video of a camera path (H.264 through imageio-ffmpeg's bundled ffmpeg)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable

import numpy as np
import torch

__all__ = ["write_video", "render_path_video"]


def write_video(path: str | os.PathLike, frames: Iterable[np.ndarray], fps: int = 30) -> Path:
    """Write uint8 [H,W,3] frames (even sizes are padded for yuv420p) atomically."""
    import imageio_ffmpeg

    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")
    writer = None
    try:
        for frame in frames:
            h, w = frame.shape[:2]
            frame = np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
            if writer is None:
                writer = imageio_ffmpeg.write_frames(
                    str(tmp), (frame.shape[1], frame.shape[0]), fps=fps, codec="libx264",
                    pix_fmt_out="yuv420p", macro_block_size=1, quality=7, ffmpeg_log_level="error",
                )
                writer.send(None)
            writer.send(np.ascontiguousarray(frame))
        if writer is None:
            raise ValueError("no frames to write")
        writer.close()
        writer = None
        os.replace(tmp, path)
    finally:
        if writer is not None:
            writer.close()
        if tmp.exists():
            tmp.unlink()
    return path


def render_path_video(gaussians, cameras, path: str | os.PathLike, fps: int = 30, background=(0.0, 0.0, 0.0)) -> Path:
    from ..render import render
    from .pixels import to_uint8

    def frames():
        with torch.no_grad():
            for cam in cameras:
                yield to_uint8(render(gaussians, cam, background).rgb)

    return write_video(path, frames(), fps)
