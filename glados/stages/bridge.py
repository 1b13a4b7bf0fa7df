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

    emit.progress(1, total, f"generating {cfg.bridge.m} candidates")
    t = time.perf_counter()
    made = priors.anchor.generate(state.view_a, state.view_b, prompt, cfg.bridge.m, state.seed,
                                  K_a=state.K_a, K_b=state.K_b)
    if len(made) != cfg.bridge.m:
        raise RuntimeError(f"the anchor generator returned {len(made)} candidates, {cfg.bridge.m} were asked for")
    candidates = [c.image for c in made]
    timings["generate_s"] = round(time.perf_counter() - t, 3)
    for i, c in enumerate(candidates):
        emit.preview_image(to_uint8(c), f"candidate {i}")

    emit.progress(1 + cfg.bridge.m, total, "scoring the candidates")
    t = time.perf_counter()
    cards = priors.judge.score(state.view_a, state.view_b, candidates)
    timings["judge_s"] = round(time.perf_counter() - t, 3)
    scores = [c.to_dict() for c in cards]
    best = int(np.argmax([c.total for c in cards]))
    emit.progress(total, total, f"judge picks candidate {best} ({cards[best].total:.2f})")
    report = {
        "prompt_source": source,
        "judge_pick": best,
        "layouts": [c.layout for c in made],
        "timings": timings,
        "seed": state.seed,
    }
    return dataclasses.replace(
        state, prompt=prompt, candidates=candidates, scores=scores, anchor_index=best,
        reports={**state.reports, "bridge": report},
    )


SPEC = StageSpec(
    name="bridge",
    title="Generative spatial bridging",
    run=run,
    outputs=("prompt", "candidates", "scores", "anchor_index", "reports"),
)
