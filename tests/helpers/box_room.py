"""A ray-cast box room: faces along the world axes with grid lines (vanishing points) and,
optionally, a non-repeating blotchy texture (so that SIFT finds distinct features).

World: y down (the floor at y = ROOM_HI[1]); cameras in OpenCV convention.
"""

from __future__ import annotations

import math

import numpy as np

from glados.geometry.panorama import yaw_matrix

SIZE = (384, 288)
FOCAL = 300.0
ROOM_LO = np.array([-3.0, -1.4, -3.5])
ROOM_HI = np.array([3.0, 1.6, 4.5])
EYE = np.array([0.3, 0.1, -0.4])


def rx(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])


def rz(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


def camera_R(yaw: float = 0.0, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """World-to-camera rotation of a camera turned right by yaw, looking up by pitch, rolled
    clockwise by roll (camera-to-world = Ry(yaw) Rx(pitch) Rz(roll))."""
    return (yaw_matrix(yaw) @ rx(pitch) @ rz(roll)).T


def intrinsics(f: float = FOCAL, size: tuple[int, int] = SIZE) -> np.ndarray:
    w, h = size
    return np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])


def _value_noise(x: np.ndarray, y: np.ndarray, seed: int) -> np.ndarray:
    """Smooth noise in [0, 1] from a hashed integer lattice, bilinearly interpolated."""
    xi, yi = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    fx, fy = x - xi, y - yi

    def lattice(i, j):
        h = (i * 73856093) ^ (j * 19349663) ^ (seed * 83492791)
        return ((h * 2654435761) % 4294967296) / 4294967296.0

    sx, sy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
    top = lattice(xi, yi) * (1 - sx) + lattice(xi + 1, yi) * sx
    bottom = lattice(xi, yi + 1) * (1 - sx) + lattice(xi + 1, yi + 1) * sx
    return top * (1 - sy) + bottom * sy


def render_room(R_w2c: np.ndarray, K: np.ndarray | None = None, size: tuple[int, int] = SIZE,
                eye: np.ndarray = EYE, ss: int = 2, texture: bool = False, far_side_shade: float = 0.8) -> np.ndarray:
    """Ray-cast the inside of the box from ``eye``; supersampled ss x ss. uint8 HxWx3.
    The faces on the far side of each axis are ``far_side_shade`` as bright (their light)."""
    K = intrinsics(size=size) if K is None else K
    w, h = size
    off = (np.arange(ss) + 0.5) / ss - 0.5
    U, V = np.meshgrid((np.arange(w)[:, None] + off).ravel(), (np.arange(h)[:, None] + off).ravel())
    rays = np.stack([U, V, np.ones_like(U)], -1) @ np.linalg.inv(K).T @ R_w2c   # world directions
    with np.errstate(divide="ignore", invalid="ignore"):
        t_axis = np.where(rays > 0, (ROOM_HI - eye) / rays, np.where(rays < 0, (ROOM_LO - eye) / rays, np.inf))
    axis = t_axis.argmin(-1)
    p = eye + t_axis.min(-1)[..., None] * rays
    base = np.array([[0.75, 0.6, 0.5], [0.55, 0.65, 0.8], [0.7, 0.75, 0.55]])
    positive = np.take_along_axis(rays, axis[..., None], -1)[..., 0] > 0   # opposite faces differ in shade
    colour = base[axis] * np.where(positive, 1.0, far_side_shade)[..., None]
    if texture:
        shade = np.zeros(axis.shape)
        for k in range(3):
            i, j = [a for a in range(3) if a != k]
            on = axis == k
            face = (k * 2 + positive.astype(int)) * 7
            blot = sum(_value_noise(p[..., i] * s, p[..., j] * s, face + o) / (o + 1)
                       for o, s in enumerate((2.0, 5.0, 11.0, 23.0)))
            shade = np.where(on, blot, shade)
        colour = colour * (0.25 + 0.95 * shade[..., None] / 2.1)
    line = np.zeros(axis.shape, bool)
    for k, spacing in ((0, 0.6), (1, 0.5), (2, 0.7)):   # in-plane grid lines, room-axis aligned
        line |= (np.abs(((p[..., k] / spacing) + 0.5) % 1.0 - 0.5) * spacing < 0.025) & (axis != k)
    colour = np.where(line[..., None], 0.15, colour)
    img = colour.reshape(h, ss, w, ss, 3).mean(axis=(1, 3))
    return (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)


def depth_room(R_w2c: np.ndarray, K: np.ndarray | None = None, size: tuple[int, int] = SIZE,
               eye: np.ndarray = EYE) -> np.ndarray:
    """The z-depth of the box's faces at each pixel centre (float32 HxW), as ``render_room``
    sees them."""
    K = intrinsics(size=size) if K is None else K
    w, h = size
    U, V = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    cam = np.stack([U, V, np.ones_like(U)], -1) @ np.linalg.inv(K).T      # z = 1 in the camera
    rays = cam @ R_w2c
    with np.errstate(divide="ignore", invalid="ignore"):
        t_axis = np.where(rays > 0, (ROOM_HI - eye) / rays, np.where(rays < 0, (ROOM_LO - eye) / rays, np.inf))
    return t_axis.min(-1).astype(np.float32)   # the rays have z = 1 in the camera: t is the z-depth
