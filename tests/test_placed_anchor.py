"""The anchor of photos placed apart: composed from the baseline's middle, at the right scale."""

import numpy as np
import torch

from glados.camera import Camera, look_at
from glados.priors.classical.placed_anchor import (BASELINE_OVER_DEPTH, CLEARANCE, anchor_pose_in_a,
                                                   metres_per_unit, placed_anchor)
from glados.render import render

from helpers.synthetic_scene import textured_room


def _relative(cam_a: Camera, cam_b: Camera) -> np.ndarray:
    return cam_b.world_to_cam @ np.linalg.inv(cam_a.world_to_cam)


def _psnr(x: np.ndarray, y: np.ndarray) -> float:
    return float(10 * np.log10(1.0 / max(np.mean((x - y) ** 2), 1e-12)))


def test_the_anchor_stands_half_way_along_the_baseline_turned_half_way():
    cam_b = look_at([1.0, 0.0, 0.4], [3.0, 0.0, 2.0])
    T = cam_b.world_to_cam
    in_a = anchor_pose_in_a(T)
    centre = -in_a[:3, :3].T @ in_a[:3, 3]
    assert np.allclose(centre, 0.5 * cam_b.center, atol=1e-9)
    turn_b = np.degrees(np.arccos((np.trace(T[:3, :3]) - 1) / 2))
    turn = np.degrees(np.arccos((np.trace(in_a[:3, :3]) - 1) / 2))
    assert abs(turn - turn_b / 2) < 1e-6


def test_the_composed_anchor_is_what_the_room_looks_like_from_there():
    """Two cameras of the synthetic room, 1.2 units apart and turned 50 degrees, lifted with
    their true depth (a metric placement): the anchor's seen pixels match the room rendered
    from the baseline's middle, and a view at A's spot (the old composition) would not."""
    room = textured_room(seed=3, density=140)
    w, h = 256, 192
    cam_a = look_at([-0.6, -0.2, 0.0], [-1.2, 0.0, 3.0], width=w, height=h, fov_y_deg=55)
    cam_b = look_at([0.6, -0.2, 0.0], [1.8, 0.0, 2.5], width=w, height=h, fov_y_deg=55)
    with torch.no_grad():
        views = [render(room, c) for c in (cam_a, cam_b)]
    rgb = [(v.rgb.numpy().clip(0, 1) * 255 + 0.5).astype(np.uint8) for v in views]
    depth = [np.where(v.depth.numpy() > 0, v.depth.numpy(), v.depth.numpy().max()) for v in views]
    b_in_a = _relative(cam_a, cam_b)
    img, hole, geo = placed_anchor(rgb[0], rgb[1], cam_a.K, cam_b.K, b_in_a, cam_a.K, (w, h), depth[0], depth[1],
                                   metric=True)
    assert geo["scale"] == "metric placement" and abs(geo["baseline_m"] - 1.2) < 1e-6
    anchor_world = np.asarray(geo["anchor_in_a"]) @ cam_a.world_to_cam
    K, size = np.asarray(geo["K_anchor"]), tuple(geo["anchor_size"])
    assert img.shape[:2] == (size[1], size[0])
    with torch.no_grad():
        truth = render(room, Camera(K, anchor_world, *size)).rgb.numpy().clip(0, 1)
        at_a = render(room, Camera(K, _turned_only(geo["anchor_in_a"]) @ cam_a.world_to_cam, *size)).rgb.numpy()
    at_a = at_a.clip(0, 1)
    seen = ~hole
    assert seen.mean() > 0.7, seen.mean()
    got = img.astype(np.float64) / 255
    ours, same_spot = _psnr(got[seen], truth[seen]), _psnr(got[seen], at_a[seen])
    print(f"anchor vs the room from the baseline's middle: {ours:.1f} dB on {seen.mean():.2f} of it; "
          f"vs the room from A's spot turned the same: {same_spot:.1f} dB")
    assert ours > 20.0 and ours > same_spot + 3.0


def _turned_only(in_a) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.asarray(in_a)[:3, :3]
    return T


def test_an_unmetric_baseline_is_guessed_from_the_depth_and_kept_in_front_of_what_a_photo_shows():
    K = np.array([[200.0, 0, 128], [0, 200.0, 96], [0, 0, 1]])
    far = np.full((192, 256), 10.0, np.float32)
    # B 3 units to A's side, out of A's view, and facing away: only the guess holds
    side = np.eye(4)
    side[:3, 3] = [-3.0, 0.0, 0.0]
    scale, how = metres_per_unit(side, far, far, K, K, metric=False)
    assert abs(scale * 3.0 - BASELINE_OVER_DEPTH * 10.0) < 1e-6 and how["baseline_m"] == 15.0
    # B straight ahead of A, facing it: B must stand in front of the 10-unit wall A sees
    facing = np.diag([-1.0, 1.0, -1.0, 1.0])
    facing[:3, 3] = -facing[:3, :3] @ np.array([0.0, 0.0, 2.0])
    scale, how = metres_per_unit(facing, far, far, K, K, metric=False)
    assert scale * 2.0 <= CLEARANCE * 10.0 * 1.0001 and "seen_from_A" in how and "seen_from_B" in how
    assert metres_per_unit(facing, far, far, K, K, metric=True)[0] == 1.0


def test_b_behind_a_is_bridged_from_the_baseline_but_not_at_one_spot():
    from glados.geometry.bridge_layout import MAX_ANCHOR_HALF_FOV_DEG, placed_layout

    K = np.array([[200.0, 0, 127.5], [0, 200.0, 95.5], [0, 0, 1]])
    behind = np.diag([-1.0, 1.0, -1.0, 1.0])   # B faces back the way A looks
    assert placed_layout(behind, K, K, (256, 192), (256, 192)) is None
    behind[:3, 3] = -behind[:3, :3] @ np.array([0.0, 0.0, 4.0])  # ... from 4 units ahead of A
    layout = placed_layout(behind, K, K, (256, 192), (256, 192))
    assert layout is not None and layout.notes["baseline"] == 4.0
    half = np.degrees(np.arctan(0.5 * layout.anchor_size[0] / layout.K_anchor[0, 0]))
    assert abs(half - MAX_ANCHOR_HALF_FOV_DEG) < 1.0


def test_without_the_baseline_a_placed_pair_is_bridged_at_a_s_spot_as_before():
    from glados.geometry.bridge_layout import placed_layout

    K = np.array([[200.0, 0, 127.5], [0, 200.0, 95.5], [0, 0, 1]])
    b = np.eye(4)
    b[:3, :3] = np.array([[0.5, 0, -0.866], [0, 1, 0], [0.866, 0, 0.5]])
    b[:3, 3] = -b[:3, :3] @ np.array([1.0, 0.0, 0.5])
    assert placed_layout(b, K, K, (256, 192), (256, 192)).apart
    turned = placed_layout(b, K, K, (256, 192), (256, 192), from_baseline=False)
    assert not turned.apart and turned.notes["baseline"] > 1.0  # the author's baseline kept in the notes
