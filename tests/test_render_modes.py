"""The two antialiasing conventions of 3DGS viewers, in our renderer (issue 16 item 2)."""

import numpy as np
import pytest
import torch

from glados.camera import Camera
from glados.render import conventions, render
from glados.splats import Gaussians

from conftest import random_gaussians


def _camera(w: int = 48, h: int = 32, f: float = 40.0) -> Camera:
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]])
    return Camera(K, np.eye(4), w, h)


def _one(sigma_px: float, opacity: float = 0.9, depth: float = 2.0, f: float = 40.0) -> Gaussians:
    """One round splat in the middle of the picture, of ``sigma_px`` pixels on the screen."""
    s = sigma_px * depth / f
    return Gaussians.from_params(torch.tensor([[0.0, 0.0, depth]]), torch.full((1, 3), s),
                                 torch.ones(1, 3), torch.tensor([opacity]))


@pytest.mark.parametrize("backend", ["cpu", "reference"])
def test_a_splat_smaller_than_a_pixel_is_dimmed_by_the_area_it_was_blurred_over(backend):
    cam = _camera()
    for sigma in (0.2, 0.5, 3.0):
        g = _one(sigma)
        classic = render(g, cam, backend=backend).alpha
        anti = render(g, cam, backend=backend, mode="antialiased").alpha
        s2 = sigma ** 2
        want = s2 / (s2 + conventions.EPS2D)  # sqrt(det ratio) of an isotropic splat
        ratio = float(anti.max() / classic.max())
        assert abs(ratio - want) < 0.02, (sigma, ratio, want)
        # the same footprint: only the opacity differs (where it stays above the alpha cut)
        on = anti > 2 * conventions.ALPHA_MIN
        assert torch.allclose(anti[on] / classic[on], torch.full_like(anti[on], ratio), rtol=0.03)


def test_both_backends_agree_in_the_antialiased_mode_and_it_has_gradients():
    cam = _camera(64, 48, 50.0)
    g = random_gaussians(300, seed=4)
    for t in (g.means, g.opacity_logits):
        t.requires_grad_(True)
    cpu = render(g, cam, backend="cpu", mode="antialiased")
    ref = render(g, cam, backend="reference", mode="antialiased")
    assert torch.allclose(cpu.rgb, ref.rgb, atol=2e-4)
    cpu.rgb.sum().backward()
    assert g.means.grad is not None and g.means.grad.abs().sum() > 0
    assert g.opacity_logits.grad.abs().sum() > 0


def test_an_unknown_mode_is_refused():
    with pytest.raises(ValueError, match="antialiased"):
        render(_one(1.0), _camera(), mode="mip")


def _subpixel_picture(noise: float, seed: int):
    """A picture made of splats smaller than a pixel (0.6 px, as our scenes' are), and its
    render with ``noise`` added as the photo: (splats, camera, photo)."""
    cam = _camera(48, 32, 40.0)
    gen = torch.Generator().manual_seed(seed)
    ys, xs = torch.meshgrid(torch.arange(32.0), torch.arange(48.0), indexing="ij")
    depth = 2.0
    pix = torch.stack([(xs.flatten() - 23.5) / 40 * depth, (ys.flatten() - 15.5) / 40 * depth,
                       torch.full((48 * 32,), depth)], -1)
    colours = (0.5 + 0.4 * torch.sin(xs.flatten()[:, None] / 3 + torch.tensor([0.0, 1.0, 2.0]))).clamp(0, 1)
    g = Gaussians.from_params(pix, torch.full((len(pix), 3), 0.6 * depth / 40), colours,
                              torch.full((len(pix),), 0.95))
    with torch.no_grad():
        photo = (render(g, cam).rgb + noise * torch.randn(32, 48, 3, generator=gen)).clamp(0, 1)
    return g, cam, photo


