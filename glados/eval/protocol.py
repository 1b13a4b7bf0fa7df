"""The paper's benchmark protocol on folders of real photos with known cameras.

For each scene folder (``view_a`` and ``view_b`` for a pair, or ``view_0``, ``view_1``, ...
for a tour of more photos; optional ``mid_*``; ``scene.json`` with optional intrinsics and
a pose per view) run the pipeline in a session, then measure on the path through the
photos' cameras (200 poses per link), for the full pipeline and for the baselines
("coarse only", "no anchor"). A tour can also be cut from any scene folder by naming its
images in order (``tour=["view_a", "mid_2", "view_b"]``). Views are keyed as a session
keys them: ``view_0`` ... (``view_a`` / ``view_b`` in scene.json read as ``view_0`` / ``view_1``).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from ..camera import Camera
from ..settings.config import Config
from ..events import Emitter
from ..pipeline import Pipeline
from ..render import render
from ..sessions.store import InputSpec, SessionStore
from ..stages import STAGES, stage_seed
from ..splats import SH_C0, Gaussians, Provenance
from ..stages import coarse as coarse_stage
from ..stages.common import resize_image
from ..state import SceneState
from ..tour import TourPath, legacy_key, photo_key, photo_keys, tour_path
from . import metrics as M
from .between import between_after_stage, between_photos, off_path_probes
from .layouts import best_candidate, layout_table

__all__ = ["SceneData", "load_scene", "find_scenes", "scene_metrics", "evaluate_scene", "evaluate_layouts",
           "stage_metrics",
           "observed_colour_change", "PATH_POSES"]

PATH_POSES = 200


@dataclass
class SceneData:
    name: str
    folder: Path
    photos: list[Path]                                            # the tour's photos in order
    K: dict[str, np.ndarray] = field(default_factory=dict)        # per view key, for the file's pixels (inputs)
    reference_K: dict[str, np.ndarray] = field(default_factory=dict)  # the dataset's, for placing mid frames
    poses: dict[str, np.ndarray] = field(default_factory=dict)    # world-to-camera per view key
    sizes: dict[str, tuple[int, int]] = field(default_factory=dict)
    mids: list[tuple[str, Path]] = field(default_factory=list)
    meta: dict[str, Any] = field(default_factory=dict)
    placed: bool = False  # ``--placement dataset``: the photos placed by the dataset's poses, as an author would

    def placement(self):
        """The dataset's poses of the photos as the author's placement (None unless ``placed``
        and photo 0 and another photo have poses)."""
        from ..io.placement import Placement

        known = {i: self.poses[k] for i, k in enumerate(self.keys) if k in self.poses}
        if not self.placed or 0 not in known or len(known) < 2:
            return None
        return Placement.from_world_poses(known)

    @property
    def keys(self) -> list[str]:
        return photo_keys(len(self.photos))


def _find(folder: Path, stem: str) -> Path | None:
    for ext in (".jpg", ".jpeg", ".png", ".webp", ".JPG", ".PNG"):
        if (folder / f"{stem}{ext}").is_file():
            return folder / f"{stem}{ext}"
    return None


def _photo_stems(folder: Path) -> list[str] | None:
    """The folder's photos in tour order: view_a, view_b; or view_0, view_1, ... (None: no scene)."""
    if _find(folder, "view_a") is not None and _find(folder, "view_b") is not None:
        return ["view_a", "view_b"]
    stems = []
    while _find(folder, f"view_{len(stems)}") is not None:
        stems.append(f"view_{len(stems)}")
    return stems if len(stems) >= 2 else None


