"""What the app does, in plain Python over glados sessions (no Gradio, no viser).

The UI module turns these calls into panels and events; tests can drive them directly.
"""

from __future__ import annotations

import datetime as _dt
import threading
from collections import OrderedDict
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import torch

from glados.camera import Camera, interpolate
from glados.settings.files import load_config
from glados.export import export_scene, latest_gaussians_path, zip_folder, zip_session
from glados.io.atomic import atomic_write_text
from glados.io.pixels import to_uint8
from glados.io.ply import read_ply
from glados.pipeline import Pipeline
from glados.render import render
from glados.sessions.retention import folder_bytes
from glados.sessions.store import BUILD_REQUEST, InputSpec, Session, SessionError, SessionFull, SessionStore, StageStatus
from glados.stages import STAGES
from glados.tour import anchor_key, tour_path, view_order

from .jobs import BuildJob, BuildProgress, JobRegistry, QueueFull
from .viewer_data import median_depth

__all__ = ["Workflow", "CameraRig", "BuildProgress", "QueueFull", "EXAMPLES"]  # BuildProgress, QueueFull: from .jobs

EXAMPLES = Path(__file__).resolve().parents[1] / "static" / "examples"
PATH_POSES = 200  # the evaluation's path between the photos, drawn in the viewer
BUILD_STAGES = STAGES[1:]  # what "Build scene" runs: every stage after the bridge
SCENE_CACHE_SIZE = 8  # scenes of the most recently viewed sessions kept in memory


def _layouts(layouts, n: int) -> list[dict | None] | None:
    """The bridge's layouts, one per candidate (a short or malformed list padded with None)."""
    if not isinstance(layouts, list):
        return None
    return [lay if isinstance(lay, dict) else None for lay in (layouts + [None] * n)[:n]]


@dataclass
class CameraRig:
    """The cameras the viewer draws: the photos' and the anchor's (with their images), the
    expansion views, the path between the photos, and how far in front of view A the scene
    is (the point the viewer orbits around)."""

    main: dict[str, tuple[Camera, np.ndarray | None]]
    views: list[Camera]
    path: list[Camera]
    target_distance: float


