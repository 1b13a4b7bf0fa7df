"""Layout hypotheses in the bridge stage: one anchor per placement of B that the photos'
Manhattan frame allows, anchors wide enough for B behind A, and the judge's layout cues."""

from __future__ import annotations

import numpy as np
import pytest

from glados.geometry.bridge_layout import (
    MAX_VIEW_OVERLAP, RotationLayout, anchor_view, manhattan_layouts, orbit_centre, view_overlap,
)
from glados.geometry.layout import rotation_angle_deg
from glados.io.pixels import from_uint8
from glados.priors.classical.anchor import PanoramicBridge, compose_view
from glados.priors.classical.judge import ClassicalJudge
from glados.priors.classical.layout_cues import facing_distance, facing_term

from helpers.box_room import SIZE, camera_R, intrinsics, render_room

K = intrinsics()
POSE_A = (0.0, -10.0, 0.0)
POSE_B = (100.0, -12.0, 2.0)


def _pair(pose_a=POSE_A, pose_b=POSE_B):
    Ra, Rb = camera_R(*pose_a), camera_R(*pose_b)
    return render_room(Ra, K, texture=True), render_room(Rb, K, texture=True), Rb @ Ra.T


def test_a_small_turn_keeps_a_s_camera_and_a_large_one_widens_the_anchor():
    R_small = camera_R(40.0)
    R, K_small, size = anchor_view(R_small, K, K, SIZE, SIZE)
    assert size == SIZE and np.allclose(K_small, K)
    assert rotation_angle_deg(R, np.eye(3)) == pytest.approx(20.0, abs=0.1)   # half-way to B
    R_big = camera_R(150.0)
    R, K_big, size = anchor_view(R_big, K, K, SIZE, SIZE)
    assert size[0] > SIZE[0] and K_big[0, 0] < K[0, 0] and size[1] == SIZE[1]
    a, b, _ = _pair((0.0, 0.0, 0.0), (150.0, 0.0, 0.0))
    _, hole, shares = compose_view(a, b, K, K, R_big, K_big, R, size)
    # each photo overlaps the anchor by about MIN_OVERLAP_DEG of its field of view
    assert shares["share_a"] > 0.04 and shares["share_b"] > 0.04 and hole.mean() > 0.5


def test_no_pinhole_anchor_for_b_straight_behind_a_narrow_view():
    narrow = intrinsics(f=600.0)   # half field of view 17.7 degrees
    assert anchor_view(camera_R(180.0), narrow, narrow, SIZE, SIZE) is None


def test_view_overlap_is_the_shared_part_of_a_s_view():
    assert view_overlap(np.eye(3), K, K, SIZE, SIZE) == pytest.approx(1.0)
    assert view_overlap(camera_R(90.0), K, K, SIZE, SIZE) == 0.0
    assert 0.3 < view_overlap(camera_R(20.0), K, K, SIZE, SIZE) < 0.8


def test_the_true_layout_is_among_the_candidates_and_overlapping_ones_are_dropped():
    a, b, true = _pair()
    layouts, report = manhattan_layouts(a, b, K, K)
    assert report["frame_confident"] and report["symmetry"] == "4 turns about the vertical"
    errors = [rotation_angle_deg(lay.R_b, true) for lay in layouts]
    assert min(errors) < 2.0, errors
    # the 10-degree hypothesis would make the two photos share most of their view
    assert report["photos_would_overlap_for_yaw_deg"] and len(layouts) == 3
    assert all(view_overlap(lay.R_b, K, K, SIZE, SIZE) <= MAX_VIEW_OVERLAP for lay in layouts)


@pytest.mark.slow
def test_one_candidate_per_layout_carrying_both_photos_exactly():
    a, b, true = _pair()
    layouts, _ = manhattan_layouts(a, b, K, K)
    made = PanoramicBridge().generate(from_uint8(a), from_uint8(b), "", 3, seed=0, K_a=K, K_b=K, layouts=layouts)
    assert len(made) == len(layouts)
    for cand, lay in zip(made, layouts):
        assert cand.layout["R_b"] == np.round(lay.R_b, 8).tolist() and "B is turned" in cand.layout["layout"]
        assert cand.image.shape[:2] == (lay.anchor_size[1], lay.anchor_size[0])
        assert cand.layout["share_a"] > 0.03 and cand.layout["share_b"] > 0.03


