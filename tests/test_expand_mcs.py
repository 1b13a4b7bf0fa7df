"""Stage 3: view selection, hole cleaning, depth alignment, the MCS loop and its LCM adapter."""

import copy
import dataclasses

import numpy as np
import pytest
import torch

from glados.settings.config import preset
from glados.settings.files import load_config
from glados.events import Emitter
from glados.pipeline import Pipeline
from glados.priors import build_priors
from glados.priors.classical.denoiser import ClassicalDenoiser, lcm_timesteps
from glados.render import render
from glados.sessions.store import SessionStore
from glados.stages import mcs as mcs_stage
from glados.stages.expand import aligned_depth, clean_holes, pick_next_view

from conftest import random_gaussians
from helpers.images import textured, write_pair
from helpers.tiny_models import save_tiny_lcm


def test_next_view_skips_mostly_empty_poses_and_neighbours():
    ratios = np.array([0.0, 0.1, 0.7, 0.3, 0.25, 0.05, 0.2])
    assert pick_next_view(ratios, [], 0.6, 1) == 3          # 0.7 is mostly holes: skipped
    assert pick_next_view(ratios, [3], 0.6, 1) == 6         # 2 and 4 neighbour the chosen pose
    assert pick_next_view(ratios, [3, 6], 0.6, 1) == 1
    assert pick_next_view(np.array([0.9, 0.8]), [], 0.6, 1) is None


def test_hole_cleaning():
    alpha = np.ones((40, 40), np.float32)
    alpha[10:20, 10:20] = 0.0   # a real hole
    alpha[30, 30] = 0.0         # a speck
    eroded = clean_holes(alpha, 0.7, erode=True)
    assert eroded[15, 15] and not eroded[30, 30]
    assert eroded[10:20, 10:20].all() and eroded[5:25, 5:25].sum() > 100  # grown back and beyond
    strip = np.ones((40, 40), np.float32)
    strip[0:2, :] = 0.0  # a two-pixel strip at the border, as turning views leave
    assert not clean_holes(strip, 0.7, erode=True).any()
    assert clean_holes(strip, 0.7, erode=False)[0].all()


def test_aligned_depth_recovers_scale_shift_and_fills_the_hole():
    rng = np.random.default_rng(0)
    truth = rng.uniform(2, 6, (30, 40)).astype(np.float32)
    pred = (truth - 1.0) / 2.0  # wrong scale and shift
    known = np.ones_like(truth, bool)
    known[10:20, 15:25] = False
    depth, info = aligned_depth(pred, truth, known, iterations=20)
    assert info["method"] == "least-squares"
    assert info["scale"] == pytest.approx(2.0, rel=1e-4) and info["shift"] == pytest.approx(1.0, abs=1e-3)
    assert np.allclose(depth[~known], truth[~known], atol=1e-3)


def test_classical_denoiser_schedule_and_steps():
    den = ClassicalDenoiser()
    assert lcm_timesteps(50, 10) == [199, 179, 159, 139, 119, 99, 79, 59, 39, 19]
    assert den.timesteps(50, 4) == [79, 59, 39, 19]
    imgs = torch.stack([torch.from_numpy(textured(40, 32, seed=s).astype(np.float32) / 255) for s in range(3)])
    z = den.encode(imgs)
    assert z.shape == (3, 3, 32, 40) and torch.allclose(den.decode(z), imgs, atol=1e-6)
    gen = torch.Generator().manual_seed(0)
    ab = den.alpha_bar(79)
    noisy = ab**0.5 * z + (1 - ab) ** 0.5 * torch.randn(z.shape, generator=gen)
    x0, eps = den.predict(noisy, 79, "")
    assert x0.shape == z.shape and eps.shape == z.shape
    assert (x0 - z).abs().mean() < (noisy / ab**0.5 - z).abs().mean()  # it denoises
    last = den.step(eps, 19, noisy, 3, gen)
    assert torch.allclose(last, (noisy - (1 - den.alpha_bar(19)) ** 0.5 * eps) / den.alpha_bar(19) ** 0.5)


