"""Pure-rotation geometry: views that share one centre, warped into each other.

Under a pure rotation a pixel maps by the homography ``K_dst R K_src^-1`` whatever its
depth, so two photos taken from (about) one spot can be placed on one panorama and a
view between them rendered exactly, with no depth at all.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

__all__ = ["yaw_matrix", "warp_rotation", "default_K", "pinhole_K", "rotation_from_rays", "half_hfov"]


def pinhole_K(width: int, height: int, focal: float) -> np.ndarray:
    """Square pixels of ``focal``, principal point at the centre (OpenCV: (W - 1) / 2)."""
    return np.array([[focal, 0, (width - 1) / 2], [0, focal, (height - 1) / 2], [0, 0, 1.0]])


def default_K(width: int, height: int, focal_factor: float) -> np.ndarray:
    """Pinhole guess: focal = factor x long side, principal point at the centre."""
    return pinhole_K(width, height, focal_factor * max(width, height))


def yaw_matrix(deg: float) -> np.ndarray:
    """Camera-to-world rotation of a camera turned ``deg`` to the right (about -y, OpenCV axes)."""
    a = math.radians(deg)
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def half_hfov(K: np.ndarray, width: int) -> float:
    """Half the horizontal field of view in degrees."""
    return math.degrees(math.atan(0.5 * width / K[0, 0]))


def warp_rotation(
    src: np.ndarray, K_src: np.ndarray, R_src: np.ndarray, K_dst: np.ndarray, R_dst: np.ndarray,
    size: tuple[int, int], interpolation: int = cv2.INTER_LINEAR,
) -> tuple[np.ndarray, np.ndarray]:
    """Render ``src`` (world-to-camera rotation ``R_src``) into a camera ``R_dst``
    of ``size`` = (width, height) sharing its centre. Returns the image and a mask of
    the pixels that really see the source (in front of it, inside it)."""
    w, h = size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pix = np.stack([u, v, np.ones_like(u)], -1)
    rays_dst = pix @ np.linalg.inv(K_dst).T                 # camera rays of the destination
    rays_src = rays_dst @ (R_src @ R_dst.T).T               # the same directions in the source camera
    z = rays_src[..., 2]
    front = z > 1e-6
    zs = np.where(front, z, 1.0)
    p = rays_src @ K_src.T
    mx = (p[..., 0] / zs).astype(np.float32)
    my = (p[..., 1] / zs).astype(np.float32)
    H, W = src.shape[:2]
    inside = front & (mx >= -0.5) & (mx <= W - 0.5) & (my >= -0.5) & (my <= H - 0.5)
    mx[~inside] = -10
    my[~inside] = -10
    out = cv2.remap(src, mx, my, interpolation, borderMode=cv2.BORDER_REPLICATE)
    return out, inside


def rotation_from_rays(rays_a: np.ndarray, rays_b: np.ndarray) -> np.ndarray:
    """The rotation R (camera A -> camera B) that best maps unit rays of A onto B (Kabsch)."""
    a = rays_a / np.linalg.norm(rays_a, axis=1, keepdims=True)
    b = rays_b / np.linalg.norm(rays_b, axis=1, keepdims=True)
    U, _, Vt = np.linalg.svd(b.T @ a)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt
