"""``cameras.json`` in the INRIA layout, so other 3DGS tools find the input views.

Each entry: ``id``, ``img_name``, ``width``, ``height``, ``position`` (camera centre),
``rotation`` (camera-to-world 3x3, rows), ``fx``, ``fy`` (focal lengths in pixels,
i.e. ``width / (2 tan(fov_x / 2))``). INRIA assumes a centred principal point; we add
``cx``/``cy`` as extra keys, which its readers ignore, so nothing is lost.

Pixel convention (version 2, ``"glados_cameras": 2`` in every entry): ``cx, cy`` as COLMAP,
gsplat, nerfstudio and WebGL viewers read them — the origin is the top-left corner of the
top-left pixel, pixel centres sit at +0.5, a centred camera has ``cx = width / 2``. Inside
GLADOS a ``Camera`` keeps OpenCV's convention (pixel centres on integers, centred
``cx = (width - 1) / 2``); the half pixel is added here and taken off by the reader.
Files without the version field (GLADOS before it, or INRIA's own) are read as what they
are: ours wrote OpenCV's ``cx``; INRIA's have none, so the camera is centred.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..camera import Camera
from .atomic import atomic_write_text

__all__ = ["cameras_to_json", "write_cameras_json", "read_cameras_json", "VERSION", "PIXEL_CENTRE"]

VERSION = 2          # 1 (no field): cx, cy in OpenCV's convention
PIXEL_CENTRE = 0.5   # where the file's pixel (0, 0) is sampled, from the image's corner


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
        "cx": cam.cx + PIXEL_CENTRE,
        "cy": cam.cy + PIXEL_CENTRE,
        "glados_cameras": VERSION,
    }


def cameras_to_json(cameras: list[tuple[str, Camera]]) -> list[dict]:
    return [camera_entry(i, name, cam) for i, (name, cam) in enumerate(cameras)]


def write_cameras_json(path: str | os.PathLike, cameras: list[tuple[str, Camera]]) -> Path:
    return atomic_write_text(path, json.dumps(cameras_to_json(cameras), indent=2))


def read_cameras_json(path: str | os.PathLike) -> list[tuple[str, Camera]]:
    out = []
    for e in json.loads(Path(path).read_text()):
        w, h = int(e["width"]), int(e["height"])
        if "cx" not in e:                       # INRIA's layout: a centred camera
            cx, cy = (w - 1) / 2, (h - 1) / 2
        elif int(e.get("glados_cameras", 1)) >= 2:
            cx, cy = float(e["cx"]) - PIXEL_CENTRE, float(e["cy"]) - PIXEL_CENTRE
        else:                                   # GLADOS before version 2 wrote OpenCV's
            cx, cy = float(e["cx"]), float(e["cy"])
        K = np.array([[e["fx"], 0, cx], [0, e["fy"], cy], [0, 0, 1]], dtype=np.float64)
        c2w = np.eye(4)
        c2w[:3, :3] = np.array(e["rotation"])
        c2w[:3, 3] = np.array(e["position"])
        out.append((e["img_name"], Camera(K, np.linalg.inv(c2w), w, h)))
    return out
