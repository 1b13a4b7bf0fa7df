"""A view's depth from an overlapping pair: stereo where measured, a guess elsewhere, and one
surface for what both views see."""

from __future__ import annotations

import numpy as np

from glados.geometry.patchmatch import StereoDepth
from glados.priors.classical.stereo_depth import FusedDepth, agree_with_other, forward_warp_depth, fuse_stereo
from glados.render import render

from helpers.synthetic_scene import textured_room, three_cameras


def _room():
    room, cams = textured_room(), three_cameras(width=160, height=120)
    outs = [render(room, cams[k], (0.0, 0.0, 0.0)) for k in (0, 2)]
    images = [(o.rgb.detach().numpy().clip(0, 1) * 255).astype(np.uint8) for o in outs]
    depths = [o.depth.detach().numpy() for o in outs]
    rel = cams[2].world_to_cam @ np.linalg.inv(cams[0].world_to_cam)
    return images, depths, cams[0], cams[2], rel[:3, :3], rel[:3, 3]


def test_one_view_seen_from_the_other_and_one_surface_for_both():
    images, depths, a, b, R, t = _room()
    seen = forward_warp_depth(depths[0], a.K, R, t, b.K, (b.width, b.height))
    both = (seen > 0) & (depths[1] > 0)
    assert both.mean() > 0.5
    assert np.median(np.abs(seen[both] - depths[1][both]) / depths[1][both]) < 0.01
    # b's guess 20 % too far where it measured nothing: it takes a's surface, which is nearer
    measured = np.zeros_like(both)
    measured[:, :40] = True
    guess = FusedDepth(np.where(measured, depths[1], 1.2 * depths[1]).astype(np.float32),
                       np.ones_like(depths[1]), measured)
    agreed = agree_with_other(guess, depths[0], a.K, R, t, b.K)
    fixed = both & ~measured
    assert np.median(np.abs(agreed.depth[fixed] - depths[1][fixed]) / depths[1][fixed]) < 0.01
    assert np.array_equal(agreed.depth[measured], guess.depth[measured])  # stereo's own depth stays
    # a guess much nearer than a's surface is an occluder a does not see: kept
    near = FusedDepth((0.5 * depths[1]).astype(np.float32), np.ones_like(depths[1]), np.zeros_like(both))
    assert np.array_equal(agree_with_other(near, depths[0], a.K, R, t, b.K).depth, near.depth)


def test_stereo_where_measured_and_the_guess_blended_in_elsewhere():
    images, depths, a, *_ = _room()
    valid = np.zeros(depths[0].shape, bool)
    valid[::2, ::2] = True
    valid[:, 80:] = False  # the right half unmeasured
    valid &= depths[0] > 0
    stereo = StereoDepth(np.where(valid, depths[0], 0).astype(np.float32), valid.astype(np.float32),
                         np.zeros(depths[0].shape + (3,), np.float32), valid, np.zeros_like(depths[0]),
                         np.where(valid, 0.01, np.inf).astype(np.float32))
    fused = fuse_stereo(images[0], a.K, stereo, long_side=160, prior=depths[0] * 1.1)
    assert np.array_equal(fused.depth[valid], depths[0][valid]) and np.array_equal(fused.measured, valid)
    def error(cols):
        d, f = depths[0][:, cols], fused.depth[:, cols]
        return float(np.median(np.abs(f[d > 0] - d[d > 0]) / d[d > 0]))
    # the guess (10 % off) pulled to the measured depth next to it, and no worse than itself far away
    assert error(slice(80, 86)) < 0.05 and error(slice(130, 160)) < 0.12
    assert np.all(fused.confidence[~valid] < fused.confidence[valid].min())
    nothing = StereoDepth(*(np.zeros_like(x) for x in (stereo.depth, stereo.confidence, stereo.normal)),
                          np.zeros_like(valid), stereo.reproj_error, stereo.depth_sigma)
    assert fuse_stereo(images[0], a.K, nothing) is None
