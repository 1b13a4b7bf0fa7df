"""The stage contract: what a stage is, and the one list of stages.

A stage is ``run(state, priors, cfg, emit) -> state`` over plain data; its
:class:`StageSpec` names the state fields it produces, which the pipeline persists.
A stage may also offer an ``edit`` entry: a change the user makes after the stage ran
(the refine stage's painted hole masks), applied to the finished state and committed
like a run. This module imports no stage and no pipeline, so anything may import it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable

if TYPE_CHECKING:
    from ..settings.config import Config
    from ..events import Emitter
    from ..state import SceneState

__all__ = ["STAGES", "StageSpec", "StageFn", "EditFn", "stage_seed"]

# The paper's five stages, in order: every list of stages in the project is this one.
STAGES: tuple[str, ...] = ("bridge", "coarse", "expand", "mcs", "refine")

StageFn = Callable[["SceneState", Any, "Config", "Emitter"], "SceneState"]
# edit(state, priors, cfg, emit, edit_input, index) -> state: ``index`` counts the edits of
# this kind so far, so an edit applied now and its replay by a re-run draw the same seed.
EditFn = Callable[["SceneState", Any, "Config", "Emitter", Any, int], "SceneState"]


@dataclass(frozen=True)
class StageSpec:
    name: str
    title: str
    run: StageFn
    outputs: tuple[str, ...]
    edit: EditFn | None = None


def stage_seed(session_seed: int, stage: str, extra: int = 0) -> int:
    """A per-stage seed derived from the session seed (stable across runs)."""
    return (int(session_seed) * 1_000_003 + sum(ord(c) * 131 ** i for i, c in enumerate(stage)) + extra) % (2**31)
