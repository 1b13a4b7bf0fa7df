import math

import cv2
import numpy as np
import pytest

from glados.camera import look_at
from glados.geometry.alignment import umeyama
from glados.geometry.depth import align_scale_shift, densify_edge_aware, depth_edges, propagate_residual
from glados.geometry.panorama import warp_rotation, yaw_matrix
from glados.geometry.two_view import relative_geometry
from glados.camera import rotation_angle_deg


def test_scale_and_shift_are_recovered():
    rng = np.random.default_rng(0)
    pred = rng.uniform(1, 5, (40, 50)).astype(np.float32)
    target = 2.5 * pred + 0.7
    mask = rng.random((40, 50)) < 0.3
    fit = align_scale_shift(pred, target, mask)
    assert fit.method == "least-squares"
    assert fit.scale == pytest.approx(2.5, rel=1e-5) and fit.shift == pytest.approx(0.7, abs=1e-4)


def test_degenerate_fits_fall_back_to_the_median_ratio():
    pred = np.full((20, 20), 3.0, np.float32)  # no spread: the shift is not identifiable
    target = np.full((20, 20), 6.0, np.float32)
    fit = align_scale_shift(pred, target, np.ones((20, 20), bool))
    assert fit.method == "median-ratio" and fit.scale == pytest.approx(2.0) and fit.shift == 0
    rng = np.random.default_rng(1)
    p = rng.uniform(1, 2, (30, 30)).astype(np.float32)
    t = 10.0 - 3.0 * p  # anti-correlated: least squares would give a negative scale
    fit = align_scale_shift(p, t, np.ones_like(p, bool))
    assert fit.method == "median-ratio" and fit.scale > 0
    assert align_scale_shift(p, t, np.zeros_like(p, bool)).method == "identity"


def test_a_shift_that_squashes_the_unfitted_pixels_is_refused():
    # fitted on a narrow far band, the least-squares line has a large negative shift: applied
    # to the whole map (as every caller does) it would put most of the view at the camera
    rng = np.random.default_rng(2)
    pred = rng.uniform(1, 10, (40, 50)).astype(np.float32)
    band = (pred > 5) & (pred < 6)
    target = 3.0 * pred - 12.0  # positive on the band, not below p = 4
    fit = align_scale_shift(pred, target, band)
    assert fit.method == "median-ratio" and fit.shift == 0
    assert (fit.apply(pred) > 0).all()
    # a modest negative shift stays a least-squares fit
    fit = align_scale_shift(pred, 2.0 * pred - 1.0, band)
    assert fit.method == "least-squares" and fit.shift == pytest.approx(-1.0, abs=1e-3)


def test_edge_aware_densification_keeps_a_depth_step_at_the_image_edge():
    H, W = 96, 128
    depth = np.full((H, W), 4.0, np.float32)
    depth[:, 64:] = 2.0  # a box in front of a wall
    img = np.zeros((H, W, 3), np.float32)
    img[:, :64] = (0.8, 0.7, 0.6)
    img[:, 64:] = (0.2, 0.3, 0.5)
    rng = np.random.default_rng(2)
    mask = rng.random((H, W)) < 0.02
    dense = densify_edge_aware(np.where(mask, depth, 0), mask, img, None)
    absrel = np.mean(np.abs(dense - depth) / depth)
    assert absrel < 0.03
    assert dense[:, 60].mean() > 3.5 and dense[:, 68].mean() < 2.5  # the step stays sharp


def test_residual_propagation_and_depth_edges():
    known = np.zeros((40, 40), bool)
    known[:, :20] = True
    residual = np.where(known, 0.5, 0.0).astype(np.float32)
    filled = propagate_residual(residual, known, iterations=20, kernel=5)
    assert np.allclose(filled[known], 0.5) and filled[:, 25].mean() > 0.4
    d = np.full((40, 40), 2.0, np.float32)
    d[:, 20:] = 6.0
    edges = depth_edges(d, 0.08)
    assert edges[:, 18:22].all() and not edges[:, :10].any()


def _project(K, R, t, X):
    p = (X @ R.T + t) @ K.T
    return p[:, :2] / p[:, 2:]


def test_rotation_only_pairs_are_recognised():
    K = np.array([[300.0, 0, 160], [0, 300, 120], [0, 0, 1]])
    rng = np.random.default_rng(3)
    X = rng.uniform([-3, -2, 4], [3, 2, 12], (300, 3))
    R = yaw_matrix(12.0).T
    pi = _project(K, np.eye(3), np.zeros(3), X) + rng.normal(0, 0.3, (300, 2))
    pj = _project(K, R, np.zeros(3), X) + rng.normal(0, 0.3, (300, 2))
    geo = relative_geometry(pi, pj, K, K)
    assert geo.model == "rotation" and rotation_angle_deg(geo.R, R) < 0.2


