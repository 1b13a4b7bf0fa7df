"""Stage: mcs (placeholder until its issue lands)."""

from __future__ import annotations

from ..pipeline import StageSpec, _not_implemented

SPEC = StageSpec(name="mcs", title="mcs", run=_not_implemented("Stage 3 — Multiview consistency sampling"), outputs=("gaussians", "reports"))