def test_a_fit_in_both_conventions_makes_them_agree_and_keeps_the_photo():
    """A picture made of splats smaller than a pixel (as our scenes are): dimmed in the
    antialiased convention until the fit in both grows what it must."""
    from glados.fitting.fit import Frame
    from glados.stages.both_conventions import fit_both_conventions
    from glados.stages.common import psnr

    g, cam, photo = _subpixel_picture(0.01, seed=3)
    frames = [Frame(photo, cam, name="view_a")]
    out, report = fit_both_conventions(g, frames, 120)
    before, after = report["before"]["view_a"], report["after"]["view_a"]
    print(before, after, report["steps"])
    # splats of 0.6 px: dimmed to 0.55 in the antialiased convention, as our scenes' median one
    assert before["classic_vs_spark"] < 30.0
    assert after["classic_vs_spark"] >= max(35.0, before["classic_vs_spark"] + 6.0)
    # both look like the photo: the worse of the two is far closer to it (on this made-up
    # picture Spark's 24.0 -> 40.1 dB, the classic render 40.0 -> 36.8)
    worst = lambda r: min(r["classic"], r["spark"])  # noqa: E731
    assert worst(after) >= worst(before) + 9.0 and worst(after) >= 36.0, (before, after)
    # it stopped once the two agreed and the classic render was back at 36 dB (40 of 120 steps)
    from glados.stages import both_conventions as bc

    assert report["steps"] < 120 and report["steps"] % bc.CHECK_EVERY == 0, report["steps"]
    assert after["classic_vs_spark"] >= bc.AGREE_DB and after["classic"] >= bc.KEEP_DB
    # (gsplat's antialiased mode, sorted by z, gains less on this grid: 27.1 -> 33.6 dB)
    assert after["classic_vs_antialiased"] >= before["classic_vs_antialiased"] + 4.0
    with torch.no_grad():  # the report says what a render shows
        assert abs(psnr(render(out, cam, mode="spark").rgb, render(out, cam).rgb)
                   - after["classic_vs_spark"]) < 0.05
    assert fit_both_conventions(g, frames, 0)[0] is g


def test_the_fit_in_both_conventions_goes_on_while_a_photo_is_under_36_db():
    """A photo the splats start 34 dB from (a tour's photos come to this fit at 20-24 dB): the
    two conventions agree within 50 steps, and stopping there (the rule that kept a photo at
    min(its start, 36 dB)) left it at 34.3 dB. The fit goes on to its most steps: 35.5 dB
    (35.1 with the squared term, which chases the picture's noise too: it weighs overlapping
    photos only)."""
    from glados.fitting.fit import Frame
    from glados.stages import both_conventions as bc
    from glados.stages.both_conventions import fit_both_conventions

    g, cam, photo = _subpixel_picture(0.02, seed=4)
    report = fit_both_conventions(g, [Frame(photo, cam, name="view_0")], 80)[1]
    before, after = report["before"]["view_0"], report["after"]["view_0"]
    assert before["classic"] < bc.KEEP_DB - 1.5 and after["classic_vs_spark"] >= bc.AGREE_DB  # they agree...
    assert report["steps"] == 80  # ...but the photo is not met yet, so it does not stop
    assert after["classic"] >= before["classic"] + 1.2, (before, after)


def test_the_agreement_weight_buys_agreement_where_the_photo_cannot_be_met():
    """Splats that cannot draw the photo (it is noise finer than they are): the photo terms
    alone leave the two conventions apart, a weight on their difference brings them together
    (at least 3 dB in 10 steps; 2.2 where the squared terms weigh the photo more, which they do
    for overlapping photos only)."""
    from glados.fitting.fit import Frame
    from glados.stages.both_conventions import fit_both_conventions

    cam = _camera(48, 32, 40.0)
    gen = torch.Generator().manual_seed(5)
    ys, xs = torch.meshgrid(torch.arange(0.0, 32.0, 2.0), torch.arange(0.0, 48.0, 2.0), indexing="ij")
    depth = 2.0
    pix = torch.stack([(xs.flatten() - 23.5) / 40 * depth, (ys.flatten() - 15.5) / 40 * depth,
                       torch.full((xs.numel(),), depth)], -1)
    g = Gaussians.from_params(pix, torch.full((len(pix), 3), 0.5 * depth / 40), torch.rand(len(pix), 3, generator=gen),
                              torch.full((len(pix),), 0.9))
    frames = [Frame(torch.rand(32, 48, 3, generator=gen), cam, name="view_a")]
    plain = fit_both_conventions(g, frames, 10)[1]
    weighed = fit_both_conventions(g, frames, 10, agreement_weight=4.0)[1]
    print(plain["after"], weighed["after"])
    assert plain["agreement_weight"] == 0.0 and weighed["agreement_weight"] == 4.0
    assert weighed["after"]["view_a"]["classic_vs_spark"] >= plain["after"]["view_a"]["classic_vs_spark"] + 3.0


