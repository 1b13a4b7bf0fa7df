"""PatchMatch stereo on the synthetic textured room: depth against the renderer's ground truth,
determinism, and refusals of ill-posed input."""

from __future__ import annotations

import numpy as np
import pytest

from glados.geometry.patchmatch import PatchMatchSettings, dense_stereo, dense_stereo_pair
from glados.render import render

from helpers.synthetic_scene import textured_room, three_cameras

SETTINGS = PatchMatchSettings(max_size=256)


@pytest.fixture(scope="module")
def room_pair():
    room = textured_room()
    cams = three_cameras(width=320, height=240)
    outs = [render(room, cams[k], (0.0, 0.0, 0.0)) for k in (0, 2)]
    images = [(o.rgb.detach().numpy().clip(0, 1) * 255).astype(np.uint8) for o in outs]
    depths = [o.depth.detach().numpy() for o in outs]
    a, b = cams[0], cams[2]
    rel = b.world_to_cam @ np.linalg.inv(a.world_to_cam)
    return images, depths, a, b, rel[:3, :3], rel[:3, 3]


def test_stereo_depth_matches_the_room_where_confident(room_pair):
    images, depths, a, b, R, t = room_pair
    si, sj = dense_stereo_pair(images[0], images[1], a.K, b.K, R, t, settings=SETTINGS)
    for sd, gt in ((si, depths[0]), (sj, depths[1])):
        assert sd.depth.shape == gt.shape and sd.confidence.shape == gt.shape
        mask = sd.valid & (gt > 0)
        assert mask.mean() > 0.3  # the two views share most of the room
        rel = np.abs(sd.depth[mask] - gt[mask]) / gt[mask]
        assert np.median(rel) < 0.02
        assert np.all(sd.confidence[~sd.valid] == 0) and np.all(sd.depth[~sd.valid] == 0)
        assert (rel > 0.05).mean() < 0.05  # few outliers survive the two-way check
        assert np.all(np.isfinite(sd.depth_sigma[mask])) and np.all(np.isinf(sd.depth_sigma[~sd.valid]))
        n = sd.normal[mask]
        np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-3)


def test_a_wrong_pose_is_not_confident(room_pair):
    images, _, a, b, R, t = room_pair
    good = dense_stereo(images[0], images[1], a.K, b.K, R, t, settings=SETTINGS)
    turn = np.array([[np.cos(0.15), 0, np.sin(0.15)], [0, 1, 0], [-np.sin(0.15), 0, np.cos(0.15)]])
    bad = dense_stereo(images[0], images[1], a.K, b.K, turn @ R, t, settings=SETTINGS)
    assert bad.valid.mean() < 0.5 * good.valid.mean()


def test_the_same_seed_gives_the_same_depth(room_pair):
    images, _, a, b, R, t = room_pair
    small = PatchMatchSettings(max_size=96, iterations=2)
    one = dense_stereo(images[0], images[1], a.K, b.K, R, t, settings=small, seed=3)
    two = dense_stereo(images[0], images[1], a.K, b.K, R, t, settings=small, seed=3)
    np.testing.assert_array_equal(one.depth, two.depth)
    np.testing.assert_array_equal(one.confidence, two.confidence)


def test_ill_posed_input_is_refused(room_pair):
    images, _, a, b, R, t = room_pair
    with pytest.raises(ValueError, match="degenerate baseline"):
        dense_stereo(images[0], images[1], a.K, b.K, R, np.zeros(3))
    with pytest.raises(ValueError, match="uint8"):
        dense_stereo(images[0].astype(np.float32), images[1], a.K, b.K, R, t)
    with pytest.raises(ValueError, match="rotation"):
        dense_stereo(images[0], images[1], a.K, b.K, 2 * R, t)
    with pytest.raises(ValueError, match="depth_range"):
        dense_stereo(images[0], images[1], a.K, b.K, R, t, (2.0, 1.0))
    with pytest.raises(ValueError, match="window"):
        PatchMatchSettings(window=4)


def test_a_rough_guess_guides_the_search_and_stereo_corrects_it(room_pair):
    images, depths, a, b, R, t = room_pair
    guesses = (depths[0] * 1.3, depths[1] * 0.8)  # a guess 20-30 % off, as the matches densified can be
    si, _ = dense_stereo_pair(images[0], images[1], a.K, b.K, R, t, settings=SETTINGS, guides=guesses)
    mask = si.valid & (depths[0] > 0)
    assert mask.mean() > 0.3
    assert np.median(np.abs(si.depth[mask] - depths[0][mask]) / depths[0][mask]) < 0.02
