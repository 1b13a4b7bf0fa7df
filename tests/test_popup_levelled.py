"""The pop-up depth prior built in the levelled frame of a tilted camera (measured pitch
and roll) on ray-cast rooms with a known depth."""

from __future__ import annotations

import functools
import hashlib
import math

import cv2
import numpy as np
import pytest
import torch

import glados.geometry.vanishing as vanishing
from glados.geometry.panorama import default_K
from glados.geometry.vanishing import frame_from_image
from glados.priors.classical.depth import EYE_HEIGHT, PopupDepth, horizon_rows, popup_depth

from helpers.box_room import camera_R as box_camera_R
from helpers.box_room import intrinsics

SIZE = (384, 288)
FOCAL = 300.0
# camera at the origin (world: y down); the floor is EYE_HEIGHT below it
ROOM_LO = np.array([-3.0, -1.4, -2.0])
ROOM_HI = np.array([3.0, EYE_HEIGHT, 6.0])


def camera_R(pitch=0.0, roll=0.0) -> np.ndarray:
    """World-to-camera rotation of a camera looking up by pitch, rolled clockwise by roll
    (camera-to-world = Rx(pitch) Rz(roll), the convention of geometry.vanishing)."""
    return box_camera_R(0.0, pitch, roll)


def _cast(R_w2c, K, U, V):
    """Hit face (0/1/2 = x/y/z), world point, camera depth z and whether the ray's
    component along the hit axis is positive, for pixel coordinates U, V."""
    rays_cam = np.stack([U, V, np.ones_like(U)], -1) @ np.linalg.inv(K).T
    rays = rays_cam @ R_w2c                                         # world directions
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(rays > 0, ROOM_HI / rays, np.where(rays < 0, ROOM_LO / rays, np.inf))
    axis, tt = t.argmin(-1), t.min(-1)
    positive = np.take_along_axis(rays, axis[..., None], -1)[..., 0] > 0
    return axis, tt[..., None] * rays, tt * rays_cam[..., 2], positive


@functools.lru_cache(maxsize=None)
def room(pitch=0.0, roll=0.0, ss=3) -> np.ndarray:
    """uint8 photo of the box room: a plain floor, walls and ceiling with a grid of dark
    lines along the room's axes and a dark skirting board; supersampled ss x ss."""
    w, h = SIZE
    off = (np.arange(ss) + 0.5) / ss - 0.5
    U, V = np.meshgrid((np.arange(w)[:, None] + off).ravel(), (np.arange(h)[:, None] + off).ravel())
    axis, p, _, positive = _cast(camera_R(pitch, roll), intrinsics(), U, V)
    base = np.array([[0.75, 0.6, 0.5], [0.45, 0.42, 0.40], [0.55, 0.65, 0.8]])
    colour = base[axis] * np.where(positive, 1.0, 0.85)[..., None]
    floor = (axis == 1) & positive
    line = np.zeros(axis.shape, bool)
    for k, spacing in ((0, 0.6), (1, 0.5), (2, 0.7)):
        line |= (np.abs(((p[..., k] / spacing) + 0.5) % 1.0 - 0.5) * spacing < 0.03) & (axis != k)
    colour = np.where((line & ~floor)[..., None], 0.35, colour)
    skirting = (axis != 1) & (p[..., 1] > EYE_HEIGHT - 0.12)
    colour = np.where(skirting[..., None], 0.1, colour)
    img = colour.reshape(h, ss, w, ss, 3).mean(axis=(1, 3))
    return (img * 255 + 0.5).astype(np.uint8)


@functools.lru_cache(maxsize=None)
def truth(pitch=0.0, roll=0.0):
    """True camera depth and floor mask at the pixel centres."""
    w, h = SIZE
    U, V = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    axis, _, z, positive = _cast(camera_R(pitch, roll), intrinsics(), U, V)
    return z, (axis == 1) & positive


@functools.lru_cache(maxsize=None)
def frame(pitch, roll):
    fr = frame_from_image(room(pitch, roll), intrinsics())
    assert fr is not None
    return fr


def true_gravity(pitch, roll) -> np.ndarray:
    return camera_R(pitch, roll) @ np.array([0.0, 1.0, 0.0])


