"""Photo fits that keep the geometry: the photos' splats stay near their rays."""

from __future__ import annotations

import math

import numpy as np
import torch

from glados.camera import look_at
from glados.fitting.fit import FitConfig, Frame, fit
from glados.splats import Gaussians, Provenance
from glados.stages.keep_geometry import photo_bounds


def _splats(provenance: list[int]) -> Gaussians:
    n = len(provenance)
    means = torch.tensor([[0.0, 0.0, 2.0 + 0.1 * i] for i in range(n)])
    return Gaussians.from_params(means, torch.full((n, 3), 0.01), torch.full((n, 3), 0.5), torch.full((n,), 0.9),
                                 provenance=torch.tensor(provenance))


def test_bounds_pull_a_photo_splat_back_to_its_ray_and_leave_the_others():
    cam = look_at(np.zeros(3), np.array([0.0, 0.0, 1.0]), width=64, height=48, fov_y_deg=50.0)
    g = _splats([Provenance.observed(0), Provenance.observed(0), Provenance.anchor()])
    bounds = photo_bounds(g, [cam], along=0.03, across_px=1.0, grow=2.0)
    means = g.means.clone()
    means[0] = torch.tensor([0.0, 0.0, 3.0])  # 50 % deeper along its ray
    means[1] = torch.tensor([0.5, 0.0, 2.1])  # far off its ray
    means[2] = torch.tensor([5.0, 5.0, 5.0])  # an anchor's splat: free
    log_scales = g.log_scales.clone()
    log_scales[1] += 3.0
    bounds.apply_(means, log_scales)
    assert torch.allclose(means[0], torch.tensor([0.0, 0.0, 2.06]), atol=1e-6)  # at the bound, on its ray
    off = means[1, :2].norm() / means[1, 2]
    assert off <= 1.0 / float(cam.K[0, 0]) + 1e-6 and abs(float(means[1, 2]) - 2.1) < 0.03 * 2.1 + 1e-6
    assert torch.equal(means[2], torch.tensor([5.0, 5.0, 5.0]))
    assert torch.allclose(log_scales[1], g.log_scales[1] + math.log(2.0))
    assert photo_bounds(g, [cam], along=0.0) is None


def test_a_bounded_fit_cannot_buy_the_photo_by_moving_splats_off_the_surface():
    torch.manual_seed(0)
    cam = look_at(np.zeros(3), np.array([0.0, 0.0, 1.0]), width=48, height=36, fov_y_deg=50.0)
    n = 300
    xy = torch.rand(n, 2) * 1.6 - 0.8
    means = torch.cat([xy, torch.full((n, 1), 2.0)], 1)
    g = Gaussians.from_params(means, torch.full((n, 3), 0.03), torch.rand(n, 3), torch.full((n,), 0.9),
                              provenance=torch.full((n,), Provenance.observed(0)))
    target = torch.rand(36, 48, 3)  # nothing the surface can show: an unbounded fit moves splats anywhere
    cfg = FitConfig(steps=40, lr_means=5e-3, random_background=False)
    free, _ = fit(g, [Frame(target, cam, name="view_0")], cfg)
    held, _ = fit(g, [Frame(target, cam, name="view_0")], cfg, bounds=photo_bounds(g, [cam], along=0.03))
    ray = g.means / g.means.norm(dim=-1, keepdim=True)
    ratio = lambda x: ((x.means * ray).sum(-1) / g.means.norm(dim=-1) - 1).abs()  # noqa: E731  (depth moved)
    assert float(ratio(free).max()) > 0.03  # the free fit does move them
    assert float(ratio(held).max()) <= 0.03 + 1e-5
    assert float(held.log_scales.amax(-1).max()) <= float(g.log_scales.amax(-1).max()) + math.log(2.0) + 1e-5
