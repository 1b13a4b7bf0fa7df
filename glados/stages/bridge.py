"""Stage 1 — generative spatial bridging.

A prompt for the space between the two views (or the user's edited one), M candidate
anchors that overlap both views, and the judge's scores; the best candidate is the
default anchor, which the user may override (recorded as a session choice).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from ..config import Config
from ..events import Emitter
from ..geometry.bridge_layout import manhattan_layouts
from ..io.pixels import to_uint8
from .contract import StageSpec
from ..state import SceneState


def run(state: SceneState, priors, cfg: Config, emit: Emitter) -> SceneState:
    timings = {}
    total = cfg.bridge.m + 2
    t = time.perf_counter()
    if state.prompt:
        prompt, source = state.prompt, "user"
    else:
        emit.progress(0, total, "writing the prompt")
        prompt, source = priors.prompt.describe(state.view_a, state.view_b), "prompt writer"
    timings["prompt_s"] = round(time.perf_counter() - t, 3)
    emit.message(f"prompt ({source}): {prompt}")

    t = time.perf_counter()
    layouts, frame_report = manhattan_layouts(to_uint8(state.view_a), to_uint8(state.view_b), state.K_a, state.K_b,
                                              seed=state.seed)
    timings["layouts_s"] = round(time.perf_counter() - t, 3)
    if layouts:
        emit.message(f"Manhattan frame in both photos: {len(layouts)} layouts of B")
    else:
        emit.message(f"{frame_report.get('reason', 'no frame')}: field-of-view layouts")
    emit.progress(1, total, f"generating {len(layouts) or cfg.bridge.m} candidates")
    t = time.perf_counter()
    made = priors.anchor.generate(state.view_a, state.view_b, prompt, cfg.bridge.m, state.seed,
                                  K_a=state.K_a, K_b=state.K_b, layouts=layouts or None)
    if not made:
        raise RuntimeError("the anchor generator returned no candidates")
    candidates = [c.image for c in made]
    timings["generate_s"] = round(time.perf_counter() - t, 3)
    for i, c in enumerate(candidates):
        emit.preview_image(to_uint8(c), f"candidate {i}")

    emit.progress(1 + cfg.bridge.m, total, "scoring the candidates")
    t = time.perf_counter()
    cards = priors.judge.score(state.view_a, state.view_b, candidates, [c.layout for c in made])
    timings["judge_s"] = round(time.perf_counter() - t, 3)
    scores = [c.to_dict() for c in cards]
    best = int(np.argmax([c.total for c in cards]))
    emit.progress(total, total, f"judge picks candidate {best} ({cards[best].total:.2f})")
    report = {
        "prompt_source": source,
        "judge_pick": best,
        "layouts": [c.layout for c in made],
        "frames": frame_report,
        "timings": timings,
        "seed": state.seed,
    }
    return dataclasses.replace(
        state, prompt=prompt, candidates=candidates, scores=scores, anchor_index=best,
        layouts=[c.layout for c in made],
        reports={**state.reports, "bridge": report},
    )


SPEC = StageSpec(
    name="bridge",
    title="Generative spatial bridging",
    run=run,
    outputs=("prompt", "candidates", "scores", "anchor_index", "layouts", "reports"),
)
