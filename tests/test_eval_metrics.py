"""Metric functions on inputs with known answers."""


import numpy as np
import pytest
import torch

from glados.camera import look_at
from glados.eval import metrics as M
from glados.eval.report import line_plot
from glados.geometry.panorama import yaw_matrix
from glados.splats import Gaussians, Provenance

from conftest import random_gaussians


def test_identical_images_and_a_known_error():
    img = torch.rand(20, 30, 3)
    assert M.psnr(img, img) == float("inf") and M.ssim(img, img) == pytest.approx(1.0, abs=1e-5)
    assert M.psnr(torch.zeros(4, 4, 3), torch.full((4, 4, 3), 0.1)) == pytest.approx(20.0)


def test_rotation_error_of_a_known_rotation():
    a = np.eye(4)
    b = np.eye(4)
    b[:3, :3] = yaw_matrix(30).T
    ours_b = np.eye(4)
    ours_b[:3, :3] = yaw_matrix(24).T
    assert M.rotation_error_deg(a, b, a, b) == pytest.approx(0.0, abs=1e-6)
    assert M.rotation_error_deg(a, ours_b, a, b) == pytest.approx(6.0, abs=1e-6)


def test_coverage_of_a_full_and_a_half_empty_view():
    cam = look_at((0, 0, 0), (0, 0, 1), width=40, height=30, fov_y_deg=40)
    depth = torch.full((30, 40), 3.0)
    rgb = torch.rand(30, 40, 3)
    full = Gaussians.from_pixels(rgb, depth, cam, 0, opacity=0.99)
    full.log_scales += float(np.log(2.0))
    mask = torch.zeros(30, 40, dtype=torch.bool)
    mask[:, :20] = True
    half = Gaussians.from_pixels(rgb, depth, cam, 0, mask=mask, opacity=0.99)
    half.log_scales += float(np.log(1.3))
    assert M.coverage_along(full, [cam])[0] < 0.01
    assert M.coverage_along(half, [cam])[0] == pytest.approx(0.5, abs=0.04)  # splats spill ~1 px over the edge


def test_photo_error_is_zero_for_a_view_of_the_photo_and_measures_a_shift():
    cam = look_at((0, 0, 0), (0, 0, 1), width=48, height=36)
    rng = np.random.default_rng(0)
    photo = rng.random((36, 48, 3)).astype(np.float32)
    depth = np.full((36, 48), 2.0, np.float32)
    alpha = np.ones((36, 48), np.float32)
    mse, n = M.photo_error(photo, depth, alpha, cam, photo, cam)
    assert mse == pytest.approx(0.0, abs=1e-10) and n == 36 * 48
    shifted = np.roll(photo, 3, axis=1)
    mse, n = M.photo_error(shifted, depth, alpha, cam, photo, cam)
    assert mse == pytest.approx(float(((shifted - photo) ** 2).mean()), rel=1e-5)


def test_consistency_error_sees_a_view_dependent_scene():
    g = random_gaussians(3000, seed=9)
    cams = [look_at((x, 0, 0), (0, 0, 4), width=64, height=48) for x in (-0.2, 0.0, 0.2)]
    clean = M.consistency_error(g, cams)
    wobbly = g.with_sh_degree(1)
    wobbly.sh[:, 1:] = 2.0 * torch.randn(wobbly.sh[:, 1:].shape, generator=torch.Generator().manual_seed(1))
    assert clean < 0.02
    assert M.consistency_error(wobbly, cams) > 2 * clean


def test_generated_share_counts_and_areas():
    cam = look_at((0, 0, 0), (0, 0, 1), width=40, height=30, fov_y_deg=40)
    depth = torch.full((30, 40), 3.0)
    left = torch.zeros(30, 40, dtype=torch.bool)
    left[:, :10] = True
    obs = Gaussians.from_pixels(torch.rand(30, 40, 3), depth, cam, Provenance.observed(0), mask=~left, opacity=0.99)
    gen = Gaussians.from_pixels(torch.rand(30, 40, 3), depth, cam, Provenance.generated("expand"), mask=left,
                                opacity=0.99)
    share = M.generated_share(Gaussians.concat([obs, gen]), [cam])
    assert share["generated_gaussians"] == pytest.approx(0.25, abs=1e-6)
    assert share["generated_area"] == pytest.approx(0.25, abs=0.05)


def test_line_plot_draws(tmp_path):
    p = line_plot({"a": [0.0, 0.5, 1.0], "b": [1.0, 0.2, 0.0]}, tmp_path / "p.png", "t", "y")
    from PIL import Image

    arr = np.asarray(Image.open(p))
    assert arr.shape == (300, 640, 3) and (arr != 255).any()
