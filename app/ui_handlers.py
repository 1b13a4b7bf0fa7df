"""The page's event handlers, grouped by the panel whose controls call them.

No pipeline logic lives here: every handler calls the Workflow (sessions and pipeline) and turns
its answers into components. Every handler takes the session id explicitly, so the named API
endpoints work for gradio_client as they do for the page.

Every handler a visitor or a client reaches with a value is ``guarded`` (app/errors.py): what it
refuses reaches the visitor in words, without the server's paths; so handlers raise the
workflow's errors and check what a client sends. Gradio reads a handler's name (the endpoint's
api_name), parameters and type hints (``gr.Request``, ``gr.SelectData``) through the guard.
"""

from __future__ import annotations

import json

import gradio as gr
import numpy as np

from glados.sessions.store import InvalidSessionId, SessionError, StageStatus

from .errors import BadRequest, camera_from_json, guarded, path_position as _position, visitor_message, whole_number
from .layout_map import layout_reading
from .page_files import page_file
from .ui_text import (bars, building_status, gallery_items, layouts_of, link_choices, moved, score_table, status_of,
                      tour_items)
from .viewer import ViewerPool
from .viewer_data import VIEWER_BACKGROUND, long_side_size
from .viewer_proxy import VIEWER_PREFIX
from .workflow import EXAMPLES, Workflow

__all__ = ["Handlers"]

EXAMPLE = EXAMPLES / "tum_office_desk"
CAPTURE_LONG_SIDE = 512  # painting needs room; the viewer's canvas sets the aspect