def load_scene(folder: Path, intrinsics: bool = True, tour: list[str] | None = None) -> SceneData:
    """``intrinsics=False`` drops the scene's K (as for photos whose cameras nobody knows);
    ``tour`` names the folder's images to use as the photos, in order (the others that are
    ``mid_*`` stay mid frames)."""
    folder = Path(folder)
    stems = list(tour) if tour else _photo_stems(folder)
    if stems is None:
        raise FileNotFoundError(f"{folder}: a scene folder needs view_a and view_b images (or view_0, view_1, ...)")
    paths = [_find(folder, s) for s in stems]
    if any(p is None for p in paths):
        missing = [s for s, p in zip(stems, paths) if p is None]
        raise FileNotFoundError(f"{folder}: no image named {', '.join(missing)}")
    meta = json.loads((folder / "scene.json").read_text()) if (folder / "scene.json").is_file() else {}
    name = meta.get("name", folder.name) + (f" ({len(stems)}-photo tour)" if tour else "")
    scene = SceneData(name, folder, paths, meta=meta)
    key_of = {stem: photo_key(i) for i, stem in enumerate(stems)}
    for stem, v in (meta.get("views") or {}).items():
        key = key_of.get(stem, legacy_key(stem) if not tour else stem)
        if "K" in v:
            scene.reference_K[key] = np.array(v["K"], dtype=np.float64)
            if intrinsics:
                scene.K[key] = scene.reference_K[key]
        if "world_to_camera" in v:
            scene.poses[key] = np.array(v["world_to_camera"], dtype=np.float64)
        if "resolution" in v:
            scene.sizes[key] = tuple(v["resolution"])
    for p in sorted(folder.glob("mid_*")):
        if p.suffix.lower() in (".jpg", ".jpeg", ".png", ".webp") and p.stem not in stems:
            scene.mids.append((p.stem, p))
    return scene


def find_scenes(root: Path, names: list[str] | None = None, intrinsics: bool = True,
                tour: list[str] | None = None) -> list[SceneData]:
    root = Path(root)
    if _photo_stems(root) is not None:
        return [load_scene(root, intrinsics, tour)]
    folders = sorted(p for p in root.iterdir() if p.is_dir() and _photo_stems(p) is not None)
    if names:
        folders = [p for p in folders if p.name in names]
    return [load_scene(p, intrinsics, tour) for p in folders]


def evaluation_path(state: SceneState) -> TourPath:
    """The protocol's path: PATH_POSES poses per link through every photo's camera."""
    return tour_path([state.cameras[k] for k in photo_keys(len(state.photos))], PATH_POSES)


def _photo_scores(state: SceneState, g: Gaussians, backend) -> dict[str, float]:
    out = {}
    for key, photo in zip(photo_keys(len(state.photos)), state.photos):
        cam = state.cameras[key]
        target = resize_image(photo, (cam.width, cam.height))
        with torch.no_grad():
            pred = render(g, cam, backend=backend).rgb.clamp(0, 1)
        out[f"psnr_{key}"] = M.psnr(pred, target)
        out[f"ssim_{key}"] = M.ssim(pred, target)
    return out


