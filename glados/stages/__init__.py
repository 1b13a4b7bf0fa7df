"""The five stages of the paper. ``STAGES`` names them in order; ``default_stages()``
imports each stage module (torch, OpenCV, the renderer) only when it is called."""

from __future__ import annotations

from .contract import STAGES, EditFn, StageFn, StageSpec, stage_seed

__all__ = ["STAGES", "StageSpec", "StageFn", "EditFn", "stage_seed", "default_stages"]


def default_stages() -> list[StageSpec]:
    """Each stage's spec, from its own module, in the order of ``STAGES``."""
    from . import bridge, coarse, expand, mcs, refine

    specs = [bridge.SPEC, coarse.SPEC, expand.SPEC, mcs.SPEC, refine.SPEC]
    assert tuple(s.name for s in specs) == STAGES
    return specs
