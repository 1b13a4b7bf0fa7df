"""Stage: coarse (placeholder until its issue lands)."""

from __future__ import annotations

from ..pipeline import StageSpec, _not_implemented

SPEC = StageSpec(name="coarse", title="coarse", run=_not_implemented("Stage 2 — Robust coarse reconstruction: pointmaps, global alignment, the coarse scaffold"), outputs=("cameras", "depths", "gaussians", "reports"))