class Handlers:
    """The handlers of one page, on one workflow and one pool of viewers (one viewer per tab)."""

    def __init__(self, workflow: Workflow, pool: ViewerPool):
        self.workflow, self.pool = workflow, pool

    # --- shared: this tab's viewer, the session a request names --------------------------------
    def viewer_html(self, request: gr.Request | None) -> str:
        if request is None:
            return ""
        viewer = self.pool.get(request.session_hash)
        # through the app's own origin (app/viewer_proxy.py): the viser port is not reachable
        return (f'<iframe id="viser-frame" src="{VIEWER_PREFIX}/{viewer.token}/?hideViserLogo" '
                f'style="width:100%;height:480px;border:0" allow="fullscreen"></iframe>')

    def push(self, sid: str, request: gr.Request | None, gaussians=None, home=None) -> None:
        viewer = self.pool.existing(request.session_hash) if request is not None else None
        if viewer is None:
            return
        if gaussians is None:
            gaussians, cams = self.workflow.scene(sid)
            if gaussians is None:
                return
            viewer.show(gaussians, cams["view_0"])
        else:
            viewer.show(gaussians, home)
        rig = self.workflow.camera_rig(sid)  # None until the coarse stage has placed the cameras
        if rig is not None:
            viewer.show_cameras(rig)

    def _need(self, sid: str) -> str:
        if not sid:
            raise gr.Error("Start a session first: upload two photos (or use the example).", print_exception=False)
        self.workflow.open(sid)  # an unknown or malformed id is refused here, before anything else is read
        return sid

    def release(self, request: gr.Request):
        self.pool.release(request.session_hash)

    # --- the page opening: a session's link (?session=ID) -----------------------------------------
    @guarded
    def on_load(self, recent: list, request: gr.Request):
        workflow = self.workflow
        sid = (request.query_params.get("session") or "").strip()
        html = self.viewer_html(request)
        choices = [r for r in (recent or []) if isinstance(r, str)]
        if not sid:
            # Leave the session, status and uploads alone: a visitor may have started one meanwhile
            skip = gr.skip()
            return (skip, html, skip, skip, skip, skip, skip, skip, gr.Dropdown(choices=choices), skip, skip, skip)
        try:
            workflow.open(sid)
        except (InvalidSessionId, SessionError) as exc:
            said = f"Could not open the session of this link. {visitor_message(exc)}"
            return ("", html, said, None, None, "", [], "", gr.Dropdown(choices=choices), bars({}), gr.skip(),
                    gr.skip())
        photos = [page_file(x) for x in workflow.working_images(sid)]
        cands = workflow.candidates(sid)
        self.push(sid, request)
        # a running build's bars come from following it (follow_build); the rest as the manifest says
        shown = gr.skip() if workflow.building(sid) else bars(workflow.stage_fractions(sid))
        return (sid, html, status_of(workflow, sid), photos[0], photos[-1], cands["prompt"] if cands else "",
                gallery_items(cands) if cands else [], score_table(cands) if cands else "",
                gr.Dropdown(choices=choices), shown, gr.Dropdown(choices=link_choices(len(photos)), value=0),
                tour_items(photos) if len(photos) > 2 else gr.skip())

    # --- 1 · Photos: a session of two photos, or a tour ----------------------------------------
    def _started(self, session, recent: list):
        photos = [page_file(x) for x in self.workflow.working_images(session.id)]
        recent = [session.id] + [r for r in (recent or []) if r != session.id][:9]
        return (session.id, status_of(self.workflow, session.id), photos[0], photos[-1], "", [], "", recent,
                gr.Dropdown(choices=recent, value=None), gr.Dropdown(choices=link_choices(len(photos)), value=0),
                tour_items(photos) if len(photos) > 2 else gr.skip())

    @guarded
    def create_session(self, path_a: str | None, path_b: str | None, recent: list):
        if not path_a or not path_b:
            raise gr.Error("Upload both photos first (view A and view B).", print_exception=False)
        return self.create_tour([path_a, path_b], recent)

    @guarded
    def create_tour(self, paths: list | None, recent: list):
        """A session of 2 to 8 photos, in the order given (the tour's)."""
        paths = [str(p) for p in (paths or [])]
        if len(paths) < 2:
            raise gr.Error("A tour needs at least two photos: upload them, then order them.", print_exception=False)
        return self._started(self.workflow.create(*paths), recent)

    @guarded
    def use_example(self, recent: list):
        return self.create_session(str(EXAMPLE / "view_a.jpg"), str(EXAMPLE / "view_b.jpg"), recent)

    @staticmethod
    def add_tour_photos(files: list | None):
        paths = [str(f) for f in (files or [])]
        return paths, tour_items(paths), None

    @staticmethod
    def pick_tour_photo(evt: gr.SelectData):
        return evt.index

    @staticmethod
    def move_tour_photo(paths: list, index: int | None, step: int):
        paths, index = moved(paths or [], index, step)
        return paths, gr.Gallery(value=tour_items(paths), selected_index=index), index

    # --- 2 · Anchors: the candidates of each link, and the pick ----------------------------------
    @guarded
    def generate_anchors(self, sid: str, prompt: str, link: int = 0, new_seed: bool = False):
        cands = self.workflow.generate(self._need(sid), prompt, new_seed=new_seed,
                                       link=whole_number(link or 0, "the link"))
        return gallery_items(cands), score_table(cands), cands["prompt"], status_of(self.workflow, sid)

    @guarded
    def regenerate(self, sid: str, prompt: str, link: int = 0):
        return self.generate_anchors(sid, prompt, link, new_seed=True)

    @guarded
    def show_link(self, sid: str, link: int):
        """The picked link's candidates, scores and prompt (nothing yet before the bridge ran)."""
        cands = self.workflow.candidates(sid, whole_number(link or 0, "the link")) if sid else None
        if cands is None:
            return gr.skip(), gr.skip(), gr.skip()
        return gallery_items(cands), score_table(cands), cands["prompt"]

    @guarded
    def choose_anchor(self, sid: str, index: int, link: int = 0) -> tuple[str, str]:
        """Pick anchor candidate ``index`` of link ``link``; returns the score table and the status."""
        workflow = self.workflow
        sid = self._need(sid)
        link = whole_number(link or 0, "the link (0 for photo 1 → photo 2, 1 for the next, ...)")
        index = whole_number(index, "the anchor (its place among the candidates, from 0)")
        workflow.choose(sid, index, link)
        cands = workflow.candidates(sid, link)
        lay = layouts_of(cands)[index]
        where = f" ({layout_reading(lay)})" if lay is not None else ""
        of = f" for photo {link + 1} → photo {link + 2}" if workflow.n_links(sid) > 1 else ""
        return score_table(cands), f"Anchor {index} picked{where}{of}. " + status_of(workflow, sid)

    @guarded
    def select_anchor(self, sid: str, link: int, evt: gr.SelectData):
        return self.choose_anchor(sid, evt.index, link)

    # --- 3 · Scene: the build, followed; the provenance colours --------------------------------
    def _stream(self, sid: str, request: gr.Request | None, updates):
        """A build's updates as (bars, preview, status), its splats pushed to this tab's viewer."""
        last = None
        for p in updates:
            if p.gaussians is not None:  # from the first splats on, the viewer starts at view A
                self.push(sid, request, p.gaussians, p.home)
            if p.preview is not None:
                last = page_file(p.preview)
            yield (bars(p.fractions, p.message), last if last is not None else gr.skip(),
                   status_of(self.workflow, sid) if p.done or p.error else building_status(sid, p.message, p.ahead))
            if p.error:
                raise gr.Error(f"The build stopped: {p.error}", print_exception=False)
        self.push(sid, request)

    @guarded
    def build_scene(self, sid: str, request: gr.Request):
        sid = self._need(sid)
        s = self.workflow.open(sid)
        if s.status("bridge") != StageStatus.DONE:
            raise gr.Error("Generate the anchors first (stage 1).", print_exception=False)
        yield from self._stream(sid, request, self.workflow.enqueue(sid).follow())

    @guarded
    def follow_build(self, sid: str, request: gr.Request):
        """A page opened on a session whose build runs follows it to the end (a reload, a
        second tab, the recent-sessions list)."""
        if not sid:
            yield gr.skip(), gr.skip(), gr.skip()
            return
        if not self.workflow.building(sid):  # (also a build that ended since the page loaded)
            yield bars(self.workflow.stage_fractions(sid)), gr.skip(), status_of(self.workflow, sid)
            return
        yield from self._stream(sid, request, self.workflow.follow(sid))

    @guarded
    def toggle_provenance(self, sid: str, on: bool, request: gr.Request):
        viewer = self.pool.existing(request.session_hash) if request is not None else None
        if viewer is not None:
            viewer.colour_by_provenance(on)
        legend = ("Blue: observed in the photos · amber: anchor · pink: generated" if on else "True colours")
        return legend

    # --- 4 · Holes: capture a view, paint, fill ------------------------------------------------
    @guarded
    def capture_view(self, sid: str, path_position: float, request: gr.Request):
        workflow = self.workflow
        sid, path_position = self._need(sid), _position(path_position)
        g, cams = workflow.scene(sid)
        if g is None:
            raise gr.Error("Build the scene first: there is nothing to look at yet.", print_exception=False)
        viewer = self.pool.existing(request.session_hash) if request is not None else None
        cam = viewer.camera(CAPTURE_LONG_SIDE) if (viewer is not None and path_position < 0) else None
        if cam is None:  # no browser camera: a pose of the path, in view A's shape
            ref = cams["view_0"]
            size = long_side_size(ref.width / ref.height, CAPTURE_LONG_SIDE)
            cam = workflow.path_camera(sid, 0.5 if path_position < 0 else path_position).resized(*size)
        # on the viewer's own background, so the holes look as they did in the viewer
        image = workflow.render_view(sid, cam, VIEWER_BACKGROUND)
        rgba = np.concatenate([image, np.full(image.shape[:2] + (1,), 255, np.uint8)], -1)
        editor = {"background": rgba, "layers": [], "composite": rgba}
        return editor, json.dumps(cam.to_dict()), "Paint over what should be filled, then press Fill."

    @guarded
    def fill_mask(self, sid: str, editor: dict, camera_json: str, request: gr.Request):
        sid = self._need(sid)
        if not camera_json:
            raise gr.Error("Capture a view first.", print_exception=False)
        cam = camera_from_json(camera_json)
        layers = (editor or {}).get("layers") or []
        if not layers:
            raise gr.Error("Nothing is painted: brush over the holes to fill.", print_exception=False)
        mask = np.zeros((cam.height, cam.width), bool)
        for layer in layers:
            arr = np.asarray(layer)
            if arr.ndim == 3 and arr.shape[2] == 4:
                m = arr[..., 3] > 0
                if m.shape != mask.shape:
                    import cv2

                    m = cv2.resize(m.astype(np.uint8), (cam.width, cam.height), interpolation=cv2.INTER_NEAREST) > 0
                mask |= m
        if not mask.any():
            raise gr.Error("Nothing is painted: brush over the holes to fill.", print_exception=False)
        try:
            g, info = self.workflow.fill(sid, cam, mask)
        except ValueError as exc:  # what the fit cannot use; the refusals the app knows go through as they are
            if visitor_message(exc) is not None:
                raise
            raise BadRequest(f"this view cannot be filled: {exc}") from None
        self.push(sid, request, g)
        after = page_file(self.workflow.render_view(sid, cam, VIEWER_BACKGROUND))
        added = info[0]["added"] if info else 0
        return f"Filled: {added} new Gaussians where you painted. " + status_of(self.workflow, sid), after

    # --- 5 · Export: the files, the path video, the tour page ------------------------------------
    @guarded
    def export(self, sid: str):
        paths = self.workflow.export(self._need(sid))
        files = [str(paths[k]) for k in ("ply", "splat", "cameras", "zip") if k in paths]
        return files, gr.DownloadButton(value=str(paths["ply"]), interactive=True), \
            "Exported: scene.ply (INRIA 3DGS layout), scene.splat, cameras.json and a zip of the session."

    @guarded
    def path_video(self, sid: str):
        paths = self.workflow.export(self._need(sid), video=True)
        return str(paths["video"]), "Rendered the path through the photos (200 poses from each to the next)."

    @guarded
    def web_page(self, sid: str, names: str = ""):
        from glados.sessions.publishing import parse_names

        sid = self._need(sid)
        if (names or "").strip():
            self.workflow.name_photos(sid, parse_names(names))
        archive, scene = self.workflow.web_page(sid)
        return [str(archive)], (f"Tour page: {archive.name}, a folder to put on any web server (index.html, "
                                f"{scene}, the cameras, the path, the plan and the Spark viewer). It starts at the "
                                "first photo. To show it in your listing, paste the snippet below into its page."), \
            embed_snippet(archive.stem)

    @guarded
    def add_annotation(self, sid: str, label: str, request: gr.Request):
        """Wait for the author's click in the 3D view and label the scene's point there."""
        sid = self._need(sid)
        if not (label or "").strip():
            raise gr.Error("Type the annotation's label first, then press the button and click its point in the 3D view.",
                           print_exception=False)
        viewer = self.pool.existing(request.session_hash) if request is not None else None
        if viewer is None or viewer.last is None:
            raise gr.Error("Build the scene first: an annotation is a point of it, clicked in the 3D view.",
                           print_exception=False)
        point = viewer.pick_point(PICK_SECONDS)
        if point is None:
            raise gr.Error(f"No point of the scene was clicked within {PICK_SECONDS} s (a click on the background "
                           "meets nothing): press the button again and click on the scene.", print_exception=False)
        items = self.workflow.annotate(sid, label, point)
        viewer.show_annotations(items)
        return (f"Annotation \"{items[-1].label}\" added at ({', '.join(f'{v:.2f}' for v in point)}); the tour page "
                f"shows {len(items)}.")


PICK_SECONDS = 120  # how long "Add annotation" waits for the click in the 3D view


def embed_snippet(folder: str) -> str:
    """The iframe a listing site pastes in to show the tour page (once uploaded as ``folder``)."""
    return (f'<iframe src="https://YOUR-SITE/{folder}/index.html" title="3D tour" allow="fullscreen" '
            'style="width: 100%; aspect-ratio: 4 / 3; border: 0;" loading="lazy"></iframe>')
