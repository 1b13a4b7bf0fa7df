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
from typing import Any

import numpy as np
import torch

from .events import Emitter, Event, EventSink
from .sessions.store import Session, SessionError, StageStatus
from .stages import STAGES, StageSpec, default_stages, stage_seed
from .stages.common import photo_cameras
from .stages.photo_guard import guard_photos
from .state import FIELD_KINDS, Link, SceneState, UserMask
from .tour import photo_keys

__all__ = ["Pipeline", "StageFailed"]


class StageFailed(RuntimeError):
    def __init__(self, stage: str, message: str):
        self.stage = stage
        super().__init__(f"stage {stage} failed: {message}")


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
        keys = s.photo_keys
        return SceneState(photos=[s.input_image(k) for k in keys], Ks=[s.input_K(k) for k in keys], seed=s.seed,
                          placement=s.placement())

    def _apply_outputs(self, state: SceneState, names: list[str], with_choices: bool) -> SceneState:
        reports: dict[str, Any] = {}
        for name in names:
            outputs = self.session.read_outputs(name)
            reports.update(outputs.pop("reports", {}) or {})
            state = dataclasses.replace(state, **{k: v for k, v in outputs.items() if hasattr(state, k)})
        state.reports = reports
        s = self.session
        if state.links is not None:  # the user's prompt and anchor of each link
            links = []
            for l, link in enumerate(state.links):
                prompt = s.link_choice(l, "prompt")
                links.append(dataclasses.replace(
                    link, prompt=prompt if prompt is not None else link.prompt,
                    anchor_index=s.chosen_anchor(l, link.anchor_index) if with_choices else link.anchor_index))
            state.links = links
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

    def _spec(self, name: str) -> StageSpec:
        spec = next((s for s in self.stages if s.name == name), None)
        if spec is None:
            raise SessionError(f"unknown stage {name!r}; stages are {', '.join(STAGES)}")
        return spec

    def _seeded(self, state: SceneState, name: str) -> SceneState:
        """The stage's seed in the state and in torch's and numpy's global generators."""
        s = self.session
        if name == "bridge":
            # what the bridge is asked for, per link: the user's prompt, if any, and the link's own
            # seed (re-rolling one link leaves the others as they were)
            state.links = [Link(prompt=s.link_choice(l, "prompt"),
                                seed=stage_seed(s.seed, "bridge" if l == 0 else f"bridge/{l}",
                                                int(s.link_choice(l, "bridge_seed", 0) or 0)))
                           for l in range(state.n_links)]
            state.seed = state.links[0].seed
        else:
            state.seed = stage_seed(s.seed, name, 0)
        torch.manual_seed(state.seed)
        np.random.seed(state.seed % (2**32))
        return state

    def _guard_photos(self, spec: StageSpec, state: SceneState) -> SceneState:
        """The stage's scene without the splats that show in a photo's view and are not the
        photo's own; its report says how many went (``photo_guard`` in the stage's report)."""
        cfg = self.session.config
        if "gaussians" not in spec.outputs or state.gaussians is None or \
                not set(photo_keys(len(state.photos))) <= set(state.cameras or {}):
            return state
        g, removed = guard_photos(state.gaussians, photo_cameras(state), cfg.photo_guard, cfg.render_backend)
        report = dict(state.reports.get(spec.name) or {})
        report["photo_guard"] = {"bound_px": cfg.photo_guard, "removed": removed}
        return dataclasses.replace(state, gaussians=g, reports={**state.reports, spec.name: report})

    def _commit(self, spec: StageSpec, state: SceneState, seconds: float) -> None:
        """Persist the fields the stage declares and its report: the one way a stage's
        results reach the session, for a run and for a user's edit alike."""
        outputs = {f: (FIELD_KINDS[f], getattr(state, f)) for f in spec.outputs if f != "reports"}
        report = state.reports.get(spec.name)
        outputs["reports"] = ("json", {spec.name: report} if report is not None else {})
        self.session.commit_stage(spec.name, outputs, seconds, report=report)

    def run_stage(self, name: str) -> SceneState:
        """Run one stage (re-running it if it was done: later stages become stale)."""
        spec = self._spec(name)
        with self.session.locked() as session:
            state = self._seeded(self.load_state(name), name)
            session.begin_stage(name)
            self._emit(Event("stage_started", name, message=spec.title))
            t0 = time.perf_counter()
            try:
                new_state = spec.run(state, self.priors, session.config, Emitter(name, self.on_event))
            except Exception as exc:  # recorded in the manifest, then re-raised as one clear error
                message = f"{type(exc).__name__}: {exc}"
                session.fail_stage(name, message)
                self._emit(Event("stage_failed", name, message=message))
                raise StageFailed(name, message) from exc
            new_state = self._guard_photos(spec, new_state)
            seconds = time.perf_counter() - t0
            self._commit(spec, new_state, seconds)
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
        refined already, fill it now through the refine stage's edit entry. The mask is a
        session input: re-running the refine stage replays every recorded mask in order."""
        mask = np.asarray(mask)
        if mask.ndim == 3:
            mask = mask.any(-1)
        mask = mask != 0
        spec = self._spec("refine")
        with self.session.locked() as session:
            if (mask.shape[0], mask.shape[1]) != (camera.height, camera.width):
                raise ValueError(f"the mask is {mask.shape[1]}x{mask.shape[0]} but the view is "
                                 f"{camera.width}x{camera.height}")
            mask_id = session.add_user_mask(camera, mask)
            if session.status("refine") != StageStatus.DONE:
                self._emit(Event("message", "refine", message=f"mask {mask_id} recorded; it is applied when "
                                 "the refine stage runs"))
                return self.final_state()
            return self._apply_edit(spec, UserMask(camera=camera, mask=mask, id=mask_id),
                                    index=len(session.choices["masks"]) - 1, what=f"mask {mask_id}")

    def _apply_edit(self, spec: StageSpec, edit_input: Any, index: int, what: str) -> SceneState:
        """Apply a user's edit to the finished state of ``spec``'s stage and commit it."""
        if spec.edit is None:
            raise SessionError(f"the {spec.name} stage takes no edits")
        state = self._seeded(self.final_state(), spec.name)
        self._emit(Event("stage_started", spec.name, message=f"applying {what}"))
        t0 = time.perf_counter()
        new_state = spec.edit(state, self.priors, self.session.config, Emitter(spec.name, self.on_event),
                              edit_input, index)
        new_state = self._guard_photos(spec, new_state)
        seconds = time.perf_counter() - t0
        self._commit(spec, new_state, seconds)
        self._emit(Event("stage_done", spec.name, seconds=seconds, message=f"{what} applied"))
        return new_state