@pytest.mark.parametrize("backend", ["cpu", "reference"])
def test_the_spark_mode_sorts_by_distance_from_the_camera(backend):
    """Two opaque splats that overlap on the screen, where camera z and distance from the
    camera disagree on which is in front: the classic and antialiased modes draw the nearer
    in z over the other, "spark" (Spark's default sort) the nearer in distance."""
    cam = _camera(64, 48, 40.0)
    means = torch.tensor([[0.0, 0.0, 2.0],     # on the axis: z 2.0, distance 2.0
                          [0.4, 0.0, 1.99]])   # off it: z 1.99 (in front by z), distance 2.03
    scale = 12.0 * 2.0 / 40.0  # 12 px on the screen: they overlap around x = 36
    g = Gaussians.from_params(means, torch.full((2, 3), scale), torch.tensor([[1.0, 0, 0], [0, 0, 1.0]]),
                              torch.tensor([0.99, 0.99]))
    x, y = 32 + 4, 24  # between the two centres (32 and 40 px), nearer the first
    for mode, front in (("classic", 2), ("antialiased", 2), ("spark", 0)):
        rgb = render(g, cam, backend=backend, mode=mode).rgb[y, x]
        assert int(rgb.argmax()) == front, (mode, rgb)
    with torch.no_grad():
        a = render(g, cam, backend=backend, mode="spark")
    assert torch.allclose(a.alpha, render(g, cam, backend=backend, mode="antialiased").alpha, atol=1e-5)


def test_both_backends_agree_in_the_spark_mode_with_frozen_splats_too():
    cam = _camera(64, 48, 50.0)
    g = random_gaussians(300, seed=5)
    frozen = random_gaussians(200, seed=6)
    cpu = render(g, cam, backend="cpu", mode="spark", fixed=frozen).rgb
    ref = render(Gaussians.concat([frozen, g]), cam, backend="reference", mode="spark").rgb
    assert torch.allclose(cpu, ref, atol=2e-3), float((cpu - ref).abs().max())
    assert not torch.allclose(cpu, render(g, cam, backend="cpu", mode="antialiased", fixed=frozen).rgb, atol=1e-3)
    with pytest.raises(ValueError, match="spark"):
        render(g, cam, mode="sparkle")


@pytest.mark.parametrize("backend", ["cpu", "reference"])
def test_render_modes_draws_and_differentiates_each_mode_as_render_does(backend):
    """One projection for several modes (the fit in both conventions) changes nothing that
    a render per mode gives: pixels and every parameter's gradient."""
    from glados.render import render_modes

    cam = _camera(64, 48, 50.0)
    modes = ("classic", "spark", "antialiased")
    weights = {m: torch.rand(48, 64, 3, generator=torch.Generator().manual_seed(k)) for k, m in enumerate(modes)}

    def grads(shared: bool):
        g = random_gaussians(300, seed=7)
        leaves = [g.means, g.log_scales, g.quats, g.opacity_logits, g.sh]
        for t in leaves:
            t.requires_grad_(True)
        outs = render_modes(g, cam, modes, backend=backend) if shared else \
            {m: render(g, cam, backend=backend, mode=m) for m in modes}
        sum(((outs[m].rgb * weights[m]).sum() + outs[m].alpha.sum()) for m in modes).backward()
        return {m: outs[m].rgb.detach() for m in modes}, [t.grad.clone() for t in leaves]

    (shared, g_shared), (apart, g_apart) = grads(True), grads(False)
    for m in modes:
        assert torch.allclose(shared[m], apart[m], atol=1e-5), (m, float((shared[m] - apart[m]).abs().max()))
    assert not torch.allclose(shared["classic"], shared["spark"], atol=1e-3)  # the modes differ
    for a, b in zip(g_shared, g_apart):
        assert torch.allclose(a, b, rtol=1e-3, atol=1e-4), float((a - b).abs().max())
    with torch.no_grad():  # and without autograd
        plain = render_modes(random_gaussians(300, seed=7), cam, modes, backend=backend)
    for m in modes:
        assert torch.allclose(plain[m].rgb, apart[m], atol=1e-4)
    with pytest.raises(ValueError, match="spark"):
        render_modes(random_gaussians(10), cam, ("classic", "sparkle"))


