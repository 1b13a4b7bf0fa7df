"""Vanishing points, Manhattan frames and layout hypotheses on ray-cast box rooms."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from glados.geometry.layout import (
    LayoutHypothesis, gravity_shared, place_b, relative_rotations, rotation_angle_deg, symmetry_group,
)
from glados.geometry.panorama import yaw_matrix
from glados.geometry.vanishing import (
    ManhattanFrame, _canonical, estimate_focal, frame_from_image, gravity_angles, line_segments,
)

from helpers.box_room import FOCAL, SIZE, camera_R, intrinsics, render_room  # noqa: E402


@functools.lru_cache(maxsize=None)
def room(yaw=0.0, pitch=0.0, roll=0.0, f=FOCAL) -> np.ndarray:
    return render_room(camera_R(yaw, pitch, roll), intrinsics(f))


@functools.lru_cache(maxsize=None)
def frame(yaw=0.0, pitch=0.0, roll=0.0) -> ManhattanFrame:
    out = frame_from_image(room(yaw, pitch, roll), intrinsics())
    assert out is not None
    return out


def oracle_frame(R_w2c: np.ndarray) -> ManhattanFrame:
    """The frame a perfect detector would return for a camera in the box room."""
    R, _ = _canonical(R_w2c)
    pitch, roll = gravity_angles(R[:, 1])
    return ManhattanFrame(R, (50, 50, 50), (2.0, 2.0, 2.0), 1, pitch, roll, 0.9, FOCAL, "given", "given",
                          intrinsics(), (None, None, None), 0.2, 4.0)


def _angle(u, v) -> float:
    return math.degrees(math.acos(min(1.0, abs(float(np.dot(u, v))))))


def _wrap(deg: float) -> float:
    return (deg + 180.0) % 360.0 - 180.0


# --------------------------------------------------------------------------- vanishing


def test_line_segments_take_uint8_or_float_and_drop_short_ones():
    img = room(10, 20, 3)
    a, b = line_segments(img), line_segments(img.astype(np.float32) / 255.0)
    assert a.shape[1] == 4 and len(a) > 50
    np.testing.assert_allclose(a, b)
    length = np.hypot(a[:, 2] - a[:, 0], a[:, 3] - a[:, 1])
    assert length.min() >= 0.025 * math.hypot(*SIZE)


POSES = [(10.0, 0.0, 0.0), (25.0, 20.0, 4.0), (-40.0, -15.0, -3.0), (130.0, 8.0, -5.0)]


@pytest.mark.parametrize("pose", POSES)
def test_directions_pitch_and_roll_match_the_room(pose):
    yaw, pitch, roll = pose
    fr = frame(*pose)
    R_true = camera_R(*pose)                   # columns: the room's axes in camera coordinates
    for c in range(3):
        assert min(_angle(fr.R_cam_from_frame[:, c], R_true[:, k]) for k in range(3)) < 1.0
    assert np.linalg.det(fr.R_cam_from_frame) == pytest.approx(1.0)
    # the vertical column is the room's down axis (world +y) and points down in the image
    assert _angle(fr.gravity, R_true[:, 1]) < 1.0 and fr.gravity[1] > 0
    assert fr.pitch_deg == pytest.approx(pitch, abs=1.5)
    assert fr.roll_deg == pytest.approx(roll, abs=1.5)
    assert fr.confidence > 0.5 and fr.vertical_confident and fr.focal_source == "given"


PAIRS = {
    "level": ((10.0, 0.0, 0.0), (100.0, 0.0, 0.0)),
    "pitched and rolled": ((10.0, 20.0, 3.0), (120.0, -8.0, -2.0)),
    "facing each other": ((5.0, 15.0, 2.0), (-170.0, 22.0, -3.0)),
}


@pytest.mark.parametrize("name", PAIRS)
def test_true_relative_rotation_is_among_the_four_hypotheses(name):
    pa, pb = PAIRS[name]
    fa, fb = frame(*pa), frame(*pb)
    R_true = camera_R(*pb) @ camera_R(*pa).T
    hyps = relative_rotations(fa, fb, use_vertical=gravity_shared(fa, fb))
    assert len(hyps) == 4
    errs = [rotation_angle_deg(h.R_ba, R_true) for h in hyps]
    best = hyps[int(np.argmin(errs))]
    assert min(errs) < 2.0
    assert best.yaw_deg == pytest.approx(_wrap(pb[0] - pa[0]), abs=2.0)
    assert best.pitch_deg == pytest.approx(pb[1] - pa[1], abs=2.0)
    assert best.roll_deg == pytest.approx(pb[2] - pa[2], abs=2.0)
    assert sorted(errs)[1] > 60  # the others really are other layouts


@pytest.mark.parametrize("focal, pose, n_finite", [
    (300.0, (35.0, 0.0, 0.0), 2),        # level: the two horizontal VPs are finite, the vertical is not
    (420.0, (-40.0, -22.0, 3.0), 3),     # pitched down: the vertical VP is finite too
])
def test_focal_estimated_from_two_finite_vanishing_points(focal, pose, n_finite):
    img = room(*pose, f=focal)
    est = estimate_focal(line_segments(img), SIZE)
    assert est.value is not None, est.reason
    assert est.value == pytest.approx(focal, rel=0.05)
    assert est.from_pair == pytest.approx(focal, rel=0.05)
    fr = frame_from_image(img)
    assert fr.focal_source == "estimated" and fr.focal == pytest.approx(focal, rel=0.05)
    assert sum(v is not None for v in fr.vanishing_points) == n_finite
    assert fr.pitch_deg == pytest.approx(pose[1], abs=1.5)
    assert fr.roll_deg == pytest.approx(pose[2], abs=1.5)


def test_fronto_parallel_view_cannot_estimate_the_focal():
    fr = frame_from_image(room(0, 0, 0))   # falls back to the focal guess, with less confidence
    assert fr.focal_source == "guess" and "cannot estimate" in fr.focal_reason
    assert fr.focal == pytest.approx(0.9 * max(SIZE))
    assert fr.confidence < frame(0, 0, 0).confidence
    assert sum(v is not None for v in fr.vanishing_points) == 1    # only the forward one is finite


def test_an_image_without_lines_gives_no_trusted_frame():
    noise = (np.random.default_rng(0).random((SIZE[1], SIZE[0], 3)) * 255).astype(np.uint8)
    for K in (intrinsics(), None):
        fr = frame_from_image(noise, K)
        assert fr is None or fr.confidence < 0.2
    assert estimate_focal(line_segments(noise), SIZE).value is None


def test_frame_is_deterministic():
    img = room(25, 20, 4)
    a, b = frame_from_image(img, intrinsics()), frame_from_image(img, intrinsics())
    np.testing.assert_array_equal(a.R_cam_from_frame, b.R_cam_from_frame)


# --------------------------------------------------------------------------- layout


def test_symmetry_groups_are_distinct_proper_rotations():
    for use_vertical, n in ((True, 4), (False, 24)):
        group = symmetry_group(use_vertical)
        assert len(group) == n
        assert all(np.allclose(S @ S.T, np.eye(3)) and np.isclose(np.linalg.det(S), 1) for S in group)
        assert len({tuple(S.ravel()) for S in group}) == n


@pytest.mark.parametrize("turn", [30.0, -75.0, 90.0, 180.0])
def test_yaw_sign_follows_yaw_matrix(turn):
    Ra, Rb = yaw_matrix(12.0).T, yaw_matrix(12.0 + turn).T      # level cameras, world-to-camera
    hyps = relative_rotations(oracle_frame(Ra), oracle_frame(Rb), use_vertical=True)
    R_true = Rb @ Ra.T
    best = min(hyps, key=lambda h: rotation_angle_deg(h.R_ba, R_true))
    assert rotation_angle_deg(best.R_ba, R_true) < 1e-6
    assert best.yaw_deg == pytest.approx(turn if turn != -180 else 180, abs=1e-6)
    np.testing.assert_allclose(best.R_ba, yaw_matrix(best.yaw_deg).T, atol=1e-9)
    if 0 < turn < 180:
        assert best.describe() == f"B is turned {turn:.0f}° right of A"
    elif turn < 0:
        assert best.describe() == f"B is turned {-turn:.0f}° left of A"
    # sorted by |yaw|, right turns before left ones, indexed in that order
    assert [h.index for h in hyps] == list(range(4))
    yaws = [round(h.yaw_deg, 6) for h in hyps]
    assert yaws == sorted(yaws, key=lambda y: (abs(y), y < 0))


def test_without_gravity_the_cube_group_still_holds_the_truth():
    Ra = camera_R(20, 50, 10)             # vertical too far from the image's y axis to trust
    Rb = camera_R(-60, -10, 5)
    fa, fb = oracle_frame(Ra), oracle_frame(Rb)
    hyps = relative_rotations(fa, fb, use_vertical=False)
    assert len(hyps) == 24
    assert min(rotation_angle_deg(h.R_ba, Rb @ Ra.T) for h in hyps) < 1e-6
    assert [h.tilt_change_deg for h in hyps[:4]] == pytest.approx([0, 0, 0, 0], abs=1e-6)


def test_rotation_angle():
    assert rotation_angle_deg(yaw_matrix(30), yaw_matrix(-15)) == pytest.approx(45)
    assert rotation_angle_deg(np.eye(3), np.eye(3)) == pytest.approx(0)


def test_place_b_same_spot_or_across_the_room():
    Ra = camera_R(0, 20, 0)              # A looks up: B still stands at A's height
    hyps = {round(h.yaw_deg): h for h in relative_rotations(oracle_frame(Ra), oracle_frame(camera_R(90, 0, 0)),
                                                            use_vertical=True)}
    assert set(hyps) == {0, 90, -90, 180}
    assert np.allclose(place_b(hyps[90], 4.0), 0) and np.allclose(hyps[90].centre_b, 0)
    c = place_b(hyps[180], 4.0, 6.0)
    assert np.linalg.norm(c) == pytest.approx(4.0)
    g = hyps[180].gravity_a
    assert abs(np.dot(c, g)) < 1e-9 and c[2] > 0          # horizontal, ahead of A
    assert np.linalg.norm(place_b(hyps[180], 4.0, 2.5)) == pytest.approx(2.5)   # B's depth caps it
    moved = hyps[180].with_centre(c)
    assert np.allclose(moved.centre_b, c) and isinstance(moved, LayoutHypothesis)
