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


def test_a_fit_in_both_conventions_makes_them_agree_and_keeps_the_photo():
    """A picture made of splats smaller than a pixel (as our scenes are): dimmed in the
    antialiased convention until the fit in both grows what it must."""
    from glados.optim import Frame
    from glados.stages.both_conventions import fit_both_conventions
    from glados.stages.common import psnr

    cam = _camera(48, 32, 40.0)
    gen = torch.Generator().manual_seed(3)
    ys, xs = torch.meshgrid(torch.arange(32.0), torch.arange(48.0), indexing="ij")
    depth = 2.0
    pix = torch.stack([(xs.flatten() - 23.5) / 40 * depth, (ys.flatten() - 15.5) / 40 * depth,
                       torch.full((48 * 32,), depth)], -1)
    colours = (0.5 + 0.4 * torch.sin(xs.flatten()[:, None] / 3 + torch.tensor([0.0, 1.0, 2.0]))).clamp(0, 1)
    g = Gaussians.from_params(pix, torch.full((len(pix), 3), 0.6 * depth / 40), colours,
                              torch.full((len(pix),), 0.95))
    with torch.no_grad():
        photo = render(g, cam).rgb + 0.01 * torch.randn(32, 48, 3, generator=gen)
    frames = [Frame(photo.clamp(0, 1), cam, name="view_a")]
    out, report = fit_both_conventions(g, frames, 120)
    before, after = report["before"]["view_a"], report["after"]["view_a"]
    print(before, after)
    # splats of 0.6 px: dimmed to 0.55 in the antialiased convention, as our scenes' median one
    assert before["classic_vs_antialiased"] < 30.0
    assert after["classic_vs_antialiased"] >= max(35.0, before["classic_vs_antialiased"] + 6.0)
    # both look like the photo: the worse of the two conventions is far closer to it (on this
    # made-up picture the classic one gives up some to get there: 40.0 -> 33.4, with the
    # antialiased one 26.8 -> 36.5; on the bundled pair's scene it gained 1.5 dB instead)
    worst = lambda r: min(r["classic"], r["antialiased"])  # noqa: E731
    assert worst(after) >= worst(before) + 6.0 and worst(after) >= 32.0, (before, after)
    with torch.no_grad():  # the report says what a render shows
        assert abs(psnr(render(out, cam, mode="antialiased").rgb, render(out, cam).rgb)
                   - after["classic_vs_antialiased"]) < 0.05
    assert fit_both_conventions(g, frames, 0)[0] is g
