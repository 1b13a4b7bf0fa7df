"""Stage: bridge (placeholder until its issue lands)."""

from __future__ import annotations

from ..pipeline import StageSpec, _not_implemented

SPEC = StageSpec(name="bridge", title="bridge", run=_not_implemented("Stage 1 — Generative spatial bridging, and the priors framework"), outputs=("prompt", "candidates", "scores", "anchor_index", "reports"))
