import numpy as np
import pytest
import torch

from glados.camera import look_at
from glados.fitting.fit import FitConfig, Frame, fit, ssim
from glados.render import render
from glados.splats import Gaussians, Provenance

from conftest import random_gaussians


def psnr(a: torch.Tensor, b: torch.Tensor) -> float:
    return float(-10 * torch.log10(((a - b) ** 2).mean()))


def _ring_cameras(n: int, size: int = 96):
    return [
        look_at((3 * np.sin(a), 0.3, 4 - 3 * np.cos(a)), (0, 0, 4), width=size, height=size, fov_y_deg=50)
        for a in np.linspace(-0.6, 0.6, n)
    ]


@pytest.mark.timeout(60)
def test_fit_recovers_a_known_scene_from_its_renders():
    truth = random_gaussians(2000, seed=11)
    cams = _ring_cameras(4)
    with torch.no_grad():
        frames = [Frame(render(truth, c).rgb, c) for c in cams]
    start = truth.clone()
    gen = torch.Generator().manual_seed(3)
    start.means += 0.02 * torch.randn(start.means.shape, generator=gen)
    start.sh[:, 0] += 0.5 * torch.randn(start.sh[:, 0].shape, generator=gen)
    start.opacity_logits[:] = 0.0
    start.log_scales += 0.2
    with torch.no_grad():
        before = [psnr(render(start, f.camera).rgb, f.image) for f in frames]
    cfg = FitConfig(steps=300, lr_means=1e-3, lr_colour=1e-2, lr_opacity=5e-2, lr_scales=5e-3)
    seen = []
    fitted, report = fit(start, frames, cfg, progress=lambda s, t, l: seen.append((s, t)))
    with torch.no_grad():
        after = [psnr(render(fitted, f.camera).rgb, f.image) for f in frames]
    assert max(before) < 25
    assert min(after) >= 30, after
    assert seen[-1] == (300, 300) and len(report.losses) == 300
    assert np.mean(report.losses[-20:]) < np.mean(report.losses[:20])


def test_frozen_gaussians_do_not_change():
    g = random_gaussians(600, seed=12)
    g.provenance[:300] = Provenance.generated("expand")
    cams = _ring_cameras(2, 48)
    frames = [Frame(torch.full((48, 48, 3), 0.5), c) for c in cams]
    trainable = ~Provenance.is_observed(g.provenance)
    fitted, _ = fit(g, frames, FitConfig(steps=20, lr_colour=1e-2), trainable=trainable)
    frozen = ~trainable
    for name in ["means", "log_scales", "quats", "opacity_logits", "sh"]:
        assert torch.equal(getattr(fitted, name)[frozen], getattr(g, name)[frozen]), name
        assert not torch.equal(getattr(fitted, name)[trainable], getattr(g, name)[trainable]), name


def test_masked_loss_ignores_pixels_outside_the_mask():
    g = random_gaussians(300, seed=13)
    cam = _ring_cameras(1, 40)[0]
    target = torch.zeros(40, 40, 3)
    mask = torch.zeros(40, 40)
    a, _ = fit(g, [Frame(target, cam, mask=mask + 1e-9 * 0)], FitConfig(steps=5))
    # an all-zero mask supervises nothing: only the scale regulariser acts
    assert torch.allclose(a.sh, g.sh) and torch.allclose(a.means, g.means)


def test_densification_keeps_provenance_in_step():
    g = random_gaussians(400, seed=14)
    g.provenance[200:] = Provenance.generated("refine")
    cam = _ring_cameras(1, 64)[0]
    target = torch.rand(64, 64, 3)
    cfg = FitConfig(steps=40, densify=True, densify_start=5, densify_every=10, lr_colour=1e-2)
    out, report = fit(g, [Frame(target, cam)], cfg)
    assert report.n_after == len(out) == len(out.provenance)
    assert report.n_after != report.n_before
    assert set(out.provenance.unique().tolist()) <= {0, Provenance.generated("refine")}


def test_ssim_of_identical_images_is_one_and_drops_with_noise():
    img = torch.rand(32, 32, 3)
    assert float(ssim(img, img)) == pytest.approx(1.0, abs=1e-5)
    noisy = (img + 0.2 * torch.randn_like(img)).clamp(0, 1)
    assert float(ssim(img, noisy)) < 0.9


