"""Global alignment on a synthetic textured scene rendered by our renderer."""

import numpy as np
import pytest
import torch

from glados.camera import rotation_angle_deg
from glados.geometry.alignment import AlignPair, AlignView, global_align
from glados.priors.classical.pointmap import ClassicalPointmaps
from glados.render import render

from helpers.synthetic_scene import textured_room, three_cameras


def _similarity_errors(w2c_est, cams):
    """Rotation (deg) and position (fraction of the baseline) errors after the best
    similarity between the estimated and the true camera set."""
    A = sum(w2c_est[i][:3, :3].T @ cams[i].R for i in range(len(cams)))
    U, _, Vt = np.linalg.svd(A)
    Ra = U @ np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    rot = [rotation_angle_deg(w2c_est[i][:3, :3] @ Ra, cams[i].R) for i in range(len(cams))]
    ce = np.array([np.linalg.inv(w)[:3, 3] for w in w2c_est]) @ Ra
    ct = np.array([c.center for c in cams])
    s = ((ce - ce.mean(0)) * (ct - ct.mean(0))).sum() / ((ce - ce.mean(0)) ** 2).sum()
    aligned = s * (ce - ce.mean(0)) + ct.mean(0)
    baseline = max(np.linalg.norm(ct[i] - ct[j]) for i in range(3) for j in range(3))
    return rot, (np.linalg.norm(aligned - ct, axis=1) / baseline).tolist()


@pytest.mark.slow
def test_three_views_of_a_synthetic_room_are_recovered():
    scene = textured_room()
    cams = three_cameras()
    with torch.no_grad():
        images = [render(scene, c).rgb.clamp(0, 1) for c in cams]
    # a rendered room: plain SIFT matches it; the focal self-calibrated from the matches (the
    # vanishing points' search, 5 % short here, is test_manhattan_pose's). What is tested is the
    # alignment of the matches' geometry: the depth between them comes from the matches alone
    # (stereo's depth of this room is test_between_room's; here it cost 80 of the test's 90 s)
    pm = ClassicalPointmaps(affine_features=False, vanishing_points=False, dense_stereo=False)
    K0, K2, how = pm.intrinsics(images[0], images[2], None, None)  # focal unknown: estimated
    assert how.startswith("estimated")
    pairs = []
    for i in range(3):
        for j in range(3):
            if i != j:
                pp = pm.pair(images[i], images[j], K0, K0)
                assert pp.info["model"] == "essential"
                pairs.append(AlignPair(i, j, pp.pts_i, pp.pts_j, pp.conf_i, pp.conf_j))
    views = [AlignView(f"v{i}", 512, 384, K0, fix_focal=False) for i in range(3)]
    result = global_align(views, pairs, iters=300)
    rot, pos = _similarity_errors(result.world_to_cam, cams)
    assert max(rot) < 1.0, rot
    assert max(pos) < 0.05, pos
    for K, cam in zip(result.K, cams):
        assert abs(K[0, 0] / cam.fx - 1) < 0.05
    assert max(result.residual) < 0.05


def _random_depth_map(seed: int):
    """A 64 x 48 view of random depth 2-3: K, its depth, its points and a confidence of 1."""
    rng = np.random.default_rng(seed)
    K = np.array([[100.0, 0, 31.5], [0, 100, 23.5], [0, 0, 1]])
    depth = rng.uniform(2, 3, (48, 64)).astype(np.float32)
    u, v = np.meshgrid(np.arange(64), np.arange(48))
    pts = np.stack([(u - 31.5) / 100 * depth, (v - 23.5) / 100 * depth, depth], -1).astype(np.float32)
    return K, depth, pts, np.ones((48, 64), np.float32)


def test_alignment_pins_known_poses_and_reports_disconnected_views():
    K, _, pts, conf = _random_depth_map(0)
    pose = np.eye(4)
    pose[:3, 3] = [0.5, 0, 0]
    views = [AlignView("a", 64, 48, K), AlignView("b", 64, 48, K, world_to_cam=pose), AlignView("c", 64, 48, K)]
    pairs = [AlignPair(0, 1, pts, pts - [0.5, 0, 0], conf, conf)]  # c has no pair at all
    res = global_align(views, pairs, iters=30)
    assert np.allclose(res.world_to_cam[1], pose)
    assert res.residual[2] == float("inf")


def test_pinned_poses_in_other_units_than_the_pairs_still_align():
    """A placement counts in its own units (metres, or a dataset's): the pairs' maps, in view
    0's depth, are brought to them before the fit, and then agree."""
    K, depth, pts, conf = _random_depth_map(1)
    units = 40.0   # the author's positions are 40 of the pairs' units each
    pose = np.eye(4)
    pose[:3, 3] = [0.5 * units, 0, 0]
    views = [AlignView("a", 64, 48, K), AlignView("b", 64, 48, K, world_to_cam=pose)]
    pairs = [AlignPair(0, 1, pts, pts - [0.5, 0, 0], conf, conf), AlignPair(1, 0, pts, pts + [0.5, 0, 0], conf, conf)]
    res = global_align(views, pairs, iters=60)
    assert np.allclose(res.world_to_cam[1], pose)
    assert max(res.residual) < 0.02, res.residual
    assert abs(float(np.median(res.depth[0])) / float(np.median(depth)) - units) < 0.02 * units
