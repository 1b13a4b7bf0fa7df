"""Between the photos: the scene judged where a visitor stands.

The photos are the constraints; the product is every view between them. Here a scene is
rendered at the **real frames taken between the photos** (``mid_*`` of a scene folder, with
the dataset's poses) and compared with what a viewer would show without any 3D:

- **the nearer photo as it is**: the input photo whose dataset camera is nearest the frame's
  (distance between centres over the link's length, plus the turn between them over 90°);
- **the frame's own mean colour**: a flat image, the floor any render should clear.

The margin is our PSNR minus the nearer photo's. Coverage is the render's mean alpha (1: the
camera sees the scene everywhere; 0: it looks into nothing).

How a frame is placed: on the link (photos l, l + 1) whose dataset segment passes nearest
its camera; the dataset's pose of the frame relative to photo l applied to our photo l, its
translation scaled by our link length over the dataset's. For a pair this is the frame
placed relative to view A, as ``../shared/notes/between.md`` measured it. Where our two
photos stand at one spot (length 0), the frames stand there too, turned as the real ones were.

Everything is read the way another program reads the export: ``scene.ply`` through plyfile
(:mod:`.export_check`), the photos' cameras from ``cameras.json`` as written, and each frame's
camera put in that file's convention (COLMAP's: pixel centres at +0.5, the dataset's OpenCV
``cx`` + 0.5). After-stage numbers write each stage's splats with the exporter's PLY writer
and read them back the same way.

Off the path (:func:`off_path_probes`): poses along the path through the photos shifted
sideways and forward by a tenth of the link's length (a tenth of view A's median depth where
the link has no length) and turned 15° either way: their coverage, and the consistency of
neighbouring probes (:func:`glados.geometry.consistency.pair_warp_error`).
"""

from __future__ import annotations

import json
import math
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..camera import Camera, median_depth, rotation_angle_deg
from ..geometry.consistency import pair_warp_error
from ..io.cameras import cameras_to_json
from ..io.images import load_image
from ..io.pixels import from_uint8
from ..io.ply import write_ply
from ..render import render
from ..splats import Gaussians
from ..stages.common import resize_image
from ..tour import tour_path
from . import metrics as M
from .export_check import read_ply_as_others_do, render_entry_as_others_do

__all__ = ["MidFrame", "place_mid_frames", "measure_frames", "between_photos", "between_after_stage",
           "off_path_probes", "photo_entries_of", "summary", "PROBE_SHIFT", "PROBE_TURN_DEG"]

PROBE_SHIFT = 0.10      # of the link's length
PROBE_TURN_DEG = 15.0
PROBES_PER_LINK = 12


@dataclass
class MidFrame:
    """One real in-between frame, placed in our scene."""

    name: str
    entry: dict              # its camera in cameras.json's layout (COLMAP pixel centres)
    target: torch.Tensor     # [H,W,3] the real frame
    nearer_photo: int        # index of the input photo nearest it in the dataset
    link: int                # the link it was placed on


def photo_entries_of(cameras_json: Path, n_photos: int) -> list[dict]:
    """The photos' entries of an exported cameras.json (they come first, in the tour's order)."""
    return json.loads(Path(cameras_json).read_text())[:n_photos]


def _entry_w2c(entry: dict) -> np.ndarray:
    c2w = np.eye(4)
    c2w[:3, :3], c2w[:3, 3] = np.array(entry["rotation"], float), np.array(entry["position"], float)
    return np.linalg.inv(c2w)


def _entry(w2c: np.ndarray, K_opencv: np.ndarray, width: int, height: int, name: str) -> dict:
    c2w = np.linalg.inv(w2c)
    return {"img_name": name, "width": int(width), "height": int(height), "position": c2w[:3, 3].tolist(),
            "rotation": c2w[:3, :3].tolist(), "fx": float(K_opencv[0, 0]), "fy": float(K_opencv[1, 1]),
            "cx": float(K_opencv[0, 2]) + 0.5, "cy": float(K_opencv[1, 2]) + 0.5}


def _centre(w2c: np.ndarray) -> np.ndarray:
    return -w2c[:3, :3].T @ w2c[:3, 3]


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    t = float(np.clip((p - a) @ ab / max(float(ab @ ab), 1e-18), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * ab)))


def _nearer_photo(true_photos: list[np.ndarray], true_x: np.ndarray, scale: float) -> int:
    """The photo nearest the frame: centre distance over the scene's link length, plus the turn over 90°."""
    cx = _centre(true_x)
    score = [np.linalg.norm(_centre(p) - cx) / scale + rotation_angle_deg(p[:3, :3], true_x[:3, :3]) / 90.0
             for p in true_photos]
    return int(np.argmin(score))