def noise_image() -> np.ndarray:
    return (np.random.default_rng(0).random((SIZE[1], SIZE[0], 3)) * 255).astype(np.uint8)


def _rel(d, z, mask):
    return np.abs(d[mask] - z[mask]) / z[mask]


def _angle(u, v) -> float:
    return math.degrees(math.acos(min(1.0, float(np.dot(u, v)))))


# --------------------------------------------------------------------------- depth


@pytest.mark.parametrize("pitch, roll", [(-20.0, 5.0), (-20.0, -5.0), (10.0, 3.0)])
def test_levelled_floor_matches_the_true_floor_and_the_level_one_does_not(pitch, roll):
    fr = frame(pitch, roll)
    # the colleague's conventions, checked on this room: pitch > 0 up, roll > 0 clockwise
    assert fr.vertical_confident
    assert fr.pitch_deg == pytest.approx(pitch, abs=1.0) and fr.roll_deg == pytest.approx(roll, abs=1.0)
    assert _angle(fr.gravity, true_gravity(pitch, roll)) < 0.5
    z, floor = truth(pitch, roll)
    level = popup_depth(room(pitch, roll), intrinsics())
    levelled = popup_depth(room(pitch, roll), intrinsics(), fr.gravity)
    # measured: levelled <= 0.6 % median, level 78 % (pitched down 20) and 35 % (up 10):
    # the level horizon sits f tan(pitch) rows off, which no pop-up detail can absorb
    assert np.median(_rel(levelled, z, floor)) < 0.03
    assert np.percentile(_rel(levelled, z, floor), 90) < 0.06
    assert np.median(_rel(level, z, floor)) > 0.25


def test_levelled_walls_stand_at_their_contact_distance():
    """Pitched down 20 degrees no ceiling is seen: everything off the floor is a wall."""
    z, floor = truth(-20.0, 5.0)
    levelled = popup_depth(room(-20.0, 5.0), intrinsics(), frame(-20.0, 5.0).gravity)
    # measured 8.5 % (the contact line snaps to the skirting board's top, walls are drawn
    # as surfaces at a constant horizontal distance per column)
    assert np.median(_rel(levelled, z, ~floor)) < 0.15


