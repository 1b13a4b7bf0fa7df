"""Export a session's scene: .ply, .splat, cameras.json, a zip of the session, a video, web
formats (.spz, .sog, .compressed.ply) and a tour page to publish."""

from __future__ import annotations

import logging
import os
import zipfile
from pathlib import Path

import numpy as np

from .camera import Camera
from .io.cameras import write_cameras_json
from .io.ply import write_ply
from .io.splat import write_splat
from .sessions.store import Session, SessionError, StageStatus
from .stages import STAGES
from .stages.photo_guard import guard_photos
from .splats import Gaussians
from .tour import TourPath, is_photo_key, photo_index, tour_path

__all__ = ["latest_gaussians", "latest_gaussians_path", "export_scene", "zip_session", "coarse_cameras",
           "scene_cameras", "write_web_page", "write_meshes", "zip_folder"]


def latest_gaussians_path(session: Session) -> tuple[Path, str]:
    """The PLY of the last finished stage that produced Gaussians, and that stage's name."""
    for name in reversed(STAGES):
        if session.status(name) == StageStatus.DONE:
            path = session.output_path(name, "gaussians")
            if path is not None and path.is_file():
                return path, name
    raise SessionError(f"session {session.id} has no scene yet: run at least the coarse stage")


def latest_gaussians(session: Session) -> tuple[Gaussians, str]:
    """The Gaussians of the last finished stage that produced any, and that stage's name."""
    from .io.ply import read_ply

    path, name = latest_gaussians_path(session)
    return read_ply(path), name


def coarse_cameras(session: Session) -> dict[str, Camera]:
    """The coarse stage's cameras by key (empty before it): read once per export and handed on."""
    return session.read_output("coarse", "cameras") or {}


def scene_cameras(session: Session, cams: dict[str, Camera] | None = None) -> list[tuple[str, Camera]]:
    """cameras.json's entries: every photo's camera in the tour's order, named as the user's
    file was, then the anchors'. ``cams``: the coarse cameras when the caller has read them."""
    cams = coarse_cameras(session) if cams is None else cams
    inputs = session.manifest["inputs"]
    names = {k: inputs[k]["original_name"] for k in session.photo_keys}
    order = sorted(cams, key=_photos_first)
    return [(names.get(k, f"{k}.png"), cams[k]) for k in order]


def _photos_first(key: str) -> tuple:
    """Sort key of view keys: the photos in the tour's order, then the anchors."""
    return (0, photo_index(key), "") if is_photo_key(key) else (1, 0, key)


def photo_cameras_of(session: Session, cams: dict[str, Camera] | None = None) -> list[Camera] | None:
    """The photos' cameras from the coarse stage, in the tour's order (None before it)."""
    cams = coarse_cameras(session) if cams is None else cams
    keys = session.photo_keys
    return [cams[k] for k in keys] if set(keys) <= set(cams) else None


def session_path(session: Session, per_link: int, cams: dict[str, Camera] | None = None) -> TourPath:
    """The tour's path through every photo's camera, ``per_link`` poses per link."""
    photos = photo_cameras_of(session, cams)
    if photos is None:
        raise SessionError("the path through the photos needs the coarse stage's cameras")
    return tour_path(photos, per_link)


def guarded(session: Session, gaussians: Gaussians, cams: dict[str, Camera] | None = None) -> Gaussians:
    """The scene as exported: the photo guard once more (every stage applies it; a session
    written by an older GLADOS may not have), so no splat that is not a photo's own shows
    in any photo's view of the file."""
    photos = photo_cameras_of(session, cams)
    if photos is None:
        return gaussians
    cfg = session.config
    out, removed = guard_photos(gaussians, photos, cfg.photo_guard, cfg.render_backend)
    if removed:
        logging.getLogger(__name__).warning("export of %s: the photo guard removed %d splats", session.id, removed)
    return out


