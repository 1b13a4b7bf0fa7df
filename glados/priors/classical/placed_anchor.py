"""The anchor of a link whose photos the author placed apart: seen from the baseline's middle.

Where B stands away from A, a view turned at A's spot cannot agree with both photos (B's
pixels move with their depth), so the anchor stands half-way along the baseline, turned
half-way from A's orientation to B's, with the widened field of view the bridge layout
worked out. Each photo's pixels are lifted to 3D with its pop-up depth and splatted into
that view together (nearer surfaces in front); what neither photo sees there is left as
a hole for the inpainter. The anchor is one per link, at the baseline's middle: the
coarse stage holds it there, so its pixels tie both photos to the author's placement.

Scale. A placement counts up to scale unless it says it is metric, and the pop-up's depth
is metre-like (eye height 1.6). A metric placement is taken as it is; otherwise the
baseline is taken as ``BASELINE_OVER_DEPTH`` times the photos' median pop-up depth, and
shortened where the other camera stands inside a photo's view, so that it stands in front
of the surface the photo shows there (``CLEARANCE`` of its distance). The factor is the
ratio of baseline to median depth of triangulated points at view A measured with the
datasets' poses on the five disjoint posed shared scenes: 1.00-1.81, median 1.61. A layout's
orbit (``geometry.bridge_layout.orbit_layout``) counts in the photos' median depth instead,
so its baseline is that depth times its length, shortened the same way.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy.spatial.transform import Rotation, Slerp

from ...camera import Camera
from ...geometry.bridge_layout import MAX_ANCHOR_HALF_FOV_DEG, MIN_OVERLAP_DEG, widened_view
from ...splats import Gaussians

__all__ = ["BASELINE_OVER_DEPTH", "CLEARANCE", "aimed_view", "anchor_pose_in_a", "metres_per_unit", "placed_anchor"]

BASELINE_OVER_DEPTH = 1.5
CLEARANCE = 0.8
SEEN_ALPHA = 0.6      # a pixel of the anchor counts as seen from this coverage on
SPLAT_GROWTH = 1.6    # lifted pixels a little larger: no cracks when seen from elsewhere


def anchor_pose_in_a(b_in_a: np.ndarray, along: float = 0.5) -> np.ndarray:
    """World-to-camera (4x4, A's camera as the world, the placement's units) of the view
    ``along`` the baseline from A to B, turned as far from A's orientation to B's."""
    T = np.asarray(b_in_a, float)
    R_b = T[:3, :3]
    centre_b = -R_b.T @ T[:3, 3]
    R = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([np.eye(3), R_b])))([along]).as_matrix()[0]
    out = np.eye(4)
    out[:3, :3] = R
    out[:3, 3] = -R @ (along * centre_b)
    return out


def _distance_along(depth: np.ndarray, K: np.ndarray, point_cam: np.ndarray) -> float | None:
    """Distance from the camera to its surface along the ray through ``point_cam`` (camera
    coordinates), or None when the point is behind the camera or outside its image."""
    if point_cam[2] <= 1e-9:
        return None
    uv = K @ (point_cam / point_cam[2])
    h, w = depth.shape
    u, v = int(math.floor(uv[0])), int(math.floor(uv[1]))
    if not (0 <= u < w and 0 <= v < h):
        return None
    ray = np.linalg.inv(K) @ np.array([u + 0.5, v + 0.5, 1.0])
    return float(depth[v, u] * np.linalg.norm(ray))


def metres_per_unit(b_in_a: np.ndarray, depth_a: np.ndarray, depth_b: np.ndarray, K_a: np.ndarray,
                    K_b: np.ndarray, metric: bool, in_depth_units: bool = False) -> tuple[float, dict]:
    """The pop-up's metres per unit of the placement, and how it was chosen.
    ``in_depth_units``: the placement counts in the photos' median depth (a layout's orbit)."""
    T = np.asarray(b_in_a, float)
    centre_b = -T[:3, :3].T @ T[:3, 3]
    length = float(np.linalg.norm(centre_b))
    if length <= 0:
        raise ValueError("the placement has no baseline: the anchor is turned at A's spot instead")
    if metric:
        return 1.0, {"scale": "metric placement", "baseline_m": round(length, 4)}
    depth = 0.5 * (float(np.median(depth_a)) + float(np.median(depth_b)))
    guess = depth * length if in_depth_units else BASELINE_OVER_DEPTH * depth
    bounds = {}
    # B's centre seen from A, A's centre seen from B: each stands in front of what the other shows
    for name, depth, K, point in (("A", depth_a, K_a, centre_b), ("B", depth_b, K_b, T[:3, 3])):
        d = _distance_along(depth, np.asarray(K, float), point)
        if d is not None:
            bounds[f"seen_from_{name}"] = round(CLEARANCE * d, 4)
    baseline = min([guess, *bounds.values()])
    how = "the layout's, in the photos' median depth" if in_depth_units else "guessed from the pop-up depth"
    return baseline / length, {"scale": how, "baseline_m": round(baseline, 4),
                               "guess_m": round(guess, 4), **bounds}


def _direction(points: np.ndarray) -> np.ndarray:
    unit = points / np.maximum(np.linalg.norm(points, axis=1, keepdims=True), 1e-12)
    mean = unit.mean(0)
    return mean / max(float(np.linalg.norm(mean)), 1e-12)


def _angle_deg(u: np.ndarray, v: np.ndarray) -> float:
    return math.degrees(math.acos(float(np.clip(u @ v, -1.0, 1.0))))


def aimed_view(points_a: np.ndarray, points_b: np.ndarray, pose: np.ndarray, K: np.ndarray,
               size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, tuple[int, int], dict]:
    """The half-way view ``pose`` (world-to-camera, metres) turned about its vertical towards
    both photos' lifted points as seen from its spot (the bisector of their mean directions),
    widened as the bridge layout widens an anchor to overlap each photo
    by ``MIN_OVERLAP_DEG``: (rotation, K, size, how)."""
    R = pose[:3, :3]
    centre = -R.T @ pose[:3, 3]
    d_a, d_b = _direction((points_a - centre) @ R.T), _direction((points_b - centre) @ R.T)
    # turned about its own vertical only: where the two photos' content lies on opposite
    # sides, what is left of the sum is up or down (tall facades), not a way to look
    axis = (d_a + d_b) * np.array([1.0, 0.0, 1.0])
    if np.linalg.norm(axis) < 1e-6:
        axis = np.array([0.0, 0.0, 1.0])
    z = axis / np.linalg.norm(axis)
    x = np.cross(np.array([0.0, 1.0, 0.0]), z)
    turn = np.stack([x, np.cross(z, x), z])
    half = math.degrees(math.atan(0.5 * size[0] / float(K[0, 0])))
    need = max(_angle_deg(z, d_a), _angle_deg(z, d_b)) - half + MIN_OVERLAP_DEG
    need = min(need, MAX_ANCHOR_HALF_FOV_DEG)
    how = {"aimed_turn_deg": round(_angle_deg(z, np.array([0.0, 0.0, 1.0])), 2), "half_fov_deg": round(max(need, half), 2)}
    if need <= half:
        return turn @ R, np.asarray(K, float).copy(), tuple(size), how
    K_wide, size_wide = widened_view(K, size, need)
    return turn @ R, K_wide, size_wide, how


def _lifted(rgb: np.ndarray, depth: np.ndarray, cam: Camera) -> Gaussians:
    g = Gaussians.from_pixels(torch.from_numpy(rgb.astype(np.float32) / 255), torch.from_numpy(depth.astype(np.float32)),
                              cam, 1, opacity=0.95)
    g.log_scales += float(np.log(SPLAT_GROWTH))
    return g


def placed_anchor(a: np.ndarray, b: np.ndarray, K_a: np.ndarray, K_b: np.ndarray, b_in_a: np.ndarray,
                  K_anchor: np.ndarray, size: tuple[int, int], depth_a: np.ndarray, depth_b: np.ndarray,
                  metric: bool = False, aim: bool = True,
                  in_depth_units: bool = False) -> tuple[np.ndarray, np.ndarray, dict]:
    """The anchor view half-way along the baseline before filling: pixels (uint8), the hole
    mask, and its geometry (``anchor_in_a``: its world-to-camera in A's frame and the
    placement's units, as the coarse stage pins it; ``K_anchor``, ``R_anchor`` and
    ``anchor_size``). ``aim``: turn and widen the view towards both photos' content
    (``aimed_view``), else keep the half-way turn and ``K_anchor``. ``in_depth_units``: see
    ``metres_per_unit``."""
    from ...render import render

    scale, how = metres_per_unit(b_in_a, depth_a, depth_b, K_a, K_b, metric, in_depth_units)
    metres = lambda T: np.block([[T[:3, :3], scale * T[:3, 3:4]], [np.zeros((1, 3)), np.ones((1, 1))]])
    cam_a = Camera(np.asarray(K_a, float), np.eye(4), a.shape[1], a.shape[0])
    cam_b = Camera(np.asarray(K_b, float), metres(np.asarray(b_in_a, float)), b.shape[1], b.shape[0])
    lifted = [_lifted(a, depth_a, cam_a), _lifted(b, depth_b, cam_b)]
    in_a = anchor_pose_in_a(b_in_a)
    if aim:
        R, K_anchor, size, aimed = aimed_view(*(g.means.detach().numpy().astype(np.float64) for g in lifted),
                                              metres(in_a), np.asarray(K_anchor, float), size)
        in_a[:3, 3] = R @ in_a[:3, :3].T @ in_a[:3, 3]   # same spot, turned
        in_a[:3, :3] = R
        how = {**how, **aimed}
    cam = Camera(np.asarray(K_anchor, float), metres(in_a), *size)
    with torch.no_grad():
        layer = render(Gaussians.concat(lifted), cam)
    alpha = layer.alpha.numpy()
    seen = alpha > SEEN_ALPHA
    rgb = (layer.rgb.numpy() / np.maximum(alpha[..., None], 1e-6)).clip(0, 1)
    out = np.zeros((size[1], size[0], 3), np.uint8)
    out[seen] = (rgb[seen] * 255 + 0.5).astype(np.uint8)
    geometry = {"anchor_in_a": np.round(in_a, 8).tolist(), "R_anchor": np.round(in_a[:3, :3], 8).tolist(),
                "K_anchor": np.asarray(K_anchor, float).tolist(), "anchor_size": list(size), "along": 0.5,
                "seen": round(float(seen.mean()), 4), **how}
    return out, ~seen, geometry