class Workflow:
    def __init__(self, store: SessionStore, preset: str = "cpu", overrides: list[str] | None = None,
                 priors: list[str] | None = None, queue_size: int | None = None, workers=None,
                 max_session_mb: float | None = None):
        from glados.workers import EmbeddedWorkers

        self.store = store
        # a session over this is refused more writes (regenerations, fills, exports)
        self.max_session_bytes = int(max_session_mb * 1e6) if max_session_mb else None
        self.workers = workers if workers is not None else EmbeddedWorkers()  # where builds run
        self.preset = preset
        self.overrides = overrides or []
        self.prior_specs = priors or []
        self._priors = None
        self._priors_lock = threading.Lock()
        self._scenes: OrderedDict[str, tuple] = OrderedDict()  # session id -> (file key, gaussians, cameras)
        self._scenes_lock = threading.Lock()
        # builds run there, not in the page that asked for them
        self.jobs = JobRegistry(max_waiting=queue_size, concurrency=self.workers.concurrency,
                                local=self.workers.local)

    # --- priors are shared by every session of the process (models load once) --------------
    @property
    def config(self):
        return load_config(self.preset, None, self.overrides, self.prior_specs)

    def priors(self):
        with self._priors_lock:
            if self._priors is None:
                from glados.priors import build_priors

                self._priors = build_priors(self.config)
            return self._priors

    def pipeline(self, session: Session, on_event=None) -> Pipeline:
        return Pipeline(session, priors=self.priors(), on_event=on_event)

    # --- sessions ----------------------------------------------------------------------------
    def create(self, *paths: str | Path) -> Session:
        """A new session from 2 to 8 uploads in the tour's order (raises ImageInputError with a
        readable message)."""
        return self.store.create([InputSpec(Path(p)) for p in paths], self.config)

    def open(self, session_id: str) -> Session:
        return self.store.open(session_id)

    def _room(self, s: Session) -> Session:
        """``s``, unless its folder is over the bound for one session (raises SessionFull)."""
        if self.max_session_bytes is not None and (used := folder_bytes(s.path)) > self.max_session_bytes:
            raise SessionFull(f"this session holds {used / 1e6:.0f} MB, over the {self.max_session_bytes / 1e6:.0f} MB "
                              "this server keeps for one: download what you need and start a new session")
        return s

    def summary(self, session_id: str) -> dict[str, Any]:
        s = self.open(session_id)
        return {"id": s.id, "stages": {n: s.status(n) for n in STAGES},
                "inputs": [s.manifest["inputs"][k]["original_name"] for k in s.photo_keys],
                "notes": {k: s.manifest["inputs"][k]["transforms"] for k in s.photo_keys}}

    def working_images(self, session_id: str) -> list[np.ndarray]:
        """The working copies of the photos, in the tour's order."""
        s = self.open(session_id)
        return [to_uint8(s.input_image(k)) for k in s.photo_keys]

    # --- stage 1 -------------------------------------------------------------------------------
    def generate(self, session_id: str, prompt: str | None = None, new_seed: bool = False, link: int = 0):
        """Run the bridge (with the user's prompt for ``link`` if it was edited; a new seed for
        that link if asked); that link's candidates and scores. The other links' candidates
        come out as they were (each draws from its own seed)."""
        s = self._room(self.open(session_id))
        pipe = self.pipeline(s)
        with s.locked():
            if prompt is not None and prompt.strip() and s.status("bridge") == StageStatus.DONE:
                # the prompt the bridge used (the user's when one was set): only its output, not the scene
                links = s.read_output("bridge", "links") or []
                current = links[link].prompt if link < len(links) else None
                if prompt.strip() != (current or "").strip():
                    s.set_choice("prompt", prompt.strip(), link=link)
            elif prompt is not None and prompt.strip() and s.status("bridge") != StageStatus.DONE:
                s.set_choice("prompt", prompt.strip(), link=link)
            if new_seed:
                s.set_choice("bridge_seed", int(s.link_choice(link, "bridge_seed", 0) or 0) + 1, link=link)
        with self.jobs.worker_lock:  # never beside a build
            state = pipe.run_stage("bridge")
        return self.candidates(session_id, link) if state else None

    def n_links(self, session_id: str) -> int:
        return self.open(session_id).n_photos - 1

    def candidates(self, session_id: str, link: int = 0) -> dict[str, Any] | None:
        """Link ``link``'s candidates, scores, the judge's pick and the chosen anchor."""
        s = self.open(session_id)
        if s.status("bridge") != StageStatus.DONE:
            return None
        links = s.read_output("bridge", "links") or []
        if not 0 <= link < len(links):
            raise SessionError(f"link must be an index from 0 to {len(links) - 1}")
        out = links[link]
        if out.overlap is not None:  # the photos overlap: no candidates, nothing to pick
            return {"link": link, "images": [], "scores": [], "judge_pick": None, "anchor": None,
                    "prompt": s.link_choice(link, "prompt") or out.prompt, "layouts": None, "overlap": out.overlap}
        return {
            "link": link,
            "images": [to_uint8(c) for c in out.candidates],
            "scores": out.scores,
            "judge_pick": int(out.anchor_index),
            "anchor": s.chosen_anchor(link, int(out.anchor_index)),
            "prompt": s.link_choice(link, "prompt") or out.prompt,
            # where each candidate places the link's second photo (one dict per candidate); None
            # for sessions made before the bridge recorded layouts
            "layouts": _layouts(out.layouts, len(out.candidates)),
        }

    def choose(self, session_id: str, index: int, link: int = 0) -> int:
        s = self.open(session_id)
        with s.locked():
            s.set_choice("anchor", int(index), link=int(link))
        return int(index)

    # --- stages 2-4 --------------------------------------------------------------------------------
    def stage_fractions(self, session_id: str) -> dict[str, float]:
        """How far each build stage is, as the session's manifest says (done: 1)."""
        s = self.open(session_id)
        return {n: (1.0 if s.status(n) == StageStatus.DONE else 0.0) for n in BUILD_STAGES}

    def enqueue(self, session_id: str) -> BuildJob:
        """The session's build of every stage after the bridge that is not done, queued (or
        the one that already waits or runs); pages follow it with ``job.follow()``, and it
        runs on when they stop listening. Its request stays in the session's folder until it
        ends, so a restart takes it on again (raises QueueFull when the queue is full)."""
        s = self.open(session_id)
        request = s.path / BUILD_REQUEST
        if not request.exists():
            atomic_write_text(request, _dt.datetime.now(_dt.timezone.utc).isoformat() + "\n")

        def work(on_event) -> None:  # only a build that starts makes a pipeline
            try:
                self.workers.run_build(self.store.root, session_id, on_event, priors=self.priors())
            except Exception:  # a failed build ended too: it is not retried at every restart
                request.unlink(missing_ok=True)
                raise
            request.unlink(missing_ok=True)  # (a process that dies mid-build leaves it)

        try:
            return self.jobs.start(session_id, self.stage_fractions(session_id), work)
        except QueueFull:
            if self.jobs.running(session_id) is None:
                request.unlink(missing_ok=True)
            raise

    def resume_requested_builds(self) -> list[str]:
        """Queue again the builds this sessions folder says were waiting or running when the
        server stopped, oldest request first; the ids queued."""
        requests = []
        for path in self.store.root.glob(f"*/{BUILD_REQUEST}"):
            try:
                requests.append((path.read_text().strip(), path.parent.name))
            except OSError:
                continue
        queued = []
        for _, sid in sorted(requests):
            if not self.store.exists(sid) or self.open(sid).status("bridge") != StageStatus.DONE:
                (self.store.root / sid / BUILD_REQUEST).unlink(missing_ok=True)
                continue
            try:
                self.enqueue(sid)
            except QueueFull:
                break  # the rest keep their requests for the next start
            queued.append(sid)
        return queued

    def follow(self, session_id: str) -> Iterator[BuildProgress]:
        """The running build of the session from where it is now (nothing when none runs)."""
        job = self.jobs.running(session_id)
        if job is not None:
            yield from job.follow()

    def building(self, session_id: str) -> bool:
        return self.jobs.running(session_id) is not None

    def scene(self, session_id: str):
        """The newest finished scene and the cameras of its session (None before coarse).

        One capture asks for it three times and the viewer once more: the PLY is read once per
        change of the file and shared, so callers must not modify what they get.
        """
        s = self.open(session_id)
        if s.status("coarse") != StageStatus.DONE:
            return None, None
        path, _ = latest_gaussians_path(s)
        # a new run of any stage is a new folder, and a re-run coarse stage makes the later
        # ones stale, so the file (and its stamp) names the scene and the cameras both
        key = (str(path), path.stat().st_mtime_ns)
        with self._scenes_lock:
            hit = self._scenes.get(session_id)
            if hit is not None and hit[0] == key:
                self._scenes.move_to_end(session_id)
                return hit[1], hit[2]
        g, cams = read_ply(path), s.read_output("coarse", "cameras")
        with self._scenes_lock:
            self._scenes[session_id] = (key, g, cams)
            while len(self._scenes) > SCENE_CACHE_SIZE:
                self._scenes.popitem(last=False)
        return g, cams

    def camera_rig(self, session_id: str) -> CameraRig | None:
        """Where the photos, the anchors and the expansion views were taken, and the path
        through every photo, for the viewer (None before the coarse stage has cameras)."""
        g, cams = self.scene(session_id)
        s = self.open(session_id)
        keys = s.photo_keys
        if cams is None or not set(keys) <= set(cams):
            return None
        images = dict(zip(keys, self.working_images(session_id)))
        links = s.read_output("bridge", "links") if s.status("bridge") == StageStatus.DONE else None
        for link, ln in enumerate(links or []):  # each link's chosen anchor (read once for all)
            index = s.chosen_anchor(link, ln.anchor_index)
            if anchor_key(link) in cams and ln.candidates and index is not None:
                images[anchor_key(link)] = to_uint8(ln.candidates[index])
        main = {k: (cams[k], images.get(k)) for k in view_order(len(keys)) if k in cams}
        views = []
        if s.status("expand") == StageStatus.DONE:
            report = (s.read_output("expand", "reports") or {}).get("expand", {})
            views = [Camera.from_dict(f["camera"]) for f in report.get("generated_frames", [])]
        photos = [cams[k] for k in keys]
        target = median_depth(g, photos[0]) if g is not None else 1.0
        return CameraRig(main=main, views=views, path=tour_path(photos, PATH_POSES).cameras, target_distance=target)

    def path_camera(self, session_id: str, t: float) -> Camera:
        """The camera a fraction ``t`` of the way along the tour, from the first photo to the
        last (each link an equal share)."""
        _, cams = self.scene(session_id)
        photos = [cams[k] for k in self.open(session_id).photo_keys]
        x = float(np.clip(t, 0.0, 1.0)) * (len(photos) - 1)
        link = min(int(x), len(photos) - 2)
        return interpolate(photos[link], photos[link + 1], x - link)

    def render_view(self, session_id: str, camera: Camera, background=(0.0, 0.0, 0.0)) -> np.ndarray:
        g, _ = self.scene(session_id)
        with torch.no_grad():
            return to_uint8(render(g, camera, torch.tensor(background, dtype=torch.float32)).rgb)

    def fill(self, session_id: str, camera: Camera, mask: np.ndarray):
        s = self._room(self.open(session_id))
        with self.jobs.worker_lock:  # never beside a build
            state = self.pipeline(s).fill_user_mask(camera, mask)
        return state.gaussians, state.reports.get("refine", {}).get("user_masks", [])[-1:]

    def export(self, session_id: str, video: bool = False) -> dict[str, Path]:
        s = self._room(self.open(session_id))
        out = s.path / "exports"
        with self.jobs.worker_lock if video else nullcontext():  # 200 poses to render: never beside a build
            paths = export_scene(s, out, video=video)
        paths.pop("stage", None)
        if not video:
            paths["zip"] = zip_session(s, out / f"glados-session-{s.id}.zip")
        return paths

    def name_photos(self, session_id: str, names: list[str]) -> list[str]:
        """The photos' names on the tour page (one per photo, in the tour's order)."""
        from glados.sessions.publishing import set_photo_names

        s = self._room(self.open(session_id))
        with s.locked():
            return set_photo_names(s, names)

    def annotate(self, session_id: str, label: str, point) -> list:
        """Add a labelled point of the scene for the tour page; every annotation of the session."""
        from glados.sessions.publishing import add_annotation, annotations

        s = self._room(self.open(session_id))
        with s.locked():
            add_annotation(s, label, point)
        return annotations(s)

    def web_page(self, session_id: str) -> tuple[Path, str]:
        """The tour page of the scene as a zip to publish, and what to say of it (the page
        loads a .ply, larger, where splat-transform is not installed)."""
        s = self._room(self.open(session_id))
        out = s.path / "exports"
        with self.jobs.worker_lock:  # compressing the scene takes a CPU for a while on a large one
            paths = export_scene(s, out, web=out / "web")
        archive = zip_folder(paths["web"], out / f"glados-tour-{s.id}.zip", f"glados-tour-{s.id}")
        scene = paths["web_scene"].name
        return archive, scene if scene == "scene.sog" else f"{scene} (splat-transform is not installed)"