def export_scene(session: Session, out_dir: str | os.PathLike, *, video: bool = False, video_frames: int = 200,
                 formats: tuple[str, ...] = (), web: str | os.PathLike | None = None,
                 mesh: bool = False) -> dict[str, Path]:
    """The scene as files in ``out_dir``: scene.ply, scene.splat, cameras.json; ``video``: the
    path through every photo as path.mp4 (``video_frames`` per link); ``formats``: web formats (keys of ``glados.web.formats.FORMATS``,
    through splat-transform); ``web``: a tour page folder (see :func:`write_web_page`);
    ``mesh``: scene_collider.glb and scene_mesh.glb (see :func:`write_meshes`)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    gaussians, stage = latest_gaussians(session)
    coarse = coarse_cameras(session)
    gaussians = guarded(session, gaussians, coarse)
    paths = {
        "ply": write_ply(out / "scene.ply", gaussians),
        "splat": write_splat(out / "scene.splat", gaussians),
    }
    cams = scene_cameras(session, coarse)
    if cams:
        paths["cameras"] = write_cameras_json(out / "cameras.json", cams)
    if video:  # ``video_frames`` per link: the whole tour at the pace of a pair
        from .io.video import render_path_video

        paths["video"] = render_path_video(gaussians, session_path(session, video_frames, coarse).cameras,
                                           out / "path.mp4")
    if formats:
        from .web.formats import FORMATS, convert

        for fmt in formats:
            paths[fmt] = convert(paths["ply"], out / f"scene{FORMATS[fmt]}", fmt)
    if mesh:
        paths.update(write_meshes(session, out))
    if web is not None:
        page = write_web_page(session, web, paths["ply"], gaussians, coarse)
        paths["web"], paths["web_scene"] = page.folder, page.scene
    paths["stage"] = Path(stage)
    return paths


def write_web_page(session: Session, folder: str | os.PathLike, ply: Path, gaussians: Gaussians,
                   cameras: dict[str, Camera] | None = None):
    """The tour page of ``session``'s scene (the exported ``ply``) in ``folder``: it starts at
    the first photo, plays the path through every photo and orbits around what the first sees;
    its plan and hotspots carry the photos' names, its labels the author's annotations, and
    walk mode stops at the scene's collider (written into the folder)."""
    from .camera import median_depth
    from .io.pixels import to_uint8
    from .sessions.publishing import annotations, photo_names
    from .stages.common import resize_image
    from .web.tour import write_tour_page

    cams = photo_cameras_of(session, cameras)
    if cams is None:
        raise SessionError("a tour page needs the coarse stage's cameras")
    inputs = session.manifest["inputs"]
    photos = [(inputs[k]["original_name"], c) for k, c in zip(session.photo_keys, cams)]  # as cameras.json names them
    look_at = median_depth(gaussians.means.detach().double().numpy(), cams[0])
    folder = Path(folder)
    collider = write_meshes(session, folder, coloured=False)["collider"]
    poster = to_uint8(resize_image(session.input_image(session.photo_keys[0]), (cams[0].width, cams[0].height)))
    return write_tour_page(folder, ply, photos, tour_path(cams, 200).cameras, look_at=look_at,
                           names=photo_names(session), annotations=[a.to_dict() for a in annotations(session)],
                           collider=collider, poster=poster)


def write_meshes(session: Session, out_dir: str | os.PathLike,
                 max_triangles: int | None = None, coloured: bool = True) -> dict[str, Path]:
    """The surfaces of the coarse stage's depth maps (the photos' first, then the anchors'),
    merged into one mesh of at most ``max_triangles`` (200k by default): ``scene_mesh.glb``
    with the views' colours and ``scene_collider.glb``, the same triangles without them, for
    a page to walk against (``coloured=False``: that one only). Their frame: :mod:`glados.io.glb`."""
    from .geometry.surface_mesh import MAX_TRIANGLES, merged_surface
    from .io.glb import write_glb
    from .pipeline import Pipeline

    if session.status("coarse") != StageStatus.DONE:
        raise SessionError("a mesh needs the coarse stage's depth maps: run at least the coarse stage")
    state = Pipeline(session).load_state("expand")
    mesh = merged_surface(surface_views(state), max_triangles or MAX_TRIANGLES)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"mesh": write_glb(out / "scene_mesh.glb", mesh)} if coloured else {}
    paths["collider"] = write_glb(out / "scene_collider.glb", mesh, coloured=False)
    return paths


def surface_views(state) -> list:
    """Each view of the coarse stage with its depth map, camera and picture: photos first."""
    from .geometry.surface_mesh import SurfaceView
    from .stages.common import resize_image

    sources = state.view_images()
    keys = sorted(state.depths or {}, key=_photos_first)
    views = []
    for k in keys:
        cam = state.cameras[k]
        image = sources.get(k)
        if image is not None:
            image = resize_image(image, (cam.width, cam.height)).numpy()
        views.append(SurfaceView(np.asarray(state.depths[k]), cam, image))
    return views


def zip_session(session: Session, out_path: str | os.PathLike) -> Path:
    """A zip of the whole session folder (inputs, every stage's outputs, manifest)."""
    def kept(rel: Path) -> bool:  # only the session's own exports/ is left out
        return rel.name != ".lock" and not rel.name.endswith(".tmp") and "exports" not in rel.parts

    return zip_folder(session.path, out_path, session.id, kept)


def zip_folder(folder: Path, out_path: str | os.PathLike, root: str, keep=lambda rel: True) -> Path:
    """A zip of ``folder``'s files (those whose path inside it ``keep`` accepts) under the
    name ``root``: a tour page to upload as it is, a session to pass on."""
    out_path = Path(out_path)
    with zipfile.ZipFile(out_path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for p in sorted(folder.rglob("*")):
            rel = p.relative_to(folder)
            if p.is_file() and keep(rel):
                zf.write(p, f"{root}/{rel}")
    return out_path
