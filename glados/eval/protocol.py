"""The paper's benchmark protocol on folders of real photos with known cameras.

For each scene folder (``view_a``, ``view_b``, optional ``mid_*``, ``scene.json`` with
optional intrinsics and poses) run the pipeline in a session, then measure on the
200-pose path between the two input cameras, for the full pipeline and for the
baselines ("coarse only", "no anchor").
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

from ..camera import Camera, trajectory
from ..config import Config
from ..events import Emitter
from ..io.pixels import from_uint8
from ..io.images import load_image
from ..pipeline import Pipeline
from ..render import render
from ..session import InputSpec, SessionStore
from ..stages import STAGES, stage_seed
from ..splats import SH_C0, Gaussians, Provenance
from ..stages import coarse as coarse_stage
from ..stages.common import resize_image
from ..state import SceneState
from . import metrics as M
from .layouts import best_candidate, layout_table

__all__ = ["SceneData", "load_scene", "find_scenes", "scene_metrics", "evaluate_scene", "evaluate_layouts",
           "stage_metrics",
           "observed_colour_change", "PATH_POSES"]

PATH_POSES = 200


@dataclass
class SceneData:
    name: str
    folder: Path
    view_a: Path
    view_b: Path
    K: dict[str, np.ndarray] = field(default_factory=dict)        # per view key, for the file's pixels (inputs)
    reference_K: dict[str, np.ndarray] = field(default_factory=dict)  # the dataset's, for placing mid frames
    poses: dict[str, np.ndarray] = field(default_factory=dict)    # world-to-camera per view key
    sizes: dict[str, tuple[int, int]] = field(default_factory=dict)
    mids: list[tuple[str, Path]] = field(default_factory=list)
    meta: dict[str, Any] = field(default_factory=dict)


def _find(folder: Path, stem: str) -> Path | None:
    for ext in (".jpg", ".jpeg", ".png", ".webp", ".JPG", ".PNG"):
        if (folder / f"{stem}{ext}").is_file():
            return folder / f"{stem}{ext}"
    return None


def load_scene(folder: Path, intrinsics: bool = True) -> SceneData:
    """``intrinsics=False`` drops the scene's K (as for photos whose cameras nobody knows)."""
    folder = Path(folder)
    a, b = _find(folder, "view_a"), _find(folder, "view_b")
    if a is None or b is None:
        raise FileNotFoundError(f"{folder}: a scene folder needs view_a and view_b images")
    meta = json.loads((folder / "scene.json").read_text()) if (folder / "scene.json").is_file() else {}
    scene = SceneData(meta.get("name", folder.name), folder, a, b, meta=meta)
    for key, v in (meta.get("views") or {}).items():
        if "K" in v:
            scene.reference_K[key] = np.array(v["K"], dtype=np.float64)
            if intrinsics:
                scene.K[key] = scene.reference_K[key]
        if "world_to_camera" in v:
            scene.poses[key] = np.array(v["world_to_camera"], dtype=np.float64)
        if "resolution" in v:
            scene.sizes[key] = tuple(v["resolution"])
    for p in sorted(folder.glob("mid_*")):
        if p.suffix.lower() in (".jpg", ".jpeg", ".png", ".webp"):
            scene.mids.append((p.stem, p))
    return scene


def find_scenes(root: Path, names: list[str] | None = None, intrinsics: bool = True) -> list[SceneData]:
    root = Path(root)
    if _find(root, "view_a") is not None:
        return [load_scene(root, intrinsics)]
    folders = sorted(p for p in root.iterdir() if p.is_dir() and _find(p, "view_a") is not None)
    if names:
        folders = [p for p in folders if p.name in names]
    return [load_scene(p, intrinsics) for p in folders]


def _image(path: Path) -> torch.Tensor:
    return from_uint8(load_image(path).rgb)