def place_mid_frames(scene, photo_entries: list[dict]) -> list[MidFrame]:
    """The scene's posed mid frames, placed relative to our photos' cameras (see the module
    docstring). ``scene``: a :class:`~glados.eval.protocol.SceneData`."""
    keys = scene.keys
    if not all(k in scene.poses for k in keys):
        return []
    true = [scene.poses[k] for k in keys]
    ours = [_entry_w2c(e) for e in photo_entries]
    true_c = [_centre(p) for p in true]
    lengths = [float(np.linalg.norm(true_c[l + 1] - true_c[l])) for l in range(len(keys) - 1)]
    scale = max(max(lengths), 1e-12)
    frames = []
    for name, path in scene.mids:
        if name not in scene.poses or name not in scene.reference_K:
            continue
        pose = scene.poses[name]
        c = _centre(pose)
        link = int(np.argmin([_segment_distance(c, true_c[l], true_c[l + 1]) for l in range(len(keys) - 1)]))
        ours_len = float(np.linalg.norm(_centre(ours[link + 1]) - _centre(ours[link])))
        s = ours_len / lengths[link] if lengths[link] > 1e-12 else 0.0
        rel = pose @ np.linalg.inv(true[link])
        rel[:3, 3] *= s
        img = from_uint8(load_image(path).rgb)
        W, H = scene.sizes.get(name, (img.shape[1], img.shape[0]))
        K = scene.reference_K[name].copy()
        if (W, H) != (img.shape[1], img.shape[0]):  # K is for scene.json's resolution: rescale to the file's
            sx, sy = img.shape[1] / W, img.shape[0] / H
            K[0] = K[0] * sx
            K[1] = K[1] * sy
            K[0, 2] = (scene.reference_K[name][0, 2] + 0.5) * sx - 0.5
            K[1, 2] = (scene.reference_K[name][1, 2] + 0.5) * sy - 0.5
        entry = _entry(rel @ ours[link], K, img.shape[1], img.shape[0], name)
        frames.append(MidFrame(name, entry, img, _nearer_photo(true, pose, scale), link))
    return frames


def _flat(target: torch.Tensor) -> torch.Tensor:
    return target.reshape(-1, 3).mean(0).expand_as(target)


def measure_frames(splats: dict[str, torch.Tensor], frames: list[MidFrame], photos: list[torch.Tensor],
                   renders: dict[str, torch.Tensor] | None = None) -> dict[str, dict[str, Any]]:
    """Per frame: our PSNR / SSIM / coverage from ``splats`` (as :func:`read_ply_as_others_do`
    gives them), the nearer photo's and the mean colour's PSNR / SSIM, and the margin.
    ``renders``: where to keep our render of each frame, by name."""
    out = {}
    for f in frames:
        rgb, alpha = render_entry_as_others_do(splats, f.entry)
        if renders is not None:
            renders[f.name] = rgb
        photo = resize_image(photos[f.nearer_photo], (f.target.shape[1], f.target.shape[0]))
        flat = _flat(f.target)
        ours, near = M.psnr(rgb, f.target), M.psnr(photo, f.target)
        out[f.name] = {"psnr": ours, "ssim": M.ssim(rgb, f.target), "coverage": float(alpha.mean()),
                       "nearer_photo": f.nearer_photo, "link": f.link,
                       "psnr_nearer_photo": near, "ssim_nearer_photo": M.ssim(photo, f.target),
                       "psnr_mean_colour": M.psnr(flat, f.target), "ssim_mean_colour": M.ssim(flat, f.target),
                       "margin": ours - near}
    return out


def summary(frames: dict[str, dict[str, Any]]) -> dict[str, float]:
    """Means over a scene's frames, and its lowest coverage."""
    if not frames:
        return {}
    vals = list(frames.values())
    mean = lambda k: float(np.mean([v[k] for v in vals]))  # noqa: E731
    return {"psnr": mean("psnr"), "psnr_nearer_photo": mean("psnr_nearer_photo"),
            "psnr_mean_colour": mean("psnr_mean_colour"), "margin": mean("margin"),
            "ssim": mean("ssim"), "ssim_nearer_photo": mean("ssim_nearer_photo"),
            "min_coverage": float(min(v["coverage"] for v in vals)), "frames": len(vals)}


