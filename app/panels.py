"""The page's panels: what each one shows (a function per panel, building its components) and what
its controls do (a function per panel, wiring its events to the handlers of app/ui_handlers.py).

Every panel is laid out before any event is wired: a panel's events also update components of
the others (starting a session fills the anchors panel). The wiring functions run in the order
``app.ui.build_ui`` calls them, which is the order the page registers its events in.
"""

from __future__ import annotations

from types import SimpleNamespace

import gradio as gr

from .ui_handlers import Handlers
from .ui_text import bars, link_choices

__all__ = ["page_state", "photos_panel", "anchors_panel", "scene_panel", "holes_panel", "export_panel",
           "wire_page_load", "wire_photos", "wire_anchors", "wire_scene", "wire_holes", "wire_export"]

UPLOAD_FIRST = ("Upload two photos of one place (they need not overlap), a tour of more in their order, "
                "or use the example.")
# "Build scene" brings the scene section (bars, 3D view) to the top: at 1280 x 800 it is then on screen
SCENE_INTO_VIEW = "(sid) => { document.querySelector('#panel-build')?.scrollIntoView({block: 'start'}); return sid; }"
URL_JS = """(sid) => { if (sid) { const u = new URL(window.location); u.searchParams.set('session', sid);
 window.history.replaceState(null, '', u); } return []; }"""
OPEN_JS = """(sid) => { if (sid) { const u = new URL(window.location); u.searchParams.set('session', sid);
 window.location.assign(u); } return []; }"""
GPU = {"concurrency_id": "gpu", "concurrency_limit": 1}  # what runs on the GPU runs one at a time


# --- layout -----------------------------------------------------------------------------------------
def page_state() -> SimpleNamespace:
    """The session id and what the page keeps beside it; the title and the status line."""
    ui = SimpleNamespace()
    ui.session_id = gr.Textbox(visible=False, elem_id="session-id", label="session id")
    # in the page (not shown): the camera of the last capture, for tools that check it
    ui.camera_json = gr.Textbox(elem_id="camera-json", label="captured camera", elem_classes=["machine-readable"])
    ui.path_position = gr.Number(value=-1, visible=False, label="path position (-1: the viewer's camera)")
    ui.recent = gr.BrowserState([], storage_key="glados-recent-sessions")
    gr.Markdown("# GLADOS\nTwo photos of one place that share no pixels in, one 3D Gaussian Splatting "
                "scene out: it reproduces both photos and fills the space between them.", elem_id="title")
    ui.status = gr.Markdown(UPLOAD_FIRST, elem_id="status")
    return ui


def photos_panel() -> SimpleNamespace:
    """1 · Photos: two views, or a tour of more in its order; the example; the recent sessions."""
    ui = SimpleNamespace()
    with gr.Group(elem_id="panel-inputs"):
        gr.Markdown("### 1 · Photos")
        with gr.Row():
            ui.img_a = gr.Image(type="filepath", label="View A", sources=["upload"], elem_id="view-a", height=240)
            ui.img_b = gr.Image(type="filepath", label="View B", sources=["upload"], elem_id="view-b", height=240)
        with gr.Row():
            ui.start = gr.Button("Start a session", variant="primary", elem_id="start")
            ui.example = gr.Button("Use the example (TUM RGB-D office, CC BY 4.0)", elem_id="example")
        with gr.Accordion("A tour: more than two photos (a home's rooms, in the order you walk them)", open=False,
                          elem_id="tour-panel"):
            ui.tour_files = gr.File(label="Tour photos (2 to 8)", file_count="multiple", file_types=["image"],
                                    type="filepath", elem_id="tour-upload")
            ui.tour_order = gr.Gallery(label="The tour's order (click a photo, then move it)", columns=8, height=160,
                                       allow_preview=False, object_fit="contain", elem_id="tour-order")
            with gr.Row():
                ui.earlier = gr.Button("◀ Earlier", elem_id="tour-earlier", size="sm")
                ui.later = gr.Button("Later ▶", elem_id="tour-later", size="sm")
                ui.start_tour = gr.Button("Start the tour", variant="primary", elem_id="start-tour")
            ui.tour_paths, ui.tour_pick = gr.State([]), gr.State(None)
        with gr.Row():
            ui.recent_dd = gr.Dropdown(label="Your recent sessions", choices=[], elem_id="recent", scale=3)
            ui.open_btn = gr.Button("Open", elem_id="open-recent", scale=1)
    return ui


