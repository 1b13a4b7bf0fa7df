"""The photo guard: content that is not a photo's own never shows in a photo's view, after
any stage and in the export."""

import dataclasses

import numpy as np
import pytest
import torch

from glados.settings.config import preset
from glados.export import export_scene
from glados.io.cameras import read_cameras_json
from glados.io.ply import read_ply
from glados.pipeline import Pipeline
from glados.render import blend_weights, render
from glados.sessions.store import SessionStore
from glados.splats import Gaussians, Provenance
from glados.stages import default_stages
from glados.stages.common import psnr
from glados.stages.contract import StageSpec
from glados.stages.photo_guard import guard_photos

from helpers.images import write_pair

BOUND = 0.25


def _intruding_expansion(state, priors, cfg, emit):
    """An expansion that went wrong the way the issue saw it: a view a quarter of the way
    from A to B looks through A's frustum, and its fill lands close to camera A, over A's
    lower-left corner (some centres inside A's image, some just outside it). Another fill
    of the same view lies where neither photo looks and must survive."""
    a, b = state.cameras["view_0"], state.cameras["view_1"]
    gen = torch.Generator().manual_seed(0)
    depth = float(np.median(state.depths["view_0"]))
    n = 300
    u = torch.rand(n, generator=gen) * 0.45 * a.width - 0.1 * a.width   # the lower-left corner and beyond
    v = a.height * (0.55 + 0.55 * torch.rand(n, generator=gen))
    rays = np.linalg.inv(a.K) @ np.stack([u.numpy(), v.numpy(), np.ones(n)])
    near = (a.R.T @ (rays * 0.3 * depth) + a.center[:, None]).T
    # behind both cameras, where no photo looks
    away = a.center + (a.center - state.gaussians.means.numpy().mean(0)) * 3.0 + np.random.default_rng(1).normal(0, 0.05, (n, 3))
    means = torch.from_numpy(np.concatenate([near, away])).float()
    fill = Gaussians.from_params(means, torch.full((2 * n, 3), 0.02 * depth), torch.rand(2 * n, 3, generator=gen),
                                 torch.full((2 * n,), 0.9), provenance=int(Provenance.generated("expand")))
    g = Gaussians.concat([state.gaussians, fill])
    return dataclasses.replace(state, gaussians=g, reports={**state.reports, "expand": {"added": 2 * n}})


def _session(tmp_path, guard):
    cfg = preset("test")
    cfg.photo_guard = guard
    cfg.prior_settings.pointmap.affine_features = False  # made-up photos: plain SIFT matches them
    a, b = write_pair(tmp_path, 96, 72, seed=3)
    session = SessionStore(tmp_path / f"s{guard}").create([a, b], cfg)
    stages = [StageSpec("expand", "intruding expansion", _intruding_expansion, ("gaussians", "reports"))
              if s.name == "expand" else s for s in default_stages()]
    return session, Pipeline(session, stages=stages)


def _photo_psnr(state):
    with torch.no_grad():
        return psnr(render(state.gaussians, state.cameras["view_0"]).rgb.clamp(0, 1),
                    render_target(state))


def render_target(state):
    from glados.stages.common import resize_image

    cam = state.cameras["view_0"]
    return resize_image(state.photos[0], (cam.width, cam.height))


@pytest.mark.slow
def test_an_expansion_that_paints_over_a_photo_leaves_the_photo_as_it_was(tmp_path):
    session, pipe = _session(tmp_path, BOUND)
    pipe.run_stage("bridge")
    coarse = pipe.run_stage("coarse")
    before = _photo_psnr(coarse)
    after_state = pipe.run_stage("expand")
    report = after_state.reports["expand"]["photo_guard"]
    assert report["bound_px"] == BOUND and report["removed"] > 50   # the intruders went...
    assert _photo_psnr(after_state) == pytest.approx(before, abs=0.05)  # ...and A is as it was
    n_fill = len(after_state.gaussians) - len(coarse.gaussians) + report["removed"]
    assert n_fill == 600 and report["removed"] < 600  # the fill behind the cameras stayed

    # the guard is what kept the photo: without it the same expansion paints over A
    _, unguarded = _session(tmp_path, None)
    unguarded.run_stage("bridge")
    unguarded.run_stage("coarse")
    assert _photo_psnr(unguarded.run_stage("expand")) < before - 1.0

    # the export, read back as another program would, has no such splat in view A or B,
    # weighed by the independent pure-PyTorch renderer
    pipe.run_all()
    out = export_scene(session, tmp_path / "export")
    g = read_ply(out["ply"])
    photos = read_cameras_json(out["cameras"])[:2]  # the photos come first, A then B
    assert [name for name, _ in photos] == ["a.png", "b.png"]
    generated = ~Provenance.is_observed(g.provenance)
    for name, cam in photos:
        w = blend_weights(g, cam, backend="reference")
        assert float(w[generated].max()) <= BOUND + 1e-3, name


def test_the_guard_removes_what_shows_over_the_bound_until_nothing_does():
    from conftest import random_gaussians
    from glados.camera import look_at
    from glados.stages.photo_guard import photo_intrusions

    g = random_gaussians(1500, seed=2)
    g.provenance[::2] = int(Provenance.generated("expand"))
    cam = look_at((0.0, 0.0, 0.0), (0.0, 0.0, 4.0), width=64, height=48, fov_y_deg=40)
    mine = ~Provenance.is_observed(g.provenance)
    w = blend_weights(g, cam, backend="reference")  # an independent renderer weighs the first round
    assert torch.equal(photo_intrusions(g, [cam], BOUND, "cpu"), mine & (w > BOUND))
    kept, removed = guard_photos(g, [cam], BOUND, "cpu")
    assert removed > int((mine & (w > BOUND)).sum()) > 20  # what the first round exposed went too
    assert len(kept) == len(g) - removed
    assert int(Provenance.is_observed(kept.provenance).sum()) == int((~mine).sum())  # the photo's own all stay
    left = blend_weights(kept, cam, backend="reference")
    assert float(left[~Provenance.is_observed(kept.provenance)].max()) <= BOUND
    assert guard_photos(g, [cam], None)[1] == 0