def scene_metrics(state: SceneState, scene: SceneData, cfg: Config, path: list[Camera] | None = None) -> dict[str, Any]:
    """Every number of the protocol for one reconstructed scene."""
    reg = state.reports.get("coarse", {})
    out: dict[str, Any] = {"failed": bool(reg.get("failed")), "failures": reg.get("failures", {})}
    cams = state.cameras
    path = path or trajectory(cams["view_a"], cams["view_b"], PATH_POSES)
    g = state.gaussians
    backend = cfg.render_backend
    with torch.no_grad():
        renders = [render(g, c, backend=backend) for c in path]
    holes = [M.hole_fraction(r.alpha, 0.5) for r in renders]
    out["holes"] = float(np.mean(holes))
    out["holes_along_path"] = [round(h, 6) for h in holes]
    out["holes_alpha_0.7"] = float(np.mean([M.hole_fraction(r.alpha, 0.7) for r in renders]))
    for key in ("view_a", "view_b"):
        cam = cams[key]
        target = resize_image(getattr(state, key), (cam.width, cam.height))
        with torch.no_grad():
            pred = render(g, cam, backend=backend).rgb.clamp(0, 1)
        out[f"psnr_{key}"] = M.psnr(pred, target)
        out[f"ssim_{key}"] = M.ssim(pred, target)
    # Photo: every path view warped into both real cameras
    total, count = 0.0, 0
    photos = {k: resize_image(getattr(state, k), (cams[k].width, cams[k].height)).numpy() for k in ("view_a", "view_b")}
    for r, c in zip(renders[::4], path[::4]):
        rgb, depth, alpha = r.rgb.clamp(0, 1).numpy(), r.depth.numpy(), r.alpha.numpy()
        for k in ("view_a", "view_b"):
            mse, n = M.photo_error(rgb, depth, alpha, c, photos[k], cams[k])
            if n:
                total += mse * n
                count += n
    out["photo"] = total / count if count else float("nan")
    out["consistency"] = M.consistency_error(g, path[::5], backend)
    out["share"] = M.generated_share(g, path[::10], backend)
    if "view_a" in scene.poses and "view_b" in scene.poses:
        out["rotation_error_deg"] = M.rotation_error_deg(cams["view_a"].world_to_cam, cams["view_b"].world_to_cam,
                                                         scene.poses["view_a"], scene.poses["view_b"])
        out["dataset_rotation_deg"] = M.rotation_error_deg(np.eye(4), np.eye(4), scene.poses["view_a"],
                                                           scene.poses["view_b"])
        mids = {}
        for name, p in scene.mids:
            if name not in scene.poses or name not in scene.reference_K:
                continue
            img = _image(p)
            W, H = scene.sizes.get(name, (img.shape[1], img.shape[0]))
            cam0 = Camera(scene.reference_K[name], np.eye(4), W, H).resized(cams["view_a"].width,
                                                                    round(cams["view_a"].width * H / W))
            cam = M.place_relative(cams["view_a"], cams["view_b"], scene.poses["view_a"], scene.poses["view_b"],
                                   scene.poses[name], cam0.K, cam0.width, cam0.height)
            with torch.no_grad():
                pred = render(g, cam, backend=backend).rgb.clamp(0, 1)
            target = resize_image(img, (cam.width, cam.height))
            mids[name] = {"psnr": M.psnr(pred, target), "ssim": M.ssim(pred, target)}
        out["mid_frames"] = mids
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
    for key in ("view_a", "view_b"):
        cam = state.cameras[key]
        with torch.no_grad():
            pred = render(g, cam, backend=backend).rgb.clamp(0, 1)
        out[f"psnr_{key}"] = M.psnr(pred, resize_image(getattr(state, key), (cam.width, cam.height)))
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
    """Views A and B alone through the coarse stage (the paper's "no anchor" ablation)."""
    state = pipe.load_state("coarse")
    return coarse_stage.run(state, pipe.priors, cfg, Emitter("coarse"), use_anchor=False)


def _layouts(pipe: Pipeline, bridge: SceneState, coarse: SceneState, scene: SceneData, cfg: Config,
             log: Callable[[str], None]) -> dict[str, Any]:
    """The candidates' layouts against the dataset; when another candidate's layout is
    nearer the truth than the judge's pick, the coarse stage run with that one too."""
    frames = bridge.reports.get("bridge", {}).get("frames", {})
    rows = layout_table(bridge.layouts, bridge.scores, scene.poses.get("view_a"), scene.poses.get("view_b"))
    out: dict[str, Any] = {"layouts": rows, "frame_confident": bool(frames.get("frame_confident")),
                           "frames": frames.get("frames", {}), "judge_pick": bridge.anchor_index}
    best = best_candidate(rows)
    out["best_candidate"] = best
    if best is None or best == bridge.anchor_index or not scene.poses:
        out["best candidate"] = {"same_as_judge": True}
        return out
    log(f"  {scene.name}: coarse stage with the best candidate ({best})")
    state = pipe.load_state("coarse")
    state.anchor_index = best
    state.seed = stage_seed(pipe.session.seed, "coarse")
    out["best candidate"] = scene_metrics(coarse_stage.run(state, pipe.priors, cfg, Emitter("coarse")), scene, cfg)
    return out


