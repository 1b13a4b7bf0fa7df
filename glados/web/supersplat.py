"""``settings.json`` for PlayCanvas's SuperSplat viewer (its schema version 2), so the scene of
a tour page can be published with that viewer too: the initial camera at photo 0, the path
through the photos as an animation track, and the photos' spots and the author's annotations
as its annotations.

Frame: positions are in ``scene.ply``'s own frame, as the viewer reads the splats' positions
(the same numbers as ``cameras.json``). ``fov`` is vertical, in degrees. The path's keyframes
are frame numbers at ``FRAME_RATE``, one per pose of the path.
"""

from __future__ import annotations

import math

import numpy as np

from ..camera import Camera

__all__ = ["supersplat_settings", "FRAME_RATE"]

FRAME_RATE = 30
SCHEMA_VERSION = 2
MAX_TRACK_KEYS = 240  # a path of 200 poses a link would be long; every k-th pose above this


def _pose(cam: Camera, look_at: float) -> dict:
    target = cam.center + look_at * cam.forward
    return {"position": [float(v) for v in cam.center], "target": [float(v) for v in target],
            "fov": float(math.degrees(cam.fov_y))}


def _track(path: list[Camera], look_at: float) -> dict:
    step = max(1, math.ceil(len(path) / MAX_TRACK_KEYS))
    keys = path[::step] + ([path[-1]] if (len(path) - 1) % step else [])
    poses = [_pose(c, look_at) for c in keys]
    frames = [float(i * step) for i in range(len(keys) - 1)] + [float(len(path) - 1)]
    return {"name": "path through the photos", "duration": (len(path) - 1) / FRAME_RATE, "frameRate": FRAME_RATE,
            "loopMode": "none", "interpolation": "spline", "smoothness": 1.0,
            "keyframes": {"times": frames,
                          "values": {"position": [v for p in poses for v in p["position"]],
                                     "target": [v for p in poses for v in p["target"]],
                                     "fov": [p["fov"] for p in poses]}}}


def _nearest_camera(point: np.ndarray, photos: list[Camera]) -> Camera:
    return min(photos, key=lambda c: float(np.linalg.norm(c.center - point)))


def supersplat_settings(photos: list[Camera], names: list[str], path: list[Camera], annotations: list[dict],
                        look_at: float, background: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> dict:
    """The settings of the tour in the SuperSplat viewer's schema (see the module's docstring).
    ``annotations``: dicts with ``label``, ``position`` and optionally ``note``."""
    if not photos:
        raise ValueError("settings.json needs at least one photo's camera")
    spots = []
    for i, (cam, name) in enumerate(zip(photos, names)):
        spot = cam.center + 0.5 * look_at * cam.forward  # in front of the camera: a hotspot one can see
        spots.append({"position": [float(v) for v in spot], "title": name, "text": f"Photo {i + 1} of the tour",
                      "camera": {"initial": _pose(cam, look_at)}})
    for a in annotations:
        point = np.asarray(a["position"], float)
        seen_from = _nearest_camera(point, photos)
        pose = {"position": [float(v) for v in seen_from.center], "target": [float(v) for v in point],
                "fov": float(math.degrees(seen_from.fov_y))}
        spots.append({"position": [float(v) for v in point], "title": a["label"], "text": a.get("note", ""),
                      "camera": {"initial": pose}})
    off = {"enabled": False}
    return {
        "version": SCHEMA_VERSION, "tonemapping": "none", "highPrecisionRendering": False,
        "background": {"color": [float(c) for c in background]},
        "postEffectSettings": {
            "sharpness": {**off, "amount": 0.0}, "bloom": {**off, "intensity": 0.1, "blurLevel": 2},
            "grading": {**off, "brightness": 1.0, "contrast": 1.0, "saturation": 1.0, "tint": [1.0, 1.0, 1.0]},
            "vignette": {**off, "intensity": 0.5, "inner": 0.3, "outer": 0.75, "curvature": 1.0},
            "fringing": {**off, "intensity": 0.5}},
        "animTracks": [_track(path, look_at)] if len(path) >= 2 else [],
        "cameras": [{"initial": _pose(photos[0], look_at)}],
        "annotations": spots,
        "startMode": "default",
    }