def test_rectified_noise_reproduces_the_latents():
    z = torch.randn(2, 3, 8, 8)
    eps_pred = 2.0 * torch.randn(2, 3, 8, 8)
    ab = 0.8
    noisy = ab**0.5 * z + (1 - ab) ** 0.5 * torch.randn(2, 3, 8, 8)
    eps = mcs_stage.rectified_noise(noisy, z, eps_pred, ab)
    assert eps.std() == pytest.approx(float(eps_pred.std()), rel=1e-4)
    raw = (noisy - ab**0.5 * z) / (1 - ab) ** 0.5
    assert torch.allclose(eps / eps.std(), raw / raw.std(), atol=1e-5)


@pytest.fixture(scope="module")
def expanded(tmp_path_factory):
    """One small scene built up to the expand stage; the MCS tests run the stage on it with
    their own settings (the stages before MCS do not read them)."""
    folder = tmp_path_factory.mktemp("expanded")
    a, b = write_pair(folder, 192, 144, seed=61)
    cfg = preset("test")
    cfg.prior_settings.pointmap.affine_features = False  # made-up photos: plain SIFT matches them
    cfg.inputs.working_long_side = 192
    cfg.mcs.start_step = 3
    cfg.mcs.photo_guard = 0.05
    cfg.photo_guard = None  # these tests weigh MCS's own guard, not the pipeline's after each stage
    session = SessionStore(folder / "s").create([a, b], cfg, seed=2)
    pipe = Pipeline(session)
    pipe.run_all(until="expand")
    return pipe


def _mcs_config(pipe, **settings):
    cfg = copy.deepcopy(pipe.session.config)
    for name, value in settings.items():
        setattr(cfg.mcs, name, value)
    return cfg


@pytest.mark.parametrize("restart", [True, False])
def test_mcs_restart_or_accumulate(expanded, monkeypatch, restart):
    cfg = _mcs_config(expanded, restart=restart, photo_guard=None)  # (the guard hands on restored copies)
    starts = []
    real_fit = mcs_stage.fit

    def spy(g, frames, cfg, **kw):
        starts.append(g)
        out = real_fit(g, frames, cfg, **kw)
        starts.append(out[0])
        return out

    monkeypatch.setattr(mcs_stage, "fit", spy)
    state = mcs_stage.run(expanded.load_state("mcs"), expanded.priors, cfg, Emitter("mcs"))
    inputs, outputs = starts[0::2], starts[1::2]
    assert len(inputs) == 3  # one fusion per timestep
    base = inputs[0]
    if restart:
        assert all(x is base for x in inputs)
    else:
        assert all(inputs[k] is outputs[k - 1] for k in range(1, 3))
    rep = state.reports["mcs"]
    assert rep["restart"] is restart and len(rep["timesteps"]) == 3


def test_lcm_adapter_takes_one_scheduler_step_per_timestep_for_the_batch(tmp_path):
    folder = save_tiny_lcm(tmp_path / "tiny-lcm")
    cfg = load_config("cpu", priors=[f"denoiser=diffusers:{folder}"])
    den = build_priors(cfg).denoiser
    steps = den.timesteps(50, 4)
    assert steps == [79, 59, 39, 19]
    views = torch.rand(3, 32, 32, 3)
    z = den.encode(views)
    assert z.shape == (3, 4, 4, 4)
    gen = torch.Generator().manual_seed(0)
    ab = den.alpha_bar(steps[0])
    lat = ab**0.5 * z + (1 - ab) ** 0.5 * torch.randn(z.shape, generator=gen)
    for k, t in enumerate(steps):
        x0, eps = den.predict(lat, t, "a room")
        assert x0.shape == lat.shape and eps.shape == lat.shape
        lat = den.step(eps, t, lat, k, gen)
        assert den.scheduler.step_index == len(den.scheduler.timesteps) - len(steps) + k + 1
    assert den.step_calls == len(steps)  # not one per view
    assert den.decode(lat).shape == (3, 32, 32, 3)


