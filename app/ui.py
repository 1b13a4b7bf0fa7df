"""The Gradio page: the workflow panels, their events and the embedded viser viewer.

No pipeline logic lives here: every handler calls the Workflow (sessions and pipeline)
and turns its answers into components. Every handler takes the session id explicitly,
so the named API endpoints work for gradio_client as they do for the page.
"""

from __future__ import annotations

import json

import gradio as gr
import numpy as np

from glados.session import InvalidSessionId, SessionError, StageStatus

from .errors import BadRequest, camera_from_json, guarded, path_position as _position, visitor_message, whole_number
from .layout_map import layout_reading
from .page_files import page_file
from .ui_text import (bars, building_status, gallery_items, layouts_of, link_choices, moved, score_table, status_of,
                      tour_items)
from .viewer import ViewerPool
from .viewer_data import VIEWER_BACKGROUND, long_side_size
from .viewer_proxy import VIEWER_PREFIX
from .workflow import EXAMPLES, Workflow

__all__ = ["build_ui"]
# Every handler below is guarded (app/errors.py): what it refuses reaches the visitor in words, without
# the server's paths; so handlers raise the workflow's errors and check what a client sends.

EXAMPLE = EXAMPLES / "tum_office_desk"
# "Build scene" brings the scene section (bars, 3D view) to the top: at 1280 x 800 it is then on screen
SCENE_INTO_VIEW = "(sid) => { document.querySelector('#panel-build')?.scrollIntoView({block: 'start'}); return sid; }"
CAPTURE_LONG_SIDE = 512  # painting needs room; the viewer's canvas sets the aspect

UPLOAD_FIRST = ("Upload two photos of one place (they need not overlap), a tour of more in their order, "
                "or use the example.")
URL_JS = """(sid) => { if (sid) { const u = new URL(window.location); u.searchParams.set('session', sid);
 window.history.replaceState(null, '', u); } return []; }"""
OPEN_JS = """(sid) => { if (sid) { const u = new URL(window.location); u.searchParams.set('session', sid);
 window.location.assign(u); } return []; }"""