@pytest.mark.slow
def test_the_judge_rejects_a_layout_whose_photos_would_disagree_where_they_overlap():
    a, b, true = _pair((0.0, -10.0, 0.0), (75.0, -10.0, 0.0))
    wrong = camera_R(15.0)  # B only 15 degrees from A: they would see the same wall, differently
    layouts = []
    for R_b in (true, wrong):
        R_anchor, K_anchor, size = anchor_view(R_b, K, K, SIZE, SIZE)
        layouts.append(RotationLayout(R_b, K, K, K_anchor, R_anchor, size, 0.0, "test"))
    made = PanoramicBridge().generate(from_uint8(a), from_uint8(b), "", 2, seed=0, K_a=K, K_b=K, layouts=layouts)
    cards = ClassicalJudge().score(from_uint8(a), from_uint8(b), [c.image for c in made], [c.layout for c in made])
    right, bad = cards
    assert {"overlap", "join", "consistency"} <= set(right.terms)
    assert right.terms["overlap"] == 1.0 and bad.terms["overlap"] < 0.5
    assert bad.details["overlap_share"] > 0.2 and right.total > bad.total


def test_without_a_frame_the_field_of_view_layouts_stay():
    rng = np.random.default_rng(0)
    noise = [(rng.random((192, 256, 3)) * 255).astype(np.uint8) for _ in range(2)]
    layouts, report = manhattan_layouts(*noise, None, None)
    assert layouts == [] and not report["frame_confident"] and "reason" in report


def test_walls_a_layout_turns_to_face_the_same_way_must_look_alike():
    # one side of the room is lit, the other in shade (half as bright), as by a window
    wide = intrinsics(f=200.0)
    Ra, Rb = camera_R(0.0, 0.0, 0.0), camera_R(-95.0, 5.0, 0.0)
    a, b = (render_room(R, wide, texture=True, far_side_shade=0.5) for R in (Ra, Rb))
    layouts, _ = manhattan_layouts(a, b, wide, wide)
    by_error = sorted(layouts, key=lambda lay: rotation_angle_deg(lay.R_b, Rb @ Ra.T))
    truth, wrong = by_error[0], by_error[1:]
    assert rotation_angle_deg(truth.R_b, Rb @ Ra.T) < 2.0
    facing = {id(lay): facing_distance(a, b, lay.to_dict()) for lay in layouts}
    # the true layout pairs no wall of A with a differently lit one of B ...
    assert facing_term(facing[id(truth)][0]) == 1.0
    # ... the one that turns B the other way makes B's shaded wall face like A's lit one
    worst = min(wrong, key=lambda lay: facing_term(facing[id(lay)][0]))
    assert facing[id(worst)][1] >= 1 and facing_term(facing[id(worst)][0]) < 0.5, facing


def test_same_facing_walls_of_one_lit_room_agree_under_the_true_layout():
    wide = intrinsics(f=200.0)
    Ra, Rb = camera_R(0.0, -10.0, 0.0), camera_R(100.0, -12.0, 2.0)
    a, b = (render_room(R, wide, texture=True, far_side_shade=0.5) for R in (Ra, Rb))
    layouts, _ = manhattan_layouts(a, b, wide, wide)
    truth = min(layouts, key=lambda lay: rotation_angle_deg(lay.R_b, Rb @ Ra.T))
    distance, pairs = facing_distance(a, b, truth.to_dict())
    assert pairs >= 1 and facing_term(distance) == 1.0   # A's right wall is B's front wall