def test_mcs_leaves_what_the_photos_show_as_it_was(expanded):
    from glados.render import render

    pipe = expanded
    state = pipe.load_state("mcs")
    cfg = _mcs_config(pipe, restart=False, photo_guard=0.05)
    photos = [state.cameras["view_0"], state.cameras["view_1"]]

    def photo_renders(g):
        with torch.no_grad():
            return [render(g, cam, backend=cfg.render_backend).rgb for cam in photos]

    before = photo_renders(state.gaussians)
    guarded = mcs_stage.run(state, pipe.priors, cfg, Emitter("mcs"))
    cfg.mcs.photo_guard = None
    plain = mcs_stage.run(state, pipe.priors, cfg, Emitter("mcs"))
    moved_plain = max(float((x - y).abs().max()) for x, y in zip(photo_renders(plain.gaussians), before))
    moved_guarded = max(float((x - y).abs().max()) for x, y in zip(photo_renders(guarded.gaussians), before))
    assert moved_plain > 0.02  # without the guard, fusion changes the photos' edges
    assert moved_guarded < 2 / 255 and moved_guarded < 0.25 * moved_plain
    changed = (guarded.gaussians.sh != state.gaussians.sh).any(-1).any(-1)
    assert changed.any()  # MCS still fits what the photos do not see
    assert guarded.reports["mcs"]["photo_guard"] == 0.05


def test_restore_puts_back_only_the_flagged_gaussians():
    before, after = random_gaussians(50, seed=1), random_gaussians(50, seed=2)
    which = torch.zeros(50, dtype=torch.bool)
    which[[3, 7, 40]] = True
    out = mcs_stage.restore(after, before, which)
    for name in ("means", "log_scales", "quats", "opacity_logits", "sh"):
        got, b, a = getattr(out, name), getattr(before, name), getattr(after, name)
        assert torch.equal(got[which], b[which]) and torch.equal(got[~which], a[~which])


def test_generated_splats_reaching_into_a_photo_are_pruned_even_from_outside_it():
    from glados.splats import Gaussians
    from glados.stages.common import prune_visible_in
    from glados.camera import look_at

    photo = look_at((0, 0, 0), (0, 0, 1), width=40, height=30, fov_y_deg=40)
    # x = 1.05 at z = 2 projects just past the right edge (u = 41.6 of 40); its spread reaches in
    means = torch.tensor([[0.0, 0.0, 2.0], [1.05, 0.0, 2.0], [3.0, 0.0, 2.0], [0.2, 0.0, 2.5]])
    scales = torch.tensor([[0.1, 0.1, 0.01], [0.2, 0.2, 0.01], [0.1, 0.1, 0.01], [0.1, 0.1, 0.01]])
    g = Gaussians.from_params(means, scales, torch.full((4, 3), 0.5), torch.full((4,), 0.9))
    uv, _ = photo.project(means.numpy().astype(np.float64))
    assert uv[1, 0] > photo.width  # the second one's centre is outside the picture
    flagged = torch.tensor([True, True, True, False])  # the last is a photo's own splat
    kept, dropped = prune_visible_in(g, [photo], flagged)
    assert dropped == 2
    assert torch.equal(kept.means, means[[2, 3]])


