"""Runs the stages on a session, incrementally, emitting events.

Every stage is ``run(state, priors, cfg, emit) -> state``. Before a stage runs, its
input state is rebuilt from the session folder (inputs, the outputs of the finished
earlier stages, the user's choices), so resuming after a crash gives exactly what an
uninterrupted run gives. After it runs, the fields it declares are written to a new
run folder and the manifest is committed.
"""

from __future__ import annotations

import dataclasses
import time
import traceback
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import torch

from .config import Config
from .events import Emitter, Event, EventSink
from .session import STAGES, Session, SessionError, StageStatus
from .state import FIELD_KINDS, SceneState, UserMask

__all__ = ["StageSpec", "Pipeline", "default_stages", "StageFailed", "stage_seed"]

StageFn = Callable[[SceneState, Any, Config, Emitter], SceneState]


@dataclass(frozen=True)
class StageSpec:
    name: str
    title: str
    run: StageFn
    outputs: tuple[str, ...]


class StageFailed(RuntimeError):
    def __init__(self, stage: str, message: str):
        self.stage = stage
        super().__init__(f"stage {stage} failed: {message}")


def _not_implemented(title: str) -> StageFn:
    def run(state, priors, cfg, emit):
        raise NotImplementedError(title)

    return run


def default_stages() -> list[StageSpec]:
    """The five stages of the paper, each from its own module."""
    from .stages import STAGE_SPECS

    return list(STAGE_SPECS)


def stage_seed(session_seed: int, stage: str, extra: int = 0) -> int:
    """A per-stage seed derived from the session seed (stable across runs)."""
    return (int(session_seed) * 1_000_003 + sum(ord(c) * 131 ** i for i, c in enumerate(stage)) + extra) % (2**31)


