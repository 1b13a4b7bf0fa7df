import math

import numpy as np
import pytest
import torch

from glados.camera import look_at
from glados.splats import SH_C0, Gaussians, Provenance

from conftest import random_gaussians


def test_from_pixels_one_gaussian_per_valid_pixel():
    cam = look_at((0, 0, -3), (0, 0, 0), width=8, height=6, fov_y_deg=40)
    rgb = torch.rand(6, 8, 3)
    depth = torch.full((6, 8), 2.5)
    depth[0, 0] = 0.0          # invalid depth
    depth[1, 1] = float("nan")
    mask = torch.ones(6, 8, dtype=torch.bool)
    mask[5, 7] = False
    g = Gaussians.from_pixels(rgb, depth, cam, Provenance.observed(1), mask=mask)
    assert len(g) == 48 - 3
    assert torch.all(g.provenance == 1)
    assert torch.allclose(g.scales(), torch.full_like(g.scales(), 2.5 / cam.fx / math.sqrt(2)), rtol=1e-5)
    assert torch.allclose(g.opacities(), torch.full((len(g),), 0.8), atol=1e-6)
    assert torch.allclose(g.rgb(), rgb[depth.isfinite() & (depth > 0) & mask], atol=1e-6)
    assert torch.allclose(g.unit_quats(), torch.tensor([1.0, 0, 0, 0]).expand(len(g), 4))
    uv, z = cam.project(g.means.double().numpy())
    assert np.allclose(z, 2.5, atol=1e-5)
    assert np.allclose(uv[0], [1, 0], atol=1e-4)  # pixel (0,1) is the first valid one


def test_concat_select_prune_keep_fields_together():
    a = random_gaussians(10, seed=1)
    b = random_gaussians(5, seed=2, sh_degree=2)
    b.provenance[:] = Provenance.generated("expand")
    c = Gaussians.concat([a, b])
    assert len(c) == 15 and c.sh_degree == 2
    assert torch.all(c.sh[:10, 1:] == 0)
    sel = c.select(torch.tensor([0, 12]))
    assert sel.provenance.tolist() == [0, Provenance.generated("expand")]
    pruned = c.prune(Provenance.is_observed(c.provenance))
    assert len(pruned) == 5 and torch.equal(pruned.means, b.means)


def test_shapes_are_validated():
    g = random_gaussians(4)
    with pytest.raises(ValueError):
        Gaussians(g.means, g.log_scales[:3], g.quats, g.opacity_logits, g.sh, g.provenance)
    with pytest.raises(ValueError):
        Gaussians(g.means, g.log_scales, g.quats, g.opacity_logits, torch.zeros(4, 2, 3), g.provenance)


def test_provenance_codes_and_names():
    assert Provenance.name(Provenance.observed(0)) == "observed:view0"
    assert Provenance.name(Provenance.anchor()) == "anchor"
    assert Provenance.name(Provenance.generated("refine")) == "generated:refine"
    assert Provenance.category(Provenance.generated("expand")) == "generated"
    with pytest.raises(ValueError):
        Provenance.generated("nonsense")


def test_activation_and_covariance():
    g = random_gaussians(20, seed=3)
    cov = g.covariances()
    s = g.scales()
    evals = torch.linalg.eigvalsh(cov)
    assert torch.allclose(evals.sort(-1).values, (s**2).sort(-1).values, rtol=1e-4, atol=1e-9)
    assert torch.allclose(g.rgb(), (g.sh[:, 0] * SH_C0 + 0.5).clamp(0, 1))
