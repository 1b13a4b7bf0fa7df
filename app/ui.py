"""The Gradio page: the workflow panels, their events and the embedded viser viewer.

``build_ui`` composes the page from its panels (app/panels.py: a function per panel for what it
shows, one for what its controls do) and their handlers (app/ui_handlers.py). No pipeline logic
lives in any of them: every handler calls the Workflow (sessions and pipeline).
"""

from __future__ import annotations

from types import SimpleNamespace

import gradio as gr

from .panels import (anchors_panel, export_panel, holes_panel, page_state, photos_panel, scene_panel, wire_anchors,
                     wire_export, wire_holes, wire_page_load, wire_photos, wire_scene)
from .ui_handlers import Handlers
from .viewer import ViewerPool
from .workflow import Workflow

__all__ = ["build_ui"]

TITLE = "GLADOS — generative 3D from disjoint views"


def build_ui(workflow: Workflow, pool: ViewerPool) -> gr.Blocks:
    h = Handlers(workflow, pool)
    with gr.Blocks(title=TITLE) as demo:
        # every panel first: the events of one update the components of others
        panels = [page_state(), photos_panel(), anchors_panel(), scene_panel(), holes_panel(), export_panel()]
        ui = SimpleNamespace(**{name: c for panel in panels for name, c in vars(panel).items()})
        wire_page_load(demo, h, ui)
        for wire in (wire_photos, wire_anchors, wire_scene, wire_holes, wire_export):
            wire(h, ui)
        demo.unload(h.release)
    return demo