def between_photos(scene, ply: Path, cameras_json: Path, photos: list[torch.Tensor]) -> dict[str, Any]:
    """The export (files on disk) at the scene's real in-between frames."""
    entries = photo_entries_of(cameras_json, len(scene.photos))
    frames = place_mid_frames(scene, entries)
    if not frames:
        return {}
    renders: dict[str, torch.Tensor] = {}
    per_frame = measure_frames(read_ply_as_others_do(ply), frames, photos, renders)
    return {"frames": per_frame, "summary": summary(per_frame),
            "_sheet": [(f.target, renders[f.name]) for f in frames]}  # (real frame, our render), for pictures


def between_after_stage(scene, state, n_photos: int) -> dict[str, Any]:
    """One stage's splats, written as the exporter writes them and read back as others do, at
    the real in-between frames; the photos' cameras as cameras.json would carry them."""
    from ..tour import photo_keys

    entries = cameras_to_json([(k, state.cameras[k]) for k in photo_keys(n_photos)])
    frames = place_mid_frames(scene, entries)
    if not frames:
        return {}
    with tempfile.TemporaryDirectory() as tmp:
        splats = read_ply_as_others_do(write_ply(Path(tmp) / "stage.ply", state.gaussians))
    per_frame = measure_frames(splats, frames, list(state.photos))
    return {"frames": per_frame, "summary": summary(per_frame)}


def _turned(cam: Camera, deg: float) -> Camera:
    """``cam`` turned about its own vertical axis (OpenCV y, pointing down)."""
    a = math.radians(deg)
    Ry = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    w2c = cam.world_to_cam.copy()
    centre = cam.center
    w2c[:3, :3] = Ry.T @ w2c[:3, :3]
    w2c[:3, 3] = -w2c[:3, :3] @ centre
    return cam.with_pose(w2c)


def _shifted(cam: Camera, offset_cam: np.ndarray) -> Camera:
    """``cam`` moved by ``offset_cam`` (in its own axes), looking the same way."""
    w2c = cam.world_to_cam.copy()
    w2c[:3, 3] = w2c[:3, 3] - offset_cam
    return cam.with_pose(w2c)


def probe_poses(photos: list[Camera], gaussians: Gaussians, per_link: int = PROBES_PER_LINK,
                shift: float = PROBE_SHIFT, turn_deg: float = PROBE_TURN_DEG) -> dict[str, list[Camera]]:
    """Off-path poses by variant: ``per_link`` poses inside each link, each shifted left, right
    and forward by ``shift`` of its link's length and turned ±``turn_deg``."""
    path = tour_path(photos, per_link + 2).interior()
    lengths = [float(np.linalg.norm(b.center - a.center)) for a, b in zip(photos[:-1], photos[1:])]
    fallback = median_depth(gaussians.means.detach().double().numpy(), photos[0])
    steps = [shift * (ln if ln > 1e-6 * fallback else fallback) for ln in lengths]
    out: dict[str, list[Camera]] = {"left": [], "right": [], "forward": [], f"turn -{turn_deg:g}°": [],
                                    f"turn +{turn_deg:g}°": []}
    for cam, link in zip(path.cameras, path.links):
        d = steps[link]
        out["left"].append(_shifted(cam, np.array([-d, 0, 0])))
        out["right"].append(_shifted(cam, np.array([d, 0, 0])))
        out["forward"].append(_shifted(cam, np.array([0, 0, d])))
        out[f"turn -{turn_deg:g}°"].append(_turned(cam, -turn_deg))
        out[f"turn +{turn_deg:g}°"].append(_turned(cam, turn_deg))
    return out


def off_path_probes(gaussians: Gaussians, photos: list[Camera], backend=None, scale: float = 0.5,
                    per_link: int = PROBES_PER_LINK) -> dict[str, dict[str, float]]:
    """Per variant: mean and lowest coverage (mean alpha) of its probes, rendered at ``scale``
    of the photos' size, and the mean consistency error of neighbouring probes (0..1 RGB)."""
    out = {}
    for variant, cams in probe_poses(photos, gaussians, per_link).items():
        cams = [c.scaled(scale) for c in cams]
        with torch.no_grad():
            outs = [render(gaussians, c, backend=backend) for c in cams]
        arr = [(o.rgb.clamp(0, 1).numpy(), o.depth.numpy(), o.alpha.numpy()) for o in outs]
        total, count = 0.0, 0
        for i in range(len(cams) - 1):
            for a, b in ((i, i + 1), (i + 1, i)):
                s, n = pair_warp_error(*arr[a], cams[a], *arr[b], cams[b])
                total, count = total + s, count + n
        cover = [float(o.alpha.mean()) for o in outs]
        out[variant] = {"coverage": float(np.mean(cover)), "min_coverage": float(min(cover)),
                        "consistency": total / count if count else float("nan"), "probes": len(cams)}
    return out
