"""Pinhole cameras in the OpenCV convention, and paths between them.

Conventions (used everywhere in GLADOS):
- camera axes: +x right, +y down, +z forward;
- ``world_to_cam`` is a 4x4 matrix, ``x_cam = R @ x_world + t``;
- ``K`` is a pinhole matrix whose pixel centres sit at integer coordinates (OpenCV);
  the renderer converts to its own half-pixel convention in one place.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

__all__ = [
    "Camera",
    "look_at",
    "interpolate",
    "trajectory",
    "rotation_angle_deg",
]


def _as_matrix(value: Any, shape: tuple[int, int], name: str) -> np.ndarray:
    arr = np.array(value, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} has non-finite entries")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Camera:
    """A pinhole camera: intrinsics ``K``, pose ``world_to_cam`` and image size."""

    K: np.ndarray
    world_to_cam: np.ndarray
    width: int
    height: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", _as_matrix(self.K, (3, 3), "K"))
        object.__setattr__(self, "world_to_cam", _as_matrix(self.world_to_cam, (4, 4), "world_to_cam"))
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(f"image size must be positive, got {self.width}x{self.height}")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        if self.K[0, 0] <= 0 or self.K[1, 1] <= 0:
            raise ValueError("focal lengths must be positive")
        R = self.world_to_cam[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
            raise ValueError("world_to_cam rotation is not a proper rotation matrix")

    # --- constructors -------------------------------------------------------------
    @staticmethod
    def from_fov(width: int, height: int, fov_y_deg: float, world_to_cam: np.ndarray | None = None) -> "Camera":
        """A centred pinhole camera with the given vertical field of view."""
        f = 0.5 * height / math.tan(math.radians(fov_y_deg) / 2)
        K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]])
        return Camera(K, np.eye(4) if world_to_cam is None else world_to_cam, width, height)

    @staticmethod
    def from_dict(d: dict) -> "Camera":
        return Camera(np.array(d["K"]), np.array(d["world_to_cam"]), int(d["width"]), int(d["height"]))

    def to_dict(self) -> dict:
        return {
            "K": self.K.tolist(),
            "world_to_cam": self.world_to_cam.tolist(),
            "width": self.width,
            "height": self.height,
        }

    # --- derived quantities -----------------------------------------------------------
    @property
    def R(self) -> np.ndarray:
        """World-to-camera rotation."""
        return self.world_to_cam[:3, :3]

    @property
    def t(self) -> np.ndarray:
        return self.world_to_cam[:3, 3]

    @property
    def cam_to_world(self) -> np.ndarray:
        out = np.eye(4)
        out[:3, :3] = self.R.T
        out[:3, 3] = -self.R.T @ self.t
        return out

    @property
    def center(self) -> np.ndarray:
        return -self.R.T @ self.t

    @property
    def forward(self) -> np.ndarray:
        """Viewing direction in world coordinates (+z of the camera)."""
        return self.R[2].copy()

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def fov_x(self) -> float:
        """Horizontal field of view in radians (from the focal length and width)."""
        return 2 * math.atan(0.5 * self.width / self.fx)

    @property
    def fov_y(self) -> float:
        return 2 * math.atan(0.5 * self.height / self.fy)

    # --- edits that keep intrinsics in sync with the image ------------------------------
    def with_pose(self, world_to_cam: np.ndarray) -> "Camera":
        return Camera(self.K, world_to_cam, self.width, self.height)

    def with_K(self, K: np.ndarray) -> "Camera":
        return Camera(K, self.world_to_cam, self.width, self.height)

    def resized(self, width: int, height: int) -> "Camera":
        """The camera of the same view resampled to ``width`` x ``height`` pixels.

        Pixel centres are at integer coordinates, so ``c' = (c + 0.5) * s - 0.5``.
        """
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0, 0] *= sx
        K[1, 1] *= sy
        K[0, 1] *= sx
        K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        return Camera(K, self.world_to_cam, width, height)

    def scaled(self, factor: float) -> "Camera":
        return self.resized(max(1, round(self.width * factor)), max(1, round(self.height * factor)))

    def cropped(self, x0: int, y0: int, width: int, height: int) -> "Camera":
        """The camera of the sub-image ``[y0:y0+height, x0:x0+width]``."""
        if x0 < 0 or y0 < 0 or x0 + width > self.width or y0 + height > self.height:
            raise ValueError(f"crop {x0},{y0},{width}x{height} outside a {self.width}x{self.height} image")
        K = self.K.copy()
        K[0, 2] -= x0
        K[1, 2] -= y0
        return Camera(K, self.world_to_cam, width, height)

    # --- geometry ------------------------------------------------------------------------
    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points [N,3] -> pixel coordinates [N,2] and camera depth [N]."""
        p = points @ self.R.T + self.t
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = (p[:, :2] / z[:, None]) * [self.fx, self.fy] + [self.cx, self.cy]
        return uv, z

    def pixel_rays(self) -> np.ndarray:
        """Camera-frame ray directions with z = 1 for every pixel centre, [H,W,3]."""
        u, v = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        x = (u - self.cx - self.K[0, 1] * (v - self.cy) / self.fy) / self.fx
        y = (v - self.cy) / self.fy
        return np.stack([x, y, np.ones_like(x)], axis=-1)

    def unproject(self, depth: np.ndarray) -> np.ndarray:
        """A z-depth map [H,W] -> world points [H,W,3]."""
        if depth.shape != (self.height, self.width):
            raise ValueError(f"depth shape {depth.shape} does not match camera {self.height}x{self.width}")
        p_cam = self.pixel_rays() * depth[..., None]
        return p_cam @ self.R + self.center  # R^T p + C, written row-wise

    def __repr__(self) -> str:
        c = np.round(self.center, 3).tolist()
        return f"Camera({self.width}x{self.height}, f=({self.fx:.1f},{self.fy:.1f}), center={c})"


