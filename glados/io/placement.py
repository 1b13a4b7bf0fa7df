"""Read ``glados run --camera-poses poses.json``: where the author says each photo was taken.

The file::

    {"convention": "opencv",            # or "opengl" (x right, y up, looking down -z)
     "metric": false,                   # true: positions in metres
     "views": {"view_0": {"world_to_camera": [[...4 x 4...]]},
               "view_1": {"camera_to_world": [[...]]}}}

``view_a`` / ``view_b`` name photos 0 and 1. Any world frame will do: what the pipeline
keeps is each placed photo's pose relative to photo 0, which must be placed (in its camera
frame, OpenCV axes: x right, y down, z forward). Positions count up to one common scale unless
``metric`` is true. Photos left out are placed by the program. Rotations must be proper
(orthonormal, determinant +1) within 1e-3; they are re-orthonormalised.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..tour import photo_key

__all__ = ["PlacementError", "Placement", "parse_camera_poses", "read_camera_poses"]

CONVENTIONS = ("opencv", "opengl")
# OpenGL / Blender camera axes (x right, y up, z back) -> OpenCV's (x right, y down, z forward)
_GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])
ROTATION_TOL = 1e-3


class PlacementError(ValueError):
    """A camera-poses file the program cannot use; the message says what to change."""


@dataclass
class Placement:
    """The author's placement: per placed photo (index in the tour), its world-to-camera
    pose in OpenCV axes with photo 0's camera as the world (photo 0 at the identity)."""

    world_to_camera: dict[int, np.ndarray] = field(default_factory=dict)
    metric: bool = False

    @property
    def placed(self) -> list[int]:
        return sorted(self.world_to_camera)

    def relative(self, i: int, j: int) -> np.ndarray | None:
        """Photo j's pose in photo i's camera frame (world-to-camera of j with i as the
        world), or None unless both are placed."""
        if i not in self.world_to_camera or j not in self.world_to_camera:
            return None
        return self.world_to_camera[j] @ np.linalg.inv(self.world_to_camera[i])

    def to_dict(self) -> dict[str, Any]:
        return {"convention": "opencv", "metric": self.metric,
                "views": {photo_key(i): {"world_to_camera": np.round(T, 10).tolist()}
                          for i, T in sorted(self.world_to_camera.items())}}

    @classmethod
    def from_world_poses(cls, world_to_camera: dict[int, np.ndarray], metric: bool = False) -> "Placement":
        """Poses in any world frame (OpenCV axes, photo 0 among them) -> photo 0's frame."""
        to_first = np.linalg.inv(world_to_camera[0])
        return cls({i: np.asarray(T, float) @ to_first for i, T in world_to_camera.items()}, metric)

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None) -> "Placement | None":
        if not data:
            return None
        return cls({int(k.split("_")[1]): np.array(v["world_to_camera"], float) for k, v in data["views"].items()},
                   bool(data.get("metric", False)))


def _index(name: str, n_photos: int) -> int:
    aliases = {"view_a": 0, "view_b": 1}
    if name in aliases:
        index = aliases[name]
    elif name.startswith("view_") and name[5:].isdigit():
        index = int(name[5:])
    else:
        raise PlacementError(f"--camera-poses: {name!r} names no photo; use view_0 to view_{n_photos - 1} "
                             "(view_a and view_b are photos 0 and 1)")
    if index >= n_photos:
        raise PlacementError(f"--camera-poses: {name} but the tour has {n_photos} photos (view_0 to view_{n_photos - 1})")
    return index


def _matrix(value: Any, where: str) -> np.ndarray:
    try:
        T = np.array(value, float)
    except (TypeError, ValueError):
        raise PlacementError(f"--camera-poses: {where} is not a 4 x 4 matrix of numbers") from None
    if T.shape == (3, 4):
        T = np.vstack([T, [0.0, 0.0, 0.0, 1.0]])
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise PlacementError(f"--camera-poses: {where} is not a 4 x 4 (or 3 x 4) matrix of finite numbers")
    if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-9):
        raise PlacementError(f"--camera-poses: {where}'s last row must be 0 0 0 1")
    R = T[:3, :3]
    if np.abs(R @ R.T - np.eye(3)).max() > ROTATION_TOL or np.linalg.det(R) < 0:
        raise PlacementError(f"--camera-poses: {where}'s rotation is not a rotation (orthonormal, determinant +1; "
                             "a scaled or mirrored camera cannot be placed)")
    u, _, vt = np.linalg.svd(R)
    T = T.copy()
    T[:3, :3] = u @ vt
    return T


def parse_camera_poses(data: Any, n_photos: int) -> Placement:
    """The placement a camera-poses document describes, in photo 0's camera frame.
    Raises :class:`PlacementError` naming what is wrong."""
    if not isinstance(data, dict) or not isinstance(data.get("views"), dict):
        raise PlacementError('--camera-poses: expected {"convention": "opencv", "views": {"view_0": '
                             '{"world_to_camera": [[...]]}, ...}}')
    convention = data.get("convention", "opencv")
    if convention not in CONVENTIONS:
        raise PlacementError(f"--camera-poses: convention {convention!r}: use one of {', '.join(CONVENTIONS)}")
    poses: dict[int, np.ndarray] = {}
    for name, entry in data["views"].items():
        index = _index(str(name), n_photos)
        if index in poses:
            raise PlacementError(f"--camera-poses: photo {index} is given twice ({name})")
        if not isinstance(entry, dict):
            raise PlacementError(f"--camera-poses: {name} must hold world_to_camera or camera_to_world")
        given = [k for k in ("world_to_camera", "camera_to_world") if k in entry]
        if len(given) != 1:
            raise PlacementError(f"--camera-poses: {name} must hold one of world_to_camera and camera_to_world")
        T = _matrix(entry[given[0]], f"{name}.{given[0]}")
        w2c = T if given[0] == "world_to_camera" else np.linalg.inv(T)
        if convention == "opengl":
            w2c = _GL_TO_CV @ w2c
        poses[index] = w2c
    if 0 not in poses:
        # photo 0's camera is the scene's world frame: the others are placed relative to it
        raise PlacementError("--camera-poses: place view_0 (the first photo) as well: the others are placed "
                             "relative to it" if poses else "--camera-poses: no photo is placed")
    return Placement.from_world_poses(poses, bool(data.get("metric", False)))


def read_camera_poses(path: str | Path, n_photos: int) -> Placement:
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise PlacementError(f"--camera-poses: {path} does not exist") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise PlacementError(f"--camera-poses: {path} is not JSON ({exc})") from None
    return parse_camera_poses(data, n_photos)
