"""Stage: refine (placeholder until its issue lands)."""

from __future__ import annotations

from ..pipeline import StageSpec, _not_implemented

SPEC = StageSpec(name="refine", title="refine", run=_not_implemented("Stage 4 — Refinement by anchored grid inpainting, super-resolution and user hole masks"), outputs=("gaussians", "reports"))
