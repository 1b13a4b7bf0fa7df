import math

import numpy as np
import pytest

from glados.camera import Camera, interpolate, look_at, rotation_angle_deg, trajectory


def rot_y(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def cam_at(center, R_c2w, f=100.0, w=64, h=48) -> Camera:
    w2c = np.eye(4)
    w2c[:3, :3] = R_c2w.T
    w2c[:3, 3] = -R_c2w.T @ np.asarray(center, float)
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]])
    return Camera(K, w2c, w, h)


def test_look_at_puts_target_at_principal_point_and_up_upwards():
    cam = look_at((1.0, -0.5, -3.0), (0.0, 0.0, 0.0), width=80, height=60)
    uv, z = cam.project(np.array([[0.0, 0.0, 0.0], [0.0, -0.3, 0.0]]))
    assert np.allclose(uv[0], [cam.cx, cam.cy], atol=1e-9)
    assert z[0] == pytest.approx(np.linalg.norm([1.0, -0.5, -3.0]))
    assert uv[1, 1] < uv[0, 1]  # world -y (up) appears higher in the image
    assert np.allclose(cam.R @ cam.R.T, np.eye(3))


def test_resize_keeps_projection_consistent_with_pixel_centres():
    cam = look_at((0, 0, -2), (0, 0, 0), width=64, height=48, fov_y_deg=50)
    big = cam.resized(128, 96)
    pts = np.array([[0.3, -0.2, 0.5], [-0.4, 0.1, -0.2]])
    uv, _ = cam.project(pts)
    uv2, _ = big.project(pts)
    # pixel centres at integers: u' = (u + 0.5) * 2 - 0.5
    assert np.allclose(uv2, (uv + 0.5) * 2 - 0.5)
    assert big.fov_y == pytest.approx(cam.fov_y)


def test_crop_shifts_principal_point():
    cam = look_at((0, 0, -2), (0, 0, 0), width=64, height=48)
    crop = cam.cropped(10, 5, 40, 30)
    p = np.array([[0.1, 0.2, 0.3]])
    assert np.allclose(crop.project(p)[0], cam.project(p)[0] - [10, 5])
    with pytest.raises(ValueError):
        cam.cropped(30, 0, 40, 10)


def test_unproject_inverts_project():
    cam = look_at((0.5, -1, -3), (0, 0, 0), width=32, height=24)
    depth = np.random.default_rng(0).uniform(1, 5, (24, 24 + 8))
    pts = cam.unproject(depth)
    uv, z = cam.project(pts.reshape(-1, 3))
    u, v = np.meshgrid(np.arange(32), np.arange(24))
    assert np.allclose(z, depth.ravel())
    assert np.allclose(uv, np.stack([u.ravel(), v.ravel()], 1), atol=1e-9)


def test_interpolation_endpoints_are_the_cameras():
    a = cam_at((-1, 0, 0), rot_y(0))
    b = cam_at((1, 0.5, 0), rot_y(120), f=140.0)
    assert interpolate(a, b, 0.0) is a
    assert interpolate(a, b, 1.0) is b
    traj = trajectory(a, b, 200)
    assert len(traj) == 200
    assert np.array_equal(traj[0].world_to_cam, a.world_to_cam) and np.array_equal(traj[0].K, a.K)
    assert np.array_equal(traj[-1].world_to_cam, b.world_to_cam) and np.array_equal(traj[-1].K, b.K)


def test_interpolated_rotations_stay_orthonormal_and_sweep_evenly():
    a = cam_at((0, 0, 0), rot_y(-80))
    b = cam_at((2, 0, 1), rot_y(90) @ np.array([[1, 0, 0], [0, 0.8, -0.6], [0, 0.6, 0.8]]))
    total = rotation_angle_deg(a.R, b.R)
    prev = None
    for cam in trajectory(a, b, 50):
        R = cam.R
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        ang = rotation_angle_deg(a.R, R)
        if prev is not None:
            assert ang - prev == pytest.approx(total / 49, abs=1e-6)
        prev = ang


def test_halfway_pose_between_known_cameras():
    a = cam_at((-1, 0, 0), rot_y(-30), f=100.0)
    b = cam_at((1, 2, 0), rot_y(50), f=200.0)
    mid = interpolate(a, b, 0.5)
    assert np.allclose(mid.center, [0, 1, 0], atol=1e-12)
    assert np.allclose(mid.cam_to_world[:3, :3], rot_y(10), atol=1e-12)
    assert mid.fx == pytest.approx(150.0) and mid.fy == pytest.approx(150.0)
    assert (mid.cx, mid.cy) == pytest.approx((a.cx, a.cy))


def test_interpolation_across_image_sizes_uses_relative_intrinsics():
    a = cam_at((0, 0, 0), rot_y(0), f=100.0, w=64, h=48)
    b = cam_at((1, 0, 0), rot_y(20), f=400.0, w=128, h=96)
    mid = interpolate(a, b, 0.5)
    assert (mid.width, mid.height) == (64, 48)
    assert mid.fx == pytest.approx(0.5 * (100 / 64 + 400 / 128) * 64)


def test_dict_round_trip_and_validation():
    cam = look_at((1, 2, 3), (0, 0, 0), width=30, height=20)
    back = Camera.from_dict(cam.to_dict())
    assert np.array_equal(back.K, cam.K) and np.array_equal(back.world_to_cam, cam.world_to_cam)
    with pytest.raises(ValueError):
        Camera(np.eye(3), np.diag([1.0, 1.0, -1.0, 1.0]), 10, 10)  # reflection, not a rotation
    with pytest.raises(ValueError):
        Camera(np.eye(3), np.eye(4), 0, 10)
    with pytest.raises(ValueError):
        look_at((0, 0, 0), (0, 0, 0))