def test_overlapping_photos_that_disagree_in_colour_are_both_met_with_view_dependent_colour():
    """Two photos of the same splats from 20 degrees apart, the second a tint warmer (a tour's
    overlapping photos disagree so, and in their depths): one colour per splat meets neither,
    a colour per direction (degree-1 harmonics, ``view_dependent``) meets both."""
    from glados.camera import look_at
    from glados.fitting.fit import Frame
    from glados.stages.both_conventions import fit_both_conventions

    g, cam, photo = _subpixel_picture(0.0, seed=6)
    side = look_at((2.0 * np.sin(np.radians(20)), 0.0, 2.0 - 2.0 * np.cos(np.radians(20))), (0.0, 0.0, 2.0),
                   width=48, height=32, K=cam.K)
    with torch.no_grad():
        warmer = (render(g, side).rgb + torch.tensor([0.12, 0.04, -0.08])).clamp(0, 1)
    frames = [Frame(photo, cam, name="view_0"), Frame(warmer, side, name="view_1")]
    flat, flat_report = fit_both_conventions(g, frames, 80)
    shaded, shaded_report = fit_both_conventions(g, frames, 80, view_dependent=True)
    print(flat_report["after"], shaded_report["after"])
    assert flat.sh_degree == 0 and flat_report["sh_degree"] == 0
    assert shaded.sh_degree == 1 and shaded_report["sh_degree"] == 1
    assert shaded.sh[:, 1:].abs().amax() > 0.1  # the colour does turn with the direction
    for name in ("view_0", "view_1"):
        flat_db, shaded_db = flat_report["after"][name]["classic"], shaded_report["after"][name]["classic"]
        # measured: 30.6 / 31.8 dB with one colour, 38.7 / 38.8 with a colour per direction
        assert shaded_db >= flat_db + 5.0 and shaded_db >= 36.0, (name, flat_db, shaded_db)


def test_the_fit_in_both_conventions_moves_only_the_photos_splats_and_guards_them_as_it_goes():
    """Generated splats behind the photo's show through its cracks: the fit leaves them as they
    are (it fits the photos' own splats), and what the guard flags goes during the fit, so the
    fit makes up for it (with its Adam moments carried over for the rest)."""
    from glados.fitting.fit import Frame
    from glados.splats import Provenance
    from glados.stages.both_conventions import fit_both_conventions

    g, cam, photo = _subpixel_picture(0.02, seed=7)  # (never 36 dB: it does not stop before the guard)
    at = g.means[::3] * 1.2
    behind = Gaussians.from_params(at, torch.full((len(at), 3), 0.05),
                                   torch.rand(len(at), 3, generator=torch.Generator().manual_seed(1)),
                                   torch.full((len(at),), 0.9), provenance=Provenance.generated("refine"))
    scene = Gaussians.concat([g, behind])
    generated = ~Provenance.is_observed(scene.provenance)
    untouched, report = fit_both_conventions(scene, [Frame(photo, cam, name="view_0")], 30)
    kept = ~Provenance.is_observed(untouched.provenance)
    assert int(kept.sum()) == int(generated.sum()) and report["guarded"] == 0
    for name in ("means", "log_scales", "opacity_logits", "sh"):
        assert torch.equal(getattr(untouched, name)[kept], getattr(scene, name)[generated]), name
    assert not torch.equal(untouched.log_scales[~kept], scene.log_scales[~generated])  # the photo's did move

    flagged = lambda s: ~Provenance.is_observed(s.provenance) & (torch.arange(len(s)) % 2 == 0)  # noqa: E731
    guarded, report = fit_both_conventions(scene, [Frame(photo, cam, name="view_0")], 50, guard=flagged)
    left = int((~Provenance.is_observed(guarded.provenance)).sum())
    assert report["guarded"] == int(generated.sum()) - left > 0
    assert len(guarded) == len(scene) - report["guarded"]
    # the fit goes on with the rest (past its dip: 33.9 dB at the start, 33.4 after 30 steps)
    assert report["after"]["view_0"]["classic"] >= report["before"]["view_0"]["classic"] + 0.4, report


