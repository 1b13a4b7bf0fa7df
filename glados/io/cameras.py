"""``cameras.json`` in the INRIA layout, so other 3DGS tools find the input views.

Each entry: ``id``, ``img_name``, ``width``, ``height``, ``position`` (camera centre),
``rotation`` (camera-to-world 3x3, rows), ``fx``, ``fy`` (focal lengths in pixels,
i.e. ``width / (2 tan(fov_x / 2))``). INRIA assumes a centred principal point; we add
``cx``/``cy`` as extra keys, which its readers ignore, so nothing is lost.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..camera import Camera
from .atomic import atomic_write_text

__all__ = ["cameras_to_json", "write_cameras_json", "read_cameras_json"]


def camera_entry(index: int, name: str, cam: Camera) -> dict:
    c2w = cam.cam_to_world
    return {
        "id": index,
        "img_name": name,
        "width": cam.width,
        "height": cam.height,
        "position": c2w[:3, 3].tolist(),
        "rotation": c2w[:3, :3].tolist(),
        "fy": cam.fy,
        "fx": cam.fx,
        "cx": cam.cx,
        "cy": cam.cy,
    }


def cameras_to_json(cameras: list[tuple[str, Camera]]) -> list[dict]:
    return [camera_entry(i, name, cam) for i, (name, cam) in enumerate(cameras)]


def write_cameras_json(path: str | os.PathLike, cameras: list[tuple[str, Camera]]) -> Path:
    return atomic_write_text(path, json.dumps(cameras_to_json(cameras), indent=2))


def read_cameras_json(path: str | os.PathLike) -> list[tuple[str, Camera]]:
    out = []
    for e in json.loads(Path(path).read_text()):
        w, h = int(e["width"]), int(e["height"])
        cx = e.get("cx", (w - 1) / 2)
        cy = e.get("cy", (h - 1) / 2)
        K = np.array([[e["fx"], 0, cx], [0, e["fy"], cy], [0, 0, 1]], dtype=np.float64)
        c2w = np.eye(4)
        c2w[:3, :3] = np.array(e["rotation"])
        c2w[:3, 3] = np.array(e["position"])
        out.append((e["img_name"], Camera(K, np.linalg.inv(c2w), w, h)))
    return out