class Pipeline:
    def __init__(
        self,
        session: Session,
        *,
        stages: list[StageSpec] | None = None,
        priors: Any = None,
        on_event: EventSink | None = None,
    ):
        self.session = session
        self.stages = stages if stages is not None else default_stages()
        names = [s.name for s in self.stages]
        if names != list(STAGES):
            raise ValueError(f"stages must be {STAGES}, got {names}")
        self._priors = priors
        self.on_event = on_event

    # --- priors are built lazily: many commands never need them ---------------------------
    @property
    def priors(self) -> Any:
        if self._priors is None:
            from .priors import build_priors

            self._priors = build_priors(self.session.config)
        return self._priors

    def _emit(self, event: Event) -> None:
        if self.on_event is not None:
            self.on_event(event)

    # --- state ------------------------------------------------------------------------
    def _base_state(self) -> SceneState:
        s = self.session
        return SceneState(
            view_a=s.input_image("view_a"),
            view_b=s.input_image("view_b"),
            K_a=s.input_K("view_a"),
            K_b=s.input_K("view_b"),
            seed=s.seed,
        )

    def _apply_outputs(self, state: SceneState, names: list[str], with_choices: bool) -> SceneState:
        reports: dict[str, Any] = {}
        for name in names:
            outputs = self.session.read_outputs(name)
            reports.update(outputs.pop("reports", {}) or {})
            state = dataclasses.replace(state, **{k: v for k, v in outputs.items() if hasattr(state, k)})
        state.reports = reports
        ch = self.session.choices
        if ch.get("prompt") is not None:
            state.prompt = ch["prompt"]
        if with_choices and ch.get("anchor") is not None:
            state.anchor_index = int(ch["anchor"])
        state.user_masks = [UserMask(camera=cam, mask=mask, id=mid) for mid, cam, mask in self.session.user_masks()]
        return state

    def load_state(self, upto: str) -> SceneState:
        """The state stage ``upto`` starts from: every earlier stage must be done."""
        earlier = list(STAGES[: STAGES.index(upto)])
        for name in earlier:
            status = self.session.status(name)
            if status != StageStatus.DONE:
                raise SessionError(f"stage {upto} needs {name} to be done first (it is {status})")
        return self._apply_outputs(self._base_state(), earlier, with_choices=upto != "bridge")

    def final_state(self) -> SceneState:
        """The state after the leading run of finished stages."""
        done = []
        for name in STAGES:
            if self.session.status(name) != StageStatus.DONE:
                break
            done.append(name)
        return self._apply_outputs(self._base_state(), done, with_choices=bool(done))

    # --- running --------------------------------------------------------------------------
    def next_stage(self) -> str | None:
        for spec in self.stages:
            if self.session.status(spec.name) != StageStatus.DONE:
                return spec.name
        return None

    def run_stage(self, name: str) -> SceneState:
        """Run one stage (re-running it if it was done: later stages become stale)."""
        spec = next((s for s in self.stages if s.name == name), None)
        if spec is None:
            raise SessionError(f"unknown stage {name!r}; stages are {', '.join(STAGES)}")
        with self.session.locked() as session:
            state = self.load_state(name)
            extra = int(session.choices.get("bridge_seed", 0)) if name == "bridge" else 0
            seed = stage_seed(session.seed, name, extra)
            state.seed = seed
            torch.manual_seed(seed)
            np.random.seed(seed % (2**32))
            cfg = session.config
            session.begin_stage(name)
            self._emit(Event("stage_started", name, message=spec.title))
            t0 = time.perf_counter()
            try:
                new_state = spec.run(state, self.priors, cfg, Emitter(name, self.on_event))
            except Exception as exc:  # recorded in the manifest, then re-raised as one clear error
                message = f"{type(exc).__name__}: {exc}" if not isinstance(exc, NotImplementedError) else \
                    f"not implemented yet: {exc}"
                session.fail_stage(name, message)
                self._emit(Event("stage_failed", name, message=message))
                raise StageFailed(name, message) from exc
            seconds = time.perf_counter() - t0
            outputs = {f: (FIELD_KINDS[f], getattr(new_state, f)) for f in spec.outputs if f != "reports"}
            report = new_state.reports.get(name)
            outputs["reports"] = ("json", {name: report} if report is not None else {})
            session.commit_stage(name, outputs, seconds, report=report)
            self._emit(Event("stage_done", name, seconds=seconds, message=f"{spec.title} done in {seconds:.1f} s"))
            return new_state

    def run_next(self) -> str | None:
        name = self.next_stage()
        if name is not None:
            self.run_stage(name)
        return name

    def run_all(self, until: str | None = None) -> list[str]:
        """Run every stage that is not done, in order (optionally stopping after ``until``)."""
        ran = []
        while (name := self.next_stage()) is not None:
            self.run_stage(name)
            ran.append(name)
            if name == until:
                break
        return ran

    def fill_user_mask(self, camera, mask: np.ndarray) -> SceneState:
        """Record a painted hole mask (non-zero = fill) on a view and, if the scene is
        refined already, run one refinement cycle for it now. The mask is a session
        input: re-running the refine stage replays every recorded mask in order."""
        from .stages.refine import apply_user_mask, user_mask_seed

        mask = np.asarray(mask)
        if mask.ndim == 3:
            mask = mask.any(-1)
        mask = mask != 0
        with self.session.locked() as session:
            if (mask.shape[0], mask.shape[1]) != (camera.height, camera.width):
                raise ValueError(f"the mask is {mask.shape[1]}x{mask.shape[0]} but the view is "
                                 f"{camera.width}x{camera.height}")
            mask_id = session.add_user_mask(camera, mask)
            if session.status("refine") != StageStatus.DONE:
                self._emit(Event("message", "refine", message=f"mask {mask_id} recorded; it is applied when "
                                 "the refine stage runs"))
                return self.final_state()
            state = self.final_state()
            t0 = time.perf_counter()
            seed = user_mask_seed(stage_seed(session.seed, "refine"), len(session.choices["masks"]) - 1)
            user = UserMask(camera=camera, mask=mask, id=mask_id)
            self._emit(Event("stage_started", "refine", message=f"filling the painted mask {mask_id}"))
            g, info = apply_user_mask(state, self.priors, session.config, state.gaussians, user, seed)
            report = dict(state.reports.get("refine") or {})
            report["user_masks"] = list(report.get("user_masks", [])) + [info]
            state = dataclasses.replace(state, gaussians=g, reports={**state.reports, "refine": report})
            outputs = {"gaussians": ("gaussians", g), "reports": ("json", {"refine": report})}
            seconds = time.perf_counter() - t0
            session.commit_stage("refine", outputs, seconds, report=report)
            self._emit(Event("preview", "refine", gaussians=g, message=f"mask {mask_id} filled"))
            self._emit(Event("stage_done", "refine", seconds=seconds, message=f"mask {mask_id} filled"))
            return state

    def describe_failure(self, exc: BaseException) -> str:
        return "".join(traceback.format_exception_only(type(exc), exc)).strip()
