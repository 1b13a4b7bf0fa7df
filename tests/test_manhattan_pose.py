"""Two-view geometry with the rotation from the photos' Manhattan frames, and the focal
found where the frames and the matches agree."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from glados.geometry.layout import rotation_angle_deg
from glados.geometry.manhattan_pose import (
    focal_by_frames, manhattan_relative_pose, prefer_manhattan, translation_given_rotation,
)
from glados.geometry.panorama import yaw_matrix
from glados.geometry.two_view import TwoView, rays
from glados.geometry.vanishing import ManhattanFrame

SIZE = (512, 384)
F_TRUE = 430.0
EXAMPLE = Path(__file__).resolve().parents[1] / "static" / "examples" / "tum_office_desk"


def _K(f: float) -> np.ndarray:
    w, h = SIZE
    return np.array([[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]])


def _frame(R_cam_from_world: np.ndarray, K_used: np.ndarray, K_true: np.ndarray = None) -> ManhattanFrame:
    """The frame a vanishing-point search would report: the world axes' vanishing points
    (seen through ``K_true``) read back through ``K_used``, made a rotation again."""
    K_true = K_used if K_true is None else K_true
    d = np.linalg.inv(K_used) @ K_true @ R_cam_from_world
    d /= np.linalg.norm(d, axis=0)
    u, _, vt = np.linalg.svd(d)
    R = u @ vt
    return ManhattanFrame(R, (60, 60, 60), (1.0, 1.0, 1.0), 1, 0.0, 0.0, 0.9, float(K_used[0, 0]), "given", "given",
                          K_used, (None, None, None), 0.5)


def _plane_scene(yaw_deg: float = 50.0, seed: int = 0, outliers: float = 0.2):
    """Matches of a textured wall (one plane: the essential matrix's degenerate case) seen
    by camera i at the world's origin and by j turned ``yaw_deg`` and stepped aside."""
    rng = np.random.default_rng(seed)
    R_j = yaw_matrix(yaw_deg).T                   # world-to-camera of j (camera i = world)
    c_j = np.array([0.6, 0.0, 0.3])
    t_j = -R_j @ c_j
    # the wall: x in [-2, 3], y in [-1, 1], z = 3.5 + 0.4 x (seen by both)
    xy = rng.uniform([-1.0, -1.0], [3.0, 1.0], (300, 2))
    X = np.c_[xy, 3.5 + 0.4 * xy[:, 0]]
    K = _K(F_TRUE)
    xj = X @ R_j.T + t_j
    keep = (X[:, 2] > 0.5) & (xj[:, 2] > 0.5)
    X, xj = X[keep], xj[keep]
    pi = (X @ K.T)[:, :2] / X[:, 2:3] + rng.normal(0, 0.3, (len(X), 2))
    pj = (xj @ K.T)[:, :2] / xj[:, 2:3] + rng.normal(0, 0.3, (len(X), 2))
    bad = rng.random(len(X)) < outliers
    pj[bad] = rng.uniform([0, 0], SIZE, (int(bad.sum()), 2))
    return pi, pj, R_j, t_j / np.linalg.norm(t_j)


def test_the_baseline_under_a_known_rotation_is_found_with_its_sign():
    pi, pj, R, t = _plane_scene()
    K = _K(F_TRUE)
    t_est, mask = translation_given_rotation(rays(pi, K), rays(pj, K), R, F_TRUE, F_TRUE)
    assert np.degrees(np.arccos(np.clip(t_est @ t, -1, 1))) < 3.0
    assert mask.mean() > 0.7                      # the 80 % good matches, less those it cannot tell
    t_flip, _ = translation_given_rotation(rays(pi, K), rays(pj, K), R.T, F_TRUE, F_TRUE)
    assert np.degrees(np.arccos(np.clip(t_flip @ t, -1, 1))) > 3.0   # a wrong rotation gives a wrong baseline


def test_the_frames_turn_that_explains_the_matches_is_the_true_one():
    pi, pj, R, t = _plane_scene(yaw_deg=50.0)
    K = _K(F_TRUE)
    view = manhattan_relative_pose(pi, pj, K, K, _frame(np.eye(3), K), _frame(R, K))
    assert view is not None and view.model == "essential"
    assert rotation_angle_deg(view.R, R) < 0.5
    assert np.degrees(np.arccos(np.clip(view.t @ t, -1, 1))) < 3.0
    assert view.points_i is not None and (view.points_i[:, 2] > 0).all()


def _view(R: np.ndarray, n: int) -> TwoView:
    pts = np.zeros((n, 2))
    return TwoView("essential", R, np.array([1.0, 0.0, 0.0]), pts, pts, np.ones((n, 3)), 0.5, 5.0)


def test_the_frames_model_replaces_only_a_disagreeing_essential_matrix_with_as_much_support():
    truth = yaw_matrix(50.0).T
    frames_model = _view(truth, 90)
    assert prefer_manhattan(_view(yaw_matrix(62.0).T, 100), frames_model) == (frames_model, "replaced")  # 12 deg
    agreeing = _view(yaw_matrix(52.0).T, 100)
    assert prefer_manhattan(agreeing, _view(truth, 90)) == (agreeing, "agrees")                  # 2 deg: kept
    strong = _view(yaw_matrix(62.0).T, 200)
    assert prefer_manhattan(strong, _view(truth, 90)) == (strong, None)                          # 45 %: kept
    assert prefer_manhattan(strong, None) == (strong, None)


def test_the_focal_is_where_the_frames_and_the_matches_agree():
    """Frames read through a wrong focal tilt the rotation they give; the search finds the
    focal within its 4 % step of the truth from a guess 20 % too long."""
    pi, pj, R, _ = _plane_scene(yaw_deg=50.0, seed=1)
    K_true = _K(F_TRUE)
    found = focal_by_frames(pi, pj, SIZE, lambda K: (_frame(np.eye(3), K, K_true), _frame(R, K, K_true)),
                            centre=1.2 * F_TRUE)
    assert found is not None
    f, view = found
    assert abs(f / F_TRUE - 1) < 0.05
    assert rotation_angle_deg(view.R, R) < 1.5


def test_a_frame_that_is_missing_leaves_no_focal():
    pi, pj, _, _ = _plane_scene()
    assert focal_by_frames(pi, pj, SIZE, lambda K: (None, None), centre=F_TRUE) is None


@pytest.mark.slow
def test_the_bundled_tours_links_get_their_focal_and_rotation_from_the_vanishing_points():
    """The bundled tour's consecutive photos overlap (101 and 139 verified affine-SIFT
    matches) but their matches lie near one plane: the essential matrix lands 14-39 degrees
    off and self-calibration 65 % off. The pointmap prior's pair uses the frames."""
    from PIL import Image

    from glados.priors.classical.pointmap import ClassicalPointmaps

    scene = json.loads((EXAMPLE / "scene.json").read_text())
    names = ["view_a", "mid_2", "view_b"]
    img = {k: np.asarray(Image.open(EXAMPLE / scene["views"][k]["file"]).convert("RGB")) for k in names}
    pm = ClassicalPointmaps()
    for a, b in zip(names, names[1:]):
        pair = pm.pair(img[a], img[b])
        wa = np.array(scene["views"][a]["world_to_camera"])[:3, :3]
        wb = np.array(scene["views"][b]["world_to_camera"])[:3, :3]
        assert pair.info["intrinsics"].startswith("vanishing points")
        assert abs(pair.info["K_i"][0][0] / scene["views"][a]["K"][0][0] - 1) < 0.05
        assert pair.info["model"] == "essential" and pair.info["vanishing_points"] == "replaced"
        assert pm.confirmed_by_frames(img[a], img[b])
        assert rotation_angle_deg(np.array(pair.info["R"]), wb @ wa.T) < 2.0