def scene_metrics(state: SceneState, scene: SceneData, cfg: Config, path: TourPath | None = None) -> dict[str, Any]:
    """Every number of the protocol for one reconstructed scene: per photo PSNR / SSIM, per
    link holes and rotation error, the whole path's holes, Photo, consistency."""
    reg = state.reports.get("coarse", {})
    out: dict[str, Any] = {"failed": bool(reg.get("failed")), "failures": reg.get("failures", {})}
    cams = state.cameras
    path = path or evaluation_path(state)
    keys = photo_keys(len(state.photos))
    g = state.gaussians
    backend = cfg.render_backend
    with torch.no_grad():
        renders = [render(g, c, backend=backend) for c in path.cameras]
    holes = [M.hole_fraction(r.alpha, 0.5) for r in renders]
    out["holes"] = float(np.mean(holes))
    out["holes_along_path"] = [round(h, 6) for h in holes]
    out["holes_alpha_0.7"] = float(np.mean([M.hole_fraction(r.alpha, 0.7) for r in renders]))
    out.update(_photo_scores(state, g, backend))
    # Photo: every path view warped into every real camera
    total, count = 0.0, 0
    photos = {k: resize_image(photo, (cams[k].width, cams[k].height)).numpy() for k, photo in zip(keys, state.photos)}
    for r, c in zip(renders[::4], path.cameras[::4]):
        rgb, depth, alpha = r.rgb.clamp(0, 1).numpy(), r.depth.numpy(), r.alpha.numpy()
        for k in keys:
            mse, n = M.photo_error(rgb, depth, alpha, c, photos[k], cams[k])
            if n:
                total += mse * n
                count += n
    out["photo"] = total / count if count else float("nan")
    out["consistency"] = M.consistency_error(g, path.cameras[::5], backend)
    out["share"] = M.generated_share(g, path.cameras[::10], backend)
    links = []
    for l in range(len(keys) - 1):
        a, b = keys[l], keys[l + 1]
        on = [h for h, link in zip(holes, path.links) if link == l]
        entry: dict[str, Any] = {"link": l, "photos": [a, b], "holes": float(np.mean(on)) if on else float("nan")}
        if a in scene.poses and b in scene.poses:
            entry["rotation_error_deg"] = M.rotation_error_deg(cams[a].world_to_cam, cams[b].world_to_cam,
                                                               scene.poses[a], scene.poses[b])
            entry["dataset_rotation_deg"] = M.rotation_error_deg(np.eye(4), np.eye(4), scene.poses[a], scene.poses[b])
        links.append(entry)
    out["links"] = links
    if "rotation_error_deg" in links[0]:  # a pair's numbers, as they have always been reported
        out["rotation_error_deg"] = links[0]["rotation_error_deg"]
        out["dataset_rotation_deg"] = links[0]["dataset_rotation_deg"]
    out["mid_frames"] = between_after_stage(scene, state, len(keys)).get("frames", {})
    out["clip_score"] = "n/a (no CLIP model given)"
    out["fid"] = "n/a (needs Inception weights)"
    out["met3r"] = "n/a (needs the MEt3R/DUSt3R weights)"
    return out


GAUSSIAN_STAGES = STAGES[1:]  # the stages that leave a scene


def stage_metrics(state: SceneState, path: list[Camera], cfg: Config) -> dict[str, float]:
    """What each stage is answerable for, after it: holes at both thresholds the stages use,
    consistency along the path, and the input views."""
    g, backend = state.gaussians, cfg.render_backend
    with torch.no_grad():
        alphas = [render(g, c, backend=backend).alpha for c in path]
    out = {"holes": float(np.mean([M.hole_fraction(a, 0.5) for a in alphas])),
           "holes_alpha_0.7": float(np.mean([M.hole_fraction(a, 0.7) for a in alphas])),
           "consistency": M.consistency_error(g, path, backend)}
    out.update({k: v for k, v in _photo_scores(state, g, backend).items() if k.startswith("psnr_")})
    return out


def observed_colour_change(before: Gaussians, after: Gaussians) -> float:
    """Largest change of an observed Gaussian's base colour (0..1 RGB) between two scenes;
    later stages keep observed Gaussians in order, so they pair up by position."""
    ob, oa = Provenance.is_observed(before.provenance), Provenance.is_observed(after.provenance)
    if int(ob.sum()) != int(oa.sum()):
        return float("nan")  # some were removed: no pairing
    if not bool(ob.any()):
        return 0.0
    return float((before.sh[ob, 0] - after.sh[oa, 0]).abs().max() * SH_C0)


def _no_anchor(pipe: Pipeline, cfg: Config) -> SceneState:
    """The photos alone through the coarse stage (the paper's "no anchor" ablation)."""
    state = pipe.load_state("coarse")
    return coarse_stage.run(state, pipe.priors, cfg, Emitter("coarse"), use_anchor=False)


def _layout_rows(bridge: SceneState, scene: SceneData, link: int) -> list[dict]:
    a, b = photo_key(link), photo_key(link + 1)
    ln = bridge.links[link]
    return layout_table(ln.layouts, ln.scores, scene.poses.get(a), scene.poses.get(b))