def test_fill_splats_in_front_of_a_photos_surface_move_back_along_their_rays_behind_it():
    """A hole seen from aside is most often a crack in a surface a photo sees; its fill, given
    a depth that stops short, would hide that photo. It moves back along its own ray (so its
    view still sees it on the same pixel, as large) until it is no longer in front of the
    surface; what cannot get there is dropped, and what the photo does not see stays where it was."""
    from glados.camera import look_at
    from glados.splats import Gaussians
    from glados.stages.common import behind_photos, occludes_views

    photo = look_at((0, 0, 0), (0, 0, 1), width=40, height=30, fov_y_deg=50)
    wall = np.full((30, 40), 3.0)  # what the photo sees: a wall 3 m away
    side = look_at((0.2, 0, 0.5), (0.2, 0, 1.5), width=40, height=30, fov_y_deg=50)  # a path pose
    # in front of the wall: two, and one a hair from the side camera (three moves of at most 10x
    # cannot take it behind); one the photo does not see (x = 6 at z = 1.5 is off its picture)
    means = torch.tensor([[0.4, 0.1, 1.5], [0.0, -0.2, 2.0], [0.2, 0.0, 0.502], [6.0, 0.0, 1.5]])
    g = Gaussians.from_params(means, torch.full((4, 3), 0.01), torch.full((4, 3), 0.5), torch.full((4,), 0.9))
    assert occludes_views(means.numpy(), [photo], [wall]).tolist() == [True, True, True, False]

    out, counts = behind_photos(g, side, [photo], [wall])
    assert counts == {"pushed_behind_photos": 3, "dropped_hiding_photos": 1}
    assert len(out) == 3 and not occludes_views(out.means.numpy(), [photo], [wall]).any()
    kept = [0, 1, 3]
    before_uv, before_z = side.project(means[kept].numpy().astype(np.float64))
    after_uv, after_z = side.project(out.means.numpy().astype(np.float64))
    assert np.allclose(after_uv, before_uv, atol=1e-3)  # the side view sees them where it did
    z = out.means[:2, 2].numpy()
    assert np.all(z >= 3.0 * 0.97) and np.all(z <= 3.0 * 1.031)  # at the wall, no longer in front
    grown = (out.log_scales - g.log_scales[kept]).exp()[:, 0].numpy()
    assert np.allclose(grown, after_z / before_z, rtol=1e-4)  # as large from the side view
    assert torch.equal(out.means[2], means[3])


def test_mcs_skips_when_what_it_may_move_draws_almost_nothing_of_its_views(expanded):
    """MCS may move only splats no photo shows: a scene of the photos' own splats alone (a
    tour whose photos cover its path) leaves it nothing to make consistent, so it skips and
    says why; with the anchor's and expansion's splats it runs, and the share it found is reported."""
    from glados.splats import Provenance

    state = expanded.load_state("mcs")
    cfg = _mcs_config(expanded, min_free_share=0.02)
    full = mcs_stage.run(state, expanded.priors, cfg, Emitter("mcs"))
    assert "skipped" not in full.reports["mcs"] and full.reports["mcs"]["free_share"] > 0.02
    photos_only = dataclasses.replace(state, gaussians=state.gaussians.select(Provenance.is_observed(state.gaussians.provenance)))
    skipped = mcs_stage.run(photos_only, expanded.priors, cfg, Emitter("mcs"))
    rep = skipped.reports["mcs"]
    assert rep["skipped"] is True and rep["free_share"] == 0.0 and "min_free_share" in rep["reason"]
    assert skipped.gaussians is photos_only.gaussians
    always = mcs_stage.run(photos_only, expanded.priors, _mcs_config(expanded, min_free_share=0.0), Emitter("mcs"))
    assert "skipped" not in always.reports["mcs"] and len(always.reports["mcs"]["steps"]) == 3
    # the share is what the free splats draw: all of each view where they are the whole scene
    views = mcs_stage.mcs_views(state, 2, 64)
    everything = torch.ones(len(state.gaussians), dtype=torch.bool)
    nothing = torch.zeros(len(state.gaussians), dtype=torch.bool)
    with torch.no_grad():
        alpha = sum(float(render(state.gaussians, v).alpha.sum()) for v in views) / sum(v.width * v.height for v in views)
    assert mcs_stage.free_share(state.gaussians, everything, views) == pytest.approx(alpha, rel=1e-3)
    assert mcs_stage.free_share(state.gaussians, nothing, views) == 0.0


