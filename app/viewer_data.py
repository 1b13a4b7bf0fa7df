"""What the viewer sends viser and reads back from it, as plain data: splat arrays in chunks,
thumbnails, and the conversions between viser's camera and ours."""

from __future__ import annotations

import numpy as np
import torch

from glados.camera import Camera, median_depth as camera_median_depth
from glados.splats import Gaussians, Provenance

__all__ = ["provenance_colours", "splat_arrays", "chunk_slices", "median_depth", "long_side_size", "camera_from_viser",
           "VIEWER_BACKGROUND", "MAX_VIEWER_SPLATS", "CHUNK_SPLATS", "frustum_rgb", "point_on_ray"]

VIEWER_BACKGROUND = (1.0, 1.0, 1.0)  # viser's canvas: what "Capture view" renders behind the scene
NOTICE_MIN_S = 1.5  # the "loading N splats…" notice shows at least this long
DATA_SCALE = 100.0  # splats are sent this much larger, under a node scaled by its inverse
FRUSTUM_RGB = {"expansion": (150, 150, 150), "path": (220, 60, 120)}
PHOTO_RGB = [(40, 110, 240), (20, 160, 90), (140, 80, 200), (0, 150, 170), (90, 90, 220), (60, 140, 40),
             (170, 60, 170), (30, 90, 140)]  # photo i of the tour (blue, green, ...)
ANCHOR_RGB = (245, 170, 30)


def frustum_rgb(name: str) -> tuple[int, int, int]:
    """The frustum colour of ``view_<i>`` (by the photo's place in the tour), of any
    ``anchor_<l>`` (amber), else of FRUSTUM_RGB's kinds."""
    if name.startswith("view_"):
        return PHOTO_RGB[int(name[5:]) % len(PHOTO_RGB)]
    if name.startswith("anchor"):
        return ANCHOR_RGB
    return FRUSTUM_RGB[name]
# a scene goes to the browser in chunks of this many splats (one viser node each, about 7 MB
# on the wire), so the first shows at once; past MAX_VIEWER_SPLATS only the most opaque go
# (the quality preset makes about 1 M; software WebGL sorts 1.5 M at a few frames a second)
CHUNK_SPLATS = 250_000
MAX_VIEWER_SPLATS = 1_500_000
WARMUP_SPLAT = {"centers": np.zeros((1, 3), np.float32), "covariances": np.eye(3, dtype=np.float32)[None] * 1e-6,
                "rgbs": np.zeros((1, 3), np.float32), "opacities": np.zeros((1, 1), np.float32)}  # drawn as nothing
THUMBNAIL_SIDE = 160  # the images on the frusta (sent once per build)
CATEGORY_RGB = {"observed": (0.20, 0.55, 0.95), "anchor": (0.98, 0.70, 0.15), "generated": (0.90, 0.25, 0.45)}


def provenance_colours(codes: torch.Tensor) -> np.ndarray:
    out = np.empty((len(codes), 3), np.float32)
    out[Provenance.is_observed(codes).numpy()] = CATEGORY_RGB["observed"]
    out[Provenance.is_anchor(codes).numpy()] = CATEGORY_RGB["anchor"]
    out[Provenance.is_generated(codes).numpy()] = CATEGORY_RGB["generated"]
    return out


def splat_arrays(g: Gaussians, by_provenance: bool = False, max_splats: int | None = None) -> dict[str, np.ndarray]:
    """What viser's ``add_gaussian_splats`` takes (activated values), scaled by DATA_SCALE,
    the most opaque first (the first chunk a browser gets shows the most), at most
    ``max_splats`` (default MAX_VIEWER_SPLATS) of them."""
    max_splats = MAX_VIEWER_SPLATS if max_splats is None else max_splats
    order = torch.argsort(g.opacities().detach(), descending=True, stable=True)[:max_splats]
    g = g.select(order)
    with torch.no_grad():
        cov = g.covariances().numpy().astype(np.float32) * DATA_SCALE**2
        rgb = provenance_colours(g.provenance) if by_provenance else g.rgb().numpy().astype(np.float32)
        return {
            "centers": g.means.numpy().astype(np.float32) * DATA_SCALE,
            "covariances": cov,
            "rgbs": rgb,
            "opacities": g.opacities().numpy().astype(np.float32)[:, None],
        }


def chunk_slices(n: int, chunk: int = CHUNK_SPLATS) -> list[slice]:
    """The chunks a scene of ``n`` splats is sent in (none for an empty scene)."""
    return [slice(i, min(i + chunk, n)) for i in range(0, n, max(1, chunk))]


def _thumbnail(image: np.ndarray | None) -> np.ndarray | None:
    if image is None:
        return None
    import cv2

    h, w = image.shape[:2]
    f = THUMBNAIL_SIDE / max(h, w)
    return cv2.resize(image, (max(1, round(w * f)), max(1, round(h * f))), interpolation=cv2.INTER_AREA) if f < 1 else image


def median_depth(g: Gaussians, cam: Camera) -> float:
    """The median depth of the splats in front of ``cam`` (1 when none is)."""
    with torch.no_grad():
        return camera_median_depth(g.means.double().numpy() if len(g) else np.zeros((0, 3)), cam)


def _quat_wxyz_to_R(q) -> np.ndarray:
    w, x, y, z = (float(v) for v in q)
    n = np.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def _R_to_wxyz(R: np.ndarray) -> tuple[float, float, float, float]:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return float(w), float(x), float(y), float(z)


def long_side_size(aspect: float, long_side: int) -> tuple[int, int]:
    """(width, height) of an image of ``aspect`` (width / height) with ``long_side`` pixels
    on its long side."""
    if aspect >= 1:
        return long_side, max(1, round(long_side / aspect))
    return max(1, round(long_side * aspect)), long_side


def camera_from_viser(wxyz, position, fov_y: float, width: int, height: int) -> Camera:
    """viser's camera (OpenCV axes, camera-to-world pose, vertical fov) as our Camera."""
    R_c2w = _quat_wxyz_to_R(wxyz)
    c2w = np.eye(4)
    c2w[:3, :3] = R_c2w
    c2w[:3, 3] = np.asarray(position, dtype=np.float64)
    f = 0.5 * height / np.tan(0.5 * fov_y)
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
    return Camera(K, np.linalg.inv(c2w), width, height)


def point_on_ray(g: Gaussians, origin, direction, min_opacity: float = 0.3, cone: float = 0.01) -> np.ndarray | None:
    """The scene's point a click's ray meets: the nearest splat (opacity >= ``min_opacity``)
    within the ray's reach, its own size or ``cone`` (radians) of the distance, whichever is
    larger; None where the ray meets nothing (the background)."""
    o = np.asarray(origin, np.float64)
    d = np.asarray(direction, np.float64)
    d = d / max(float(np.linalg.norm(d)), 1e-12)
    means = g.means.detach().double().numpy()
    rel = means - o
    t = rel @ d
    off = np.linalg.norm(rel - t[:, None] * d, axis=1)
    size = g.scales().detach().double().amax(-1).numpy()
    near = (t > 0) & (g.opacities().detach().numpy() >= min_opacity) & (off <= np.maximum(size, cone * t))
    if not near.any():
        return None
    k = np.flatnonzero(near)[np.argmin(t[near])]
    return o + t[k] * d  # on the ray, at the splat's depth: the point the visitor pointed at