def _layouts(pipe: Pipeline, bridge: SceneState, coarse: SceneState, scene: SceneData, cfg: Config,
             log: Callable[[str], None]) -> dict[str, Any]:
    """Each link's candidates' layouts against the dataset; for a pair, when another
    candidate's layout is nearer the truth than the judge's pick, the coarse stage run with
    that one too."""
    frames = bridge.reports.get("bridge", {}).get("frames", {})
    rows = _layout_rows(bridge, scene, 0)
    link0 = bridge.links[0]
    out: dict[str, Any] = {"layouts": rows, "frame_confident": bool(frames.get("frame_confident")),
                           "frames": frames.get("frames", {}), "judge_pick": link0.anchor_index}
    if bridge.n_links > 1:
        out["link_layouts"] = [{"link": l, "layouts": _layout_rows(bridge, scene, l),
                                "judge_pick": bridge.links[l].anchor_index,
                                "best_candidate": best_candidate(_layout_rows(bridge, scene, l))}
                               for l in range(bridge.n_links)]
    best = best_candidate(rows)
    out["best_candidate"] = best
    if best is None or best == link0.anchor_index or not scene.poses or bridge.n_links > 1:
        out["best candidate"] = {"same_as_judge": best is None or best == link0.anchor_index}
        return out
    log(f"  {scene.name}: coarse stage with the best candidate ({best})")
    state = pipe.load_state("coarse")
    state.links[0].anchor_index = best
    state.seed = stage_seed(pipe.session.seed, "coarse")
    out["best candidate"] = scene_metrics(coarse_stage.run(state, pipe.priors, cfg, Emitter("coarse")), scene, cfg)
    return out


def _create(scene: SceneData, store: SessionStore, cfg: Config, seed: int):
    return store.create([InputSpec(p, scene.K.get(k)) for k, p in zip(scene.keys, scene.photos)], cfg, seed=seed,
                        placement=scene.placement())


def evaluate_layouts(scene: SceneData, store: SessionStore, cfg: Config, *, seed: int = 0,
                     log: Callable[[str], None] = print) -> dict[str, Any]:
    """The bridge stage alone: each candidate's layout against the dataset (seconds a scene)."""
    session = _create(scene, store, cfg, seed)
    t = time.perf_counter()
    log(f"  {scene.name}: bridge")
    bridge = Pipeline(session).run_stage("bridge")
    frames = bridge.reports.get("bridge", {}).get("frames", {})
    rows = _layout_rows(bridge, scene, 0)
    out = {"scene": scene.name, "session": session.id, "timings_s": {"bridge": round(time.perf_counter() - t, 2)},
           "layouts": rows, "frame_confident": bool(frames.get("frame_confident")), "frames": frames.get("frames", {}),
           "judge_pick": bridge.links[0].anchor_index, "best_candidate": best_candidate(rows),
           "has_intrinsics": bool(scene.K)}
    if bridge.n_links > 1:
        out["link_layouts"] = [{"link": l, "layouts": _layout_rows(bridge, scene, l),
                                "judge_pick": bridge.links[l].anchor_index} for l in range(bridge.n_links)]
    return out