def test_a_baseline_gives_the_essential_matrix_pose():
    K = np.array([[300.0, 0, 160], [0, 300, 120], [0, 0, 1]])
    rng = np.random.default_rng(4)
    X = rng.uniform([-2, -1.5, 3], [2, 1.5, 8], (300, 3))
    R = yaw_matrix(-8.0).T
    t = np.array([-1.0, 0.05, 0.1])
    pi = _project(K, np.eye(3), np.zeros(3), X) + rng.normal(0, 0.3, (300, 2))
    pj = _project(K, R, t, X) + rng.normal(0, 0.3, (300, 2))
    geo = relative_geometry(pi, pj, K, K)
    assert geo.model == "essential"
    assert rotation_angle_deg(geo.R, R) < 0.5
    assert math.degrees(math.acos(np.clip(geo.t @ t / np.linalg.norm(t), -1, 1))) < 2.0
    assert geo.parallax_deg > 2


def test_umeyama_recovers_a_similarity():
    rng = np.random.default_rng(5)
    src = rng.normal(size=(50, 3))
    R = yaw_matrix(33).T @ np.array([[1, 0, 0], [0, 0.6, -0.8], [0, 0.8, 0.6]])
    dst = 2.5 * src @ R.T + [1, -2, 3]
    s, R_est, t = umeyama(src, dst)
    assert s == pytest.approx(2.5) and np.allclose(R_est, R) and np.allclose(t, [1, -2, 3])


def test_rotation_warp_is_exact_for_shared_centres():
    cam_a = look_at((0, 0, 0), (0, 0, 1), width=80, height=60)
    img = (np.random.default_rng(6).random((60, 80, 3)) * 255).astype(np.uint8)
    warped, seen = warp_rotation(img, cam_a.K, np.eye(3), cam_a.K, np.eye(3), (80, 60), cv2.INTER_NEAREST)
    assert seen.all() and np.array_equal(warped, img)
    turned, seen = warp_rotation(img, cam_a.K, np.eye(3), cam_a.K, yaw_matrix(20).T, (80, 60))
    assert 0.2 < seen.mean() < 0.9 and not seen[:, -1].any() and seen[:, 0].all()


def test_brute_force_matching_finds_the_neighbours_opencv_finds():
    """Our matrix-product nearest neighbours against OpenCV's brute-force matcher (an
    independent implementation): the same nearest, second-nearest distance and way back,
    and the ratio and mutual tests keep exactly the pairs OpenCV's matches would keep."""

    from glados.geometry.matching import Features, match, nearest_two

    rng = np.random.default_rng(7)
    # SIFT-like: integer descriptors; a share of b are noisy copies of a, so matches exist
    a = rng.integers(0, 120, (3000, 128)).astype(np.float32)
    b = np.concatenate([a[:1500] + rng.integers(-6, 7, (1500, 128)), rng.integers(0, 120, (2100, 128))])
    b = b.astype(np.float32)[rng.permutation(3600)]
    nearest, d1, d2, back = nearest_two(a, b, chunk=700)  # chunked: the way back spans chunks
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(a, b, k=2)
    assert np.array_equal(nearest, [m.trainIdx for m, _ in knn])
    assert np.allclose(d1, [m.distance for m, _ in knn], rtol=1e-4, atol=1e-2)
    assert np.allclose(d2, [n.distance for _, n in knn], rtol=1e-4, atol=1e-2)
    assert np.array_equal(back, [m.trainIdx for m in cv2.BFMatcher(cv2.NORM_L2).match(b, a)])
    fa = Features(rng.random((3000, 2)) * 100, a, (100, 100))
    fb = Features(rng.random((3600, 2)) * 100, b, (100, 100))
    pa, pb = match(fa, fb, ratio=0.8, mutual=True)
    want = [(m.queryIdx, m.trainIdx) for m, n in knn if m.distance < 0.8 * n.distance and back[m.trainIdx] == m.queryIdx]
    assert 1000 < len(pa) == len(want) and np.array_equal(pb, fb.points[[j for _, j in want]])


def test_matches_do_not_depend_on_what_ran_before(monkeypatch):
    # FLANN's randomised trees draw from OpenCV's per-thread RNG: the same two photos
    # matched after other draws (an earlier pair, an earlier visitor) must match the same
    from glados.geometry import matching

    rng = np.random.default_rng(9)
    n = 5200  # enough features for the KD-tree forest (affine SIFT gives tens of thousands)
    desc_a = rng.random((n, 128), np.float32)
    desc_b = desc_a[rng.permutation(n)] + rng.normal(0, 0.12, (n, 128)).astype(np.float32)
    fa = matching.Features(rng.uniform(0, 500, (n, 2)), desc_a, (512, 384))
    fb = matching.Features(rng.uniform(0, 500, (n, 2)), desc_b, (512, 384))

    def matched_after_other_draws() -> list[np.ndarray]:
        out = []
        for burn in (0, 3, 40):
            if burn:
                cv2.randu(np.zeros((burn, 1), np.float32), 0, 1)
            out.append(matching.match(fa, fb, mutual=True)[0])
        return out

    runs = matched_after_other_draws()
    assert len(runs[0]) > 100 and all(np.array_equal(r, runs[0]) for r in runs[1:])
    monkeypatch.setattr(matching, "same_draws", lambda: None)  # the test can tell the two apart
    unseeded = matched_after_other_draws()
    assert any(not np.array_equal(r, unseeded[0]) for r in unseeded[1:])