def anchors_panel() -> SimpleNamespace:
    """2 · Anchors: the link, its prompt, the candidates and their scores."""
    ui = SimpleNamespace()
    with gr.Group(elem_id="panel-anchors"):
        gr.Markdown("### 2 · Anchors: views that bridge the photos")
        ui.link = gr.Dropdown(choices=link_choices(2), value=0, label="Link: the two photos these anchors bridge",
                              elem_id="link", interactive=True)
        ui.prompt = gr.Textbox(label="Prompt for the space between the photos (edit it, then generate)", lines=2,
                               elem_id="prompt")
        with gr.Row():
            ui.gen = gr.Button("Generate anchors", variant="primary", elem_id="generate")
            ui.regen = gr.Button("Regenerate (new seed)", elem_id="regenerate")
        ui.gallery = gr.Gallery(label="Candidates (click one to pick it)", columns=3, allow_preview=False,
                                object_fit="contain", height="auto", elem_id="gallery")
        ui.scores = gr.Markdown(elem_id="scores")
    return ui


def scene_panel() -> SimpleNamespace:
    """3 · Scene: the build button, its bars, the 3D view and the latest preview; provenance colours."""
    ui = SimpleNamespace()
    with gr.Group(elem_id="panel-build"):
        gr.Markdown("### 3 · Scene")
        ui.build = gr.Button("Build scene", variant="primary", elem_id="build")
        ui.progress = gr.HTML(bars({}), elem_id="progress")
        with gr.Row():
            with gr.Column(scale=3):  # the 3D view is what the user watches; the preview is a glance
                ui.viewer = gr.HTML(elem_id="viewer")
            with gr.Column(scale=1, min_width=220):
                ui.preview = gr.Image(label="Latest preview", interactive=False, elem_id="preview", height=240)
        with gr.Row(equal_height=True):  # the legend says what the toggle's colours mean, beside it
            ui.prov = gr.Checkbox(label="Colour the Gaussians by provenance", elem_id="provenance", scale=1)
            ui.legend = gr.Markdown(elem_id="legend")
    return ui


def holes_panel() -> SimpleNamespace:
    """4 · Holes: capture a view, paint over what should be filled, fill."""
    ui = SimpleNamespace()
    with gr.Group(elem_id="panel-masks"):
        gr.Markdown("### 4 · Holes: paint where the scene should be filled")
        ui.capture = gr.Button("Capture view", elem_id="capture")
        ui.editor = gr.ImageEditor(type="numpy", image_mode="RGBA", sources=(), transforms=(),
                                   brush=gr.Brush(colors=["#ff0055"], color_mode="fixed", default_size=16),
                                   eraser=gr.Eraser(default_size=16),
                                   layers=gr.LayerOptions(allow_additional_layers=False),
                                   height=360, elem_id="editor", label="Captured view")
        ui.fill = gr.Button("Fill the painted holes", variant="primary", elem_id="fill")
    return ui


def export_panel() -> SimpleNamespace:
    """5 · Export: the scene's files, the path video and the tour page, to download; the photos'
    names and the annotations (a label, then a click in the 3D view) the page shows."""
    ui = SimpleNamespace()
    with gr.Group(elem_id="panel-export"):
        gr.Markdown("### 5 · Export")
        with gr.Row():
            ui.export_btn = gr.Button("Export", elem_id="export")
            ui.dl_ply = gr.DownloadButton("Download scene.ply", interactive=False, elem_id="download-ply")
            ui.video_btn = gr.Button("Render the path video (mp4)", elem_id="video-button")
            ui.web_btn = gr.Button("Tour page to publish (zip)", elem_id="web-page")
        with gr.Row(equal_height=True):
            ui.names = gr.Textbox(label="The photos' names on the tour page (comma-separated, in the tour's order)",
                                  placeholder="Living room, Kitchen", elem_id="photo-names", scale=2)
            ui.note_label = gr.Textbox(label="An annotation for the tour page", placeholder="South-facing window",
                                       elem_id="note-label", scale=2)
            # the view is above: press, then click the thing in it
            ui.note_btn = gr.Button("Add the annotation: then click its point in the 3D view", elem_id="add-note",
                                    scale=1)
        ui.files = gr.File(label="Downloads", file_count="multiple", elem_id="downloads")
        ui.embed = gr.Textbox(label="Embed the tour page in your listing (once it is on your site)", lines=2,
                              elem_id="embed", interactive=False, buttons=["copy"])
        ui.video = gr.Video(label="The path through the photos", elem_id="path-video")
    return ui


# --- events (``ui``: every panel's components together) -------------------------------------------
def wire_page_load(demo: gr.Blocks, h: Handlers, ui: SimpleNamespace) -> None:
    """Opening the page: a session's link opens it, and a running build is followed."""
    demo.load(h.on_load, [ui.recent], [ui.session_id, ui.viewer, ui.status, ui.img_a, ui.img_b, ui.prompt, ui.gallery,
                                       ui.scores, ui.recent_dd, ui.progress, ui.link, ui.tour_order],
              api_visibility="private").then(
        h.follow_build, [ui.session_id], [ui.progress, ui.preview, ui.status], api_visibility="private",
        concurrency_limit=None)  # every page may follow; the build itself holds the gpu slot