def evaluate_layouts(scene: SceneData, store: SessionStore, cfg: Config, *, seed: int = 0,
                     log: Callable[[str], None] = print) -> dict[str, Any]:
    """The bridge stage alone: each candidate's layout against the dataset (seconds a scene)."""
    spec = lambda key, path: InputSpec(path, scene.K.get(key))  # noqa: E731
    session = store.create(spec("view_a", scene.view_a), spec("view_b", scene.view_b), cfg, seed=seed)
    t = time.perf_counter()
    log(f"  {scene.name}: bridge")
    bridge = Pipeline(session).run_stage("bridge")
    frames = bridge.reports.get("bridge", {}).get("frames", {})
    rows = layout_table(bridge.layouts, bridge.scores, scene.poses.get("view_a"), scene.poses.get("view_b"))
    return {"scene": scene.name, "session": session.id, "timings_s": {"bridge": round(time.perf_counter() - t, 2)},
            "layouts": rows, "frame_confident": bool(frames.get("frame_confident")), "frames": frames.get("frames", {}),
            "judge_pick": bridge.anchor_index, "best_candidate": best_candidate(rows),
            "has_intrinsics": bool(scene.K)}


def evaluate_scene(scene: SceneData, store: SessionStore, cfg: Config, *, seed: int = 0,
                   log: Callable[[str], None] = print) -> dict[str, Any]:
    """Run the pipeline on one scene and measure the full result and the baselines."""
    spec = lambda key, path: InputSpec(path, scene.K.get(key))  # noqa: E731
    session = store.create(spec("view_a", scene.view_a), spec("view_b", scene.view_b), cfg, seed=seed)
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
                              "prompt": final.prompt, "anchor_index": final.anchor_index,
                              "has_poses": bool(scene.poses), "has_intrinsics": bool(scene.K)}
    t = time.perf_counter()
    path = trajectory(final.cameras["view_a"], final.cameras["view_b"], PATH_POSES)
    result["full"] = scene_metrics(final, scene, cfg, path)
    result["coarse only"] = scene_metrics(states["coarse"], scene, cfg, path)
    result["after_stage"] = {name: stage_metrics(states[name], path[::5], cfg) for name in GAUSSIAN_STAGES}
    result["observed_colour_change"] = observed_colour_change(states["coarse"].gaussians, final.gaussians)
    result["export"] = export_metrics(session, final, cfg)
    expand_share = timings["expand"] / timings["pipeline"] if timings["pipeline"] else float("nan")
    result["expand_share"] = {"of_wall": round(expand_share, 4),
                              "of_coarse": round(timings["expand"] / timings["coarse"], 3) if timings["coarse"] else None}
    result.update(_layouts(pipe, states["bridge"], states["coarse"], scene, cfg, log))
    log(f"  {scene.name}: no-anchor baseline")
    na = _no_anchor(pipe, cfg)
    result["no anchor"] = scene_metrics(na, scene, cfg) if not na.reports["coarse"]["failed"] else \
        {"failed": True, "failures": na.reports["coarse"]["failures"]}
    result["timings_s"]["metrics"] = round(time.perf_counter() - t, 2)
    result["_states"] = {"final": final, "coarse": states["coarse"], "path": path}
    return result


def export_metrics(session, final: SceneState, cfg: Config) -> dict[str, Any]:
    """The exported scene as another program reads it (plyfile, cameras.json as written):
    PSNR at the photos' views against the photos at the scene's size, and how many splats
    that are not a photo's own still show there over the photo guard's bound."""
    from ..export import export_scene
    from ..stages.common import photo_cameras
    from ..stages.photo_guard import photo_intrusions
    from ..io.ply import read_ply
    from .export_check import photo_views_as_others_see_them

    paths = export_scene(session, session.path / "exports")
    out: dict[str, Any] = {}
    for key, (name, rgb) in zip(("view_a", "view_b"), photo_views_as_others_see_them(paths["ply"], paths["cameras"])):
        cam = final.cameras[key]
        out[f"psnr_{key}"] = M.psnr(rgb, resize_image(getattr(final, key), (cam.width, cam.height)))
    if cfg.photo_guard is not None:
        g = read_ply(paths["ply"])
        out["intruding_splats"] = int(photo_intrusions(g, photo_cameras(final), cfg.photo_guard, cfg.render_backend).sum())
    return out


def finite_mean(values: list[float]) -> float:
    vals = [v for v in values if isinstance(v, (int, float)) and math.isfinite(v)]
    return float(np.mean(vals)) if vals else float("nan")
