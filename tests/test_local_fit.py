"""Fitting new splats in the crops they fill, and the probes' alpha updated from the new splats alone."""

import numpy as np
import torch

from glados.camera import Camera
from glados.settings.config import preset
from glados.render import render
from glados.splats import Gaussians, Provenance
from glados.stages.expand import probe_alphas, with_added
from glados.stages.local_fit import crop_box, crop_boxes, fit_in_crop, reaching_into

from conftest import random_gaussians


def _camera(w: int = 96, h: int = 64) -> Camera:
    return Camera.from_fov(w, h, 50.0)


def test_crop_boxes_follow_the_pieces_of_a_fill():
    mask = np.zeros((64, 96), bool)
    mask[:, :2] = True          # a strip along the left edge
    mask[:, 93:] = True         # and one along the right edge
    boxes = crop_boxes(mask, pad=4, min_size=16)
    assert len(boxes) == 2
    for x0, y0, w, h in boxes:
        assert w <= 16 and h == 64                # thin, not the whole view
        assert mask[y0:y0 + h, x0:x0 + w].any()
    covered = np.zeros_like(mask)
    for x0, y0, w, h in boxes:
        covered[y0:y0 + h, x0:x0 + w] = True
    assert covered[mask].all()
    # a speck in a corner grows to the minimum size and stays inside the image
    speck = np.zeros((64, 96), bool)
    speck[63, 95] = True
    assert crop_box(speck, pad=2, min_size=16) == (80, 48, 16, 16)
    assert crop_boxes(np.zeros((8, 8), bool)) == []


def test_splats_reaching_into_a_crop():
    cam = _camera()
    g = random_gaussians(300, seed=1, spread=3.0)
    reach = reaching_into(g, cam.cropped(0, 0, 24, 16)).numpy()
    uv, z = cam.project(g.means.numpy().astype(float))
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < 24) & (uv[:, 1] >= 0) & (uv[:, 1] < 16) & (z > 0)
    assert inside.any() and reach[inside].all()      # every splat centred in the crop
    assert not reach.all()                           # but not the whole scene


def test_new_splats_are_fitted_in_their_crop_and_the_scene_is_left_alone():
    cam = _camera()
    H, W = cam.height, cam.width
    depth = torch.full((H, W), 3.0)
    grey = torch.full((H, W, 3), 0.5)
    hole = np.zeros((H, W), bool)
    hole[20:36, 60:80] = True
    scene = Gaussians.from_pixels(grey, depth, cam, Provenance.observed(0), mask=torch.from_numpy(~hole))
    target = grey.clone()
    target[torch.from_numpy(hole)] = torch.tensor([0.9, 0.2, 0.1])
    # the new splats start with the wrong colour; the fit must bring them to the target
    new = Gaussians.from_pixels(torch.full((H, W, 3), 0.2), depth, cam, Provenance.generated("expand"),
                                mask=torch.from_numpy(hole))
    cfg = preset("cpu").fit_config(100, seed=0)
    fitted = fit_in_crop(scene, new, cam, target, hole, cfg, extent=1.0)
    assert len(fitted) == len(new)
    with torch.no_grad():
        before = render(Gaussians.concat([scene, new]), cam).straight_rgb()
        after = render(Gaussians.concat([scene, fitted]), cam).straight_rgb()
    err = lambda img: float((img - target)[torch.from_numpy(hole)].abs().mean())  # noqa: E731
    assert err(after) < 0.6 * err(before)
    assert torch.equal(scene.means, Gaussians.from_pixels(grey, depth, cam, Provenance.observed(0),
                                                          mask=torch.from_numpy(~hole)).means)


def test_probe_alpha_from_the_added_splats_alone_equals_a_whole_render():
    cams = [_camera(), _camera().with_pose(np.array([[0.96, 0, -0.28, 0.1], [0, 1, 0, 0], [0.28, 0, 0.96, 0],
                                                     [0, 0, 0, 1]]))]
    scene = random_gaussians(400, seed=2, spread=2.0)
    added = random_gaussians(60, seed=3, spread=2.0, depth=3.0)
    incremental = with_added(probe_alphas(scene, cams), added, cams)
    whole = probe_alphas(Gaussians.concat([scene, added]), cams)
    for a, b in zip(incremental, whole):
        assert np.abs(a - b).max() < 1e-3