def test_where_photos_overlap_the_first_steps_fit_the_classic_convention_alone(monkeypatch):
    """Overlapping photos come to the fit far from their classic renders: its first
    CLASSIC_FIRST steps draw the classic convention alone (half a step's cost), the rest both;
    disjoint photos are fitted in both from the first step."""
    from glados.camera import look_at
    from glados.fitting.fit import Frame
    from glados.stages import both_conventions as bc

    g, cam, photo = _subpixel_picture(0.0, seed=8)
    side = look_at((0.4, 0.0, 0.05), (0.0, 0.0, 2.0), width=48, height=32, K=cam.K)
    with torch.no_grad():
        warmer = (render(g, side).rgb + torch.tensor([0.1, 0.0, -0.05])).clamp(0, 1)
    frames = [Frame(photo, cam, name="view_0"), Frame(warmer, side, name="view_1")]
    drawn = []
    real = bc.render_modes

    def recording(scene, camera, modes, *args, **kwargs):
        if "antialiased" not in modes:  # a step's render, not a look at the agreement
            drawn.append(tuple(modes))
        return real(scene, camera, modes, *args, **kwargs)

    monkeypatch.setattr(bc, "render_modes", recording)
    steps = bc.CLASSIC_FIRST + 3
    _, overlapping = bc.fit_both_conventions(g, frames, steps, view_dependent=True)
    both = ("classic", bc.other_convention(None))
    assert drawn == [("classic",)] * (2 * bc.CLASSIC_FIRST) + [both] * 6
    assert overlapping["classic_first"] == bc.CLASSIC_FIRST and overlapping["steps"] == steps
    drawn.clear()
    _, disjoint = bc.fit_both_conventions(g, frames[:1], steps)
    assert drawn == [both] * steps and disjoint["classic_first"] == 0


def test_a_path_view_that_asks_to_stay_covered_has_the_fit_close_the_cracks_it_sees():
    """A view off the photo, nearer the wall, sees cracks between the photo's splats that the
    photo's own terms leave as they are (here: a part of the photo its frame does not weigh,
    as sharpening leaves cracks on a tour's path); with that view asking to stay opaque
    (``coverage``) the fit closes them (measured: 59 % of that side's pixels, then none)."""
    from glados.camera import look_at
    from glados.fitting.fit import Frame
    from glados.stages.both_conventions import fit_both_conventions

    g, cam, _ = _subpixel_picture(0.0, seed=5)
    g.log_scales = g.log_scales + float(np.log(0.35))  # splats of 0.2 px: cracks from nearer
    with torch.no_grad():
        photo = render(g, cam).rgb
    weighed = torch.ones(32, 48, dtype=torch.bool)
    weighed[:, 24:] = False
    frames = [Frame(photo, cam, mask=weighed, name="view_0")]
    near = look_at((0.05, 0.0, 1.33), (0.0, 0.0, 2.0), width=48, height=32, K=cam.K)  # the wall 3x nearer

    def holes(scene):
        with torch.no_grad():
            return float((render(scene, near).alpha < 0.5)[:, 28:].float().mean())  # the unweighed side

    plain, plain_report = fit_both_conventions(g, frames, 20)
    covered, covered_report = fit_both_conventions(g, frames, 20, coverage=[near], coverage_weight=3.0)
    assert holes(plain) > 0.3 and holes(covered) < 0.2 * holes(plain)
    assert covered_report["coverage"] == {"views": 1, "weight": 3.0} and plain_report["coverage"]["views"] == 0