def look_at(
    eye: Sequence[float],
    target: Sequence[float],
    up: Sequence[float] = (0.0, -1.0, 0.0),
    *,
    width: int = 512,
    height: int = 512,
    fov_y_deg: float = 60.0,
    K: np.ndarray | None = None,
) -> Camera:
    """A camera at ``eye`` looking at ``target``; ``up`` is the world direction that
    appears upwards in the image (``-y`` by default, as in OpenCV/COLMAP worlds)."""
    eye_v = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye_v
    if np.linalg.norm(z) < 1e-12:
        raise ValueError("eye and target coincide")
    z /= np.linalg.norm(z)
    down = -np.asarray(up, dtype=np.float64)
    x = np.cross(down, z)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("up direction is parallel to the viewing direction")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])  # rows: camera axes in world coordinates
    w2c = np.eye(4)
    w2c[:3, :3] = R
    w2c[:3, 3] = -R @ eye_v
    if K is None:
        return Camera.from_fov(width, height, fov_y_deg, w2c)
    return Camera(K, w2c, width, height)


def _normalised_intrinsics(cam: Camera) -> np.ndarray:
    """Intrinsics in units of the image size, so cameras of different sizes interpolate."""
    return np.array(
        [cam.fx / cam.width, cam.fy / cam.height, (cam.cx + 0.5) / cam.width, (cam.cy + 0.5) / cam.height]
    )


def interpolate(a: Camera, b: Camera, t: float, *, width: int | None = None, height: int | None = None) -> Camera:
    """The camera a fraction ``t`` of the way from ``a`` to ``b``.

    Centre: linear; rotation: spherical-linear (shortest arc); intrinsics: linear in
    image-relative units, expressed for the output size (``a``'s size by default).
    ``t = 0`` and ``t = 1`` return ``a`` and ``b`` themselves (resized if asked).
    """
    width = a.width if width is None else width
    height = a.height if height is None else height
    if t <= 0.0 or t >= 1.0:
        end = a if t <= 0.0 else b
        return end if (end.width, end.height) == (width, height) else end.resized(width, height)
    centre = (1 - t) * a.center + t * b.center
    from scipy.spatial.transform import Rotation, Slerp  # 0.8 s to import: only where a path is made

    rots = Rotation.from_matrix(np.stack([a.R, b.R]))
    R = Slerp([0.0, 1.0], rots)([t]).as_matrix()[0]
    n = (1 - t) * _normalised_intrinsics(a) + t * _normalised_intrinsics(b)
    K = np.array(
        [[n[0] * width, 0.0, n[2] * width - 0.5], [0.0, n[1] * height, n[3] * height - 0.5], [0.0, 0.0, 1.0]]
    )
    w2c = np.eye(4)
    w2c[:3, :3] = R
    w2c[:3, 3] = -R @ centre
    return Camera(K, w2c, width, height)


def trajectory(a: Camera, b: Camera, n: int = 200, *, width: int | None = None, height: int | None = None) -> list[Camera]:
    """``n`` cameras from ``a`` to ``b`` inclusive (the paper's 200-pose evaluation path)."""
    if n < 2:
        raise ValueError("a trajectory needs at least two poses")
    return [interpolate(a, b, float(t), width=width, height=height) for t in np.linspace(0.0, 1.0, n)]


def rotation_angle_deg(R1: np.ndarray, R2: np.ndarray) -> float:
    """Angle of the relative rotation ``R1^T R2`` in degrees."""
    cos = (np.trace(R1.T @ R2) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def median_depth(points: np.ndarray, cam: Camera) -> float:
    """The median depth in ``cam`` of the ``points`` [N,3] in front of it (1 when none is):
    where an orbit around what the camera sees should turn."""
    z = (np.asarray(points, dtype=np.float64) @ cam.R.T + cam.t)[:, 2] if len(points) else np.ones(1)
    z = z[z > 0]
    return float(np.median(z)) if len(z) else 1.0
