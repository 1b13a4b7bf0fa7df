"""A static tour page of a scene: ``index.html``, the scene, its cameras and the A -> B path,
and a third-party web renderer (Spark on three.js, vendored from npm with its licence).

The folder opens from any static file host or ``python -m http.server``: the page starts at
the first photo's camera, plays the path to the last one, and lets the visitor orbit, fly to
a photo's spot from the plan or its hotspot, read the author's annotations and walk (against
``scene_collider.glb`` where the folder has one). ``tour.json`` says what the page shows:
the scene file, the photos' names, the annotations (points in the scene's frame), the
collider, the walking plane's up direction, the poster shown while the scene loads.
``settings.json`` beside it says the same to PlayCanvas's SuperSplat viewer.
Cameras are in ``cameras.json``'s layout (INRIA's, with ``cx, cy`` in the pixel-centre
+0.5 convention WebGL uses; see :mod:`glados.io.cameras`); ``path.json`` has the same
entries for every pose of the path. Spark is set to the classic 3DGS conventions the scene
is fitted in (see ``page/tour.js``).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..camera import Camera
from ..io.atomic import atomic_write_text
from ..io.cameras import cameras_to_json, write_cameras_json
from .formats import SplatTransformMissing, convert
from .supersplat import supersplat_settings

__all__ = ["TourPage", "write_tour_page", "photos_up", "PAGE_DIR", "VENDOR_DIR"]

HERE = Path(__file__).resolve().parent
PAGE_DIR = HERE / "page"      # our page: index.html, tour.js
VENDOR_DIR = HERE / "vendor"  # spark/ and three/ as npm ships them, with their LICENSE files
PAGE_FILES = ("index.html", "tour.js", "plan.js", "labels.js", "walk.js")
TOUR_VERSION = 2  # 2: names, annotations, collider, up, poster
log = logging.getLogger(__name__)


@dataclass
class TourPage:
    folder: Path
    scene: Path          # the scene file the page loads (.sog, or the .ply without splat-transform)
    compressed: bool     # False: splat-transform was missing and the page loads the .ply
    note: str = ""


def write_tour_page(out_dir: str | os.PathLike, ply: str | os.PathLike, cameras: list[tuple[str, Camera]],
                    path: list[Camera], *, look_at: float = 1.0, background: str = "#000000",
                    compress: bool = True, names: list[str] | None = None, annotations: list[dict] = (),
                    collider: str | os.PathLike | None = None, poster: np.ndarray | None = None) -> TourPage:
    """Write the page into ``out_dir`` (made if missing; files of an earlier page replaced).

    ``cameras``: (image name, camera) of the photos, in tour order; the page starts at the
    first. ``path``: the poses the "Play path" button walks. ``look_at``: how far in front of
    a camera the orbit's centre is (the scene's median depth in view A is a good one).
    ``names``: the photos' names (default: their image names); ``annotations``: dicts with
    ``label``, ``position`` (scene frame) and optionally ``note``; ``collider``: a .glb of the
    scene's surfaces (:func:`glados.export.write_meshes`), copied in for walk mode;
    ``poster``: an [H, W, 3] uint8 picture shown while the scene loads (the first photo).
    """
    if not cameras:
        raise ValueError("a tour page needs at least one camera")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for name in PAGE_FILES:
        shutil.copyfile(PAGE_DIR / name, out / name)
    shutil.copytree(VENDOR_DIR, out / "vendor", dirs_exist_ok=True)
    note = ""
    scene = out / "scene.sog"
    compressed = compress
    if compress:
        try:
            convert(ply, scene, "sog")
        except SplatTransformMissing as exc:
            compressed, note = False, f"the page loads the uncompressed .ply: {exc}"
            log.warning("tour page: %s", note)
    if not compressed:
        scene.unlink(missing_ok=True)
        scene = out / "scene.ply"
        shutil.copyfile(ply, scene)
    write_cameras_json(out / "cameras.json", cameras)
    atomic_write_text(out / "path.json", json.dumps(cameras_to_json([(f"path_{i:03d}", c) for i, c in enumerate(path)])))
    photo_names = list(names) if names is not None else [n for n, _ in cameras]
    if len(photo_names) != len(cameras):
        raise ValueError(f"{len(photo_names)} names for {len(cameras)} photos")
    tour = {"glados_tour": TOUR_VERSION, "scene": scene.name, "cameras": "cameras.json", "path": "path.json",
            "look_at": float(look_at), "background": background, "names": photo_names,
            "annotations": [dict(a) for a in annotations], "up": photos_up([c for _, c in cameras]).tolist(),
            "collider": None, "poster": None}
    if collider is not None:
        if Path(collider).resolve() != (out / "scene_collider.glb").resolve():
            shutil.copyfile(collider, out / "scene_collider.glb")
        tour["collider"] = "scene_collider.glb"
    if poster is not None:
        from PIL import Image

        Image.fromarray(np.asarray(poster, np.uint8)).save(out / "poster.jpg", quality=88)
        tour["poster"] = "poster.jpg"
    atomic_write_text(out / "tour.json", json.dumps(tour, indent=2))
    # the same tour for PlayCanvas's SuperSplat viewer (see glados.web.supersplat)
    rgb = tuple(int(background.lstrip("#")[k:k + 2], 16) / 255 for k in (0, 2, 4))
    settings = supersplat_settings([c for _, c in cameras], photo_names, path, list(annotations), look_at, rgb)
    atomic_write_text(out / "settings.json", json.dumps(settings, indent=2))
    return TourPage(folder=out, scene=scene, compressed=compressed, note=note)


def photos_up(cameras: list[Camera]) -> np.ndarray:
    """The photos' mean up direction in the scene's frame (each camera's -y axis): the normal
    of the plane the page walks in, and the plan's view direction."""
    up = sum(-c.R[1] for c in cameras)
    return up / max(float(np.linalg.norm(up)), 1e-12)