def test_frame_validation():
    cam = _ring_cameras(1, 16)[0]
    with pytest.raises(ValueError):
        Frame(torch.zeros(8, 16, 3), cam)
    with pytest.raises(ValueError):
        fit(Gaussians.empty(), [], FitConfig())


def test_ssim_map_is_kornias():
    # our one-pass SSIM against an independent implementation of the same definition
    from kornia.metrics import ssim as kornia_ssim

    from glados.fitting.fit import ssim_map

    gen = torch.Generator().manual_seed(3)
    for h, w in ((48, 64), (19, 23)):
        a = torch.rand(h, w, 3, generator=gen)
        b = (a + 0.2 * torch.randn(h, w, 3, generator=gen)).clamp(0, 1)
        want = kornia_ssim(a.permute(2, 0, 1)[None], b.permute(2, 0, 1)[None], 11, max_val=1.0)[0].mean(0)
        got = ssim_map(a, b)
        assert got.shape == (h, w) and (got - want).abs().max() < 1e-5
        assert 0.1 < float(got.mean()) < 0.9



@pytest.mark.parametrize("fused", [True, False])
def test_the_fits_adam_steps_as_torchs(fused, monkeypatch):
    from glados.fitting.adam import Adam

    if not fused:
        monkeypatch.delattr(torch, "_fused_adam_")
    gen = torch.Generator().manual_seed(4)
    start = torch.randn(50, 3, generator=gen)
    ours, theirs = start.clone(), torch.nn.Parameter(start.clone())
    adam, reference = Adam(ours, lr=0.05, eps=1e-15), torch.optim.Adam([theirs], lr=0.05, eps=1e-15)
    for _ in range(6):
        grad = torch.randn(50, 3, generator=gen)
        adam.step(grad)
        theirs.grad = grad.clone()
        reference.step()
    assert not torch.equal(ours, start)
    assert torch.allclose(ours, theirs.detach(), atol=1e-6)


def test_the_fits_adam_reads_a_strided_gradient_as_it_is():
    """A gradient that is a slice of a bigger one (the backward of a concatenation gives such):
    torch's fused kernel alone reads its memory as if it were dense."""
    from glados.fitting.adam import Adam

    gen = torch.Generator().manual_seed(6)
    whole = torch.randn(40, 4, 3, generator=gen)
    grad = whole[:, 1]  # every fourth row of the buffer
    assert not grad.is_contiguous()
    ours, theirs = torch.zeros(40, 3), torch.nn.Parameter(torch.zeros(40, 3))
    Adam(ours, lr=0.1).step(grad)
    theirs.grad = grad.clone()
    torch.optim.Adam([theirs], lr=0.1).step()
    assert torch.allclose(ours, theirs.detach(), atol=1e-6)


def test_a_fit_keeps_base_colours_that_8_bit_formats_hold(tmp_path):
    """A photo brighter than its half-opaque splats can draw asks their colours above 1: with
    colour_range (the default) the fit keeps each splat's base colour within [0, 1], so the
    .splat file (8-bit colours, clipped at 1) draws the fitted scene as the .ply does; without
    it the colours leave that range and the .splat draws something else."""
    from glados.io.splat import read_splat, write_splat
    from glados.render.sh import C0

    start = random_gaussians(400, seed=21)
    start.opacity_logits[:] = -1.0  # ~27 % opaque each: a white photo needs colours above 1
    cams = _ring_cameras(2)
    frames = [Frame(torch.full((c.height, c.width, 3), 0.97), c) for c in cams]
    scores = {}
    for on in (True, False):
        cfg = FitConfig(steps=60, lr_colour=5e-2, lr_opacity=0.0, lr_means=0.0, lr_scales=0.0, lr_rotation=0.0,
                        random_background=False, colour_range=on)
        fitted, _ = fit(start, frames, cfg)
        base = C0 * fitted.sh[:, 0] + 0.5
        path = write_splat(tmp_path / f"colour-range-{on}.splat", fitted)
        with torch.no_grad():
            ours = render(fitted, cams[0]).rgb
            eight_bit = render(read_splat(path), cams[0]).rgb
        scores[on] = (float(base.max()), psnr(eight_bit, ours))
    assert scores[True][0] <= 1.0 + 1e-6 and scores[True][1] >= 45.0, scores
    assert scores[False][0] > 1.2 and scores[False][1] < scores[True][1] - 10, scores
