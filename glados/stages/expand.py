"""Stage: expand (placeholder until its issue lands)."""

from __future__ import annotations

from ..pipeline import StageSpec, _not_implemented

SPEC = StageSpec(name="expand", title="expand", run=_not_implemented("Stage 3 — Iterative context expansion (warp-and-inpaint)"), outputs=("gaussians", "reports"))