def test_horizon_follows_the_tilt():
    pitch, roll = -20.0, 5.0
    K, w = intrinsics(), SIZE[0]
    # the true horizon: horizontal world directions projected into the camera
    th = np.radians(np.linspace(-60, 60, 241))
    d = camera_R(pitch, roll) @ np.stack([np.sin(th), np.zeros_like(th), np.cos(th)])
    px = K @ (d / d[2])
    slope, offset = np.polyfit(px[0], px[1], 1)
    cols = np.arange(w)
    true_rows = slope * cols + offset
    assert np.abs(horizon_rows(K, true_gravity(pitch, roll), w) - true_rows).max() < 1e-6
    measured = horizon_rows(K, frame(pitch, roll).gravity, w)
    assert np.abs(measured - true_rows).max() < 1.5
    # pitched down: far above the principal point's row; rolled clockwise: rises to the right
    assert measured[w // 2] == pytest.approx(K[1, 2] - FOCAL * math.tan(math.radians(20)), abs=1.5)
    assert (measured[-1] - measured[0]) / (w - 1) == pytest.approx(-math.tan(math.radians(roll)), abs=0.01)
    # the floor's iso-depth rows are parallel to it: where the floor reaches 3 units deep
    z, _ = truth(pitch, roll)
    levelled = popup_depth(room(pitch, roll), K, frame(pitch, roll).gravity)
    level = popup_depth(room(pitch, roll), K)
    for c in (60, w - 60):
        row_true = int(np.argmax(z[::-1, c] > 3.0))
        assert abs(int(np.argmax(levelled[::-1, c] > 3.0)) - row_true) <= 2
    assert abs(int(np.argmax(level[::-1, 60] > 3.0)) - int(np.argmax(level[::-1, w - 60] > 3.0))) <= 1


def test_a_straight_down_gravity_gives_the_level_pop_up():
    K = intrinsics()
    for img in (room(-20.0, 5.0), noise_image()):
        np.testing.assert_allclose(popup_depth(img, K, np.array([0.0, 1.0, 0.0])), popup_depth(img, K),
                                   rtol=1e-5)


def test_gravity_pointing_up_the_image_is_refused():
    with pytest.raises(ValueError, match="down the image"):
        popup_depth(noise_image(), intrinsics(), np.array([0.0, -1.0, 0.0]))


def _kerb_street() -> np.ndarray:
    H, W = 120, 160
    img = np.zeros((H, W, 3), np.uint8)
    img[:30] = (120, 170, 230)
    img[30:80] = (150, 120, 100)
    img[80:] = (90, 90, 90)
    img[80:82] = (20, 20, 20)
    rng = np.random.default_rng(0)
    return np.clip(img + rng.normal(0, 1.0, img.shape), 0, 255).astype(np.uint8)


# sha256 (first 16 hex) of the inputs and of popup_depth's output before gravity existed,
# recorded with OpenCV 5.1.0 without the contrib modules (the filter's floats may differ
# in other builds)
BEFORE = {"kerb": ("3a9e2bbd05492035", "821700fc57ed1aa7"), "room": ("d06451cc2af55108", "7cc3b4ba952bd541")}


def _sha(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()[:16]


@pytest.mark.skipif(cv2.__version__ != "5.1.0" or hasattr(cv2, "ximgproc"),
                    reason="output hashes recorded with OpenCV 5.1.0 without contrib")
@pytest.mark.parametrize("name", list(BEFORE))
def test_without_gravity_the_output_is_bit_identical_to_before(name):
    img = _kerb_street() if name == "kerb" else room(-20.0, 5.0)
    K = default_K(img.shape[1], img.shape[0], 0.9)
    assert _sha(img) == BEFORE[name][0]          # the input itself did not change
    d = popup_depth(img, K)
    assert _sha(d) == BEFORE[name][1]
    np.testing.assert_array_equal(popup_depth(img, K, None), d)


# --------------------------------------------------------------------------- estimator


def _as_tensor(img: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(img.astype(np.float32) / 255.0)


@pytest.fixture
def counted_frames(monkeypatch):
    calls = []
    real = vanishing.frame_from_image

    def counting(image, K=None, **kw):
        calls.append(K)
        return real(image, K, **kw)

    monkeypatch.setattr(vanishing, "frame_from_image", counting)
    return calls


def test_popup_depth_levels_confident_frames_only(counted_frames):
    K = intrinsics()
    est = PopupDepth()
    img = room(-20.0, 5.0)
    got = est.depth(_as_tensor(img), K).numpy()
    np.testing.assert_array_equal(got, popup_depth(img, K, frame(-20.0, 5.0).gravity))
    assert not np.array_equal(got, popup_depth(img, K))
    # no lines, no trusted vertical: exactly the level pop-up
    noise = noise_image()
    np.testing.assert_array_equal(est.depth(_as_tensor(noise), K).numpy(), popup_depth(noise, K))
    # switched off: the level pop-up, and no vanishing points are looked for
    n = len(counted_frames)
    off = PopupDepth(level_from_lines=False).depth(_as_tensor(img), K).numpy()
    np.testing.assert_array_equal(off, popup_depth(img, K))
    assert len(counted_frames) == n


def test_the_measured_vertical_is_cached_per_image_and_K(counted_frames):
    est, img = PopupDepth(), _as_tensor(room(-20.0, 5.0))
    a = est.depth(img, intrinsics())
    b = est.depth(img.clone(), intrinsics())
    assert len(counted_frames) == 1 and torch.equal(a, b)
    est.depth(img, intrinsics(320.0))
    est.depth(_as_tensor(room(-20.0, -5.0)), intrinsics())
    assert len(counted_frames) == 3


def test_without_K_the_measured_horizon_is_kept_for_the_guessed_focal():
    img = room(-20.0, 5.0)
    est = PopupDepth(focal_guess=0.9)
    d = est.depth(_as_tensor(img), None).numpy()
    K_guess = default_K(SIZE[0], SIZE[1], 0.9)             # a wrong focal (346 px, true 300)
    g = est.gravity(img, None, K_guess)
    assert g is not None
    np.testing.assert_array_equal(d, popup_depth(img, K_guess, g))
    true_rows = horizon_rows(intrinsics(), true_gravity(-20.0, 5.0), SIZE[0])
    assert np.abs(horizon_rows(K_guess, g, SIZE[0]) - true_rows).max() < 2.0