def evaluate_scene(scene: SceneData, store: SessionStore, cfg: Config, *, seed: int = 0,
                   log: Callable[[str], None] = print) -> dict[str, Any]:
    """Run the pipeline on one scene and measure the full result and the baselines."""
    session = _create(scene, store, cfg, seed)
    pipe = Pipeline(session)
    timings = {}
    t_all = time.perf_counter()
    states = {}
    for name in STAGES:
        t = time.perf_counter()
        log(f"  {scene.name}: {name}")
        states[name] = pipe.run_stage(name)
        timings[name] = round(time.perf_counter() - t, 2)
    timings["pipeline"] = round(time.perf_counter() - t_all, 2)
    final = states["refine"]
    result: dict[str, Any] = {"scene": scene.name, "session": session.id, "timings_s": timings,
                              "photos": len(final.photos),
                              "prompt": final.links[0].prompt, "anchor_index": final.links[0].anchor_index,
                              "prompts": [ln.prompt for ln in final.links],
                              "anchor_indices": [ln.anchor_index for ln in final.links],
                              "has_poses": bool(scene.poses), "has_intrinsics": bool(scene.K)}
    t = time.perf_counter()
    path = evaluation_path(final)
    result["full"] = scene_metrics(final, scene, cfg, path)
    result["coarse only"] = scene_metrics(states["coarse"], scene, cfg, path)
    every5 = path.cameras[::5]
    result["after_stage"] = {name: stage_metrics(states[name], every5, cfg) for name in GAUSSIAN_STAGES}
    result["observed_colour_change"] = observed_colour_change(states["coarse"].gaussians, final.gaussians)
    from ..export import export_scene
    paths = export_scene(session, session.path / "exports")
    result["export"] = export_metrics(paths, final, cfg)
    log(f"  {scene.name}: between the photos")
    result["between"] = between_photos(scene, paths["ply"], paths["cameras"], list(final.photos))
    result["between_after_stage"] = {name: between_after_stage(scene, states[name], len(final.photos))
                                     for name in GAUSSIAN_STAGES}
    result["off_path"] = off_path_probes(final.gaussians, [final.cameras[k] for k in scene.keys], cfg.render_backend)
    expand_share = timings["expand"] / timings["pipeline"] if timings["pipeline"] else float("nan")
    result["expand_share"] = {"of_wall": round(expand_share, 4),
                              "of_coarse": round(timings["expand"] / timings["coarse"], 3) if timings["coarse"] else None}
    result.update(_layouts(pipe, states["bridge"], states["coarse"], scene, cfg, log))
    log(f"  {scene.name}: no-anchor baseline")
    na = _no_anchor(pipe, cfg)
    result["no anchor"] = scene_metrics(na, scene, cfg) if not na.reports["coarse"]["failed"] else \
        {"failed": True, "failures": na.reports["coarse"]["failures"]}
    result["timings_s"]["metrics"] = round(time.perf_counter() - t, 2)
    result["_states"] = {"final": final, "coarse": states["coarse"], "path": path.cameras}
    return result


def export_metrics(paths: dict[str, Path], final: SceneState, cfg: Config) -> dict[str, Any]:
    """The exported scene (``paths`` of :func:`glados.export.export_scene`) as another program
    reads it (plyfile, cameras.json as written):
    PSNR at the photos' views against the photos at the scene's size, and how many splats
    that are not a photo's own still show there over the photo guard's bound; and how alike
    the photos' views look in the classic convention and in Spark's default (antialiased,
    sorted by distance), both drawn by our renderer from the file as GLADOS reads it."""
    from ..stages.common import photo_cameras
    from ..stages.photo_guard import photo_intrusions
    from ..io.ply import read_ply
    from .export_check import photo_views_as_others_see_them

    out: dict[str, Any] = {}
    keys = photo_keys(len(final.photos))  # cameras.json lists the photos first, in the tour's order
    for key, photo, (name, rgb) in zip(keys, final.photos,
                                       photo_views_as_others_see_them(paths["ply"], paths["cameras"], len(keys))):
        cam = final.cameras[key]
        out[f"psnr_{key}"] = M.psnr(rgb, resize_image(photo, (cam.width, cam.height)))
    g = read_ply(paths["ply"])
    with torch.no_grad():
        for key in keys:
            cam = final.cameras[key]
            out[f"conventions_{key}"] = M.psnr(render(g, cam, mode="spark").rgb.clamp(0, 1),
                                               render(g, cam).rgb.clamp(0, 1))
    if cfg.photo_guard is not None:
        out["intruding_splats"] = int(photo_intrusions(g, photo_cameras(final), cfg.photo_guard, cfg.render_backend).sum())
    return out


def finite_mean(values: list[float]) -> float:
    vals = [v for v in values if isinstance(v, (int, float)) and math.isfinite(v)]
    return float(np.mean(vals)) if vals else float("nan")
