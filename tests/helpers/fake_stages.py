"""Small deterministic stages for testing the pipeline contract (not the method).

They do real work on real data (random numbers from the stage seed, a short fit), so
persistence and resume are exercised on the same kinds of outputs the real stages
write. ``GLADOS_TEST_SLOW`` makes the expand stage slow enough to be killed mid-way.
"""

from __future__ import annotations

import dataclasses
import os
import time

import numpy as np
import torch

from glados.camera import look_at
from glados.fitting.fit import FitConfig, Frame, fit
from glados.stages import StageSpec, default_stages
from glados.splats import Gaussians, Provenance
from glados.state import Link


def _bridge(state, priors, cfg, emit):
    links = []
    for l, request in enumerate(state.links):
        gen = torch.Generator().manual_seed(request.seed)
        a, b = state.link_photos(l)
        h, w = a.shape[:2]
        b_small = torch.nn.functional.interpolate(b.permute(2, 0, 1)[None], size=(h, w),
                                                  mode="bilinear")[0].permute(1, 2, 0)
        cands = [(0.5 * a + 0.5 * b_small + 0.1 * torch.rand(h, w, 3, generator=gen)).clamp(0, 1) for _ in range(3)]
        scores = [{"total": float(c.mean()), "terms": {"mean": float(c.mean())}} for c in cands]
        best = int(np.argmax([s["total"] for s in scores]))
        links.append(Link(prompt=request.prompt or "a test scene", candidates=cands, scores=scores, anchor_index=best,
                          seed=request.seed))
    emit.progress(3, 3, "candidates")
    return dataclasses.replace(state, links=links)


def _coarse(state, priors, cfg, emit):
    gen = torch.Generator().manual_seed(state.seed)
    first = state.photos[0]
    h, w = first.shape[:2]
    cams = {f"view_{i}": look_at((0.3 * i, 0, 0), (0.3 * i, 0, 1), width=p.shape[1], height=p.shape[0])
            for i, p in enumerate(state.photos)}
    depth = 2.0 + 0.1 * torch.rand(h, w, generator=gen)
    g = Gaussians.from_pixels(first, depth, cams["view_0"], Provenance.observed(0))
    for anchor in state.anchors():
        g.sh[:, 0, 0] += float(anchor.mean())  # depends on the picked anchors
    return dataclasses.replace(state, cameras=cams, depths={"view_0": depth.numpy()},
                               gaussians=g, reports={**state.reports, "coarse": {"registered": True}})


def _expand(state, priors, cfg, emit):
    slow = float(os.environ.get("GLADOS_TEST_SLOW", "0"))
    frames = [Frame(state.photos[0], state.cameras["view_0"])]
    steps = 12

    def progress(step, total, loss):
        emit.progress(step, total, f"loss {loss:.4f}")
        if slow:
            time.sleep(slow)

    g, _ = fit(state.gaussians, frames, FitConfig(steps=steps, seed=state.seed), progress=progress)
    return dataclasses.replace(state, gaussians=g)


def _mcs(state, priors, cfg, emit):
    gen = torch.Generator().manual_seed(state.seed)
    g = state.gaussians.clone()
    g.sh[:, 0] += 0.01 * torch.randn(g.sh[:, 0].shape, generator=gen)
    return dataclasses.replace(state, gaussians=g)


def _refine(state, priors, cfg, emit):
    g = state.gaussians
    keep = torch.arange(len(g)) % 2 == 0
    out = g.select(keep)
    for m in state.user_masks:
        out.sh[:, 0, 1] += 0.001 * float(m.mask.mean())
    return dataclasses.replace(state, gaussians=out)


def fake_stages() -> list[StageSpec]:
    """The real stages' contract (names, titles, outputs, edit entries) over fake work:
    a change to what a real stage outputs is exercised here too."""
    fakes = {"bridge": _bridge, "coarse": _coarse, "expand": _expand, "mcs": _mcs, "refine": _refine}
    return [dataclasses.replace(spec, run=fakes[spec.name],
                                edit=_edit if spec.edit is not None else None) for spec in default_stages()]


def _edit(state, priors, cfg, emit, mask, index):
    g = state.gaussians.clone()
    g.sh[:, 0, 2] += 0.001 * (index + 1) * float(np.asarray(mask.mask).mean())
    return dataclasses.replace(state, gaussians=g)


def main() -> None:
    """python -m helpers.fake_stages ROOT ID: run every stage of a session."""
    import sys

    from glados.pipeline import Pipeline
    from glados.sessions.store import SessionStore

    root, sid = sys.argv[1], sys.argv[2]
    session = SessionStore(root).open(sid)
    Pipeline(session, stages=fake_stages(), priors=object()).run_all()


if __name__ == "__main__":
    main()
