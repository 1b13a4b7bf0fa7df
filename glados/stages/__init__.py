"""The five stages of the paper, in order. Each module exposes ``SPEC``."""

from __future__ import annotations

from ..pipeline import StageSpec
from . import bridge, coarse, expand, mcs, refine

STAGE_SPECS: tuple[StageSpec, ...] = (bridge.SPEC, coarse.SPEC, expand.SPEC, mcs.SPEC, refine.SPEC)