def test_the_hole_search_draws_the_photos_splats_grown_so_cracks_between_them_are_no_holes():
    """The photos' last fit grows their splats, which closes the cracks a path pose sees
    between them; a hole no photo shows stays one. ``photo_splats_grown`` grows the photos'
    splats alone (not an anchor's, not generated ones)."""
    from glados.camera import look_at
    from glados.render import coverage
    from glados.splats import Gaussians, Provenance
    from glados.stages.expand import photo_splats_grown

    photo = look_at((0, 0, 0), (0, 0, 1), width=80, height=60, fov_y_deg=50)
    ys, xs = np.mgrid[0:60, 0:80]
    gap = (xs >= 38) & (xs < 42) & (ys >= 29) & (ys < 31)  # nothing of the wall was seen there
    rays = np.linalg.inv(photo.K) @ np.stack([xs[~gap] + 0.0, ys[~gap] + 0.0, np.ones((~gap).sum())])
    means = torch.from_numpy((rays * 3.0).T).float()  # the wall 3 m away, a splat per pixel
    pixel = 3.0 / photo.K[0, 0]
    wall = Gaussians.from_params(means, torch.full((len(means), 3), 0.3 * pixel), torch.full((len(means), 3), 0.5),
                                 torch.full((len(means),), 0.95), provenance=Provenance.observed(0))
    other = Gaussians.from_params(torch.tensor([[0.0, 2.0, 3.0], [0.5, 2.0, 3.0]]), torch.full((2, 3), 0.05),
                                  torch.ones(2, 3), torch.full((2,), 0.9))
    other.provenance = torch.tensor([Provenance.anchor(0), Provenance.generated("expand")])
    scene = Gaussians.concat([wall, other])
    closer = look_at((0, 0, 2.0), (0, 0, 3.0), width=80, height=60, fov_y_deg=50)  # a path pose
    plain = clean_holes(coverage(scene, closer).numpy(), 0.7, erode=False)
    grown_scene = photo_splats_grown(scene, 2.0)
    grown = clean_holes(coverage(grown_scene, closer).numpy(), 0.7, erode=False)
    uv, _ = closer.project(np.array([[x * 3.0, y * 3.0, 3.0] for x, y in [
        ((40 - photo.K[0, 2]) / photo.K[0, 0], (30 - photo.K[1, 2]) / photo.K[1, 1])]]))
    centre = tuple(np.round(uv[0]).astype(int))[::-1]
    assert plain.mean() > 0.6  # cracks everywhere between the wall's splats (measured: all of it)...
    assert grown[centre] and 0.03 < grown.mean() < 0.3 * plain.mean()  # ...grown: the gap alone (8 %)
    assert torch.allclose(grown_scene.log_scales[:len(wall)], wall.log_scales + float(np.log(2.0)))
    assert torch.equal(grown_scene.log_scales[len(wall):], other.log_scales)
    assert torch.equal(grown_scene.means, scene.means) and photo_splats_grown(scene, 1.0) is scene


def test_expansion_with_the_photos_splats_grown_fills_no_cracks_between_them(expanded):
    """On the small scene, the path's holes as the photos' splats are drawn are cracks between
    them: drawn grown (as the cpu preset's photo fit will grow them), the search finds none to
    fill, and the stage adds nothing."""
    from glados.stages import expand as expand_stage

    state = expanded.load_state("expand")
    reports = {}
    for growth in (1.0, 2.0):
        cfg = copy.deepcopy(expanded.session.config)
        cfg.expand.photo_growth = growth
        out = expand_stage.run(state, expanded.priors, cfg, Emitter("expand"))
        reports[growth] = (out.reports["expand"], len(out.gaussians))
    (plain, n_plain), (grown, n_grown) = reports[1.0], reports[2.0]
    # measured: 3.9 % of the path's pixels, two views filled with 63 splats; grown, 0 %
    assert plain["path_hole_ratio"]["before"] > 0.01 and plain["views"]
    assert grown["path_hole_ratio"]["before"] < 0.25 * plain["path_hole_ratio"]["before"]
    assert len(grown["views"]) < len(plain["views"]) and n_grown < n_plain
    assert (plain["photo_growth"], grown["photo_growth"]) == (1.0, 2.0)