def test_the_orientation_map_finds_the_wall_in_front_and_its_facing():
    from glados.geometry.orientation import facing_surfaces
    from glados.geometry.vanishing import frame_from_image

    R = camera_R(0.0, 0.0, 0.0)
    img = render_room(R, K, texture=True)
    frame = frame_from_image(img, K)
    surfaces = facing_surfaces(img, frame.R_cam_from_frame, K, np.eye(3))
    # the level camera looks down +z at the far wall, which faces back at it (-z)
    front = max(surfaces, key=lambda s: abs(s.normal[2]))
    assert front.normal[2] < -0.99 and front.mask[SIZE[1] // 3:2 * SIZE[1] // 3, SIZE[0] // 3:2 * SIZE[0] // 3].mean() > 0.5
    assert all(abs(float(np.linalg.norm(s.normal)) - 1.0) < 1e-6 for s in surfaces)


def test_an_orbit_stands_b_where_both_axes_meet_one_unit_out():
    from glados.geometry.bridge_layout import ORBIT_MIN_TURN_DEG, orbit_centre, orbit_layout

    R = camera_R(90.0)
    c = orbit_centre(R)
    z_b = R.T @ np.array([0.0, 0.0, 1.0])
    assert np.allclose(c + z_b, [0.0, 0.0, 1.0])  # one unit along B's axis is one unit along A's
    # B facing back: across the room, two units ahead of A
    assert np.allclose(orbit_centre(camera_R(180.0)), [0.0, 0.0, 2.0], atol=1e-9)
    turn = RotationLayout(R, K, K, K, camera_R(45.0), SIZE, 90.0, "manhattan", {"hypothesis": 1})
    orbit = orbit_layout(turn, SIZE, SIZE)
    assert orbit.apart and not turn.apart and orbit.notes["hypothesis"] == 1
    assert orbit.notes["distance_unit"] == "median depth" and "both centred on one thing" in orbit.describe()
    assert np.allclose(orbit.to_dict()["centre_b"], c, atol=1e-8)
    small = RotationLayout(camera_R(ORBIT_MIN_TURN_DEG - 5), K, K, K, np.eye(3), SIZE, 15.0, "manhattan")
    assert orbit_layout(small, SIZE, SIZE) is None


def test_with_orbits_each_turn_comes_with_b_walked_round_and_the_eval_reads_its_baseline():
    from glados.eval.layouts import layout_table
    from glados.eval.report_layouts import placed_right

    a, b, true = _pair()
    plain, _ = manhattan_layouts(a, b, K, K)
    both, _ = manhattan_layouts(a, b, K, K, orbits=True)
    turns = [lay for lay in both if not lay.apart]
    assert [rotation_angle_deg(x.R_b, y.R_b) for x, y in zip(turns, plain)] == pytest.approx([0.0] * len(plain), abs=1e-4)
    assert len(both) > len(plain) and all(lay.notes.get("placement") == "orbit" for lay in both if lay.apart)
    # the dataset's B orbiting the room's middle, 1.5 units ahead of A, turned as B truly is
    true_b = np.eye(4)
    true_b[:3, :3] = true
    true_b[:3, 3] = -true @ (1.5 * orbit_centre(true))
    rows = layout_table([lay.to_dict() for lay in both], None, np.eye(4), true_b)
    assert all(r["baseline_error_deg"] is None for r, lay in zip(rows, both) if not lay.apart)
    right = [r for r, lay in zip(rows, both) if lay.apart and r["rotation_error_deg"] < 2.0]
    assert right and right[0]["baseline_error_deg"] < 2.0 and placed_right(rows)
    assert not placed_right([r for r, lay in zip(rows, both) if not lay.apart])


@pytest.mark.slow
def test_an_orbit_candidate_is_made_from_the_middle_of_its_baseline():
    a, b, _ = _pair()
    both, _ = manhattan_layouts(a, b, K, K, orbits=True)
    made = PanoramicBridge().generate(from_uint8(a), from_uint8(b), "", 3, seed=0, K_a=K, K_b=K, layouts=both)
    assert len(made) == len(both)
    for cand, lay in zip(made, both):
        assert cand.image.shape[:2] == (cand.layout["anchor_size"][1], cand.layout["anchor_size"][0])
        if lay.apart:
            assert cand.layout["scale"] == "the layout's, in the photos' median depth"
            centre = -np.array(cand.layout["anchor_in_a"])[:3, :3].T @ np.array(cand.layout["anchor_in_a"])[:3, 3]
            assert np.allclose(centre, 0.5 * orbit_centre(lay.R_b), atol=1e-6)
        else:
            assert "anchor_in_a" not in cand.layout