def wire_photos(h: Handlers, ui: SimpleNamespace) -> None:
    """1 · Photos: starting a session (two photos, a tour, the example) and opening a recent one."""
    outs = [ui.session_id, ui.status, ui.img_a, ui.img_b, ui.prompt, ui.gallery, ui.scores, ui.recent, ui.recent_dd,
            ui.link, ui.tour_order]
    ui.start.click(h.create_session, [ui.img_a, ui.img_b, ui.recent], outs, api_name="create_session").then(
        None, [ui.session_id], None, js=URL_JS)
    ui.start_tour.click(h.create_tour, [ui.tour_paths, ui.recent], outs, api_name="create_tour").then(
        None, [ui.session_id], None, js=URL_JS)
    tour = [ui.tour_paths, ui.tour_order, ui.tour_pick]
    ui.tour_files.upload(h.add_tour_photos, [ui.tour_files], tour, api_visibility="private")
    ui.tour_order.select(h.pick_tour_photo, None, [ui.tour_pick], api_visibility="private")
    ui.earlier.click(lambda p, i: h.move_tour_photo(p, i, -1), [ui.tour_paths, ui.tour_pick], tour,
                     api_visibility="private")
    ui.later.click(lambda p, i: h.move_tour_photo(p, i, 1), [ui.tour_paths, ui.tour_pick], tour,
                   api_visibility="private")
    # the link dropdown is the anchors panel's, its choices the photos' (a tour of n photos has n - 1
    # links); wired here, between the tour and the example, to keep the page's order of events (the
    # front end numbers them in it)
    ui.link.change(h.show_link, [ui.session_id, ui.link], [ui.gallery, ui.scores, ui.prompt],
                   api_visibility="private")
    ui.example.click(h.use_example, [ui.recent], outs, api_name="use_example").then(
        None, [ui.session_id], None, js=URL_JS)
    ui.open_btn.click(None, [ui.recent_dd], None, js=OPEN_JS)


def wire_anchors(h: Handlers, ui: SimpleNamespace) -> None:
    """2 · Anchors: generating the candidates of a link, and picking one (a click, or choose_anchor)."""
    ui.gen.click(h.generate_anchors, [ui.session_id, ui.prompt, ui.link], [ui.gallery, ui.scores, ui.prompt, ui.status],
                 api_name="generate_anchors", **GPU)
    ui.regen.click(h.regenerate, [ui.session_id, ui.prompt, ui.link], [ui.gallery, ui.scores, ui.prompt, ui.status],
                   api_name="regenerate", **GPU)
    ui.gallery.select(h.select_anchor, [ui.session_id, ui.link], [ui.scores, ui.status], api_visibility="private")
    gr.api(h.choose_anchor, api_name="choose_anchor")


def wire_scene(h: Handlers, ui: SimpleNamespace) -> None:
    """3 · Scene: the build, annotations, and the provenance colours."""
    # the click only queues the build with the workers and follows it: it holds no slot of the page's queue
    ui.build.click(h.build_scene, [ui.session_id], [ui.progress, ui.preview, ui.status], api_name="build_scene",
                   concurrency_limit=None, js=SCENE_INTO_VIEW)
    ui.prov.change(h.toggle_provenance, [ui.session_id, ui.prov], [ui.legend], api_visibility="private")
    # waits for the author's click in the 3D view: holds no slot other visitors need
    ui.note_btn.click(h.add_annotation, [ui.session_id, ui.note_label], [ui.status], api_name="add_annotation",
                      concurrency_limit=None)


def wire_holes(h: Handlers, ui: SimpleNamespace) -> None:
    """4 · Holes: capturing a view (the viewer's camera, or a point of the path) and filling what is painted."""
    ui.capture.click(h.capture_view, [ui.session_id, ui.path_position], [ui.editor, ui.camera_json, ui.status],
                     api_name="capture_view")
    ui.fill.click(h.fill_mask, [ui.session_id, ui.editor, ui.camera_json], [ui.status, ui.preview], api_name="fill",
                  **GPU)


def wire_export(h: Handlers, ui: SimpleNamespace) -> None:
    """5 · Export: the files, the path video and the tour page."""
    ui.export_btn.click(h.export, [ui.session_id], [ui.files, ui.dl_ply, ui.status], api_name="export")
    ui.video_btn.click(h.path_video, [ui.session_id], [ui.video, ui.status], api_name="path_video", **GPU)
    ui.web_btn.click(h.web_page, [ui.session_id, ui.names], [ui.files, ui.status, ui.embed], api_name="web_page", **GPU)