def build_ui(workflow: Workflow, pool: ViewerPool) -> gr.Blocks:
    def viewer_html(request: gr.Request | None) -> str:
        if request is None:
            return ""
        viewer = pool.get(request.session_hash)
        # through the app's own origin (app/viewer_proxy.py): the viser port is not reachable
        return (f'<iframe id="viser-frame" src="{VIEWER_PREFIX}/{viewer.token}/?hideViserLogo" '
                f'style="width:100%;height:480px;border:0" allow="fullscreen"></iframe>')

    def push(sid: str, request: gr.Request | None, gaussians=None, home=None) -> None:
        viewer = pool.existing(request.session_hash) if request is not None else None
        if viewer is None:
            return
        if gaussians is None:
            gaussians, cams = workflow.scene(sid)
            if gaussians is None:
                return
            viewer.show(gaussians, cams["view_0"])
        else:
            viewer.show(gaussians, home)
        rig = workflow.camera_rig(sid)  # None until the coarse stage has placed the cameras
        if rig is not None:
            viewer.show_cameras(rig)

    # --- handlers ------------------------------------------------------------------------------
    def on_load(recent: list, request: gr.Request):
        sid = (request.query_params.get("session") or "").strip()
        html = viewer_html(request)
        choices = [r for r in (recent or []) if isinstance(r, str)]
        if not sid:
            # Leave the session, status and uploads alone: a visitor may have started one meanwhile
            skip = gr.skip()
            return (skip, html, skip, skip, skip, skip, skip, skip, gr.Dropdown(choices=choices), skip, skip, skip)
        try:
            workflow.open(sid)
        except (InvalidSessionId, SessionError) as exc:
            said = f"Could not open the session of this link. {visitor_message(exc)}"
            return ("", html, said, None, None, "", [], "", gr.Dropdown(choices=choices), bars({}), gr.skip(), gr.skip())
        photos = [page_file(x) for x in workflow.working_images(sid)]
        cands = workflow.candidates(sid)
        push(sid, request)
        # a running build's bars come from following it (follow_build); the rest as the manifest says
        shown = gr.skip() if workflow.building(sid) else bars(workflow.stage_fractions(sid))
        return (sid, html, status_of(workflow, sid), photos[0], photos[-1], cands["prompt"] if cands else "",
                gallery_items(cands) if cands else [], score_table(cands) if cands else "", gr.Dropdown(choices=choices),
                shown, gr.Dropdown(choices=link_choices(len(photos)), value=0),
                tour_items(photos) if len(photos) > 2 else gr.skip())

    def _started(session, recent: list):
        photos = [page_file(x) for x in workflow.working_images(session.id)]
        recent = [session.id] + [r for r in (recent or []) if r != session.id][:9]
        return (session.id, status_of(workflow, session.id), photos[0], photos[-1], "", [], "", recent,
                gr.Dropdown(choices=recent, value=None), gr.Dropdown(choices=link_choices(len(photos)), value=0),
                tour_items(photos) if len(photos) > 2 else gr.skip())

    def create_session(path_a: str | None, path_b: str | None, recent: list):
        if not path_a or not path_b:
            raise gr.Error("Upload both photos first (view A and view B).", print_exception=False)
        return create_tour([path_a, path_b], recent)

    def create_tour(paths: list | None, recent: list):
        """A session of 2 to 8 photos, in the order given (the tour's)."""
        paths = [str(p) for p in (paths or [])]
        if len(paths) < 2:
            raise gr.Error("A tour needs at least two photos: upload them, then order them.", print_exception=False)
        return _started(workflow.create(*paths), recent)

    def use_example(recent: list):
        return create_session(str(EXAMPLE / "view_a.jpg"), str(EXAMPLE / "view_b.jpg"), recent)

    def add_tour_photos(files: list | None):
        paths = [str(f) for f in (files or [])]
        return paths, tour_items(paths), None

    def pick_tour_photo(evt: gr.SelectData):
        return evt.index

    def move_tour_photo(paths: list, index: int | None, step: int):
        paths, index = moved(paths or [], index, step)
        return paths, gr.Gallery(value=tour_items(paths), selected_index=index), index

    def _need(sid: str) -> str:
        if not sid:
            raise gr.Error("Start a session first: upload two photos (or use the example).", print_exception=False)
        workflow.open(sid)  # an unknown or malformed id is refused here, before anything else is read
        return sid

    def generate_anchors(sid: str, prompt: str, link: int = 0, new_seed: bool = False):
        cands = workflow.generate(_need(sid), prompt, new_seed=new_seed, link=whole_number(link or 0, "the link"))
        return gallery_items(cands), score_table(cands), cands["prompt"], status_of(workflow, sid)

    def regenerate(sid: str, prompt: str, link: int = 0):
        return generate_anchors(sid, prompt, link, new_seed=True)

    def show_link(sid: str, link: int):
        """The picked link's candidates, scores and prompt (nothing yet before the bridge ran)."""
        cands = workflow.candidates(sid, whole_number(link or 0, "the link")) if sid else None
        if cands is None:
            return gr.skip(), gr.skip(), gr.skip()
        return gallery_items(cands), score_table(cands), cands["prompt"]

    def choose_anchor(sid: str, index: int, link: int = 0) -> tuple[str, str]:
        """Pick anchor candidate ``index`` of link ``link``; returns the score table and the status."""
        sid, link = _need(sid), whole_number(link or 0, "the link (0 for photo 1 → photo 2, 1 for the next, ...)")
        index = whole_number(index, "the anchor (its place among the candidates, from 0)")
        workflow.choose(sid, index, link)
        cands = workflow.candidates(sid, link)
        lay = layouts_of(cands)[index]
        where = f" ({layout_reading(lay)})" if lay is not None else ""
        of = f" for photo {link + 1} → photo {link + 2}" if workflow.n_links(sid) > 1 else ""
        return score_table(cands), f"Anchor {index} picked{where}{of}. " + status_of(workflow, sid)

    def select_anchor(sid: str, link: int, evt: gr.SelectData):
        return choose_anchor(sid, evt.index, link)

    def _stream(sid: str, request: gr.Request | None, updates):
        """A build's updates as (bars, preview, status), its splats pushed to this tab's viewer."""
        last = None
        for p in updates:
            if p.gaussians is not None:  # from the first splats on, the viewer starts at view A
                push(sid, request, p.gaussians, p.home)
            if p.preview is not None:
                last = page_file(p.preview)
            yield (bars(p.fractions, p.message), last if last is not None else gr.skip(),
                   status_of(workflow, sid) if p.done or p.error else building_status(sid, p.message, p.ahead))
            if p.error:
                raise gr.Error(f"The build stopped: {p.error}", print_exception=False)
        push(sid, request)

    def build_scene(sid: str, request: gr.Request):
        sid = _need(sid)
        s = workflow.open(sid)
        if s.status("bridge") != StageStatus.DONE:
            raise gr.Error("Generate the anchors first (stage 1).", print_exception=False)
        yield from _stream(sid, request, workflow.enqueue(sid).follow())

    def follow_build(sid: str, request: gr.Request):
        """A page opened on a session whose build runs follows it to the end (a reload, a
        second tab, the recent-sessions list)."""
        if not sid:
            yield gr.skip(), gr.skip(), gr.skip()
            return
        if not workflow.building(sid):  # (also a build that ended since the page loaded)
            yield bars(workflow.stage_fractions(sid)), gr.skip(), status_of(workflow, sid)
            return
        yield from _stream(sid, request, workflow.follow(sid))

    def capture_view(sid: str, path_position: float, request: gr.Request):
        sid, path_position = _need(sid), _position(path_position)
        g, cams = workflow.scene(sid)
        if g is None:
            raise gr.Error("Build the scene first: there is nothing to look at yet.", print_exception=False)
        viewer = pool.existing(request.session_hash) if request is not None else None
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

    def fill_mask(sid: str, editor: dict, camera_json: str, request: gr.Request):
        sid = _need(sid)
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
            g, info = workflow.fill(sid, cam, mask)
        except ValueError as exc:  # what the fit cannot use; the refusals the app knows go through as they are
            if visitor_message(exc) is not None:
                raise
            raise BadRequest(f"this view cannot be filled: {exc}") from None
        push(sid, request, g)
        after = page_file(workflow.render_view(sid, cam, VIEWER_BACKGROUND))
        added = info[0]["added"] if info else 0
        return f"Filled: {added} new Gaussians where you painted. " + status_of(workflow, sid), after

    def toggle_provenance(sid: str, on: bool, request: gr.Request):
        viewer = pool.existing(request.session_hash) if request is not None else None
        if viewer is not None:
            viewer.colour_by_provenance(on)
        legend = ("Blue: observed in the photos · amber: anchor · pink: generated" if on else "True colours")
        return legend

    def export(sid: str):
        paths = workflow.export(_need(sid))
        files = [str(paths[k]) for k in ("ply", "splat", "cameras", "zip") if k in paths]
        return files, gr.DownloadButton(value=str(paths["ply"]), interactive=True), \
            "Exported: scene.ply (INRIA 3DGS layout), scene.splat, cameras.json and a zip of the session."

    def path_video(sid: str):
        paths = workflow.export(_need(sid), video=True)
        return str(paths["video"]), "Rendered the path through the photos (200 poses from each to the next)."

    def web_page(sid: str):
        archive, scene = workflow.web_page(_need(sid))
        return [str(archive)], (f"Tour page: {archive.name}, a folder to put on any web server (index.html, "
                                f"{scene}, the cameras, the path and the Spark viewer). It starts at the first photo.")

    def release(request: gr.Request):
        pool.release(request.session_hash)

    (on_load, create_session, create_tour, use_example, generate_anchors, regenerate, show_link, choose_anchor,
     select_anchor, build_scene, follow_build, capture_view, fill_mask, toggle_provenance, export, path_video,
     web_page) = map(guarded, (on_load, create_session, create_tour, use_example, generate_anchors, regenerate,
                               show_link, choose_anchor, select_anchor, build_scene, follow_build, capture_view,
                               fill_mask, toggle_provenance, export, path_video, web_page))

    # --- layout --------------------------------------------------------------------------------------
    with gr.Blocks(title="GLADOS — generative 3D from disjoint views") as demo:
        session_id = gr.Textbox(visible=False, elem_id="session-id", label="session id")
        # in the page (not shown): the camera of the last capture, for tools that check it
        camera_json = gr.Textbox(elem_id="camera-json", label="captured camera", elem_classes=["machine-readable"])
        path_position = gr.Number(value=-1, visible=False, label="path position (-1: the viewer's camera)")
        recent = gr.BrowserState([], storage_key="glados-recent-sessions")
        gr.Markdown("# GLADOS\nTwo photos of one place that share no pixels in, one 3D Gaussian Splatting "
                    "scene out: it reproduces both photos and fills the space between them.", elem_id="title")
        status = gr.Markdown(UPLOAD_FIRST, elem_id="status")

        with gr.Group(elem_id="panel-inputs"):
            gr.Markdown("### 1 · Photos")
            with gr.Row():
                img_a = gr.Image(type="filepath", label="View A", sources=["upload"], elem_id="view-a", height=240)
                img_b = gr.Image(type="filepath", label="View B", sources=["upload"], elem_id="view-b", height=240)
            with gr.Row():
                start = gr.Button("Start a session", variant="primary", elem_id="start")
                example = gr.Button("Use the example (TUM RGB-D office, CC BY 4.0)", elem_id="example")
            with gr.Accordion("A tour: more than two photos (a home's rooms, in the order you walk them)", open=False,
                              elem_id="tour-panel"):
                tour_files = gr.File(label="Tour photos (2 to 8)", file_count="multiple", file_types=["image"],
                                     type="filepath", elem_id="tour-upload")
                tour_order = gr.Gallery(label="The tour's order (click a photo, then move it)", columns=8, height=160,
                                        allow_preview=False, object_fit="contain", elem_id="tour-order")
                with gr.Row():
                    earlier = gr.Button("◀ Earlier", elem_id="tour-earlier", size="sm")
                    later = gr.Button("Later ▶", elem_id="tour-later", size="sm")
                    start_tour = gr.Button("Start the tour", variant="primary", elem_id="start-tour")
                tour_paths, tour_pick = gr.State([]), gr.State(None)
            with gr.Row():
                recent_dd = gr.Dropdown(label="Your recent sessions", choices=[], elem_id="recent", scale=3)
                open_btn = gr.Button("Open", elem_id="open-recent", scale=1)

        with gr.Group(elem_id="panel-anchors"):
            gr.Markdown("### 2 · Anchors: views that bridge the photos")
            link = gr.Dropdown(choices=link_choices(2), value=0, label="Link: the two photos these anchors bridge",
                               elem_id="link", interactive=True)
            prompt = gr.Textbox(label="Prompt for the space between the photos (edit it, then generate)", lines=2,
                                elem_id="prompt")
            with gr.Row():
                gen = gr.Button("Generate anchors", variant="primary", elem_id="generate")
                regen = gr.Button("Regenerate (new seed)", elem_id="regenerate")
            gallery = gr.Gallery(label="Candidates (click one to pick it)", columns=3, allow_preview=False,
                                 object_fit="contain", height="auto", elem_id="gallery")
            scores = gr.Markdown(elem_id="scores")

        with gr.Group(elem_id="panel-build"):
            gr.Markdown("### 3 · Scene")
            build = gr.Button("Build scene", variant="primary", elem_id="build")
            progress = gr.HTML(bars({}), elem_id="progress")
            with gr.Row():
                with gr.Column(scale=3):  # the 3D view is what the user watches; the preview is a glance
                    viewer = gr.HTML(elem_id="viewer")
                with gr.Column(scale=1, min_width=220):
                    preview = gr.Image(label="Latest preview", interactive=False, elem_id="preview", height=240)
            with gr.Row(equal_height=True):  # the legend says what the toggle's colours mean, beside it
                prov = gr.Checkbox(label="Colour the Gaussians by provenance", elem_id="provenance", scale=1)
                legend = gr.Markdown(elem_id="legend")

        with gr.Group(elem_id="panel-masks"):
            gr.Markdown("### 4 · Holes: paint where the scene should be filled")
            capture = gr.Button("Capture view", elem_id="capture")
            editor = gr.ImageEditor(type="numpy", image_mode="RGBA", sources=(), transforms=(),
                                    brush=gr.Brush(colors=["#ff0055"], color_mode="fixed", default_size=16),
                                    eraser=gr.Eraser(default_size=16), layers=gr.LayerOptions(allow_additional_layers=False),
                                    height=360, elem_id="editor", label="Captured view")
            fill = gr.Button("Fill the painted holes", variant="primary", elem_id="fill")

        with gr.Group(elem_id="panel-export"):
            gr.Markdown("### 5 · Export")
            with gr.Row():
                export_btn = gr.Button("Export", elem_id="export")
                dl_ply = gr.DownloadButton("Download scene.ply", interactive=False, elem_id="download-ply")
                video_btn = gr.Button("Render the path video (mp4)", elem_id="video-button")
                web_btn = gr.Button("Tour page to publish (zip)", elem_id="web-page")
            files = gr.File(label="Downloads", file_count="multiple", elem_id="downloads")
            video = gr.Video(label="The path through the photos", elem_id="path-video")

        gpu = {"concurrency_id": "gpu", "concurrency_limit": 1}
        demo.load(on_load, [recent], [session_id, viewer, status, img_a, img_b, prompt, gallery, scores, recent_dd,
                                      progress, link, tour_order], api_visibility="private").then(
            follow_build, [session_id], [progress, preview, status], api_visibility="private",
            concurrency_limit=None)  # every page may follow; the build itself holds the gpu slot
        outs = [session_id, status, img_a, img_b, prompt, gallery, scores, recent, recent_dd, link, tour_order]
        start.click(create_session, [img_a, img_b, recent], outs, api_name="create_session").then(
            None, [session_id], None, js=URL_JS)
        start_tour.click(create_tour, [tour_paths, recent], outs, api_name="create_tour").then(
            None, [session_id], None, js=URL_JS)
        tour_files.upload(add_tour_photos, [tour_files], [tour_paths, tour_order, tour_pick], api_visibility="private")
        tour_order.select(pick_tour_photo, None, [tour_pick], api_visibility="private")
        earlier.click(lambda p, i: move_tour_photo(p, i, -1), [tour_paths, tour_pick], [tour_paths, tour_order, tour_pick],
                      api_visibility="private")
        later.click(lambda p, i: move_tour_photo(p, i, 1), [tour_paths, tour_pick], [tour_paths, tour_order, tour_pick],
                    api_visibility="private")
        link.change(show_link, [session_id, link], [gallery, scores, prompt], api_visibility="private")
        example.click(use_example, [recent], outs, api_name="use_example").then(None, [session_id], None, js=URL_JS)
        open_btn.click(None, [recent_dd], None, js=OPEN_JS)
        gen.click(generate_anchors, [session_id, prompt, link], [gallery, scores, prompt, status],
                  api_name="generate_anchors", **gpu)
        regen.click(regenerate, [session_id, prompt, link], [gallery, scores, prompt, status], api_name="regenerate",
                    **gpu)
        gallery.select(select_anchor, [session_id, link], [scores, status], api_visibility="private")
        gr.api(choose_anchor, api_name="choose_anchor")
        # the click only queues the build with the workers and follows it: it holds no slot of the page's queue
        build.click(build_scene, [session_id], [progress, preview, status], api_name="build_scene",
                    concurrency_limit=None, js=SCENE_INTO_VIEW)
        prov.change(toggle_provenance, [session_id, prov], [legend], api_visibility="private")
        capture.click(capture_view, [session_id, path_position], [editor, camera_json, status], api_name="capture_view")
        fill.click(fill_mask, [session_id, editor, camera_json], [status, preview], api_name="fill", **gpu)
        export_btn.click(export, [session_id], [files, dl_ply, status], api_name="export")
        video_btn.click(path_video, [session_id], [video, status], api_name="path_video", **gpu)
        web_btn.click(web_page, [session_id], [files, status], api_name="web_page", **gpu)
        demo.unload(release)
    return demo
